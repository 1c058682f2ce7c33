//! Writing shards: a temporary name while open, synced and renamed when complete.

use std::collections::BTreeMap;
use std::fs::{self, File};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};

use mcap::records::{MessageHeader, Metadata};

use super::encode::{CHANNELS, TOPIC_INFO, TOPIC_OUTCOME, encode_episode};
use super::hashing::HashingFile;
use super::{
    EpisodeEntry, FORMAT, META_EPISODES, META_SHARD, META_SUMMARIES, Result, SLOT_NS, ShardError, ShardMeta,
};
use crate::pb::h2r::v1 as h2rpb;
use crate::pb::schema_data;
use crate::record::{Episode, GIT_REVISION, VERSION};

#[derive(Clone, Debug)]
pub struct ShardOptions {
    /// zstd level of the chunks.
    pub zstd_level: u32,
    /// Target uncompressed chunk size in bytes.
    pub chunk_size: u64,
    /// Rotation (for [`ShardSet`]): a new shard once this many bytes are written...
    pub max_bytes: u64,
    /// ...or this many episodes.
    pub max_episodes: usize,
}

impl Default for ShardOptions {
    fn default() -> Self {
        ShardOptions { zstd_level: 1, chunk_size: 1 << 20, max_bytes: 256 << 20, max_episodes: usize::MAX }
    }
}

/// A complete shard on disk.
#[derive(Clone, Debug, PartialEq)]
pub struct ShardInfo {
    pub path: PathBuf,
    pub bytes: u64,
    /// Hex SHA-256 of the whole file.
    pub sha256: String,
    pub episodes: Vec<EpisodeEntry>,
    pub meta: ShardMeta,
    /// Protobuf bytes before compression.
    pub payload_bytes: u64,
}

impl ShardInfo {
    pub fn log_range(&self) -> (u64, u64) {
        let start = self.episodes.first().map(|e| e.log_start).unwrap_or(0);
        let end = self.episodes.last().map(|e| e.log_end).unwrap_or(0);
        (start, end)
    }
}

/// One shard being written. Dropped without [`ShardWriter::finish`], it leaves nothing behind.
pub struct ShardWriter {
    path: PathBuf,
    tmp: PathBuf,
    mcap: Option<mcap::Writer<HashingFile>>,
    channels: Vec<u16>,
    episodes: Vec<EpisodeEntry>,
    /// The `h2r.summaries` record, built as episodes are appended.
    summaries: h2rpb::EpisodeSummaries,
    /// The `h2r.shard` record, written at the end with the other tables (a store's reader
    /// reads them with the summary in one ranged read of the file's last bytes).
    shard_meta: BTreeMap<String, String>,
    meta: ShardMeta,
    payload: u64,
    sequence: u32,
    written: Arc<AtomicU64>,
}

/// The temporary name a shard has while it is written: hidden, and not ending in `.mcap`.
pub fn temporary_path(path: &Path) -> PathBuf {
    let name = path.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
    path.with_file_name(format!(".{name}.partial"))
}

