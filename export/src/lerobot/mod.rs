//! The LeRobot v3.0 dataset layout, from the episodes an index query names:
//!
//! ```text
//! OUT/meta/info.json                              features, totals, fps, splits, paths
//! OUT/meta/stats.json                             per-feature min, max, mean, std, count, quantiles
//! OUT/meta/tasks.parquet                          the one task
//! OUT/meta/episodes/chunk-000/file-000.parquet    one row per episode (lengths, places, h2r's metadata)
//! OUT/data/chunk-000/file-000.parquet             one row per frame, episodes in order
//! ```
//!
//! Frames are the recorded action steps (LeRobot's fps is 1 / the action step). Compact shards
//! are re-rendered on the way, as the trainer's loader does. The output is written under a
//! temporary name and renamed when complete; the same query and data give the same bytes.

mod features;
mod files;
mod frames;
mod meta;
mod stats;

use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};

use h2r_sim::config::SimConfig;
use h2r_storage::index::IndexedEpisode;
use h2r_storage::shard::ShardReader;
use rayon::prelude::*;

pub use features::JOINTS;
pub use frames::NO_POINT;

/// LeRobot's defaults: files per chunk directory, and the size a data file is closed at.
pub const CHUNKS_SIZE: u32 = 1000;
pub const FILE_SIZE_MB: u64 = 100;

/// The one task every h2r episode performs.
pub const TASK: &str = "hand-over: take the object from the human hand";

