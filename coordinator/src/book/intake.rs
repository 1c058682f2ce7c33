//! Shard intake and the book's one database writer: each round takes the verified shards
//! that arrived and the ledger's changes since the last round, and commits them in one
//! transaction with one disk sync; every completion is answered after its commit.

use std::collections::BTreeSet;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};

use h2r_storage::campaign::CampaignSpec;
use h2r_storage::index::{EpisodeRow, add_shards_tx, relative_path, rows_of};
use h2r_storage::record::{EpisodeInfo, EpisodeOutcome};
use h2r_storage::shard::{EpisodeEntry, ShardInfo, ShardMeta, ShardReader, UnitRange};
use h2r_storage::store::Store;
use tokio::sync::{Notify, mpsc, oneshot};

use super::ledger::{Dirty, Ledger};
use super::{BookError, Completion, Result, now_ms, store};

/// Most completions one durable commit takes.
const COMMIT_BATCH: usize = 64;

/// A verified shard waiting for the committer.
pub struct CommitJob {
    pub cid: i64,
    pub unit: u64,
    /// The lease that completed the unit (kept on the unit's row: who did it).
    pub lease_id: String,
    pub campaign: String,
    pub source: Source,
    pub info: ShardInfo,
    pub rows: Vec<EpisodeRow>,
    pub reply: oneshot::Sender<Result<Completion>>,
}

/// Where a shard waits for the committer.
#[derive(Clone, Debug)]
pub enum Source {
    /// Received through the coordinator, in `DIR/incoming/`.
    File(PathBuf),
    /// Uploaded by its worker to this key of the shard store.
    Object(String),
}

pub enum Job {
    Complete(Box<CommitJob>),
    /// Answered once everything changed before it is committed.
    Flush(oneshot::Sender<Result<()>>),
}

/// What the committer works with.
pub struct Committer {
    pub conn: sqlx::SqliteConnection,
    pub data: PathBuf,
    pub ledger: Arc<Mutex<Ledger>>,
    /// Held while a round writes: other writers (campaign changes, registrations) wait.
    pub write: Arc<tokio::sync::Mutex<()>>,
    /// Signalled when the ledger has changes to write.
    pub changed: Arc<Notify>,
    /// The object store shards go to, instead of `DIR/shards/`, and the task that deletes
    /// the uploads they were copied from.
    pub shard_store: Option<(Store, mpsc::UnboundedSender<String>)>,
}

/// The ledger is never left half-changed by a panic (every change is a few field writes), so
/// a poisoned lock is still good to use.
pub fn lock(ledger: &Mutex<Ledger>) -> std::sync::MutexGuard<'_, Ledger> {
    ledger.lock().unwrap_or_else(|p| p.into_inner())
}

impl Committer {
    pub async fn run(mut self, mut rx: mpsc::Receiver<Job>) {
        loop {
            let first = tokio::select! {
                j = rx.recv() => match j {
                    Some(j) => Some(j),
                    None => break,
                },
                _ = self.changed.notified() => None,
            };
            let mut jobs: Vec<Job> = first.into_iter().collect();
            while jobs.len() < COMMIT_BATCH {
                match rx.try_recv() {
                    Ok(j) => jobs.push(j),
                    Err(_) => break,
                }
            }
            self.round(jobs).await;
        }
        // The last changes, when the book is dropped.
        self.round(Vec::new()).await;
    }

    async fn round(&mut self, jobs: Vec<Job>) {
        let (mut shards, mut flushes) = (Vec::new(), Vec::new());
        for j in jobs {
            match j {
                Job::Complete(c) => shards.push(*c),
                Job::Flush(f) => flushes.push(f),
            }
        }
        let _w = self.write.clone().lock_owned().await;
        let dirty = lock(&self.ledger).take_dirty();
        if dirty.is_empty() && shards.is_empty() && flushes.is_empty() {
            return;
        }
        match self.commit(&dirty, &mut shards).await {
            Ok(done) => {
                self.settle(shards, done);
                for f in flushes {
                    let _ = f.send(Ok(()));
                }
            }
            Err(e) => {
                // Nothing was committed: the ledger's changes first, then each shard alone, so
                // that one bad shard does not fail the others.
                tracing::warn!("commit of {} shards failed ({e}); committing one by one", shards.len());
                let mut none = Vec::new();
                let r =
                    self.commit(&dirty, &mut none).await.map_err(|e| self.stored_not(e, "the lease book"));
                if let Err(e) = &r {
                    tracing::error!("writing the lease book failed: {e}");
                    lock(&self.ledger).restore_dirty(dirty);
                }
                for f in flushes {
                    let _ = f.send(r.as_ref().map(|_| ()).map_err(BookError::again));
                }
                for job in shards {
                    let mut one = vec![job];
                    match self.commit(&Dirty::default(), &mut one).await {
                        Ok(done) => self.settle(one, done),
                        Err(e) => {
                            let e = self.stored_not(e, "the shard");
                            tracing::error!("intake commit failed: {e}");
                            for job in one {
                                let _ = job.reply.send(Err(e.again()));
                            }
                        }
                    }
                }
            }
        }
    }

