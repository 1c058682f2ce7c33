//! Reading shards: the summary and episode table first, then only the chunks an episode spans.

use std::collections::BTreeMap;
use std::fs::File;
use std::path::{Path, PathBuf};

use h2r_sim::episode::Phase;
use mcap::sans_io::indexed_reader::{IndexedReadEvent, IndexedReader, IndexedReaderOptions};
use mcap::sans_io::{LinearReadEvent, LinearReader, LinearReaderOptions};
use memmap2::Mmap;
use prost::Message;
use serde::Serialize;

use super::encode::{
    self, HAND_ENTITY, OBJECT_ENTITY, TOPIC_ACTION, TOPIC_CLOUD, TOPIC_INFO, TOPIC_OUTCOME, TOPIC_SCENE,
    TOPIC_STATE,
};
use super::{
    EpisodeEntry, FORMAT, META_EPISODES, META_SHARD, META_SUMMARIES, Result, SLOT_NS, ShardError, ShardMeta,
};
use crate::pb::foxglove as fx;
use crate::pb::from_pose;
use crate::pb::h2r::v1 as h2rpb;
use crate::record::{
    CloudSource, Episode, EpisodeInfo, EpisodeOutcome, Geometry, Observations, Step, phase_from_pb,
};

/// The largest record or uncompressed chunk a reader accepts. Shards are written in 1 MiB
/// chunks (`ShardOptions::chunk_size`) of messages of a few KB; the bound keeps a damaged or
/// hostile file (an upload's checksum only proves it arrived as sent) from making the reader
/// allocate whatever its length fields claim.
pub const MAX_RECORD_BYTES: usize = 256 << 20;

/// A small shard: read into memory rather than mapped (for the coordinator's checks of uploads
/// of a few KB, a map's page faults and the unmap's TLB shootdown on every core cost more than
/// copying the bytes), and kept in memory by the coordinator as it arrives.
pub const SMALL_SHARD_BYTES: u64 = 1 << 20;

/// A shard's bytes: mapped, or read when small.
enum FileBytes {
    Mapped(Mmap),
    Read(Vec<u8>),
}

impl std::ops::Deref for FileBytes {
    type Target = [u8];
    fn deref(&self) -> &[u8] {
        match self {
            FileBytes::Mapped(m) => m,
            FileBytes::Read(v) => v,
        }
    }
}

/// An open, complete shard.
pub struct ShardReader {
    path: PathBuf,
    map: FileBytes,
    summary: mcap::Summary,
    meta: BTreeMap<String, String>,
    episodes: Vec<EpisodeEntry>,
    /// The `h2r.summaries` record, where the writer's version wrote one.
    recorded: Option<Vec<(EpisodeInfo, EpisodeOutcome)>>,
}

/// A shard's metadata records as read: the `h2r.shard` map, the episode table and the
/// recorded summaries (shards from before them lack them).
pub(crate) struct Tables {
    pub meta: BTreeMap<String, String>,
    pub episodes: Vec<EpisodeEntry>,
    pub recorded: Option<Vec<(EpisodeInfo, EpisodeOutcome)>>,
}

