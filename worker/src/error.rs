//! What can stop a worker, or one of its clients, for good.

use std::path::PathBuf;

#[derive(Debug, thiserror::Error)]
pub enum WorkerError {
    /// The coordinator's address, TLS settings or token cannot work (no retry can mend them).
    #[error("--coordinator {url}: {what}")]
    Target { url: String, what: String },
    /// The coordinator could not be reached.
    #[error("--coordinator {url}: cannot connect: {what}")]
    Connect { url: String, what: String },
    /// The scratch directory could not be made or used.
    #[error("--scratch {}: {source}", path.display())]
    Scratch { path: PathBuf, source: std::io::Error },
    /// A shard this worker wrote could not be read back for its upload.
    #[error("{}: {source}", path.display())]
    Shard { path: PathBuf, source: std::io::Error },
    /// The coordinator refused a request for good (not a reason to reconnect).
    #[error("coordinator refused: {0}")]
    Refused(String),
    /// An upload task ended without an answer (it panicked or was cancelled).
    #[error("upload task: {0}")]
    Task(String),
}