    /// Marks the committed units done and answers every shard of the round.
    fn settle(&self, shards: Vec<CommitJob>, done: Vec<Completion>) {
        let now = now_ms();
        {
            let mut l = lock(&self.ledger);
            if !shards.is_empty() {
                l.storage_error = None;
            }
            for (job, c) in shards.iter().zip(&done) {
                if matches!(c, Completion::Accepted { .. }) {
                    l.mark_done(job.cid, job.unit, now);
                }
            }
        }
        for (job, c) in shards.into_iter().zip(done) {
            let _ = job.reply.send(Ok(c));
        }
    }

    /// A failed commit as the storage failure it is (the disk full, named as such), recorded
    /// for `status`.
    fn stored_not(&self, e: BookError, what: &str) -> BookError {
        let e = match e {
            BookError::Io { path, source } => BookError::storage(
                &format!("storing {what} at {}", path.display()),
                &source,
                super::is_disk_full(&source),
            ),
            BookError::Db(d) => BookError::from_db(&format!("committing {what} to the index"), d),
            other => other,
        };
        super::note_storage_failure(&self.ledger, &e);
        e
    }

    /// One transaction: the ledger's changes, then the shards (moved into place, indexed, their
    /// units done); on error the moves are undone and nothing is committed.
    async fn commit(&mut self, dirty: &Dirty, shards: &mut [CommitJob]) -> Result<Vec<Completion>> {
        use sqlx::Connection;
        let mut results = Vec::with_capacity(shards.len());
        let mut taken = std::collections::HashSet::new();
        let mut accepted = Vec::new();
        let mut moves = Vec::new();
        let mut placed = Vec::new();
        for (i, job) in shards.iter_mut().enumerate() {
            // Done before, or by an earlier shard of this round: the shard is dropped.
            if lock(&self.ledger).is_done(job.cid, job.unit) || !taken.insert((job.cid, job.unit)) {
                results.push(Completion::Duplicate);
                continue;
            }
            let rel = super::objects::shard_key(&job.campaign, job.unit);
            let shard = match (&self.shard_store, &job.source) {
                (Some((s, _)), source) => {
                    placed.push((source.clone(), rel.clone()));
                    s.url_of(&rel)
                }
                (None, Source::File(file)) => {
                    let target = self.data.join(&rel);
                    moves.push((file.clone(), target.clone()));
                    relative_path(&self.data, &target)
                }
                (None, Source::Object(key)) => {
                    return Err(BookError::Invalid(format!("an object ({key}) but no shard store")));
                }
            };
            job.info.path = PathBuf::from(&shard);
            results.push(Completion::Accepted { shard });
            accepted.push(i);
        }
        // The moves and the disk sync are blocking and take the longest: off the async threads,
        // while the transaction's statements run; copies into the store meanwhile too.
        let data = self.data.clone();
        let files = tokio::task::spawn_blocking(move || move_and_sync(&data, moves));
        let store = self.shard_store.clone();
        let objects = async {
            match &store {
                Some((s, _)) => super::objects::place(s, &placed).await,
                None => Ok(()),
            }
        };
        let statements = async {
            let mut tx = self.conn.begin().await?;
            store::write(&mut tx, dirty).await?;
            let new: Vec<(i64, &ShardInfo, &[EpisodeRow])> = accepted
                .iter()
                .map(|&i| (shards[i].cid, &shards[i].info, shards[i].rows.as_slice()))
                .collect();
            let ids = add_shards_tx(&mut tx, &self.data, &new).await?;
            let done: Vec<(i64, u64, &str, i64)> = accepted
                .iter()
                .zip(ids)
                .map(|(&i, id)| (shards[i].cid, shards[i].unit, shards[i].lease_id.as_str(), id))
                .collect();
            store::write_done(&mut tx, &done, now_ms()).await?;
            Ok::<_, BookError>(tx)
        };
        let (r, placed_ok) = tokio::join!(statements, objects);
        let (moved, synced) = files.await.map_err(|e| BookError::Invalid(format!("moving shards: {e}")))?;
        // The shards' bytes and their renames are on disk (or in the store) before the index
        // says they exist.
        let r = match (r, synced, placed_ok) {
            (Ok(tx), Ok(()), Ok(())) => tx.commit().await.map_err(BookError::from),
            (Err(e), _, _) | (Ok(_), Err(e), _) | (Ok(_), Ok(()), Err(e)) => Err(e),
        };
        if r.is_err() {
            for (original, target) in &moved {
                let _ = std::fs::rename(target, original);
            }
        } else if let Some((_, deleter)) = &store {
            // Committed: what they were copied from goes (a leftover upload is swept later).
            super::objects::remove_sources(deleter, &placed);
        }
        r.map(|()| results)
    }
}