impl Tables {
    pub fn read(
        path: &Path,
        records: impl Iterator<Item = Result<mcap::records::Metadata>>,
    ) -> Result<Tables> {
        let mut meta = BTreeMap::new();
        let (mut episodes, mut recorded) = (None, None);
        for m in records {
            let m = m?;
            let value = |k: &str| m.metadata.get(k).map(String::as_str).unwrap_or("");
            if m.name == META_SHARD {
                meta = m.metadata;
            } else if m.name == META_EPISODES {
                episodes = Some(
                    serde_json::from_str::<Vec<EpisodeEntry>>(value("episodes"))
                        .map_err(|e| ShardError::invalid(path, format!("bad {META_EPISODES} table: {e}")))?,
                );
            } else if m.name == META_SUMMARIES {
                recorded =
                    Some(decode_summaries(value("episodes")).map_err(|e| {
                        ShardError::invalid(path, format!("bad {META_SUMMARIES} record: {e}"))
                    })?);
            }
        }
        match meta.get("format") {
            Some(f) if f == FORMAT => {}
            Some(f) => {
                return Err(ShardError::invalid(path, format!("shard format {f}, this h2r reads {FORMAT}")));
            }
            None => {
                return Err(ShardError::invalid(path, format!("no {META_SHARD} metadata: not an h2r shard")));
            }
        }
        let episodes =
            episodes.ok_or_else(|| ShardError::invalid(path, format!("no {META_EPISODES} metadata")))?;
        if let Some(r) = &recorded
            && (r.len() != episodes.len() || r.iter().zip(&episodes).any(|((i, _), e)| i.seed != e.seed))
        {
            return Err(ShardError::invalid(
                path,
                format!("the {META_SUMMARIES} record does not list the episode table's seeds"),
            ));
        }
        Ok(Tables { meta, episodes, recorded })
    }

    /// The `h2r.shard` map as a [`ShardMeta`].
    pub fn shard_meta(meta: &BTreeMap<String, String>) -> ShardMeta {
        ShardMeta {
            campaign: meta.get("campaign").cloned().unwrap_or_default(),
            writer: meta.get("writer").cloned().unwrap_or_default(),
            spec: meta.get("campaign_spec").and_then(|s| serde_json::from_str(s).ok()),
            unit: meta.get("unit").and_then(|s| serde_json::from_str(s).ok()),
            observations: meta
                .get("observations")
                .and_then(|s| Observations::parse(s))
                .unwrap_or_else(Observations::legacy),
        }
    }
}

fn decode_summaries(text: &str) -> std::result::Result<Vec<(EpisodeInfo, EpisodeOutcome)>, String> {
    use base64::Engine;
    let bytes = base64::engine::general_purpose::STANDARD.decode(text).map_err(|e| e.to_string())?;
    let all = h2rpb::EpisodeSummaries::decode(bytes.as_slice()).map_err(|e| e.to_string())?;
    all.episodes
        .into_iter()
        .map(|s| match (s.info, s.outcome) {
            (Some(i), Some(o)) => Ok((i, o)),
            _ => Err("an episode without its info or outcome".to_string()),
        })
        .collect()
}

fn map_file(path: &Path) -> Result<FileBytes> {
    use std::io::Read;
    let mut f = File::open(path).map_err(ShardError::io(path))?;
    let len = f.metadata().map_err(ShardError::io(path))?.len();
    if len < SMALL_SHARD_BYTES {
        let mut v = Vec::with_capacity(len as usize);
        f.read_to_end(&mut v).map_err(ShardError::io(path))?;
        return Ok(FileBytes::Read(v));
    }
    // SAFETY: shards are immutable once renamed into place; nothing writes a mapped file.
    unsafe { Mmap::map(&f) }.map(FileBytes::Mapped).map_err(ShardError::io(path))
}

impl ShardReader {
    pub fn open(path: &Path) -> Result<ShardReader> {
        Self::parse(path, map_file(path)?)
    }

    /// A shard whose bytes are already in memory (an upload just received and written to
    /// `path`, the name its messages give): the same checks as `open`, without reading it back.
    pub fn from_bytes(path: &Path, bytes: Vec<u8>) -> Result<ShardReader> {
        Self::parse(path, FileBytes::Read(bytes))
    }

