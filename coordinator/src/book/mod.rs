//! The campaign and lease book. Its live state is in memory (`ledger`): acquire, heartbeat
//! and status are answered from it without a database round trip, and its changes are written
//! behind, in the next round of the one committer (`intake`), together with the shards that
//! arrived meanwhile. What a worker is told is durable is durable before the reply: a
//! completion, a failure, a campaign. A lease is not: one handed out just before a crash is
//! unknown after the restart, its completion is refused and its unit done again, which loses
//! nothing that was acknowledged.

mod intake;
mod ledger;
mod objects;
mod store;

use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};

use h2r_storage::campaign::CampaignSpec;
use h2r_storage::index::{Index, ensure_campaign_tx};
use h2r_storage::shard::ShardInfo;
use rand::Rng;
use sqlx::Row;
use tokio::sync::{Notify, mpsc, oneshot};

use h2r_storage::store::Store;
use intake::{CommitJob, Committer, Job, Source, lock};
pub use ledger::MAX_ATTEMPTS;
use ledger::{Campaign, Ledger, UnitState};
pub use objects::upload_key;

#[derive(Debug, thiserror::Error)]
pub enum BookError {
    #[error("{0}")]
    Invalid(String),
    #[error("{0}")]
    NotFound(String),
    #[error("{0}")]
    Conflict(String),
    /// Not now: the state of things forbids it (a campaign with live leases is not deleted).
    #[error("{0}")]
    Refused(String),
    /// The coordinator could not store what it was sent (its disk is full when `full`): not
    /// the sender's fault; the sender keeps it and sends it again.
    #[error("{message}")]
    Storage { message: String, full: bool },
    #[error(transparent)]
    Index(#[from] h2r_storage::index::IndexError),
    #[error("index: {0}")]
    Db(#[from] sqlx::Error),
    #[error("{}: {source}", path.display())]
    Io { path: PathBuf, source: std::io::Error },
}

pub type Result<T> = std::result::Result<T, BookError>;

/// Whether an I/O error says the file system is full.
pub fn is_disk_full(e: &std::io::Error) -> bool {
    e.kind() == std::io::ErrorKind::StorageFull || e.raw_os_error() == Some(28)
}

impl BookError {
    /// A failure to store: ENOSPC named as such, with what to do about it.
    pub fn storage(what: &str, e: &dyn std::fmt::Display, full: bool) -> BookError {
        let message = if full {
            format!(
                "the coordinator's data disk is full (ENOSPC): {what}: {e}; free space on it (units wait, \
                 their workers keep their shards; `h2r campaign retry NAME` re-queues parked units)"
            )
        } else {
            format!("the coordinator's storage failed: {what}: {e}")
        };
        BookError::Storage { message, full }
    }

    /// The same failure, as a storage failure, for one more receiver (`BookError` holds errors
    /// that do not clone).
    fn again(&self) -> BookError {
        let full = matches!(self, BookError::Storage { full: true, .. });
        BookError::Storage { message: self.to_string(), full }
    }

    /// A database error, as a storage failure where SQLite says its disk is full.
    pub fn from_db(what: &str, e: sqlx::Error) -> BookError {
        let full = match &e {
            sqlx::Error::Io(io) => is_disk_full(io),
            sqlx::Error::Database(d) => {
                d.code().is_some_and(|c| c == "13") || d.message().contains("disk is full")
            }
            _ => false,
        };
        BookError::storage(what, &e, full)
    }
}

pub fn now_ms() -> i64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_millis() as i64)
        .unwrap_or(0)
}

#[derive(Clone, Debug)]
pub struct Lease {
    pub lease_id: String,
    pub spec: CampaignSpec,
    pub unit: u64,
    pub deadline_ms: i64,
    pub attempt: u32,
}

#[derive(Clone, Debug, Default, serde::Serialize)]
pub struct Counts {
    pub total: u64,
    pub pending: u64,
    pub leased: u64,
    pub done: u64,
    pub parked: u64,
}

