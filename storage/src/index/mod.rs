//! The dataset index in SQLite (sqlx): campaigns, shards, episodes.
//!
//! `DIR/index.sqlite` beside `DIR/shards/`. WAL mode, foreign keys on, `synchronous = FULL` so a
//! committed shard survives a crash. Queries are checked at run time (`sqlx::query`), so the
//! build needs no database.

mod audit;
mod owner;
mod query;
mod rows;

use std::path::{Path, PathBuf};
use std::str::FromStr;
use std::time::Duration;

use sqlx::sqlite::{
    SqliteConnectOptions, SqliteJournalMode, SqlitePool, SqlitePoolOptions, SqliteSynchronous,
};
use sqlx::{QueryBuilder, Row, Sqlite, Transaction};

pub use audit::{
    CACHE_DIR, DAMAGED_DIR, Problem, RebuildReport, VerifyReport, file_sha256, rebuild, shard_files,
};
pub use owner::{DataLock, OWNER_FILE};
pub use query::{Filter, Stats, StatsGroup};
pub use rows::{EpisodeRow, IndexedEpisode, rows_of};

use crate::campaign::CampaignSpec;
use crate::shard::ShardInfo;

pub const INDEX_FILE: &str = "index.sqlite";
pub const SHARD_DIR: &str = "shards";

static MIGRATOR: sqlx::migrate::Migrator = sqlx::migrate!("./migrations");

#[derive(Debug, thiserror::Error)]
pub enum IndexError {
    #[error("{}: {source}", path.display())]
    Db { path: PathBuf, source: sqlx::Error },
    #[error("{}: migrating the index: {source}", path.display())]
    Migrate { path: PathBuf, source: sqlx::migrate::MigrateError },
    #[error("{}: {what}", path.display())]
    Invalid { path: PathBuf, what: String },
    #[error(transparent)]
    Shard(#[from] crate::shard::ShardError),
    #[error("{}: {source}", path.display())]
    Io { path: PathBuf, source: std::io::Error },
}

pub type Result<T> = std::result::Result<T, IndexError>;

/// An open index of one data directory.
#[derive(Clone)]
pub struct Index {
    pool: SqlitePool,
    options: SqliteConnectOptions,
    data: PathBuf,
    file: PathBuf,
}

fn unix_now() -> i64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_secs() as i64)
        .unwrap_or(0)
}

impl Index {
    /// Opens (creating if needed) the index of `data`, applying migrations.
    pub async fn open(data: &Path) -> Result<Index> {
        std::fs::create_dir_all(data.join(SHARD_DIR))
            .map_err(|source| IndexError::Io { path: data.to_path_buf(), source })?;
        Self::open_file(data, &data.join(INDEX_FILE), true, SqliteSynchronous::Full).await
    }

    /// Like [`Index::open`], for a service: pooled connections commit with `synchronous =
    /// NORMAL` (a commit survives the process being killed, not a power cut), and
    /// [`Index::durable_connection`] gives `FULL` commits for what must survive anything.
    pub async fn open_for_service(data: &Path) -> Result<Index> {
        std::fs::create_dir_all(data.join(SHARD_DIR))
            .map_err(|source| IndexError::Io { path: data.to_path_buf(), source })?;
        Self::open_file(data, &data.join(INDEX_FILE), true, SqliteSynchronous::Normal).await
    }

    /// A connection of its own whose commits are synced to disk before they return.
    pub async fn durable_connection(&self) -> Result<sqlx::SqliteConnection> {
        use sqlx::ConnectOptions;
        self.options.clone().synchronous(SqliteSynchronous::Full).connect().await.map_err(self.db())
    }

    /// Opens the index of `data`, which must exist.
    pub async fn open_existing(data: &Path) -> Result<Index> {
        let file = data.join(INDEX_FILE);
        if !file.exists() {
            return Err(IndexError::Invalid {
                path: data.to_path_buf(),
                what: format!(
                    "no {INDEX_FILE} here (not an h2r data directory? `h2r index rebuild` makes one from shards)"
                ),
            });
        }
        Self::open_file(data, &file, false, SqliteSynchronous::Full).await
    }

    async fn open_file(data: &Path, file: &Path, create: bool, sync: SqliteSynchronous) -> Result<Index> {
        let db = |source| IndexError::Db { path: file.to_path_buf(), source };
        let opts = SqliteConnectOptions::from_str(&format!("sqlite://{}", file.display()))
            .map_err(db)?
            .create_if_missing(create)
            .journal_mode(SqliteJournalMode::Wal)
            .synchronous(sync)
            .foreign_keys(true)
            .busy_timeout(Duration::from_secs(30))
            // 64 MiB of page cache: index updates of large batches stay in memory.
            .pragma("cache_size", "-65536")
            .pragma("temp_store", "memory");
        let pool =
            SqlitePoolOptions::new().max_connections(4).connect_with(opts.clone()).await.map_err(db)?;
        MIGRATOR
            .run(&pool)
            .await
            .map_err(|source| IndexError::Migrate { path: file.to_path_buf(), source })?;
        Ok(Index { pool, options: opts, data: data.to_path_buf(), file: file.to_path_buf() })
    }

    pub fn pool(&self) -> &SqlitePool {
        &self.pool
    }

    pub fn data_dir(&self) -> &Path {
        &self.data
    }

    pub fn file(&self) -> &Path {
        &self.file
    }