    fn parse(path: &Path, map: FileBytes) -> Result<ShardReader> {
        if map.len() < 8 || &map[..8] != mcap::MAGIC {
            return Err(ShardError::invalid(path, "not an MCAP file (bad magic at the start)"));
        }
        if &map[map.len() - 8..] != mcap::MAGIC {
            return Err(ShardError::invalid(
                path,
                "truncated: no MCAP footer at the end (an interrupted write?); `recover` can salvage its complete episodes",
            ));
        }
        let summary = mcap::Summary::read(&map)
            .map_err(ShardError::mcap(path))?
            .ok_or_else(|| ShardError::invalid(path, "no summary section; shards always have one"))?;
        let records = summary
            .metadata_indexes
            .iter()
            .map(|idx| mcap::read::metadata(&map, idx).map_err(ShardError::mcap(path)));
        let Tables { meta, episodes, recorded } = Tables::read(path, records)?;
        Ok(ShardReader { path: path.to_path_buf(), map, summary, meta, episodes, recorded })
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    pub fn episodes(&self) -> &[EpisodeEntry] {
        &self.episodes
    }

    pub fn meta(&self) -> ShardMeta {
        Tables::shard_meta(&self.meta)
    }

    /// Whether the shard stores its clouds (shards from before the choice do).
    pub fn observations(&self) -> Observations {
        self.meta().observations
    }

    /// The `h2r.summaries` record (every episode's info and outcome), where the shard has one.
    pub fn recorded_summaries(&self) -> Option<&[(EpisodeInfo, EpisodeOutcome)]> {
        self.recorded.as_deref()
    }

    /// The `h2r.shard` metadata record as written (format, versions, campaign).
    pub fn metadata(&self) -> &BTreeMap<String, String> {
        &self.meta
    }

    pub fn summary(&self) -> &mcap::Summary {
        &self.summary
    }

    pub fn bytes(&self) -> u64 {
        self.map.len() as u64
    }

    /// The whole file, for checksums.
    pub fn data(&self) -> &[u8] {
        &self.map
    }

    /// The episode of `seed`, read through the chunk index.
    pub fn read_episode(&self, seed: u64) -> Result<Episode> {
        self.read_entry(self.entry(seed)?)
    }

    fn entry(&self, seed: u64) -> Result<&EpisodeEntry> {
        self.episodes
            .iter()
            .find(|e| e.seed == seed)
            .ok_or_else(|| ShardError::NoEpisode { path: self.path.clone(), seed })
    }

    pub fn read_entry(&self, entry: &EpisodeEntry) -> Result<Episode> {
        self.read_entry_with(entry, CloudSteps::All)
    }

    /// The episode of `seed` without its clouds (none decoded, none re-rendered: every step's
    /// cloud is empty and [`Episode::clouds`] says [`CloudSource::Skipped`]).
    pub fn read_episode_without_clouds(&self, seed: u64) -> Result<Episode> {
        self.read_entry_with(self.entry(seed)?, CloudSteps::None)
    }

    /// The episode of `seed` with the clouds of the steps `clouds` names.
    pub fn read_episode_with(&self, seed: u64, clouds: CloudSteps) -> Result<Episode> {
        self.read_entry_with(self.entry(seed)?, clouds)
    }

    fn read_entry_with(&self, entry: &EpisodeEntry, clouds: CloudSteps) -> Result<Episode> {
        let opts = IndexedReaderOptions::new().starting_at(entry.log_start).ending_before(entry.log_end + 1);
        let mut asm = Assembler { clouds, ..Default::default() };
        self.indexed(opts, |topic, t, data| {
            asm.add(topic, t, data).map_err(|w| ShardError::invalid(&self.path, w))
        })?;
        let ep = asm
            .finish()
            .map_err(|w| ShardError::invalid(&self.path, format!("episode of seed {}: {w}", entry.seed)))?;
        if ep.info.seed != entry.seed {
            return Err(ShardError::invalid(
                &self.path,
                format!("episode table says seed {} but the messages hold seed {}", entry.seed, ep.info.seed),
            ));
        }
        Ok(ep)
    }

    /// Each episode's info and outcome (only the chunks holding them are read), in table order.
    pub fn summaries(&self) -> Result<Vec<(EpisodeInfo, EpisodeOutcome)>> {
        let opts = IndexedReaderOptions::new().include_topics([TOPIC_INFO, TOPIC_OUTCOME]);
        let mut infos: BTreeMap<u64, EpisodeInfo> = BTreeMap::new();
        let mut outcomes: BTreeMap<u64, EpisodeOutcome> = BTreeMap::new();
        self.indexed(opts, |topic, t, data| {
            let slot = t / SLOT_NS;
            let bad = |w| ShardError::invalid(&self.path, w);
            if topic == TOPIC_INFO {
                infos.insert(slot, decode(topic, data).map_err(bad)?);
            } else if topic == TOPIC_OUTCOME {
                outcomes.insert(slot, decode(topic, data).map_err(bad)?);
            }
            Ok(())
        })?;
        self.episodes
            .iter()
            .map(|e| {
                let slot = e.log_start / SLOT_NS;
                match (infos.remove(&slot), outcomes.remove(&slot)) {
                    (Some(i), Some(o)) if i.seed == e.seed => Ok((i, o)),
                    _ => Err(ShardError::invalid(
                        &self.path,
                        format!("episode of seed {} lacks its info or outcome", e.seed),
                    )),
                }
            })
            .collect()
    }

    /// Every episode in order.
    pub fn iter(&self) -> impl Iterator<Item = Result<Episode>> + '_ {
        self.episodes.iter().map(|e| self.read_entry(e))
    }