#[derive(Clone, Debug)]
pub struct ParkedUnit {
    pub unit: u64,
    pub seeds: std::ops::Range<u64>,
    pub attempts: u32,
    pub error: String,
}

#[derive(Clone, Debug)]
pub struct CampaignStatus {
    pub name: String,
    pub state: String,
    pub seeds: Counts,
    pub units: Counts,
    pub seeds_per_second: f64,
    pub eta_s: f64,
    pub parked: Vec<ParkedUnit>,
    pub lease_expiries: u64,
}

/// What happened to a completion.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum Completion {
    Accepted {
        shard: String,
    },
    /// The unit was already done: the shard was dropped.
    Duplicate,
}

pub struct Book {
    pub index: Index,
    pub lease_ms: i64,
    /// Where shards are kept when not under `DIR/shards`: an object store.
    pub shard_store: Option<Store>,
    ledger: Arc<Mutex<Ledger>>,
    /// SQLite has one writer; serialising writers here avoids lock-upgrade failures.
    write: Arc<tokio::sync::Mutex<()>>,
    jobs: mpsc::Sender<Job>,
    changed: Arc<Notify>,
}

fn new_lease_id() -> String {
    let mut r = rand::rng();
    format!("{:016x}{:016x}", r.random::<u64>(), r.random::<u64>())
}

fn shutting_down<T>(_: T) -> BookError {
    BookError::Storage { message: "the coordinator is shutting down".into(), full: false }
}

impl Book {
    /// The book of `index`, loaded from it, with its committer: one task that writes on a
    /// connection of its own with `synchronous = FULL`, so that one disk sync covers every
    /// change and completion that arrived meanwhile.
    pub async fn open(index: Index, lease_ms: i64, shard_store: Option<Store>) -> Result<Book> {
        let ledger = Arc::new(Mutex::new(store::load(index.pool(), now_ms(), lease_ms).await?));
        let conn = index.durable_connection().await?;
        let write = Arc::new(tokio::sync::Mutex::new(()));
        let changed = Arc::new(Notify::new());
        let (jobs, rx) = mpsc::channel(1024);
        let committer = Committer {
            conn,
            data: index.data_dir().to_path_buf(),
            ledger: ledger.clone(),
            write: write.clone(),
            changed: changed.clone(),
            shard_store: shard_store.clone().map(|s| {
                let (tx, rx) = mpsc::unbounded_channel();
                tokio::spawn(objects::deleter(s.clone(), rx));
                (s, tx)
            }),
        };
        tokio::spawn(committer.run(rx));
        Ok(Book { index, lease_ms, shard_store, ledger, write, jobs, changed })
    }

    fn pool(&self) -> &sqlx::SqlitePool {
        self.index.pool()
    }

    /// Returns once every change made before the call is committed.
    pub async fn flush(&self) -> Result<()> {
        let (reply, answer) = oneshot::channel();
        self.jobs.send(Job::Flush(reply)).await.map_err(shutting_down)?;
        answer.await.map_err(shutting_down)?
    }

    /// Creates a campaign; an existing one of the same name must have the same spec.
    pub async fn create_campaign(&self, spec: &CampaignSpec) -> Result<bool> {
        spec.validate().map_err(|e| BookError::Invalid(e.to_string()))?;
        let _w = self.write.lock().await;
        if let Some(c) = lock(&self.ledger).campaign_by_name(&spec.name) {
            let old = &c.spec;
            if old != spec {
                return Err(BookError::Conflict(format!(
                    "campaign '{}' exists with a different spec ({}..{}, {}, {}, unit {})",
                    old.name, old.seed_start, old.seed_end, old.preset, old.planner, old.unit_size
                )));
            }
            return Ok(false);
        }
        let mut tx = self.pool().begin().await?;
        let id = ensure_campaign_tx(&mut tx, spec).await?;
        tx.commit().await?;
        lock(&self.ledger).campaigns.insert(id, Campaign::new(id, spec.clone(), true));
        Ok(true)
    }