impl ShardWriter {
    pub fn create(path: &Path, meta: ShardMeta, opts: &ShardOptions) -> Result<ShardWriter> {
        if path.exists() {
            return Err(ShardError::invalid(path, "already exists; shards are never overwritten"));
        }
        let tmp = temporary_path(path);
        let file = File::create(&tmp).map_err(ShardError::io(&tmp))?;
        let options = mcap::WriteOptions::new()
            .compression(Some(mcap::Compression::Zstd))
            .compression_level(opts.zstd_level)
            // On the writer's own thread: mcap's default, a zstd worker per core, spawns threads
            // for every shard that compete with the episode threads already using every core.
            .compression_threads(0)
            .chunk_size(Some(opts.chunk_size))
            .profile("h2r")
            .disable_seeking(true);
        let sink = HashingFile::new(file);
        let written = sink.position();
        let mut w = options.create(sink).map_err(ShardError::mcap(&tmp))?;
        let shard_meta = BTreeMap::from([
            ("format".to_string(), FORMAT.to_string()),
            ("h2r_version".to_string(), VERSION.to_string()),
            ("git_revision".to_string(), GIT_REVISION.to_string()),
            ("campaign".to_string(), meta.campaign.clone()),
            ("writer".to_string(), meta.writer.clone()),
            ("observations".to_string(), meta.observations.name().to_string()),
        ]);
        let mut shard_meta = shard_meta;
        if let Some(spec) = &meta.spec {
            shard_meta.insert("campaign_spec".into(), serde_json::to_string(spec).expect("spec serialises"));
        }
        if let Some(unit) = &meta.unit {
            shard_meta.insert("unit".into(), serde_json::to_string(unit).expect("a unit serialises"));
        }
        let mut channels = Vec::new();
        for (topic, schema) in CHANNELS {
            let data = schema_data(schema).expect("every channel's schema is compiled in");
            let sid = w.add_schema(schema, "protobuf", data).map_err(ShardError::mcap(&tmp))?;
            channels.push(
                w.add_channel(sid, topic, "protobuf", &BTreeMap::new()).map_err(ShardError::mcap(&tmp))?,
            );
        }
        Ok(ShardWriter {
            path: path.to_path_buf(),
            tmp,
            mcap: Some(w),
            channels,
            episodes: Vec::new(),
            summaries: Default::default(),
            shard_meta,
            meta,
            payload: 0,
            sequence: 0,
            written,
        })
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    pub fn episodes(&self) -> &[EpisodeEntry] {
        &self.episodes
    }

    /// Bytes written to the file so far (chunks are written when full).
    pub fn bytes_written(&self) -> u64 {
        self.written.load(Ordering::Relaxed)
    }

    /// Protobuf bytes appended so far.
    pub fn payload_bytes(&self) -> u64 {
        self.payload
    }

    pub fn append(&mut self, e: &Episode) -> Result<()> {
        let ordinal = self.episodes.len() as u32;
        let base = u64::from(ordinal) * SLOT_NS;
        let msgs = encode_episode(e, base, self.meta.observations, ordinal == 0);
        let end = msgs.last().map(|m| m.log_time).unwrap_or(base);
        if end - base >= SLOT_NS {
            return Err(ShardError::invalid(
                &self.path,
                format!(
                    "episode of seed {} lasts {} s, longer than a shard slot",
                    e.info.seed,
                    (end - base) / 1_000_000_000
                ),
            ));
        }
        let w = self.mcap.as_mut().expect("writer open until finish");
        for m in &msgs {
            // An episode's info and outcome each get a chunk of their own (a few hundred bytes),
            // so that the index, the coordinator's intake and `rebuild` read only those and never
            // decompress the steps. The first info shares the chunk of the schema records: a
            // chunk without messages has no message index, and readers read it whatever they ask.
            let alone = [TOPIC_INFO, TOPIC_OUTCOME].contains(&CHANNELS[m.channel].0);
            if alone && (ordinal > 0 || m.channel != 0) {
                w.flush().map_err(ShardError::mcap(&self.tmp))?;
            }
            let header = MessageHeader {
                channel_id: self.channels[m.channel],
                sequence: self.sequence,
                log_time: m.log_time,
                publish_time: m.log_time,
            };
            self.sequence = self.sequence.wrapping_add(1);
            w.write_to_known_channel(&header, &m.data).map_err(ShardError::mcap(&self.tmp))?;
            if alone {
                w.flush().map_err(ShardError::mcap(&self.tmp))?;
            }
            self.payload += m.data.len() as u64;
        }
        self.episodes.push(EpisodeEntry {
            seed: e.info.seed,
            ordinal,
            log_start: base,
            log_end: end,
            status: e.outcome.status.clone(),
            steps: e.steps.len() as u32,
        });
        // The record holds the messages as written (their timestamps are the slot's).
        let written =
            |topic: &str| msgs.iter().find(|m| CHANNELS[m.channel].0 == topic).map(|m| m.data.as_slice());
        let info = written(TOPIC_INFO).and_then(|d| prost::Message::decode(d).ok());
        let outcome = written(TOPIC_OUTCOME).and_then(|d| prost::Message::decode(d).ok());
        self.summaries.episodes.push(h2rpb::EpisodeSummary { info, outcome });
        Ok(())
    }

    /// Writes the episode table and the summary, syncs, renames into place.
    pub fn finish(mut self) -> Result<ShardInfo> {
        let mut w = self.mcap.take().expect("writer open until finish");
        let table = serde_json::to_string(&self.episodes).expect("episode entries serialise");
        let summaries = {
            use base64::Engine;
            base64::engine::general_purpose::STANDARD.encode(prost::Message::encode_to_vec(&self.summaries))
        };
        let shard_meta = std::mem::take(&mut self.shard_meta);
        w.write_metadata(&Metadata { name: META_SHARD.into(), metadata: shard_meta })
            .map_err(ShardError::mcap(&self.tmp))?;
        w.write_metadata(&Metadata {
            name: META_SUMMARIES.into(),
            metadata: BTreeMap::from([("episodes".to_string(), summaries)]),
        })
        .map_err(ShardError::mcap(&self.tmp))?;
        w.write_metadata(&Metadata {
            name: META_EPISODES.into(),
            metadata: BTreeMap::from([("episodes".to_string(), table)]),
        })
        .map_err(ShardError::mcap(&self.tmp))?;
        w.finish().map_err(ShardError::mcap(&self.tmp))?;
        let (_file, digest) = w.into_inner().finish().map_err(ShardError::io(&self.tmp))?;
        let bytes = fs::metadata(&self.tmp).map_err(ShardError::io(&self.tmp))?.len();
        fs::rename(&self.tmp, &self.path).map_err(ShardError::io(&self.path))?;
        sync_dir(&self.path);
        Ok(ShardInfo {
            path: self.path.clone(),
            bytes,
            sha256: hex::encode(digest),
            episodes: std::mem::take(&mut self.episodes),
            meta: self.meta.clone(),
            payload_bytes: self.payload,
        })
    }
}

/// Makes a rename durable (best effort: not every platform can open a directory).
fn sync_dir(path: &Path) {
    if let Some(dir) = path.parent()
        && let Ok(d) = File::open(if dir.as_os_str().is_empty() { Path::new(".") } else { dir })
    {
        let _ = d.sync_all();
    }
}

impl Drop for ShardWriter {
    fn drop(&mut self) {
        if self.mcap.take().is_some() {
            // Unfinished: the partial file must not survive to look like data.
            let _ = fs::remove_file(&self.tmp);
        }
    }
}

/// Shards rotated by size or episode count: `DIR/PREFIX-000000.mcap`, `-000001`, ...
pub struct ShardSet {
    dir: PathBuf,
    prefix: String,
    meta: ShardMeta,
    opts: ShardOptions,
    current: Option<ShardWriter>,
    next: u32,
    done: Vec<ShardInfo>,
}

impl ShardSet {
    pub fn new(dir: &Path, prefix: &str, meta: ShardMeta, opts: ShardOptions) -> ShardSet {
        ShardSet {
            dir: dir.to_path_buf(),
            prefix: prefix.into(),
            meta,
            opts,
            current: None,
            next: 0,
            done: vec![],
        }
    }

    pub fn append(&mut self, e: &Episode) -> Result<()> {
        if self.current.is_none() {
            let path = self.dir.join(format!("{}-{:06}.mcap", self.prefix, self.next));
            self.next += 1;
            self.current = Some(ShardWriter::create(&path, self.meta.clone(), &self.opts)?);
        }
        let w = self.current.as_mut().expect("just opened");
        w.append(e)?;
        if w.bytes_written() >= self.opts.max_bytes || w.episodes().len() >= self.opts.max_episodes {
            let w = self.current.take().expect("open");
            self.done.push(w.finish()?);
        }
        Ok(())
    }

    /// Finishes the open shard and returns every shard written.
    pub fn finish(mut self) -> Result<Vec<ShardInfo>> {
        if let Some(w) = self.current.take() {
            self.done.push(w.finish()?);
        }
        Ok(std::mem::take(&mut self.done))
    }
}