    /// Feeds `f` (topic, log time, bytes) every message the options select, reading only the
    /// chunks they need out of the mapped file.
    fn indexed(
        &self,
        opts: IndexedReaderOptions,
        mut f: impl FnMut(&str, u64, &[u8]) -> Result<()>,
    ) -> Result<()> {
        let opts = opts.with_record_length_limit(MAX_RECORD_BYTES);
        let mut reader =
            IndexedReader::new_with_options(&self.summary, opts).map_err(ShardError::mcap(&self.path))?;
        reader
            .add_decompressor(super::zstd_pool::PooledZstd::new().map_err(ShardError::mcap(&self.path))?)
            .map_err(ShardError::mcap(&self.path))?;
        while let Some(event) = reader.next_event() {
            match event.map_err(ShardError::mcap(&self.path))? {
                IndexedReadEvent::ReadChunkRequest { offset, length } => {
                    let Some(bytes) = self.map.get(offset as usize..offset as usize + length) else {
                        return Err(ShardError::invalid(
                            &self.path,
                            format!("chunk at {offset} runs past the end"),
                        ));
                    };
                    reader.insert_chunk_record_data(offset, bytes).map_err(ShardError::mcap(&self.path))?;
                }
                IndexedReadEvent::Message { header, data } => {
                    let topic = self.topic(header.channel_id)?;
                    f(topic, header.log_time, data)?;
                }
            }
        }
        Ok(())
    }

    fn topic(&self, channel: u16) -> Result<&str> {
        self.summary
            .channels
            .get(&channel)
            .map(|c| c.topic.as_str())
            .ok_or_else(|| ShardError::invalid(&self.path, format!("message on unknown channel {channel}")))
    }

    /// Checks every chunk's CRC (over its decompressed records) through the chunk index,
    /// without decoding messages: what the coordinator's intake and `index rebuild` ask of every
    /// shard. Returns the chunks checked.
    pub fn check_crcs(&self) -> Result<usize> {
        let mut out = Vec::new();
        for c in &self.summary.chunk_indexes {
            let at = c.chunk_start_offset;
            let bad = |what: String| ShardError::invalid(&self.path, format!("chunk at byte {at}: {what}"));
            let record = usize::try_from(at)
                .ok()
                .zip(usize::try_from(c.chunk_length).ok())
                .and_then(|(a, n)| self.map.get(a..a.checked_add(n)?))
                .ok_or_else(|| bad("runs past the end of the file".into()))?;
            if record.len() < 9 || record[0] != mcap::records::op::CHUNK {
                return Err(bad("not a chunk record".into()));
            }
            let chunk = mcap::parse_record(record[0], &record[9..]).map_err(ShardError::mcap(&self.path))?;
            let mcap::records::Record::Chunk { header, data } = chunk else {
                return Err(bad("not a chunk record".into()));
            };
            let size = usize::try_from(header.uncompressed_size)
                .ok()
                .filter(|&n| n <= MAX_RECORD_BYTES)
                .ok_or_else(|| bad(format!("{} bytes uncompressed, too large", header.uncompressed_size)))?;
            out.clear();
            out.resize(size, 0);
            match header.compression.as_str() {
                "" if data.len() == size => out.copy_from_slice(&data),
                "zstd" => super::zstd_pool::decode_frame(&data, &mut out).map_err(|e| bad(e.to_string()))?,
                other => {
                    return Err(bad(format!("compression '{other}' or its size is not what was written")));
                }
            }
            if header.uncompressed_crc != 0 && crc32fast::hash(&out) != header.uncompressed_crc {
                return Err(bad("CRC mismatch: its records are damaged".into()));
            }
        }
        Ok(self.summary.chunk_indexes.len())
    }

