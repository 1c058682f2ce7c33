//! One owner per data directory: an exclusive lock on the directory itself (its inode, so a
//! symlink or another spelling of the path meets the same lock), held while a coordinator
//! serves it or `index rebuild` replaces its index. Two owners would each treat the other's
//! uploads as leftovers of a crash and delete them.

use std::fs::{File, TryLockError};
use std::io::Write;
use std::path::Path;

use super::{IndexError, Result};

/// Who holds the lock, for the refusal's message (written beside it; the lock is the truth).
pub const OWNER_FILE: &str = ".owner";

/// The held lock; released when dropped (or when the process ends, however it ends).
#[derive(Debug)]
pub struct DataLock {
    _dir: File,
}

impl DataLock {
    /// Takes the data directory `data` (created if needed) for `role` ("coordinator",
    /// "index rebuild"), or says who has it.
    pub fn acquire(data: &Path, role: &str) -> Result<DataLock> {
        let io = |source| IndexError::Io { path: data.to_path_buf(), source };
        std::fs::create_dir_all(data).map_err(io)?;
        let dir = File::open(data).map_err(io)?;
        match dir.try_lock() {
            Ok(()) => {}
            Err(TryLockError::WouldBlock) => {
                let holder = std::fs::read_to_string(data.join(OWNER_FILE)).unwrap_or_default();
                let holder = holder.trim();
                return Err(IndexError::Invalid {
                    path: data.to_path_buf(),
                    what: format!(
                        "the data directory is in use by {} (one owner per data directory: stop it first, \
                         or use another --data)",
                        if holder.is_empty() { "another process" } else { holder }
                    ),
                });
            }
            Err(TryLockError::Error(e)) => return Err(io(e)),
        }
        let who = format!(
            "{role} (pid {} on {}, since unix time {})",
            std::process::id(),
            hostname(),
            std::time::SystemTime::now()
                .duration_since(std::time::UNIX_EPOCH)
                .map(|d| d.as_secs())
                .unwrap_or(0)
        );
        let owner = data.join(OWNER_FILE);
        // Best effort: the message is a courtesy, the lock is held either way.
        if let Ok(mut f) = File::create(&owner) {
            let _ = writeln!(f, "{who}");
        }
        Ok(DataLock { _dir: dir })
    }
}

fn hostname() -> String {
    std::fs::read_to_string("/proc/sys/kernel/hostname")
        .map(|s| s.trim().to_string())
        .unwrap_or_else(|_| "?".into())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_second_owner_is_refused_by_any_path_until_the_first_lets_go() {
        let dir = tempfile::tempdir().unwrap();
        let data = dir.path().join("data");
        let first = DataLock::acquire(&data, "coordinator").unwrap();
        let e = DataLock::acquire(&data, "index rebuild").unwrap_err().to_string();
        assert!(e.contains("in use by coordinator (pid"), "{e}");
        let link = dir.path().join("link");
        std::os::unix::fs::symlink(&data, &link).unwrap();
        assert!(DataLock::acquire(&link, "coordinator").is_err(), "through a symlink too");
        assert!(DataLock::acquire(&data.join("."), "coordinator").is_err(), "by another spelling too");
        drop(first);
        DataLock::acquire(&link, "coordinator").unwrap();
    }
}