    /// Campaigns in creation order after the one with id `after`, at most `max` of them and
    /// fewer where their specs would pass `max_bytes`; the id to continue after, if more follow.
    pub async fn list(
        &self,
        after: i64,
        max: usize,
        max_bytes: usize,
    ) -> Result<(Vec<(CampaignSpec, String)>, Option<i64>)> {
        let l = lock(&self.ledger);
        let (mut out, mut bytes, mut last) = (Vec::new(), 0, after);
        for (&id, c) in l.campaigns.range(after + 1..) {
            let size = c.spec.planner_params.len() + c.spec.name.len() + 64;
            if out.len() >= max || (!out.is_empty() && bytes + size > max_bytes) {
                return Ok((out, Some(last)));
            }
            bytes += size;
            last = id;
            out.push((c.spec.clone(), state_name(c).into()));
        }
        Ok((out, None))
    }

    fn campaign_id(&self, name: &str) -> Result<i64> {
        lock(&self.ledger)
            .campaign_by_name(name)
            .map(|c| c.id)
            .ok_or_else(|| BookError::NotFound(format!("no campaign named '{name}'")))
    }

    /// Re-queues a campaign's parked units with fresh attempts (after the cause, a full disk
    /// for one, is mended); how many. Durable before it returns.
    pub async fn retry(&self, name: &str) -> Result<u64> {
        let cid = self.campaign_id(name)?;
        let n = lock(&self.ledger).retry(cid);
        self.flush().await?;
        Ok(n)
    }

    /// Deletes a campaign: refused while a unit of it is leased, and, without `purge`, while it
    /// has indexed shards. With `purge` its episodes, shards' rows and shard files go too.
    /// Returns the shards and episodes removed.
    pub async fn delete(&self, name: &str, purge: bool) -> Result<(u64, u64)> {
        let cid = self.campaign_id(name)?;
        let _w = self.write.lock().await;
        let was_active = lock(&self.ledger).campaigns.get(&cid).is_some_and(|c| c.active);
        if !lock(&self.ledger).hold_for_deletion(cid) {
            return Err(BookError::Refused(format!(
                "campaign '{name}' has units leased to workers: cancel it, wait for them, then delete"
            )));
        }
        let r = self.delete_rows(cid, name, purge).await;
        let Ok((paths, episodes)) = r else {
            if let Some(c) = lock(&self.ledger).campaigns.get_mut(&cid) {
                c.active = was_active;
            }
            return r.map(|_| (0, 0));
        };
        lock(&self.ledger).remove_campaign(cid);
        drop(_w);
        // A store's objects go in bulk requests (S3: 1,000 keys each), grouped by store.
        let mut objects: std::collections::BTreeMap<String, (Store, Vec<String>)> = Default::default();
        for p in &paths {
            if h2r_storage::store::is_url(p) {
                match Store::open_object(p) {
                    Ok((store, key)) => objects
                        .entry(store.url().to_string())
                        .or_insert_with(|| (store, Vec::new()))
                        .1
                        .push(key),
                    Err(e) => tracing::warn!(shard = %p, "deleting a purged shard: {e}"),
                }
                continue;
            }
            let f = self.index.data_dir().join(p);
            if let Err(e) = std::fs::remove_file(&f) {
                tracing::warn!(shard = %f.display(), "deleting a purged shard: {e}");
            }
        }
        for (store, keys) in objects.values() {
            for e in store.delete_many(keys).await {
                tracing::warn!("deleting a purged shard: {e}");
            }
        }
        let _ = std::fs::remove_dir(self.index.data_dir().join(h2r_storage::index::SHARD_DIR).join(name));
        Ok((paths.len() as u64, episodes))
    }

