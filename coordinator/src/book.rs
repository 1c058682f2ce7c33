//! The campaign and lease book: every state change is one SQLite transaction in the index.

use std::path::{Path, PathBuf};

use h2r_storage::campaign::CampaignSpec;
use h2r_storage::index::{Index, add_shard_tx, ensure_campaign_tx, relative_path, rows_of};
use h2r_storage::shard::{ShardInfo, ShardReader};
use rand::Rng;
use sqlx::Row;
use std::sync::Arc;
use std::sync::atomic::{AtomicI64, Ordering};

use tokio::sync::{Mutex, mpsc, oneshot};

/// Attempts after which a unit is parked.
pub const MAX_ATTEMPTS: i64 = 3;

#[derive(Debug, thiserror::Error)]
pub enum BookError {
    #[error("{0}")]
    Invalid(String),
    #[error("{0}")]
    NotFound(String),
    #[error("{0}")]
    Conflict(String),
    #[error(transparent)]
    Index(#[from] h2r_storage::index::IndexError),
    #[error("index: {0}")]
    Db(#[from] sqlx::Error),
    #[error("{}: {source}", path.display())]
    Io { path: PathBuf, source: std::io::Error },
}

pub type Result<T> = std::result::Result<T, BookError>;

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

#[derive(Clone, Debug, Default)]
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
    /// SQLite has one writer; serialising writers here avoids lock-upgrade failures.
    write: Arc<Mutex<()>>,
    pub lease_ms: i64,
    commits: mpsc::Sender<CommitJob>,
    last_expiry: AtomicI64,
    /// Campaign specs never change once created.
    specs: Mutex<std::collections::HashMap<i64, CampaignSpec>>,
}

/// A verified shard waiting for the committer.
struct CommitJob {
    cid: i64,
    unit: u64,
    campaign: String,
    file: PathBuf,
    info: ShardInfo,
    rows: Vec<h2r_storage::index::EpisodeRow>,
    reply: oneshot::Sender<Result<Completion>>,
}

/// Most completions one durable commit takes.
const COMMIT_BATCH: usize = 64;

fn spec_of(r: &sqlx::sqlite::SqliteRow) -> CampaignSpec {
    CampaignSpec {
        name: r.get("name"),
        preset: r.get("preset"),
        planner: r.get("planner"),
        planner_params: r.get("planner_params"),
        seed_start: r.get::<i64, _>("seed_start") as u64,
        seed_end: r.get::<i64, _>("seed_end") as u64,
        unit_size: r.get::<i64, _>("unit_size") as u64,
    }
}

fn new_lease_id() -> String {
    let mut r = rand::rng();
    format!("{:016x}{:016x}", r.random::<u64>(), r.random::<u64>())
}

/// The campaign columns that [`spec_of`] reads, as a literal for `concat!`.
macro_rules! campaign_columns {
    () => {
        "id, name, preset, planner, planner_params, seed_start, seed_end, unit_size, state, next_unit"
    };
}

impl Book {
    /// The book of `index`, with its committer: shard intake is group-committed on a
    /// connection of its own with `synchronous = FULL`, so one disk sync covers every
    /// completion that arrived meanwhile, and each is durable before its reply.
    pub async fn open(index: Index, lease_ms: i64) -> Result<Book> {
        let conn = index.durable_connection().await?;
        let write = Arc::new(Mutex::new(()));
        let (commits, rx) = mpsc::channel(1024);
        tokio::spawn(committer(conn, index.data_dir().to_path_buf(), write.clone(), rx));
        Ok(Book { index, write, lease_ms, commits, last_expiry: AtomicI64::new(0), specs: Mutex::default() })
    }

    fn pool(&self) -> &sqlx::SqlitePool {
        self.index.pool()
    }