    pub(crate) fn db(&self) -> impl FnOnce(sqlx::Error) -> IndexError + '_ {
        move |source| IndexError::Db { path: self.file.clone(), source }
    }

    pub async fn close(self) {
        self.pool.close().await;
    }

    /// The id of the campaign named `spec.name`, inserting it if new.
    pub async fn ensure_campaign(&self, spec: &CampaignSpec) -> Result<i64> {
        let mut tx = self.pool.begin().await.map_err(self.db())?;
        let id = ensure_campaign_tx(&mut tx, spec).await.map_err(self.db())?;
        tx.commit().await.map_err(self.db())?;
        Ok(id)
    }

    pub async fn campaign_id(&self, name: &str) -> Result<Option<i64>> {
        let row = sqlx::query("SELECT id FROM campaigns WHERE name = ?")
            .bind(name)
            .fetch_optional(&self.pool)
            .await
            .map_err(self.db())?;
        Ok(row.map(|r| r.get(0)))
    }

    /// Indexes a finished shard and its episodes in one transaction.
    pub async fn add_shard(&self, campaign_id: i64, shard: &ShardInfo, rows: &[EpisodeRow]) -> Result<i64> {
        let mut tx = self.pool.begin().await.map_err(self.db())?;
        let id = add_shard_tx(&mut tx, &self.data, campaign_id, shard, rows).await.map_err(self.db())?;
        tx.commit().await.map_err(self.db())?;
        Ok(id)
    }
}

/// Inserts the campaign if its name is new; returns its id.
pub async fn ensure_campaign_tx(tx: &mut Transaction<'_, Sqlite>, spec: &CampaignSpec) -> sqlx::Result<i64> {
    if let Some(r) = sqlx::query("SELECT id FROM campaigns WHERE name = ?")
        .bind(&spec.name)
        .fetch_optional(&mut **tx)
        .await?
    {
        return Ok(r.get(0));
    }
    let r = sqlx::query(
        "INSERT INTO campaigns (name, preset, planner, planner_params, seed_start, seed_end, unit_size, observations, created_at)
         VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?) RETURNING id",
    )
    .bind(&spec.name)
    .bind(&spec.preset)
    .bind(&spec.planner)
    .bind(&spec.planner_params)
    .bind(spec.seed_start as i64)
    .bind(spec.seed_end as i64)
    .bind(spec.unit_size as i64)
    .bind(spec.observations.name())
    .bind(unix_now())
    .fetch_one(&mut **tx)
    .await?;
    Ok(r.get(0))
}

/// The path a shard is indexed under: relative to the data directory when inside it.
pub fn relative_path(data: &Path, path: &Path) -> String {
    path.strip_prefix(data).unwrap_or(path).to_string_lossy().into_owned()
}

/// SQLite's default limit on the parameters one statement binds: multi-row statements are cut
/// to fit.
pub const MAX_PARAMS: usize = 32766;

/// Inserts a shard row and its episode rows inside `tx`; returns the shard id.
pub async fn add_shard_tx(
    tx: &mut Transaction<'_, Sqlite>,
    data: &Path,
    campaign_id: i64,
    shard: &ShardInfo,
    rows: &[EpisodeRow],
) -> sqlx::Result<i64> {
    Ok(add_shards_tx(tx, data, &[(campaign_id, shard, rows)]).await?[0])
}

/// Inserts shard rows, each with its campaign and episode rows, inside `tx`, in a few
/// multi-row statements (what a batch of completions costs the coordinator's writer);
/// returns the shard ids in order.
pub async fn add_shards_tx(
    tx: &mut Transaction<'_, Sqlite>,
    data: &Path,
    shards: &[(i64, &ShardInfo, &[EpisodeRow])],
) -> sqlx::Result<Vec<i64>> {
    let mut ids = Vec::with_capacity(shards.len());
    let now = unix_now();
    for batch in shards.chunks(MAX_PARAMS / 9) {
        let mut q = QueryBuilder::<Sqlite>::new(
            "INSERT INTO shards (campaign_id, path, bytes, sha256, episodes, log_start, log_end, observations, \
             created_at) ",
        );
        q.push_values(batch, |mut b, &(campaign_id, shard, _)| {
            let (log_start, log_end) = shard.log_range();
            b.push_bind(campaign_id)
                .push_bind(relative_path(data, &shard.path))
                .push_bind(shard.bytes as i64)
                .push_bind(&shard.sha256)
                .push_bind(shard.episodes.len() as i64)
                .push_bind(log_start as i64)
                .push_bind(log_end as i64)
                .push_bind(shard.meta.observations.name())
                .push_bind(now);
        });
        // RETURNING gives no order: the paths (unique) say which id is whose.
        q.push(" RETURNING id, path");
        let by_path: std::collections::HashMap<String, i64> = q
            .build()
            .fetch_all(&mut **tx)
            .await?
            .iter()
            .map(|r| (r.get::<String, _>(1), r.get::<i64, _>(0)))
            .collect();
        for &(_, shard, _) in batch {
            ids.push(*by_path.get(&relative_path(data, &shard.path)).ok_or(sqlx::Error::RowNotFound)?);
        }
    }
    let episodes: Vec<(i64, i64, &EpisodeRow)> = shards
        .iter()
        .zip(&ids)
        .flat_map(|(&(cid, _, rows), &sid)| rows.iter().map(move |r| (cid, sid, r)))
        .collect();
    rows::insert_episodes(tx, &episodes).await?;
    let counted: Vec<(i64, &EpisodeRow)> = episodes.iter().map(|&(cid, _, r)| (cid, r)).collect();
    rows::count_episodes(tx, &counted).await?;
    Ok(ids)
}
