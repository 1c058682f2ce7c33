//! Output conventions: `--format json` prints one JSON document on stdout; logs go to stderr.

use clap::ValueEnum;
use serde::Serialize;

#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, ValueEnum)]
pub enum Format {
    /// Human-readable text.
    #[default]
    Text,
    /// One JSON document on stdout.
    Json,
}

pub fn print_json<T: Serialize>(value: &T) -> anyhow::Result<()> {
    let s = serde_json::to_string_pretty(value)?;
    println!("{s}");
    Ok(())
}

/// Refuses an output path given as `flag` that exists or whose directory does not, before
/// minutes of work are spent, not after.
pub fn check_new_file(p: &std::path::Path, flag: &str) -> anyhow::Result<()> {
    if p.exists() {
        anyhow::bail!("{flag} {}: already exists; not overwritten", p.display());
    }
    let dir = p.parent().filter(|d| !d.as_os_str().is_empty()).unwrap_or(std::path::Path::new("."));
    if !dir.is_dir() {
        anyhow::bail!("{flag} {}: directory {} does not exist", p.display(), dir.display());
    }
    Ok(())
}

/// Logs go to stderr, filtered by `RUST_LOG` (default: warnings; services also log progress).
pub fn init_logging(service: bool) {
    let default = if service { "warn,h2r_coordinator=info,h2r_worker=info" } else { "warn" };
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new(default));
    tracing_subscriber::fmt().with_env_filter(filter).with_writer(std::io::stderr).init();
}

/// Rounds for display so that JSON stays readable; full precision lives in the shards.
pub fn round(x: f64, digits: i32) -> f64 {
    let p = 10f64.powi(digits);
    (x * p).round() / p
}