    /// Creates a campaign; an existing one of the same name must have the same spec.
    pub async fn create_campaign(&self, spec: &CampaignSpec) -> Result<bool> {
        spec.validate().map_err(BookError::Invalid)?;
        let _w = self.write.lock().await;
        let existing = sqlx::query(concat!("SELECT ", campaign_columns!(), " FROM campaigns WHERE name = ?"))
            .bind(&spec.name)
            .fetch_optional(self.pool())
            .await?;
        if let Some(r) = existing {
            let old = spec_of(&r);
            if &old != spec {
                return Err(BookError::Conflict(format!(
                    "campaign '{}' exists with a different spec ({}..{}, {}, {}, unit {})",
                    old.name, old.seed_start, old.seed_end, old.preset, old.planner, old.unit_size
                )));
            }
            return Ok(false);
        }
        let mut tx = self.pool().begin().await?;
        ensure_campaign_tx(&mut tx, spec).await?;
        tx.commit().await?;
        Ok(true)
    }

    pub async fn list(&self) -> Result<Vec<(CampaignSpec, String)>> {
        let rows = sqlx::query(concat!("SELECT ", campaign_columns!(), " FROM campaigns ORDER BY id"))
            .fetch_all(self.pool())
            .await?;
        Ok(rows.iter().map(|r| (spec_of(r), r.get("state"))).collect())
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
        Ok(())
    }

    pub async fn register(&self, hostname: &str, threads: u32, version: &str) -> Result<String> {
        let id = format!("w-{}", &new_lease_id()[..12]);
        let _w = self.write.lock().await;
        sqlx::query(
            "INSERT INTO workers (id, hostname, threads, version, registered_ms) VALUES (?, ?, ?, ?, ?)",
        )
        .bind(&id)
        .bind(hostname)
        .bind(i64::from(threads))
        .bind(version)
        .bind(now_ms())
        .execute(self.pool())
        .await?;
        Ok(id)
    }

    /// Expired leases back to the queue, counted per campaign.
    async fn expire(&self, tx: &mut sqlx::Transaction<'_, sqlx::Sqlite>, now: i64) -> Result<()> {
        sqlx::query(
            "UPDATE campaigns SET lease_expiries = lease_expiries + (SELECT COUNT(*) FROM units u \
             WHERE u.campaign_id = campaigns.id AND u.state = 'leased' AND u.deadline_ms < ?1) \
             WHERE id IN (SELECT campaign_id FROM units WHERE state = 'leased' AND deadline_ms < ?1)",
        )
        .bind(now)
        .execute(&mut **tx)
        .await?;
        sqlx::query(
            "UPDATE units SET state = CASE WHEN attempts >= ?2 THEN 'parked' ELSE 'pending' END, \
             last_error = CASE WHEN attempts >= ?2 THEN 'lease expired ' || attempts || ' times' ELSE last_error END, \
             lease_id = NULL, deadline_ms = NULL WHERE state = 'leased' AND deadline_ms < ?1",
        )
        .bind(now)
        .bind(MAX_ATTEMPTS)
        .execute(&mut **tx)
        .await?;
        Ok(())
    }