fn io(path: &Path) -> impl FnOnce(std::io::Error) -> BookError {
    let path = path.to_path_buf();
    move |source| BookError::Io { path, source }
}

/// Moves each received shard to its place and makes the files and their directory entries
/// durable; returns the moves done (to undo them if the commit fails) and whether all went well.
/// A file at a target that the index does not know is an orphan of a crash between move and
/// commit: it was never acknowledged, and the new shard replaces it.
fn move_and_sync(data: &Path, moves: Vec<(PathBuf, PathBuf)>) -> (Vec<(PathBuf, PathBuf)>, Result<()>) {
    let mut moved = Vec::with_capacity(moves.len());
    let mut dirs = BTreeSet::new();
    for (from, to) in moves {
        let dir = to.parent().unwrap_or(data).to_path_buf();
        if dirs.insert(dir.clone())
            && let Err(e) = std::fs::create_dir_all(&dir).map_err(io(&dir))
        {
            return (moved, Err(e));
        }
        if let Err(e) = std::fs::rename(&from, &to).map_err(io(&to)) {
            return (moved, Err(e));
        }
        moved.push((from, to));
    }
    if moved.is_empty() {
        return (moved, Ok(()));
    }
    let synced = sync_shards(data, &dirs, &moved);
    (moved, synced)
}

/// Makes the round's shards and their directory entries durable. On Linux one `syncfs` of
/// the data directory's file system does it for the whole round: one journal commit and one
/// cache flush, where a sync of each file and directory costs one of each per shard. Elsewhere,
/// each file and directory is synced.
fn sync_shards(data: &Path, dirs: &BTreeSet<PathBuf>, moved: &[(PathBuf, PathBuf)]) -> Result<()> {
    #[cfg(target_os = "linux")]
    {
        let _ = (dirs, moved);
        let d = std::fs::File::open(data).map_err(io(data))?;
        rustix::fs::syncfs(&d).map_err(|e| io(data)(e.into()))
    }
    #[cfg(not(target_os = "linux"))]
    {
        let _ = data;
        for p in moved.iter().map(|m| &m.1).chain(dirs) {
            std::fs::File::open(p).and_then(|f| f.sync_all()).map_err(io(p))?;
        }
        Ok(())
    }
}

pub type Checked = (Vec<EpisodeRow>, Vec<EpisodeEntry>, ShardMeta, u64);

/// The shard holds exactly the unit's seeds, made with the campaign's preset and planner, records
/// the campaign's spec and this unit, and every chunk's CRC holds (a checksum the sender
/// computed over damaged bytes vouches for nothing). `bytes`, when given, are the file's (kept
/// from the upload): not read back.
pub fn check_shard(
    file: &Path,
    bytes: Option<Vec<u8>>,
    spec: &CampaignSpec,
    unit: u64,
    lease_id: &str,
) -> Result<Checked> {
    let reader = match bytes {
        Some(b) => ShardReader::from_bytes(file, b),
        None => ShardReader::open(file),
    }
    .map_err(|e| BookError::Invalid(format!("shard for lease {lease_id}: {e}")))?;
    check_seeds(reader.episodes(), &reader.meta(), spec, unit)?;
    reader
        .check_crcs()
        .map_err(|e| BookError::Invalid(format!("shard for lease {lease_id}: damaged: {e}")))?;
    let summaries = reader.summaries().map_err(|e| BookError::Invalid(e.to_string()))?;
    let rows = check_summaries(&summaries, reader.episodes(), spec, unit)?;
    Ok((rows, reader.episodes().to_vec(), reader.meta(), reader.bytes()))
}