#[derive(Debug, thiserror::Error)]
pub enum ExportError {
    #[error("{path}: already exists (choose a new --out; nothing was written)")]
    Exists { path: PathBuf },
    #[error("the query names no episodes")]
    Empty,
    #[error("{path}: {source}")]
    Io { path: PathBuf, source: std::io::Error },
    #[error("{path}: seed {seed}: {what}")]
    Episode { path: PathBuf, seed: i64, what: String },
    #[error("writing parquet: {0}")]
    Parquet(#[from] parquet::errors::ParquetError),
    #[error("building columns: {0}")]
    Arrow(#[from] arrow_schema::ArrowError),
    #[error("cannot start {threads} threads: {what}")]
    Threads { threads: usize, what: String },
}

/// What frames carry of the camera.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Observations {
    /// The cloud (`observation.points`, `observation.point_labels`).
    Points,
    /// Poses, joints and actions only.
    None,
}

#[derive(Clone, Debug)]
pub struct Options {
    pub observations: Observations,
    /// A data file is closed, and the next begun, once it holds this many megabytes (MiB).
    /// Default [`FILE_SIZE_MB`].
    pub file_size_mb: u64,
    /// Files per chunk directory. Default [`CHUNKS_SIZE`].
    pub chunks_size: u32,
    /// Threads reading (and re-rendering) episodes; writing is sequential.
    pub threads: usize,
}

impl Default for Options {
    fn default() -> Self {
        Options {
            observations: Observations::Points,
            file_size_mb: FILE_SIZE_MB,
            chunks_size: CHUNKS_SIZE,
            threads: std::thread::available_parallelism().map_or(1, |n| n.get()),
        }
    }
}

/// What an export wrote.
#[derive(Clone, Debug, serde::Serialize)]
pub struct Summary {
    pub out: PathBuf,
    pub episodes: u64,
    pub frames: u64,
    pub data_files: usize,
    pub bytes: u64,
}

/// Episodes in dataset order: train, val, test (each a contiguous range for `splits`), then by
/// campaign and seed.
fn ordered(rows: &[IndexedEpisode]) -> Vec<&IndexedEpisode> {
    let rank = |s: &str| ["train", "val", "test"].iter().position(|x| *x == s).unwrap_or(3);
    let mut v: Vec<&IndexedEpisode> = rows.iter().collect();
    v.sort_by(|a, b| {
        (rank(&a.split), &a.split, &a.campaign, a.seed).cmp(&(rank(&b.split), &b.split, &b.campaign, b.seed))
    });
    v
}

/// Writes the episodes of `rows` (an index query's answer, shards under `data`) to `out`.
pub fn export(
    data: &Path,
    rows: &[IndexedEpisode],
    out: &Path,
    opts: &Options,
) -> Result<Summary, ExportError> {
    if out.exists() {
        return Err(ExportError::Exists { path: out.to_path_buf() });
    }
    if rows.is_empty() {
        return Err(ExportError::Empty);
    }
    let name = out.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_else(|| "export".into());
    let tmp = out.with_file_name(format!(".{name}.partial"));
    // A leftover of an export that stopped: ours by its name, and never complete.
    if tmp.exists() {
        std::fs::remove_dir_all(&tmp).map_err(|e| ExportError::Io { path: tmp.clone(), source: e })?;
    }
    std::fs::create_dir_all(&tmp).map_err(|e| ExportError::Io { path: tmp.clone(), source: e })?;
    let result = write_all(data, &ordered(rows), &tmp, opts);
    if result.is_err() {
        let _ = std::fs::remove_dir_all(&tmp);
    }
    let mut summary = result?;
    std::fs::rename(&tmp, out).map_err(|e| ExportError::Io { path: out.to_path_buf(), source: e })?;
    summary.out = out.to_path_buf();
    Ok(summary)
}

/// An episode read and turned into frames, with what the dataset needs to know of it.
struct Read {
    frames: frames::Frames,
    /// Its recorded columns' statistics (the reading threads gather them).
    stats: stats::Stats,
    dt: f64,
    points: usize,
}

fn read(
    data: &Path,
    row: &IndexedEpisode,
    readers: &Mutex<HashMap<String, Arc<ShardReader>>>,
    obs: Observations,
) -> Result<Read, ExportError> {
    let path = data.join(&row.shard);
    let bad = |what: String| ExportError::Episode { path: path.clone(), seed: row.seed, what };
    let reader = {
        let mut map = readers.lock().expect("readers");
        match map.get(&row.shard) {
            Some(r) => r.clone(),
            None => {
                let r = Arc::new(ShardReader::open(&path).map_err(|e| bad(e.to_string()))?);
                map.insert(row.shard.clone(), r.clone());
                r
            }
        }
    };
    let ep = match obs {
        Observations::Points => reader.read_episode(row.seed as u64),
        Observations::None => reader.read_episode_without_clouds(row.seed as u64),
    }
    .map_err(|e| bad(e.to_string()))?;
    let config: SimConfig = serde_json::from_str(&ep.info.sim_config_json)
        .map_err(|e| bad(format!("its simulator configuration does not parse: {e}")))?;
    let points = config.camera.points;
    let with = (obs == Observations::Points).then_some(points);
    let frames = frames::of_episode(&ep, with).map_err(bad)?;
    let mut stats = stats::Stats::new(&features::all(with));
    stats.add(&frames, 0);
    Ok(Read { frames, stats, dt: config.action_dt(), points })
}

/// What the first episode opens: the features, the data files, the statistics and the
/// episodes table.
struct Writers {
    features: Vec<features::Feature>,
    schema: Arc<arrow_schema::Schema>,
    rolling: files::Rolling,
    stats: stats::Aggregate,
    table: meta::EpisodesWriter,
}

fn write_all(
    data: &Path,
    rows: &[&IndexedEpisode],
    out: &Path,
    opts: &Options,
) -> Result<Summary, ExportError> {
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(opts.threads.max(1))
        .build()
        .map_err(|e| ExportError::Threads { threads: opts.threads, what: e.to_string() })?;
    let readers = Mutex::new(HashMap::new());
    let limit = opts.file_size_mb.max(1) * 1024 * 1024;
    let mut dataset: Option<Writers> = None;
    // The first episode's action step and cloud size, which every other must share.
    let mut first: Option<(f64, usize)> = None;
    let mut episodes: usize = 0;
    let mut frames_total: i64 = 0;
    // Episodes are ordered by split, so each split is one range of episode indices.
    let mut splits: BTreeMap<String, (usize, usize)> = BTreeMap::new();
    // Enough episodes in flight to keep every thread busy, few enough to bound memory.
    for batch in rows.chunks(opts.threads.max(1) * 4) {
        let read: Vec<Result<Read, ExportError>> =
            pool.install(|| batch.par_iter().map(|r| read(data, r, &readers, opts.observations)).collect());
        for (row, r) in batch.iter().zip(read) {
            let r = r?;
            let (dt, points) = *first.get_or_insert((r.dt, r.points));
            let differs = if r.dt != dt {
                Some(format!("its action step is {} s where the first episode's is {dt} s", r.dt))
            } else if opts.observations == Observations::Points && r.points != points {
                Some(format!("its clouds have {} points where the first episode's have {points}", r.points))
            } else {
                None
            };
            if let Some(what) = differs {
                return Err(ExportError::Episode { path: data.join(&row.shard), seed: row.seed, what });
            }
            let Writers { features, schema, rolling, stats, table } = dataset.get_or_insert_with(|| {
                let f = features::all((opts.observations == Observations::Points).then_some(r.points));
                let s = features::schema(&f);
                // About 12 MB of clouds per row group.
                let rolling =
                    files::Rolling::new(&out.join("data"), s.clone(), limit, opts.chunks_size, 1000);
                let stats = stats::Aggregate::new(&f);
                let table = meta::EpisodesWriter::new(
                    out,
                    f.iter().map(|f| f.name).collect(),
                    limit,
                    opts.chunks_size,
                );
                Writers { features: f, schema: s, rolling, stats, table }
            });
            let len = r.frames.len as i64;
            let at = frames::Placement { episode_index: episodes as i64, first: frames_total, dt };
            let recorded = r.frames.columns.len();
            let placed = r.frames.place(&at);
            let mut of_episode = r.stats;
            of_episode.add(&placed, recorded);
            let of_episode = of_episode.finish();
            stats.add(&of_episode);
            let loc = rolling.write(&placed.into_batch(features, schema)?)?;
            splits
                .entry(row.split.clone())
                .and_modify(|r| r.1 = episodes + 1)
                .or_insert((episodes, episodes + 1));
            table.push(meta::EpisodeRow {
                row: (*row).clone(),
                length: len,
                from: frames_total,
                data: loc,
                stats: of_episode,
            })?;
            episodes += 1;
            frames_total += len;
        }
    }
    let Writers { features, mut rolling, stats, table, .. } = dataset.ok_or(ExportError::Empty)?;
    rolling.close()?;
    table.finish()?;
    let dt = first.map_or(1.0, |f| f.0);
    meta::write_tasks(out)?;
    meta::write_json(&out.join("meta/stats.json"), &stats.finish())?;
    meta::write_info(out, &features, (episodes, frames_total), &splits, dt, opts)?;
    let bytes = walk_bytes(out)?;
    Ok(Summary {
        out: out.to_path_buf(),
        episodes: episodes as u64,
        frames: frames_total as u64,
        data_files: rolling.files.len(),
        bytes,
    })
}

fn walk_bytes(dir: &Path) -> Result<u64, ExportError> {
    let mut total = 0;
    for e in walkdir::WalkDir::new(dir) {
        let e = e.map_err(|e| ExportError::Io { path: dir.to_path_buf(), source: e.into() })?;
        if e.file_type().is_file() {
            total += e
                .metadata()
                .map_err(|e| ExportError::Io { path: dir.to_path_buf(), source: e.into() })?
                .len();
        }
    }
    Ok(total)
}
