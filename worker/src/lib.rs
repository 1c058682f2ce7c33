//! h2r's worker: a pull loop over the coordinator's leases, an episode pool, shard upload.

pub mod client;
mod error;
pub mod policies;
mod run;

pub use error::WorkerError;
pub use run::{WorkerConfig, WorkerReport, run};