    /// Every record of the file in order, each chunk's CRC checked before it is read.
    fn records(&self, mut each: impl FnMut(mcap::records::Record<'_>) -> Result<()>) -> Result<()> {
        // mcap's MessageStream reads a chunk's records before it checks the chunk's CRC and
        // trusts their lengths, so one damaged byte could ask for any allocation (a flipped byte
        // asked for 225 GB and aborted the process). The sans-io reader checks each chunk's CRC
        // before reading into it and refuses anything larger than MAX_RECORD_BYTES.
        let opts = LinearReaderOptions::default()
            .with_prevalidate_chunk_crcs(true)
            .with_record_length_limit(MAX_RECORD_BYTES);
        let mut reader = LinearReader::new_with_options(opts);
        // The thread's pooled zstd context: this loop may decode one chunk over several calls,
        // and nothing else on this thread decodes until it ends (`each` only parses).
        reader
            .add_decompressor(super::zstd_pool::PooledZstd::new().map_err(ShardError::mcap(&self.path))?)
            .map_err(ShardError::mcap(&self.path))?;
        let mut rest: &[u8] = &self.map;
        while let Some(event) = reader.next_event() {
            match event.map_err(ShardError::mcap(&self.path))? {
                LinearReadEvent::ReadRequest(need) => {
                    let len = need.min(rest.len());
                    reader.insert(len).copy_from_slice(&rest[..len]);
                    reader.notify_read(len);
                    rest = &rest[len..];
                }
                LinearReadEvent::Record { opcode, data } => {
                    each(mcap::parse_record(opcode, data).map_err(ShardError::mcap(&self.path))?)?
                }
            }
        }
        Ok(())
    }

    /// Decodes every message of the file in one pass, checking chunk CRCs: the deep check.
    pub fn validate(&self) -> Result<usize> {
        let mut n = 0;
        let mut asms: BTreeMap<u64, Assembler> = BTreeMap::new();
        self.records(|record| {
            if let mcap::records::Record::Message { header, data } = record {
                let topic = self.topic(header.channel_id)?;
                asms.entry(header.log_time / SLOT_NS)
                    .or_default()
                    .add(topic, header.log_time, &data)
                    .map_err(|w| ShardError::invalid(&self.path, w))?;
                n += 1;
            }
            Ok(())
        })?;
        if asms.len() != self.episodes.len() {
            return Err(ShardError::invalid(
                &self.path,
                format!(
                    "{} episodes in the messages, {} in the episode table",
                    asms.len(),
                    self.episodes.len()
                ),
            ));
        }
        for (slot, a) in asms {
            a.finish()
                .map_err(|w| ShardError::invalid(&self.path, format!("episode in slot {slot}: {w}")))?;
        }
        // What a store's reader indexes from (the summaries record) is what the chunks hold.
        if let Some(recorded) = self.recorded_summaries()
            && recorded != self.summaries()?.as_slice()
        {
            return Err(ShardError::invalid(
                &self.path,
                format!("the {META_SUMMARIES} record differs from the episodes' info and outcome messages"),
            ));
        }
        Ok(n)
    }

    pub fn stats(&self) -> ShardStats {
        let counts =
            self.summary.stats.as_ref().map(|s| s.channel_message_counts.clone()).unwrap_or_default();
        let mut topics: Vec<TopicStats> = self
            .summary
            .channels
            .iter()
            .map(|(id, c)| TopicStats {
                topic: c.topic.clone(),
                schema: c.schema.as_ref().map(|s| s.name.clone()).unwrap_or_default(),
                messages: counts.get(id).copied().unwrap_or(0),
            })
            .collect();
        topics.sort_by(|a, b| a.topic.cmp(&b.topic));
        let chunks = &self.summary.chunk_indexes;
        ShardStats {
            path: self.path.display().to_string(),
            bytes: self.bytes(),
            episodes: self.episodes.clone(),
            messages: self.summary.stats.as_ref().map(|s| s.message_count).unwrap_or(0),
            chunks: chunks.len(),
            compressed_bytes: chunks.iter().map(|c| c.compressed_size).sum(),
            uncompressed_bytes: chunks.iter().map(|c| c.uncompressed_size).sum(),
            topics,
            metadata: self.meta.clone(),
        }
    }
}

#[derive(Clone, Debug, Serialize)]
pub struct TopicStats {
    pub topic: String,
    pub schema: String,
    pub messages: u64,
}

/// What `h2r shard inspect` shows.
#[derive(Clone, Debug, Serialize)]
pub struct ShardStats {
    pub path: String,
    pub bytes: u64,
    pub episodes: Vec<EpisodeEntry>,
    pub messages: u64,
    pub chunks: usize,
    pub compressed_bytes: u64,
    pub uncompressed_bytes: u64,
    pub topics: Vec<TopicStats>,
    pub metadata: BTreeMap<String, String>,
}

/// The complete episodes of a shard whose end is missing (an interrupted write): messages are
/// read from the start until the first damaged record, and every episode with its outcome kept.
pub fn recover(path: &Path) -> Result<Vec<Episode>> {
    let map = map_file(path)?;
    let opts = mcap::read::Options::IgnoreEndMagic | mcap::read::Options::ValidateChunkCrcs;
    let mut asms: BTreeMap<u64, Assembler> = BTreeMap::new();
    let stream = mcap::MessageStream::new_with_options(&map, opts).map_err(ShardError::mcap(path))?;
    for m in stream {
        let Ok(m) = m else { break };
        if asms.entry(m.log_time / SLOT_NS).or_default().add(&m.channel.topic, m.log_time, &m.data).is_err() {
            break;
        }
    }
    Ok(asms.into_values().filter_map(|a| a.finish().ok()).collect())
}

#[derive(Default)]
struct PartialStep {
    state: Option<h2rpb::RobotState>,
    action: Option<h2rpb::ExpertAction>,
    cloud: Option<h2r_sim::camera::PointCloud>,
}

/// Collects one episode's messages (any order) into an [`Episode`].
#[derive(Default)]
struct Assembler {
    info: Option<h2rpb::EpisodeInfo>,
    geometry: Option<Geometry>,
    steps: BTreeMap<u64, PartialStep>,
    outcome: Option<h2rpb::EpisodeOutcome>,
    /// Which steps' clouds to give.
    clouds: CloudSteps,
}

/// Which steps of an episode a read gives clouds for.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum CloudSteps {
    /// Every step's.
    #[default]
    All,
    /// Those of the steps up to the last the policy acted in (phase `Approach`), the clouds a
    /// learner's samples use: a compact shard's later steps are not re-rendered and keep an
    /// empty cloud (a full shard's are decoded as recorded). The earlier steps' clouds are
    /// the ones [`CloudSteps::All`] gives, since an empty view only repeats earlier steps.
    ThroughApproach,
    /// None: recorded clouds are not decoded, compact ones not re-rendered, every step's cloud
    /// is empty and [`Episode::clouds`] says [`CloudSource::Skipped`].
    None,
}