    /// The index rows of a campaign, in one transaction; the shard paths it had.
    async fn delete_rows(&self, cid: i64, name: &str, purge: bool) -> Result<(Vec<String>, u64)> {
        let mut tx = self.pool().begin().await?;
        let paths: Vec<String> = sqlx::query_scalar("SELECT path FROM shards WHERE campaign_id = ?")
            .bind(cid)
            .fetch_all(&mut *tx)
            .await?;
        if !paths.is_empty() && !purge {
            return Err(BookError::Refused(format!(
                "campaign '{name}' has {} indexed shards: --purge deletes them with it",
                paths.len()
            )));
        }
        let episodes =
            sqlx::query("DELETE FROM episodes WHERE campaign_id = ?").bind(cid).execute(&mut *tx).await?;
        for sql in [
            "DELETE FROM episode_counts WHERE campaign_id = ?",
            "DELETE FROM units WHERE campaign_id = ?",
            "DELETE FROM leases WHERE campaign_id = ?",
        ] {
            sqlx::query(sql).bind(cid).execute(&mut *tx).await?;
        }
        sqlx::query("DELETE FROM shards WHERE campaign_id = ?").bind(cid).execute(&mut *tx).await?;
        sqlx::query("DELETE FROM campaigns WHERE id = ?").bind(cid).execute(&mut *tx).await?;
        tx.commit().await?;
        Ok((paths, episodes.rows_affected()))
    }

    pub async fn cancel(&self, name: &str) -> Result<()> {
        let _w = self.write.lock().await;
        let n = sqlx::query("UPDATE campaigns SET state = 'cancelled' WHERE name = ?")
            .bind(name)
            .execute(self.pool())
            .await?
            .rows_affected();
        if n == 0 {
            return Err(BookError::NotFound(format!("no campaign named '{name}'")));
        }
        if let Some(c) = lock(&self.ledger).campaign_by_name_mut(name) {
            c.active = false;
        }
        Ok(())
    }

    pub async fn register(&self, hostname: &str, threads: u32, version: &str) -> Result<String> {
        let id = format!("w-{}", &new_lease_id()[..12]);
        let _w = self.write.lock().await;
        let written = sqlx::query(
            "INSERT INTO workers (id, hostname, threads, version, registered_ms) VALUES (?, ?, ?, ?, ?)",
        )
        .bind(&id)
        .bind(hostname)
        .bind(i64::from(threads))
        .bind(version)
        .bind(now_ms())
        .execute(self.pool())
        .await;
        // The row is for people reading the index; leases need only the id in memory. A worker
        // is not turned away because the disk is full: its shards wait with it.
        if let Err(e) = written {
            let e = BookError::from_db("registering a worker", e);
            tracing::error!("{e}");
            self.storage_failed(&e);
        }
        lock(&self.ledger).workers.insert(id.clone());
        Ok(id)
    }

    /// Up to `max` units for `worker`; the flag says whether every campaign is finished.
    pub async fn acquire(&self, worker: &str, max: u32) -> Result<(Vec<Lease>, bool)> {
        let (leases, drained) = {
            let mut l = lock(&self.ledger);
            if !l.workers.contains(worker) {
                return Err(BookError::NotFound(format!(
                    "worker '{worker}' is not registered with this coordinator (register first)"
                )));
            }
            let (issued, drained) = l.acquire(worker, max, now_ms(), self.lease_ms, new_lease_id);
            let leases: Vec<Lease> = issued
                .into_iter()
                .map(|i| Lease {
                    lease_id: i.lease_id,
                    spec: l.campaigns[&i.campaign].spec.clone(),
                    unit: i.unit,
                    deadline_ms: i.deadline_ms,
                    attempt: i.attempt,
                })
                .collect();
            (leases, drained)
        };
        if !leases.is_empty() {
            self.changed.notify_one();
        }
        Ok((leases, drained))
    }