    /// Up to `max` units for `worker`; the flag says whether every campaign is finished.
    pub async fn acquire(&self, worker: &str, max: u32) -> Result<(Vec<Lease>, bool)> {
        let _w = self.write.lock().await;
        let now = now_ms();
        let mut tx = self.pool().begin().await?;
        // Expiry is a scan of the leased units: often enough at a tenth of a second.
        if now - self.last_expiry.load(Ordering::Relaxed) >= 100 {
            self.expire(&mut tx, now).await?;
            self.last_expiry.store(now, Ordering::Relaxed);
        }
        let mut picked: Vec<(i64, u64)> = sqlx::query(
            "SELECT u.campaign_id, u.unit FROM units u JOIN campaigns c ON c.id = u.campaign_id \
             WHERE u.state = 'pending' AND c.state = 'active' ORDER BY u.campaign_id, u.unit LIMIT ?",
        )
        .bind(i64::from(max))
        .fetch_all(&mut *tx)
        .await?
        .iter()
        .map(|r| (r.get(0), r.get::<i64, _>(1) as u64))
        .collect();
        if picked.len() < max as usize {
            let fresh = sqlx::query(
                "SELECT id, next_unit, (seed_end - seed_start + unit_size - 1) / unit_size AS units FROM campaigns \
                 WHERE state = 'active' AND next_unit < (seed_end - seed_start + unit_size - 1) / unit_size ORDER BY id",
            )
            .fetch_all(&mut *tx)
            .await?;
            for r in fresh {
                let (cid, next, units): (i64, i64, i64) = (r.get(0), r.get(1), r.get(2));
                let take = (max as i64 - picked.len() as i64).min(units - next);
                if take <= 0 {
                    break;
                }
                for u in next..next + take {
                    sqlx::query("INSERT INTO units (campaign_id, unit, state) VALUES (?, ?, 'pending')")
                        .bind(cid)
                        .bind(u)
                        .execute(&mut *tx)
                        .await?;
                    picked.push((cid, u as u64));
                }
                sqlx::query(
                    "UPDATE campaigns SET next_unit = ?, started_ms = COALESCE(started_ms, ?) WHERE id = ?",
                )
                .bind(next + take)
                .bind(now)
                .bind(cid)
                .execute(&mut *tx)
                .await?;
            }
        }
        let mut leases = Vec::new();
        let deadline = now + self.lease_ms;
        for (cid, unit) in picked {
            let id = new_lease_id();
            let r = sqlx::query(
                "UPDATE units SET state = 'leased', lease_id = ?, deadline_ms = ?, attempts = attempts + 1 \
                 WHERE campaign_id = ? AND unit = ? RETURNING attempts",
            )
            .bind(&id)
            .bind(deadline)
            .bind(cid)
            .bind(unit as i64)
            .fetch_one(&mut *tx)
            .await?;
            let attempt: i64 = r.get(0);
            sqlx::query(
                "INSERT INTO leases (id, campaign_id, unit, worker, issued_ms) VALUES (?, ?, ?, ?, ?)",
            )
            .bind(&id)
            .bind(cid)
            .bind(unit as i64)
            .bind(worker)
            .bind(now)
            .execute(&mut *tx)
            .await?;
            let spec = match self.specs.lock().await.get(&cid) {
                Some(s) => s.clone(),
                None => {
                    let r =
                        sqlx::query(concat!("SELECT ", campaign_columns!(), " FROM campaigns WHERE id = ?"))
                            .bind(cid)
                            .fetch_one(&mut *tx)
                            .await?;
                    spec_of(&r)
                }
            };
            self.specs.lock().await.insert(cid, spec.clone());
            leases.push(Lease { lease_id: id, spec, unit, deadline_ms: deadline, attempt: attempt as u32 });
        }
        let drained = if leases.is_empty() {
            let open: i64 = sqlx::query(
                "SELECT COUNT(*) FROM campaigns c WHERE c.state = 'active' AND \
                 (c.next_unit < (c.seed_end - c.seed_start + c.unit_size - 1) / c.unit_size \
                  OR EXISTS (SELECT 1 FROM units u WHERE u.campaign_id = c.id AND u.state IN ('pending', 'leased')))",
            )
            .fetch_one(&mut *tx)
            .await?
            .get(0);
            open == 0
        } else {
            false
        };
        tx.commit().await?;
        Ok((leases, drained))
    }

    /// Extends a live lease; `None` when it was lost (expired and re-queued, or done).
    pub async fn heartbeat(&self, lease_id: &str) -> Result<Option<i64>> {
        let _w = self.write.lock().await;
        let deadline = now_ms() + self.lease_ms;
        let n = sqlx::query("UPDATE units SET deadline_ms = ? WHERE lease_id = ? AND state = 'leased'")
            .bind(deadline)
            .bind(lease_id)
            .execute(self.pool())
            .await?
            .rows_affected();
        Ok((n > 0).then_some(deadline))
    }

