//! `h2r export lerobot`: the episodes an index query names, as a LeRobot v3.0 dataset.

use std::path::PathBuf;

use anyhow::Context;
use h2r_export::lerobot::{self, Observations, Options};
use h2r_storage::index::IndexedEpisode;

use super::index::query_rows;
use crate::output::{Format, print_json};

/// Every success, whatever its split (`splits` in `meta/info.json` keeps them apart).
pub const DEFAULT_QUERY: &str = "status=success";

#[derive(clap::Subcommand, Debug)]
pub enum Export {
    /// LeRobot v3.0 (parquet): what LeRobotDataset and Hugging Face datasets load.
    Lerobot(Args),
}

#[derive(clap::Args, Debug)]
pub struct Args {
    /// The data directory (index.sqlite and shards/).
    #[arg(long)]
    pub data: PathBuf,
    /// The dataset directory to write; must not exist (it appears, complete, at the end).
    #[arg(long)]
    pub out: PathBuf,
    /// Which episodes: KEY=VALUE[,...] with the keys of `h2r index query` (campaign, split,
    /// status, planner, benchmark, family, min-time, max-time).
    #[arg(long, default_value = DEFAULT_QUERY)]
    pub query: String,
    /// `points`: each frame carries the 1,024-point cloud (end-effector frame) and its labels
    /// (0 object, 1 hand, -1 no point: nothing seen yet); `none`: poses, joints and actions.
    #[arg(long, default_value = "points", value_parser = parse_observations)]
    pub observations: Observations,
    /// A data file is closed, and the next begun, at this many MiB (LeRobot's default 100).
    #[arg(long, default_value_t = lerobot::FILE_SIZE_MB)]
    pub file_size_mb: u64,
    /// Threads reading and re-rendering episodes (default: all cores).
    #[arg(long)]
    pub threads: Option<usize>,
    #[arg(long, value_enum, default_value_t)]
    pub format: Format,
}

fn parse_observations(s: &str) -> Result<Observations, String> {
    match s {
        "points" => Ok(Observations::Points),
        "none" => Ok(Observations::None),
        _ => Err(format!("'{s}': expected points or none")),
    }
}

pub fn run(e: Export) -> anyhow::Result<()> {
    let Export::Lerobot(a) = e;
    let s = lerobot_export(&a, &query_rows(&a.data, &a.query, None)?)?;
    match a.format {
        Format::Json => print_json(&s),
        Format::Text => {
            println!(
                "wrote {} episodes, {} frames ({} data files, {} bytes) to {}",
                s.episodes,
                s.frames,
                s.data_files,
                s.bytes,
                s.out.display()
            );
            Ok(())
        }
    }
}

/// Exports `rows` (the answer to `a.query`).
fn lerobot_export(a: &Args, rows: &[IndexedEpisode]) -> anyhow::Result<lerobot::Summary> {
    let mut opts =
        Options { observations: a.observations, file_size_mb: a.file_size_mb, ..Options::default() };
    if let Some(t) = a.threads {
        opts.threads = t;
    }
    lerobot::export(&a.data, rows, &a.out, &opts)
        .with_context(|| format!("h2r export lerobot --data {} --out {}", a.data.display(), a.out.display()))
}

#[derive(clap::Args, Debug)]
pub struct BenchArgs {
    /// The data directory to export from.
    #[arg(long)]
    data: PathBuf,
    #[arg(long, default_value = DEFAULT_QUERY)]
    query: String,
    #[arg(long, default_value = "points", value_parser = parse_observations)]
    observations: Observations,
    /// Threads reading episodes; the figure is per thread (one core each).
    #[arg(long, default_value_t = 1)]
    threads: usize,
    #[arg(long, value_enum, default_value_t)]
    format: Format,
}

#[derive(serde::Serialize)]
struct ExportBench {
    episodes: u64,
    frames: u64,
    threads: usize,
    seconds: f64,
    frames_per_second_per_core: f64,
    /// The export's bytes, and the bytes of the shards it read (every shard the episodes are in).
    export_bytes: u64,
    shard_bytes: u64,
}

/// Exports into a temporary directory (removed afterwards) and times it.
pub fn bench(b: BenchArgs) -> anyhow::Result<()> {
    let dir = tempfile::tempdir().context("a temporary directory")?;
    let a = Args {
        data: b.data.clone(),
        out: dir.path().join("export"),
        query: b.query.clone(),
        observations: b.observations,
        file_size_mb: lerobot::FILE_SIZE_MB,
        threads: Some(b.threads),
        format: b.format,
    };
    let rows = query_rows(&a.data, &a.query, None)?;
    let shards: std::collections::BTreeSet<&str> = rows.iter().map(|r| r.shard.as_str()).collect();
    let mut shard_bytes = 0;
    for s in shards {
        shard_bytes += std::fs::metadata(a.data.join(s)).with_context(|| s.to_string())?.len();
    }
    let t = std::time::Instant::now();
    let s = lerobot_export(&a, &rows)?;
    let seconds = t.elapsed().as_secs_f64();
    let r = ExportBench {
        episodes: s.episodes,
        frames: s.frames,
        threads: b.threads,
        seconds,
        frames_per_second_per_core: s.frames as f64 / seconds / b.threads.max(1) as f64,
        export_bytes: s.bytes,
        shard_bytes,
    };
    match b.format {
        Format::Json => print_json(&r),
        Format::Text => {
            println!(
                "{} frames of {} episodes in {:.2} s on {} thread(s): {:.0} frames/s per core; {} bytes written from {} bytes of shards",
                r.frames,
                r.episodes,
                r.seconds,
                r.threads,
                r.frames_per_second_per_core,
                r.export_bytes,
                r.shard_bytes
            );
            Ok(())
        }
    }
}
