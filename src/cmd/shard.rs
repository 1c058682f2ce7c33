//! `h2r shard inspect FILE.mcap`: what a shard holds.

use std::path::PathBuf;

use h2r_storage::shard::ShardReader;
use serde::Serialize;

use crate::output::{Format, print_json};

#[derive(clap::Subcommand, Debug)]
pub enum Shard {
    /// Episodes, topics, message counts and sizes of one shard.
    Inspect(InspectArgs),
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
    }
}

fn inspect(a: InspectArgs) -> anyhow::Result<()> {
    let r = ShardReader::open(&a.file)?;
    let validated_messages = if a.validate { Some(r.validate()?) } else { None };
    let rep = Report { stats: r.stats(), validated_messages };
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