    /// The campaign and unit a lease was for (live or not).
    pub async fn lease_unit(&self, lease_id: &str) -> Result<(i64, CampaignSpec, u64)> {
        let r = sqlx::query(
            "SELECT l.unit AS lunit, c.id, c.name, c.preset, c.planner, c.planner_params, c.seed_start, c.seed_end, \
             c.unit_size, c.state FROM leases l JOIN campaigns c ON c.id = l.campaign_id WHERE l.id = ?",
        )
        .bind(lease_id)
        .fetch_optional(self.pool())
        .await?
        .ok_or_else(|| BookError::NotFound(format!("no lease '{lease_id}'")))?;
        Ok((r.get("id"), spec_of(&r), r.get::<i64, _>("lunit") as u64))
    }

    pub async fn fail(&self, lease_id: &str, error: &str) -> Result<bool> {
        let _w = self.write.lock().await;
        let r = sqlx::query(
            "UPDATE units SET state = CASE WHEN attempts >= ? THEN 'parked' ELSE 'pending' END, last_error = ?, \
             lease_id = NULL, deadline_ms = NULL WHERE lease_id = ? AND state = 'leased' RETURNING state",
        )
        .bind(MAX_ATTEMPTS)
        .bind(error)
        .bind(lease_id)
        .fetch_optional(self.pool())
        .await?;
        match r {
            None => Err(BookError::NotFound(format!("lease '{lease_id}' is not live"))),
            Some(r) => Ok(r.get::<String, _>(0) == "parked"),
        }
    }

    /// Intake of a received, checksummed shard file at `file` for the unit of `lease_id`: checks
    /// that it holds exactly the unit's seeds, moves it under `DIR/shards/`, and indexes it in
    /// the transaction that marks the unit done.
    pub async fn complete(&self, lease_id: &str, file: &Path, sha256: &str) -> Result<Completion> {
        let (cid, spec, unit) = self.lease_unit(lease_id).await?;
        // Reading and checking the file is blocking work: off the async threads.
        let (path, sp, lid) = (file.to_path_buf(), spec.clone(), lease_id.to_string());
        let checked = tokio::task::spawn_blocking(move || check_shard(&path, &sp, unit, &lid))
            .await
            .map_err(|e| BookError::Invalid(format!("checking the shard: {e}")))?;
        let (rows, entries, meta, bytes) = checked?;

        let info = ShardInfo {
            path: PathBuf::new(),
            bytes,
            sha256: sha256.into(),
            episodes: entries,
            meta,
            payload_bytes: 0,
        };
        let (reply, answer) = oneshot::channel();
        let job =
            CommitJob { cid, unit, campaign: spec.name.clone(), file: file.to_path_buf(), info, rows, reply };
        self.commits
            .send(job)
            .await
            .map_err(|_| BookError::Invalid("the coordinator is shutting down".into()))?;
        answer.await.map_err(|_| BookError::Invalid("the coordinator is shutting down".into()))?
    }

