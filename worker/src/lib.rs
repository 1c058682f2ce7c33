//! h2r's worker: a pull loop over the coordinator's leases, an episode pool, shard upload.

pub mod client;
pub mod policies;
mod run;

pub use run::{WorkerConfig, WorkerReport, run};