    /// Extends a live lease; `None` when it was lost (expired and re-queued, or done).
    pub async fn heartbeat(&self, lease_id: &str) -> Result<Option<i64>> {
        Ok(lock(&self.ledger).heartbeat(lease_id, now_ms(), self.lease_ms))
    }

    /// The campaign and unit a lease was for (live or not).
    pub async fn lease_unit(&self, lease_id: &str) -> Result<(i64, CampaignSpec, u64)> {
        let known = {
            let l = lock(&self.ledger);
            l.leases.get(lease_id).map(|&(cid, n)| (cid, l.campaigns[&cid].spec.clone(), n))
        };
        if let Some(k) = known {
            return Ok(k);
        }
        // An old lease (its unit since returned or done, or from before a restart).
        let r = sqlx::query("SELECT campaign_id, unit FROM leases WHERE id = ?")
            .bind(lease_id)
            .fetch_optional(self.pool())
            .await?
            .ok_or_else(|| BookError::NotFound(format!("no lease '{lease_id}'")))?;
        let (cid, n): (i64, i64) = (r.get(0), r.get(1));
        let spec = lock(&self.ledger).campaigns.get(&cid).map(|c| c.spec.clone());
        let spec = spec.ok_or_else(|| BookError::NotFound(format!("no campaign for lease '{lease_id}'")))?;
        Ok((cid, spec, n as u64))
    }

    /// A worker gave up on its unit; says whether the unit is now parked. Durable before it
    /// returns.
    pub async fn fail(&self, lease_id: &str, error: &str) -> Result<bool> {
        let parked = lock(&self.ledger)
            .fail(lease_id, error)
            .map_err(|_| BookError::NotFound(format!("lease '{lease_id}' is not live")))?;
        self.flush().await?;
        Ok(parked)
    }

    /// Intake of a received, checksummed shard file at `file` for the unit of `lease_id`: checks
    /// that it holds exactly the unit's seeds; the committer moves it under `DIR/shards/`,
    /// syncs it and indexes it in the transaction that marks the unit done.
    pub async fn complete(&self, lease_id: &str, file: &Path, sha256: &str) -> Result<Completion> {
        self.complete_received(lease_id, file, sha256, None).await
    }

    /// `complete` for an upload whose bytes the caller still holds (small shards): the check
    /// reads them rather than the file.
    pub async fn complete_received(
        &self,
        lease_id: &str,
        file: &Path,
        sha256: &str,
        bytes: Option<Vec<u8>>,
    ) -> Result<Completion> {
        let (cid, spec, unit) = self.lease_unit(lease_id).await?;
        // Reading and checking the file is blocking work: off the async threads. (The committer
        // makes it durable with the other shards of its round, in one sync.)
        let (path, sp, lid) = (file.to_path_buf(), spec.clone(), lease_id.to_string());
        let checked = tokio::task::spawn_blocking(move || intake::check_shard(&path, bytes, &sp, unit, &lid))
            .await
            .map_err(|e| BookError::Invalid(format!("checking the shard: {e}")))?;
        let source = Source::File(file.to_path_buf());
        self.submit((cid, &spec.name, unit), lease_id, sha256, source, checked?).await
    }

    /// Hands a checked shard to the committer and waits for its answer.
    async fn submit(
        &self,
        (cid, campaign, unit): (i64, &str, u64),
        lease_id: &str,
        sha256: &str,
        source: Source,
        (rows, entries, meta, bytes): intake::Checked,
    ) -> Result<Completion> {
        let info = ShardInfo {
            path: PathBuf::new(),
            bytes,
            sha256: sha256.into(),
            episodes: entries,
            meta,
            payload_bytes: 0,
        };
        let (reply, answer) = oneshot::channel();
        let job = CommitJob {
            cid,
            unit,
            lease_id: lease_id.into(),
            campaign: campaign.into(),
            source,
            info,
            rows,
            reply,
        };
        self.jobs.send(Job::Complete(Box::new(job))).await.map_err(shutting_down)?;
        answer.await.map_err(shutting_down)?
    }