    pub async fn status(&self, campaign: Option<&str>) -> Result<Vec<CampaignStatus>> {
        let now = now_ms();
        let rows = sqlx::query(concat!(
            "SELECT ",
            campaign_columns!(),
            ", lease_expiries, started_ms FROM campaigns WHERE (?1 IS NULL OR name = ?1) ORDER BY id"
        ))
        .bind(campaign)
        .fetch_all(self.pool())
        .await?;
        if let Some(c) = campaign
            && rows.is_empty()
        {
            return Err(BookError::NotFound(format!("no campaign named '{c}'")));
        }
        let mut out = Vec::new();
        for r in rows {
            let spec = spec_of(&r);
            let cid: i64 = r.get("id");
            let last_unit = spec.units().saturating_sub(1);
            let last_seeds = spec.unit_seeds(last_unit).count() as u64;
            let mut units = Counts { total: spec.units(), ..Default::default() };
            let mut seeds = Counts { total: spec.seeds(), ..Default::default() };
            let by_state = sqlx::query(
                "SELECT state, COUNT(*), MAX(unit = ?) FROM units WHERE campaign_id = ? GROUP BY state",
            )
            .bind(last_unit as i64)
            .bind(cid)
            .fetch_all(self.pool())
            .await?;
            for s in by_state {
                let (state, n, has_last): (String, i64, i64) = (s.get(0), s.get(1), s.get(2));
                let n = n as u64;
                let sd = n * spec.unit_size - if has_last == 1 { spec.unit_size - last_seeds } else { 0 };
                match state.as_str() {
                    "leased" => (units.leased, seeds.leased) = (n, sd),
                    "done" => (units.done, seeds.done) = (n, sd),
                    "parked" => (units.parked, seeds.parked) = (n, sd),
                    _ => {}
                }
            }
            units.pending = units.total - units.leased - units.done - units.parked;
            seeds.pending = seeds.total - seeds.leased - seeds.done - seeds.parked;
            let window_start = (now - 60_000).max(r.get::<Option<i64>, _>("started_ms").unwrap_or(now));
            let recent: i64 =
                sqlx::query("SELECT COUNT(*) FROM units WHERE campaign_id = ? AND done_ms >= ?")
                    .bind(cid)
                    .bind(window_start)
                    .fetch_one(self.pool())
                    .await?
                    .get(0);
            let window = ((now - window_start) as f64 / 1e3).max(1e-3);
            let seeds_per_second = recent as f64 * spec.unit_size as f64 / window;
            let remaining = seeds.pending + seeds.leased;
            let eta_s = if remaining == 0 {
                0.0
            } else if seeds_per_second > 0.0 {
                remaining as f64 / seeds_per_second
            } else {
                -1.0
            };
            let parked = sqlx::query("SELECT unit, attempts, COALESCE(last_error, '') FROM units WHERE campaign_id = ? AND state = 'parked' ORDER BY unit LIMIT 100")
                .bind(cid)
                .fetch_all(self.pool())
                .await?
                .iter()
                .map(|p| {
                    let unit = p.get::<i64, _>(0) as u64;
                    ParkedUnit { unit, seeds: spec.unit_seeds(unit), attempts: p.get::<i64, _>(1) as u32, error: p.get(2) }
                })
                .collect();
            out.push(CampaignStatus {
                name: spec.name.clone(),
                state: r.get("state"),
                seeds,
                units,
                seeds_per_second,
                eta_s,
                parked,
                lease_expiries: r.get::<i64, _>("lease_expiries") as u64,
            });
        }
        Ok(out)
    }
}

/// Takes verified shards in batches: one transaction, one sync, then every reply.
async fn committer(
    mut conn: sqlx::SqliteConnection,
    data: PathBuf,
    write: Arc<Mutex<()>>,
    mut rx: mpsc::Receiver<CommitJob>,
) {
    while let Some(first) = rx.recv().await {
        let mut jobs = vec![first];
        while jobs.len() < COMMIT_BATCH {
            match rx.try_recv() {
                Ok(j) => jobs.push(j),
                Err(_) => break,
            }
        }
        let _w = write.lock().await;
        let mut moved = Vec::new();
        match commit_batch(&mut conn, &data, &mut jobs, &mut moved).await {
            Ok(results) => {
                for (job, r) in jobs.into_iter().zip(results) {
                    let _ = job.reply.send(Ok(r));
                }
            }
            Err(e) => {
                // Nothing was committed: the files go back where they were received, and each
                // job is tried alone so that one bad shard does not fail the others.
                undo(&moved);
                tracing::warn!("intake batch of {} failed ({e}); committing one by one", jobs.len());
                for job in jobs {
                    let mut one = [job];
                    let mut m = Vec::new();
                    let r = commit_batch(&mut conn, &data, &mut one, &mut m).await;
                    if r.is_err() {
                        undo(&m);
                    }
                    let [job] = one;
                    let _ = job.reply.send(r.map(|mut v| v.remove(0)).map_err(|e| {
                        tracing::error!("intake commit failed: {e}");
                        BookError::Invalid(format!("intake commit failed: {e}"))
                    }));
                }
            }
        }
    }
}

/// Moves shards back from where an uncommitted batch put them.
fn undo(moved: &[(PathBuf, PathBuf)]) {
    for (target, original) in moved {
        let _ = std::fs::rename(target, original);
    }
}

async fn commit_batch(
    conn: &mut sqlx::SqliteConnection,
    data: &Path,
    jobs: &mut [CommitJob],
    moved: &mut Vec<(PathBuf, PathBuf)>,
) -> Result<Vec<Completion>> {
    use sqlx::Connection;
    let mut tx = conn.begin().await?;
    let mut results = Vec::with_capacity(jobs.len());
    let mut dirs = std::collections::BTreeSet::new();
    for job in jobs.iter_mut() {
        let state: String = sqlx::query("SELECT state FROM units WHERE campaign_id = ? AND unit = ?")
            .bind(job.cid)
            .bind(job.unit as i64)
            .fetch_one(&mut *tx)
            .await?
            .get(0);
        if state == "done" {
            let _ = std::fs::remove_file(&job.file);
            results.push(Completion::Duplicate);
            continue;
        }
        let dir = data.join(h2r_storage::index::SHARD_DIR).join(&job.campaign);
        std::fs::create_dir_all(&dir).map_err(|source| BookError::Io { path: dir.clone(), source })?;
        let target = dir.join(format!("unit-{:08}.mcap", job.unit));
        // A file here that the index does not know is an orphan of a crash between move and
        // commit: it was never acknowledged, and this shard replaces it.
        std::fs::rename(&job.file, &target)
            .map_err(|source| BookError::Io { path: target.clone(), source })?;
        moved.push((target.clone(), job.file.clone()));
        dirs.insert(dir);
        job.info.path = target.clone();
        let shard_id = add_shard_tx(&mut tx, data, job.cid, &job.info, &job.rows).await?;
        sqlx::query(
            "UPDATE units SET state = 'done', shard_id = ?, done_ms = ?, lease_id = NULL, deadline_ms = NULL \
             WHERE campaign_id = ? AND unit = ?",
        )
        .bind(shard_id)
        .bind(now_ms())
        .bind(job.cid)
        .bind(job.unit as i64)
        .execute(&mut *tx)
        .await?;
        results.push(Completion::Accepted { shard: relative_path(data, &target) });
    }
    // The renames must be on disk before the index says the shards exist.
    for d in dirs {
        if let Ok(f) = std::fs::File::open(&d) {
            let _ = f.sync_all();
        }
    }
    tx.commit().await?;
    Ok(results)
}

type Checked = (
    Vec<h2r_storage::index::EpisodeRow>,
    Vec<h2r_storage::shard::EpisodeEntry>,
    h2r_storage::shard::ShardMeta,
    u64,
);

/// The shard holds exactly the unit's seeds, made with the campaign's preset and planner.
fn check_shard(file: &Path, spec: &CampaignSpec, unit: u64, lease_id: &str) -> Result<Checked> {
    let seeds = spec.unit_seeds(unit);
    let reader = ShardReader::open(file)
        .map_err(|e| BookError::Invalid(format!("shard for lease {lease_id}: {e}")))?;
    let got: Vec<u64> = reader.episodes().iter().map(|e| e.seed).collect();
    let mut sorted = got.clone();
    sorted.sort_unstable();
    if sorted != seeds.clone().collect::<Vec<_>>() {
        return Err(BookError::Invalid(format!(
            "shard for unit {unit} of '{}' must hold seeds {}..{} exactly once, holds {:?}",
            spec.name, seeds.start, seeds.end, got
        )));
    }
    let summaries = reader.summaries().map_err(|e| BookError::Invalid(e.to_string()))?;
    if let Some((i, _)) = summaries.iter().find(|(i, _)| i.preset != spec.preset || i.planner != spec.planner)
    {
        return Err(BookError::Invalid(format!(
            "shard for unit {unit} was made with {} / {}, the campaign is {} / {}",
            i.preset, i.planner, spec.preset, spec.planner
        )));
    }
    Ok((rows_of(&summaries, reader.episodes()), reader.episodes().to_vec(), reader.meta(), reader.bytes()))
}