/// The shard's episode table holds exactly the unit's seeds, and its metadata the campaign's
/// spec and this unit.
pub fn check_seeds(
    episodes: &[EpisodeEntry],
    meta: &ShardMeta,
    spec: &CampaignSpec,
    unit: u64,
) -> Result<()> {
    let seeds = spec.unit_seeds(unit);
    let got: Vec<u64> = episodes.iter().map(|e| e.seed).collect();
    let mut sorted = got.clone();
    sorted.sort_unstable();
    if sorted != seeds.clone().collect::<Vec<_>>() {
        return Err(BookError::Invalid(format!(
            "shard for unit {unit} of '{}' must hold seeds {}..{} exactly once, holds {:?}",
            spec.name, seeds.start, seeds.end, got
        )));
    }
    if meta.spec.as_ref() != Some(spec) {
        return Err(BookError::Invalid(format!(
            "shard for unit {unit} of '{}' records campaign spec {}, the campaign's is {}",
            spec.name,
            meta.spec.as_ref().map_or("none".into(), |s| serde_json::to_string(s).unwrap_or_default()),
            serde_json::to_string(spec).unwrap_or_default()
        )));
    }
    let want = UnitRange { index: unit, seed_start: seeds.start, seed_end: seeds.end };
    if meta.unit != Some(want) {
        return Err(BookError::Invalid(format!(
            "shard for unit {unit} of '{}' records unit {:?}, expected {want:?}",
            spec.name, meta.unit
        )));
    }
    Ok(())
}

/// Every episode was made with the campaign's preset and planner; the index rows they give.
pub fn check_summaries(
    summaries: &[(EpisodeInfo, EpisodeOutcome)],
    episodes: &[EpisodeEntry],
    spec: &CampaignSpec,
    unit: u64,
) -> Result<Vec<EpisodeRow>> {
    if let Some((i, _)) = summaries.iter().find(|(i, _)| i.preset != spec.preset || i.planner != spec.planner)
    {
        return Err(BookError::Invalid(format!(
            "shard for unit {unit} was made with {} / {}, the campaign is {} / {}",
            i.preset, i.planner, spec.preset, spec.planner
        )));
    }
    Ok(rows_of(summaries, episodes))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn moves_land_in_new_directories_and_a_failed_move_reports_the_ones_to_undo() {
        let dir = tempfile::tempdir().unwrap();
        let data = dir.path();
        let incoming = data.join("incoming");
        std::fs::create_dir_all(&incoming).unwrap();
        let up = |name: &str| {
            let p = incoming.join(name);
            std::fs::write(&p, name).unwrap();
            p
        };
        let target = |c: &str, n: u32| data.join("shards").join(c).join(format!("unit-{n:08}.mcap"));
        // Two campaigns' directories made on the way; the bytes arrive intact.
        let moves = vec![(up("a"), target("x", 0)), (up("b"), target("y", 3))];
        let (moved, r) = move_and_sync(data, moves.clone());
        r.unwrap();
        assert_eq!(moved, moves);
        assert_eq!(std::fs::read(target("y", 3)).unwrap(), b"b");
        assert!(!incoming.join("a").exists());
        // The second upload is missing: the first was moved and is reported, so that the
        // committer can put it back; the error names the target.
        let moves = vec![(up("c"), target("x", 1)), (incoming.join("gone"), target("x", 2))];
        let (moved, r) = move_and_sync(data, moves.clone());
        let e = r.unwrap_err().to_string();
        assert!(e.contains("unit-00000002.mcap"), "{e}");
        assert_eq!(moved, moves[..1]);
        assert!(target("x", 1).exists() && !target("x", 2).exists());
        // Nothing to move: nothing synced, no error.
        let (moved, r) = move_and_sync(&data.join("missing"), Vec::new());
        assert!(moved.is_empty() && r.is_ok());
    }
}