    /// The ids of the leases live now.
    pub fn live_leases(&self) -> Vec<String> {
        lock(&self.ledger).leases.keys().cloned().collect()
    }

    /// What is wrong with the coordinator itself now: its last storage failure, while no shard
    /// has been stored since.
    pub fn warnings(&self) -> Vec<String> {
        lock(&self.ledger).storage_error.iter().map(|(ms, e)| format!("{e} (at unix ms {ms})")).collect()
    }

    /// Records a storage failure for `status`.
    pub fn storage_failed(&self, e: &BookError) {
        note_storage_failure(&self.ledger, e);
    }

    pub async fn status(&self, campaign: Option<&str>) -> Result<Vec<CampaignStatus>> {
        let now = now_ms();
        let l = lock(&self.ledger);
        let out: Vec<CampaignStatus> = l
            .campaigns
            .values()
            .filter(|c| campaign.is_none_or(|n| n == c.spec.name))
            .map(|c| status_of(&l, c, now))
            .collect();
        if let Some(c) = campaign
            && out.is_empty()
        {
            return Err(BookError::NotFound(format!("no campaign named '{c}'")));
        }
        Ok(out)
    }
}

/// Keeps a storage failure in the ledger, for `status` to report until a shard is stored.
fn note_storage_failure(ledger: &Mutex<Ledger>, e: &BookError) {
    if let BookError::Storage { message, .. } = e {
        lock(ledger).storage_error = Some((now_ms(), message.clone()));
    }
}

/// `active`, `done` (every unit done) or `cancelled`.
fn state_name(c: &Campaign) -> &'static str {
    if !c.active {
        "cancelled"
    } else if c.finished() {
        "done"
    } else {
        "active"
    }
}

fn status_of(l: &Ledger, c: &Campaign, now: i64) -> CampaignStatus {
    let spec = &c.spec;
    let last_unit = spec.units().saturating_sub(1);
    let short = spec.unit_size - spec.unit_seeds(last_unit).count() as u64;
    let last_state = c.state_of(last_unit);
    let (mut leased, mut parked) = (0, 0);
    for u in c.units.values() {
        match u.state {
            UnitState::Leased { .. } => leased += 1,
            UnitState::Parked => parked += 1,
            UnitState::Pending => {}
        }
    }
    let seeds_in = |state: &str, n: u64| n * spec.unit_size - if last_state == state { short } else { 0 };
    let units = Counts {
        total: spec.units(),
        pending: spec.units() - leased - c.done_units - parked,
        leased,
        done: c.done_units,
        parked,
    };
    let mut seeds = Counts {
        total: spec.seeds(),
        pending: 0,
        leased: seeds_in("leased", leased),
        done: seeds_in("done", c.done_units),
        parked: seeds_in("parked", parked),
    };
    seeds.pending = seeds.total - seeds.leased - seeds.done - seeds.parked;
    let seeds_per_second = l.seeds_per_second(c, now);
    let remaining = seeds.pending + seeds.leased;
    let eta_s = if remaining == 0 {
        0.0
    } else if seeds_per_second > 0.0 {
        remaining as f64 / seeds_per_second
    } else {
        -1.0
    };
    let mut parked: Vec<ParkedUnit> = c
        .units
        .iter()
        .filter(|(_, u)| u.state == UnitState::Parked)
        .map(|(&unit, u)| ParkedUnit {
            unit,
            seeds: spec.unit_seeds(unit),
            attempts: u.attempts,
            error: u.last_error.clone().unwrap_or_default(),
        })
        .collect();
    parked.sort_by_key(|p| p.unit);
    parked.truncate(100);
    CampaignStatus {
        name: spec.name.clone(),
        state: state_name(c).into(),
        seeds,
        units,
        seeds_per_second,
        eta_s,
        parked,
        lease_expiries: c.lease_expiries,
    }
}
