//! `h2r shard inspect|cloud|render`: what a shard holds, one step's cloud, and a compact
//! shard written out with its clouds.

use std::path::{Path, PathBuf};

use anyhow::Context;
use h2r_storage::record::{CloudSource, Observations};
use h2r_storage::shard::{ShardMeta, ShardOptions, ShardReader, ShardWriter};
use serde::Serialize;

use crate::output::{Format, check_new_file, print_json};

#[derive(clap::Subcommand, Debug)]
pub enum Shard {
    /// Episodes, topics, message counts and sizes of one shard.
    Inspect(InspectArgs),
    /// One step's cloud (points in the end-effector frame, labels 0 object, 1 hand), recorded
    /// or re-rendered from a compact shard.
    Cloud(CloudArgs),
    /// Writes a shard in the full layout (every step's cloud recorded), for viewers.
    Render(RenderArgs),
}

#[derive(clap::Args, Debug)]
pub struct CloudArgs {
    file: PathBuf,
    /// The episode's seed.
    #[arg(long)]
    seed: u64,
    /// The action step (0-based).
    #[arg(long)]
    step: u32,
    #[arg(long, value_enum, default_value_t)]
    format: Format,
}

#[derive(clap::Args, Debug)]
pub struct RenderArgs {
    file: PathBuf,
    /// The full shard to write (must not exist).
    #[arg(long, value_name = "FULL.mcap")]
    out: PathBuf,
}

#[derive(Serialize)]
struct CloudReport {
    seed: u64,
    step: u32,
    /// `recorded` or `re-rendered`.
    source: &'static str,
    points: Vec<[f32; 3]>,
    labels: Vec<u8>,
}

#[derive(clap::Args, Debug)]
pub struct InspectArgs {
    file: PathBuf,
    /// Also decode every message and check every chunk's CRC.
    #[arg(long)]
    validate: bool,
    #[arg(long, value_enum, default_value_t)]
    format: Format,
}

#[derive(Serialize)]
struct Report {
    #[serde(flatten)]
    stats: h2r_storage::shard::ShardStats,
    /// Messages decoded by `--validate`.
    validated_messages: Option<usize>,
}

pub fn run(s: Shard) -> anyhow::Result<()> {
    match s {
        Shard::Inspect(a) => inspect(a),
        Shard::Cloud(a) => cloud(a),
        Shard::Render(a) => render(a),
    }
}

/// The shard at `file`: a path, or an object's URL (`s3://BUCKET/KEY`), downloaded to a
/// temporary directory that lives as long as the reader's guard.
fn open(file: &Path) -> anyhow::Result<(ShardReader, Option<tempfile::TempDir>)> {
    let name = file.to_string_lossy();
    if !h2r_storage::store::is_url(&name) {
        return Ok((ShardReader::open(file)?, None));
    }
    let dir = tempfile::tempdir().context("a temporary directory")?;
    let local = dir.path().join("shard.mcap");
    super::block_on(async {
        let (store, key) = h2r_storage::store::Store::open_object(&name)?;
        store.download(&key, &local).await
    })
    .with_context(|| format!("fetching {name}"))?;
    Ok((ShardReader::open(&local).with_context(|| name.to_string())?, Some(dir)))
}

fn cloud(a: CloudArgs) -> anyhow::Result<()> {
    let (r, _copy) = open(&a.file)?;
    let e = r.read_episode(a.seed)?;
    let Some(s) = e.steps.iter().find(|s| s.step == a.step) else {
        anyhow::bail!(
            "{}: seed {} has steps 0..{}, not step {}",
            a.file.display(),
            a.seed,
            e.steps.len(),
            a.step
        );
    };
    let source = match e.clouds {
        CloudSource::Recorded => "recorded",
        CloudSource::Rendered => "re-rendered",
        CloudSource::Skipped => unreachable!("clouds are read"),
    };
    let rep = CloudReport {
        seed: a.seed,
        step: a.step,
        source,
        points: s.cloud.points.clone(),
        labels: s.cloud.labels.clone(),
    };
    if a.format == Format::Json {
        return print_json(&rep);
    }
    let hand = rep.labels.iter().filter(|l| **l == 1).count();
    println!(
        "seed {} step {}: {} points ({} object, {hand} hand), {source}",
        rep.seed,
        rep.step,
        rep.points.len(),
        rep.points.len() - hand
    );
    for (p, l) in rep.points.iter().zip(&rep.labels) {
        println!("{:>10.6} {:>10.6} {:>10.6} {l}", p[0], p[1], p[2]);
    }
    Ok(())
}

fn render(a: RenderArgs) -> anyhow::Result<()> {
    check_new_file(&a.out, "--out")?;
    let (r, _copy) = open(&a.file)?;
    let meta = ShardMeta { observations: Observations::Full, ..r.meta() };
    // Written under a temporary name and renamed when complete: a failure leaves nothing.
    let mut w = ShardWriter::create(&a.out, meta, &ShardOptions::default())
        .with_context(|| format!("--out {}", a.out.display()))?;
    for e in r.iter() {
        w.append(&e?)?;
    }
    let info = w.finish()?;
    println!("{}: {} episodes, {} bytes", a.out.display(), info.episodes.len(), info.bytes);
    Ok(())
}

fn inspect(a: InspectArgs) -> anyhow::Result<()> {
    let (r, _copy) = open(&a.file)?;
    let validated_messages = if a.validate { Some(r.validate()?) } else { None };
    // Named as the user named it (not the temporary copy of an object).
    let stats = h2r_storage::shard::ShardStats { path: a.file.to_string_lossy().into_owned(), ..r.stats() };
    let rep = Report { stats, validated_messages };
    if a.format == Format::Json {
        return print_json(&rep);
    }
    let s = &rep.stats;
    println!(
        "{}: {} bytes, {} episodes, {} messages in {} chunks",
        s.path,
        s.bytes,
        s.episodes.len(),
        s.messages,
        s.chunks
    );
    if s.compressed_bytes > 0 {
        println!(
            "  chunks: {} bytes compressed, {} uncompressed (ratio {:.2})",
            s.compressed_bytes,
            s.uncompressed_bytes,
            s.uncompressed_bytes as f64 / s.compressed_bytes as f64
        );
    }
    for (k, v) in &s.metadata {
        if k != "campaign_spec" {
            println!("  {k}: {v}");
        }
    }
    println!("  topics:");
    for t in &s.topics {
        println!("    {:<20} {:<26} {:>8} messages", t.topic, t.schema, t.messages);
    }
    println!("  episodes:");
    for e in &s.episodes {
        println!("    seed {:<10} {:<14} {:>4} steps", e.seed, e.status, e.steps);
    }
    if let Some(n) = rep.validated_messages {
        println!("  validated: every one of {n} messages decodes, every chunk CRC holds");
    }
    Ok(())
}
