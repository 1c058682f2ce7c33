//! MCAP shards: many episodes per file, zstd chunks, a full summary, protobuf schemas.
//!
//! Episode `k` of a shard occupies log times `[k * SLOT_NS, (k + 1) * SLOT_NS)`: its info and
//! scene at the slot's start, one message per topic per action step at the step's episode
//! time, its outcome last. The `h2r.episodes` metadata record lists every episode's seed and
//! log-time range, so a reader seeks to one through the chunk index without scanning.

pub mod encode;
mod hashing;
pub mod head;
pub mod reader;
pub mod writer;
mod zstd_pool;

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

pub use head::ShardHead;
pub use reader::{CloudSteps, SMALL_SHARD_BYTES, ShardReader, ShardStats, TopicStats, recover};
pub use writer::{ShardInfo, ShardOptions, ShardSet, ShardWriter};

/// Log time reserved per episode (episodes end by the 13 s limit).
pub const SLOT_NS: u64 = 20_000_000_000;
/// The `format` of shard metadata this version writes and reads.
pub const FORMAT: &str = "h2r-shard/1";
/// Metadata record names.
pub const META_SHARD: &str = "h2r.shard";
pub const META_EPISODES: &str = "h2r.episodes";
/// Every episode's info and outcome (base64 of `EpisodeSummaries`), from versions that write it.
pub const META_SUMMARIES: &str = "h2r.summaries";

/// Where a shard came from, written as the `h2r.shard` metadata record.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct ShardMeta {
    pub campaign: String,
    /// Free-form origin: `episode`, `worker HOST`, `bench`.
    pub writer: String,
    /// The whole campaign, so that an index can be rebuilt from shards alone.
    pub spec: Option<crate::campaign::CampaignSpec>,
    /// The campaign's unit this shard holds, for a coordinator's worker; `None` for shards
    /// written outside a campaign's units (and by versions that did not record it).
    pub unit: Option<UnitRange>,
    /// Whether the shard stores the clouds (shards from before the choice do).
    #[serde(default = "crate::record::Observations::legacy")]
    pub observations: crate::record::Observations,
}

/// One unit of a campaign: its number and its seeds `seed_start..seed_end`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct UnitRange {
    pub index: u64,
    pub seed_start: u64,
    /// Exclusive.
    pub seed_end: u64,
}

/// One episode's place in a shard.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EpisodeEntry {
    pub seed: u64,
    pub ordinal: u32,
    pub log_start: u64,
    /// Inclusive: the outcome's log time.
    pub log_end: u64,
    pub status: String,
    pub steps: u32,
}

#[derive(Debug, thiserror::Error)]
pub enum ShardError {
    #[error("{}: {source}", path.display())]
    Io { path: PathBuf, source: std::io::Error },
    #[error("{}: not a readable MCAP shard: {source}", path.display())]
    Mcap { path: PathBuf, source: mcap::McapError },
    #[error("{}: {what}", path.display())]
    Invalid { path: PathBuf, what: String },
    #[error("{}: no episode with seed {seed}", path.display())]
    NoEpisode { path: PathBuf, seed: u64 },
}

impl ShardError {
    pub(crate) fn io(path: &Path) -> impl FnOnce(std::io::Error) -> ShardError + '_ {
        move |source| ShardError::Io { path: path.to_path_buf(), source }
    }
    pub(crate) fn mcap(path: &Path) -> impl FnOnce(mcap::McapError) -> ShardError + '_ {
        move |source| ShardError::Mcap { path: path.to_path_buf(), source }
    }
    pub(crate) fn invalid(path: &Path, what: impl Into<String>) -> ShardError {
        ShardError::Invalid { path: path.to_path_buf(), what: what.into() }
    }
}

pub type Result<T> = std::result::Result<T, ShardError>;
