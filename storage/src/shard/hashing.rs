//! A file writer that hashes what it writes, so a shard's SHA-256 costs no second pass.

use std::fs::File;
use std::io::{self, BufWriter, Seek, SeekFrom, Write};
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};

use sha2::{Digest, Sha256};

pub struct HashingFile {
    inner: BufWriter<File>,
    hasher: Sha256,
    pos: u64,
    /// The position, readable while the MCAP writer owns this.
    shared: Arc<AtomicU64>,
}

impl HashingFile {
    pub fn new(f: File) -> HashingFile {
        let shared = Arc::new(AtomicU64::new(0));
        HashingFile { inner: BufWriter::with_capacity(1 << 20, f), hasher: Sha256::new(), pos: 0, shared }
    }

    /// A handle on the number of bytes written.
    pub fn position(&self) -> Arc<AtomicU64> {
        self.shared.clone()
    }

    /// Flushes, syncs to disk, and gives the digest.
    pub fn finish(self) -> io::Result<(File, [u8; 32])> {
        let f = self.inner.into_inner().map_err(|e| e.into_error())?;
        f.sync_all()?;
        Ok((f, self.hasher.finalize().into()))
    }
}

impl Write for HashingFile {
    fn write(&mut self, buf: &[u8]) -> io::Result<usize> {
        let n = self.inner.write(buf)?;
        self.hasher.update(&buf[..n]);
        self.pos += n as u64;
        self.shared.store(self.pos, Ordering::Relaxed);
        Ok(n)
    }
    fn flush(&mut self) -> io::Result<()> {
        self.inner.flush()
    }
}

/// Only reports the position: the MCAP writer runs with seeking disabled, and asks for nothing
/// else.
impl Seek for HashingFile {
    fn seek(&mut self, to: SeekFrom) -> io::Result<u64> {
        match to {
            SeekFrom::Current(0) | SeekFrom::End(0) => Ok(self.pos),
            SeekFrom::Start(p) if p == self.pos => Ok(self.pos),
            other => Err(io::Error::new(
                io::ErrorKind::Unsupported,
                format!("hashing writer cannot seek to {other:?}"),
            )),
        }
    }
}