fn decode<M: Message + Default>(topic: &str, data: &[u8]) -> std::result::Result<M, String> {
    M::decode(data).map_err(|e| format!("undecodable message on {topic}: {e}"))
}

impl Assembler {
    fn add(&mut self, topic: &str, t: u64, data: &[u8]) -> std::result::Result<(), String> {
        match topic {
            TOPIC_INFO => self.info = Some(decode(topic, data)?),
            TOPIC_OUTCOME => self.outcome = Some(decode(topic, data)?),
            TOPIC_SCENE => {
                let u: fx::SceneUpdate = decode(topic, data)?;
                let mesh = |id: &str| {
                    u.entities
                        .iter()
                        .find(|e| e.id == id)
                        .and_then(|e| e.triangles.first())
                        .map(encode::mesh_of)
                };
                if let (Some(object), Some(hand)) = (mesh(OBJECT_ENTITY), mesh(HAND_ENTITY)) {
                    self.geometry = Some(Geometry { object, hand });
                }
            }
            TOPIC_STATE => self.steps.entry(t).or_default().state = Some(decode(topic, data)?),
            TOPIC_ACTION => self.steps.entry(t).or_default().action = Some(decode(topic, data)?),
            TOPIC_CLOUD if self.clouds == CloudSteps::None => {}
            TOPIC_CLOUD => {
                let c: fx::PointCloud = decode(topic, data)?;
                let cloud = encode::cloud_of(&c)
                    .ok_or_else(|| format!("point cloud on {topic} is not h2r's layout"))?;
                self.steps.entry(t).or_default().cloud = Some(cloud);
            }
            // Transforms repeat what the robot state holds; viewers use them.
            _ => {}
        }
        Ok(())
    }

    fn finish(self) -> std::result::Result<Episode, String> {
        let info = self.info.ok_or("no episode info message")?;
        let outcome = self.outcome.ok_or("no outcome message (incomplete episode)")?;
        let mut steps = Vec::with_capacity(self.steps.len());
        // A compact record holds no clouds at all; a full one, one per step.
        let recorded = self.steps.values().any(|p| p.cloud.is_some());
        for (t, p) in self.steps {
            let (Some(s), Some(a)) = (p.state, p.action) else {
                return Err(format!("step at log time {t} lacks its state or action"));
            };
            let cloud = match p.cloud {
                Some(c) => c,
                None if !recorded => Default::default(),
                None => return Err(format!("step at log time {t} lacks its cloud")),
            };
            let joints: [f64; 9] = s
                .joints
                .as_slice()
                .try_into()
                .map_err(|_| format!("step {}: {} joints, not 9", s.step, s.joints.len()))?;
            let ee_delta: [f64; 6] = a
                .ee_delta
                .as_slice()
                .try_into()
                .map_err(|_| format!("step {}: action is not 6-D", s.step))?;
            let joint_targets: [f64; 9] =
                a.joint_targets.as_slice().try_into().map_err(|_| {
                    format!("step {}: {} joint targets, not 9", s.step, a.joint_targets.len())
                })?;
            let phase = h2rpb::Phase::try_from(s.phase)
                .ok()
                .and_then(phase_from_pb)
                .ok_or_else(|| format!("step {}: bad phase {}", s.step, s.phase))?;
            steps.push(Step {
                step: s.step,
                time_s: s.time_s,
                frame: s.frame,
                phase,
                joints,
                ee_pose: from_pose(s.ee_pose.as_ref()),
                object_pose: from_pose(s.object_pose.as_ref()),
                hand_pose: from_pose(s.hand_pose.as_ref()),
                ee_delta,
                joint_targets,
                close_gripper: a.close_gripper,
                motion: a.motion,
                cloud,
            });
        }
        let clouds = if self.clouds == CloudSteps::None {
            CloudSource::Skipped
        } else if recorded || steps.is_empty() {
            CloudSource::Recorded
        } else {
            let through = match self.clouds {
                CloudSteps::ThroughApproach => {
                    steps.iter().rposition(|s| s.phase == Phase::Approach).map_or(0, |i| i + 1)
                }
                _ => steps.len(),
            };
            crate::render::render_clouds(&info, self.geometry.as_ref(), &mut steps[..through])?;
            CloudSource::Rendered
        };
        Ok(Episode { info, clouds, geometry: self.geometry, steps, outcome })
    }
}
