//! `verify` (the index and the shards agree) and `rebuild` (the index from shards alone).

use std::collections::{BTreeSet, HashSet};
use std::io::Read;
use std::path::{Path, PathBuf};

use serde::Serialize;
use sha2::{Digest, Sha256};
use sqlx::Row;

use super::{
    INDEX_FILE, Index, IndexError, Result, SHARD_DIR, add_shard_tx, ensure_campaign_tx, relative_path,
    rows_of,
};
use crate::campaign::CampaignSpec;
use crate::shard::{ShardInfo, ShardReader};

#[derive(Clone, Debug, Serialize)]
pub struct Problem {
    pub shard: String,
    pub what: String,
}

#[derive(Clone, Debug, Default, Serialize)]
pub struct VerifyReport {
    pub shards: u64,
    pub episodes: u64,
    pub bytes: u64,
    pub problems: Vec<Problem>,
    /// Shards that `index rebuild` set aside in `DIR/damaged/` (not problems of the index:
    /// listed so that they are not forgotten).
    pub damaged: Vec<String>,
}

#[derive(Clone, Debug, Default, Serialize)]
pub struct RebuildReport {
    pub campaigns: u64,
    pub shards: u64,
    pub episodes: u64,
    /// Shards left out: refused campaign names, or seeds another shard already gave.
    pub skipped: Vec<Problem>,
    /// Shards whose bytes are damaged (a chunk CRC fails, or they do not parse): moved to
    /// `DIR/damaged/`, not indexed.
    pub damaged: Vec<Problem>,
}

/// Hex SHA-256 of a file, streamed. (A read loop: sha2 0.11's hasher is no `io::Write` to
/// `io::copy` into.)
pub fn file_sha256(path: &Path) -> std::io::Result<String> {
    let mut f = std::fs::File::open(path)?;
    let mut h = Sha256::new();
    let mut buf = vec![0u8; 1 << 20];
    loop {
        let n = f.read(&mut buf)?;
        if n == 0 {
            break;
        }
        h.update(&buf[..n]);
    }
    Ok(hex::encode(h.finalize()))
}

/// Every `.mcap` file under `root`, sorted, not following symlinks; hidden files and
/// directories (`.NAME.partial` while written, a worker's scratch) excluded. A missing `root`
/// holds none.
fn mcap_files(root: &Path) -> Result<Vec<PathBuf>> {
    if !root.exists() {
        return Ok(Vec::new());
    }
    let hidden = |e: &walkdir::DirEntry| e.depth() > 0 && e.file_name().to_string_lossy().starts_with('.');
    let mut files = Vec::new();
    for e in walkdir::WalkDir::new(root).sort_by_file_name().into_iter().filter_entry(|e| !hidden(e)) {
        let e = e.map_err(|e| {
            let path = e.path().unwrap_or(root).to_path_buf();
            IndexError::Io { path, source: e.into() }
        })?;
        if e.file_type().is_file() && e.path().extension().is_some_and(|x| x == "mcap") {
            files.push(e.into_path());
        }
    }
    // (Depth first with each directory sorted by name: the paths come sorted.)
    Ok(files)
}

/// Every complete shard file under `DIR/shards` and its subdirectories (the coordinator files
/// shards by campaign), sorted.
pub fn shard_files(data: &Path) -> Result<Vec<PathBuf>> {
    mcap_files(&data.join(SHARD_DIR))
}

/// Every shard file anywhere under the data directory but the cache of a store's shards, and
/// apart those under `DIR/damaged/`.
fn mcap_files_under(data: &Path) -> Result<(Vec<PathBuf>, Vec<PathBuf>)> {
    let (damaged, cache) = (data.join(DAMAGED_DIR), data.join(CACHE_DIR));
    Ok(mcap_files(data)?
        .into_iter()
        .filter(|p| !p.starts_with(&cache))
        .partition(|p| !p.starts_with(&damaged)))
}

/// Where readers keep local copies of shards in an object store, under the data directory.
pub const CACHE_DIR: &str = "cache";

impl Index {
    /// Checks that every indexed shard exists with its size and checksum, holds exactly its
    /// indexed episodes, and that every shard anywhere under the data directory is indexed.
    pub async fn verify(&self) -> Result<VerifyReport> {
        let mut rep = VerifyReport::default();
        let shards = sqlx::query("SELECT id, path, bytes, sha256 FROM shards ORDER BY id")
            .fetch_all(self.pool())
            .await
            .map_err(self.db())?;
        let mut indexed = HashSet::new();
        let (mut objects, mut stores) = (HashSet::new(), BTreeSet::new());
        for r in shards {
            let (id, rel, bytes, sha): (i64, String, i64, String) = (r.get(0), r.get(1), r.get(2), r.get(3));
            if crate::store::is_url(&rel) {
                rep.shards += 1;
                let seeds = self.indexed_seeds(id).await?;
                match verify_object(&rel, bytes as u64, &sha, &seeds).await {
                    Ok(()) => {
                        rep.episodes += seeds.len() as u64;
                        rep.bytes += bytes as u64;
                    }
                    Err(what) => rep.problems.push(Problem { shard: rel.clone(), what }),
                }
                if let Some((root, _)) = rel.rsplit_once(&format!("/{SHARD_DIR}/")) {
                    stores.insert(root.to_string());
                }
                objects.insert(rel);
                continue;
            }
            let path = self.data_dir().join(&rel);
            indexed.insert(path.clone());
            rep.shards += 1;
            let mut problem = |what: String| rep.problems.push(Problem { shard: rel.clone(), what });
            let Ok(m) = std::fs::metadata(&path) else {
                problem("indexed but missing on disk".into());
                continue;
            };
            if m.len() != bytes as u64 {
                problem(format!("size {} bytes, the index says {bytes}", m.len()));
                continue;
            }
            let p = path.clone();
            let got =
                tokio::task::spawn_blocking(move || file_sha256(&p)).await.expect("hashing does not panic");
            match got {
                Err(e) => {
                    problem(format!("unreadable: {e}"));
                    continue;
                }
                Ok(h) if h != sha => {
                    problem(format!("checksum mismatch: the index says {sha}, the file hashes to {h}"));
                    continue;
                }
                Ok(_) => {}
            }
            let seeds = self.indexed_seeds(id).await?;
            rep.episodes += seeds.len() as u64;
            rep.bytes += bytes as u64;
            match ShardReader::open(&path) {
                Err(e) => problem(format!("unreadable shard: {e}")),
                Ok(reader) => {
                    let in_file: BTreeSet<u64> = reader.episodes().iter().map(|e| e.seed).collect();
                    if in_file != seeds {
                        problem(format!(
                            "holds {} episodes, {} indexed; seeds differ",
                            in_file.len(),
                            seeds.len()
                        ));
                    }
                }
            }
        }
        // Every shard under the stores' `shards/` is indexed (an upload's leftovers in
        // `incoming/` are the coordinator's to sweep).
        for root in stores {
            let listed = match crate::store::Store::open(&root) {
                Ok(s) => s.list(SHARD_DIR).await.map_err(|e| e.to_string()),
                Err(e) => Err(e.to_string()),
            };
            match listed {
                Ok(keys) => {
                    for (key, _) in keys {
                        let url = format!("{root}/{key}");
                        if key.ends_with(".mcap") && !objects.contains(&url) {
                            rep.problems
                                .push(Problem { shard: url, what: "in the store but not indexed".into() });
                        }
                    }
                }
                Err(what) => {
                    rep.problems.push(Problem { shard: root.clone(), what: format!("cannot list: {what}") })
                }
            }
        }
        let (on_disk, damaged) = mcap_files_under(self.data_dir())?;
        rep.damaged = damaged.iter().map(|f| relative_path(self.data_dir(), f)).collect();
        for f in on_disk {
            if !indexed.contains(&f) {
                rep.problems.push(Problem {
                    shard: relative_path(self.data_dir(), &f),
                    what: "on disk but not indexed".into(),
                });
            }
        }
        Ok(rep)
    }
}

impl Index {
    async fn indexed_seeds(&self, shard_id: i64) -> Result<BTreeSet<u64>> {
        Ok(sqlx::query("SELECT seed FROM episodes WHERE shard_id = ?")
            .bind(shard_id)
            .fetch_all(self.pool())
            .await
            .map_err(self.db())?
            .iter()
            .map(|r| r.get::<i64, _>(0) as u64)
            .collect())
    }
}

/// An indexed object: there, of its size, hashing (streamed) to its checksum, holding its
/// indexed seeds; or what is wrong.
async fn verify_object(
    url: &str,
    bytes: u64,
    sha: &str,
    seeds: &BTreeSet<u64>,
) -> std::result::Result<(), String> {
    use crate::store::{Store, StoreError};
    let (store, key) = Store::open_object(url).map_err(|e| e.to_string())?;
    let (n, got) = match store.sha256(&key).await {
        Ok(h) => h,
        Err(StoreError::NotFound { .. }) => return Err("indexed but missing from the store".into()),
        Err(e) => return Err(format!("unreadable: {e}")),
    };
    if n != bytes {
        return Err(format!("size {n} bytes, the index says {bytes}"));
    }
    if got != sha {
        return Err(format!("checksum mismatch: the index says {sha}, the object hashes to {got}"));
    }
    let (_, head) = store.shard_head(&key).await.map_err(|e| format!("unreadable shard: {e}"))?;
    let in_object: BTreeSet<u64> = head.episodes().iter().map(|e| e.seed).collect();
    if &in_object != seeds {
        return Err(format!("holds {} episodes, {} indexed; seeds differ", in_object.len(), seeds.len()));
    }
    Ok(())
}

/// Where `index rebuild` sets aside shards it finds damaged, under the data directory (their
/// paths under `shards/` kept).
pub const DAMAGED_DIR: &str = "damaged";

/// A shard read for rebuild, before it is indexed.
struct Found {
    rel: String,
    info: ShardInfo,
    rows: Vec<super::EpisodeRow>,
    spec: CampaignSpec,
    /// Whether the spec is the campaign's own (recorded with the unit's range), rather than
    /// guessed from a shard of an older version that recorded its unit's range as the spec.
    whole: bool,
}

/// Rebuilds `DIR/index.sqlite` from the shards in `DIR/shards` alone, replacing the old index
/// only once the new one is complete. Holds the data directory's lock throughout. Every shard's
/// chunk CRCs are checked: a damaged shard is moved to `DIR/damaged/` and reported, never
/// indexed.
pub async fn rebuild(data: &Path) -> Result<RebuildReport> {
    let _owner = super::DataLock::acquire(data, "index rebuild")?;
    let tmp = data.join(format!(".{INDEX_FILE}.rebuild"));
    remove_db(&tmp);
    let mut rep = RebuildReport::default();
    let mut found = Vec::new();
    for f in shard_files(data)? {
        let rel = relative_path(data, &f);
        let (path, r) = (f.clone(), rel.clone());
        let read = tokio::task::spawn_blocking(move || read_for_rebuild(&path, r)).await;
        match read.unwrap_or_else(|e| Err(Unusable::Damaged(format!("reading panicked: {e}")))) {
            Ok(x) => found.push(x),
            Err(Unusable::Skip(what)) => rep.skipped.push(Problem { shard: rel, what }),
            Err(Unusable::Damaged(what)) => {
                let to = data.join(DAMAGED_DIR).join(f.strip_prefix(data.join(SHARD_DIR)).unwrap_or(&f));
                let moved = to
                    .parent()
                    .map_or(Ok(()), std::fs::create_dir_all)
                    .and_then(|()| std::fs::rename(&f, &to));
                let what = match moved {
                    Ok(()) => format!("damaged ({what}); moved to {}", relative_path(data, &to)),
                    Err(e) => format!("damaged ({what}); could not be moved aside: {e}"),
                };
                rep.damaged.push(Problem { shard: rel, what });
            }
        }
    }
    // The campaigns' specs: a recorded whole spec wins; older shards' unit specs are joined.
    let mut specs: std::collections::BTreeMap<String, (CampaignSpec, bool)> = Default::default();
    let mut kept = Vec::new();
    for x in found {
        match specs.get_mut(&x.spec.name) {
            None => {
                specs.insert(x.spec.name.clone(), (x.spec.clone(), x.whole));
            }
            Some((s, true)) if x.whole && *s != x.spec => {
                rep.skipped.push(Problem {
                    shard: x.rel.clone(),
                    what: format!(
                        "its campaign spec for '{}' differs from the one in the shards before it",
                        s.name
                    ),
                });
                continue;
            }
            Some((_, true)) => {}
            Some(entry) if x.whole => *entry = (x.spec.clone(), true),
            Some((s, false)) => {
                s.seed_start = s.seed_start.min(x.spec.seed_start);
                s.seed_end = s.seed_end.max(x.spec.seed_end);
                s.unit_size = s.unit_size.max(x.spec.unit_size);
            }
        }
        kept.push(x);
    }
    let index = Index::open_file(data, &tmp, true, sqlx::sqlite::SqliteSynchronous::Full).await?;
    let mut seen: HashSet<(i64, u64)> = HashSet::new();
    let mut campaigns = HashSet::new();
    for x in kept {
        let spec = &specs[&x.spec.name].0;
        let mut tx = index.pool().begin().await.map_err(index.db())?;
        let cid = ensure_campaign_tx(&mut tx, spec).await.map_err(index.db())?;
        if let Some(r) = x.rows.iter().find(|r| seen.contains(&(cid, r.seed))) {
            rep.skipped.push(Problem {
                shard: x.rel,
                what: format!("seed {} of campaign {} is already in an earlier shard", r.seed, spec.name),
            });
            continue;
        }
        add_shard_tx(&mut tx, data, cid, &x.info, &x.rows).await.map_err(index.db())?;
        tx.commit().await.map_err(index.db())?;
        seen.extend(x.rows.iter().map(|r| (cid, r.seed)));
        campaigns.insert(cid);
        rep.shards += 1;
        rep.episodes += x.rows.len() as u64;
    }
    rep.campaigns = campaigns.len() as u64;
    restore_units(&index).await.map_err(index.db())?;
    index.close().await;
    let target = data.join(INDEX_FILE);
    remove_db(&target);
    std::fs::rename(&tmp, &target).map_err(|source| IndexError::Io { path: target.clone(), source })?;
    Ok(rep)
}

/// Why a shard is not indexed.
enum Unusable {
    /// Readable, but not to be indexed (a bad campaign name).
    Skip(String),
    /// Its bytes are damaged.
    Damaged(String),
}

fn read_for_rebuild(f: &Path, rel: String) -> std::result::Result<Found, Unusable> {
    let damaged = |e: crate::shard::ShardError| Unusable::Damaged(e.to_string());
    let reader = ShardReader::open(f).map_err(damaged)?;
    reader.check_crcs().map_err(damaged)?;
    let summaries = reader.summaries().map_err(damaged)?;
    let meta = reader.meta();
    let rows = rows_of(&summaries, reader.episodes());
    let whole = meta.spec.is_some() && meta.unit.is_some();
    let spec = meta.spec.clone().unwrap_or_else(|| {
        let first = summaries.first().map(|(i, _)| i.clone()).unwrap_or_default();
        let lo = rows.iter().map(|r| r.seed).min().unwrap_or(0);
        let hi = rows.iter().map(|r| r.seed).max().unwrap_or(0);
        CampaignSpec {
            name: if meta.campaign.is_empty() { "unnamed".into() } else { meta.campaign.clone() },
            preset: first.preset,
            planner: first.planner,
            planner_params: first.planner_params_json,
            seed_start: lo,
            seed_end: hi + 1,
            unit_size: rows.len().max(1) as u64,
            observations: meta.observations,
        }
    });
    spec.validate_shape().map_err(|e| Unusable::Skip(format!("its campaign spec is refused: {e}")))?;
    let sha256 = hex::encode(Sha256::digest(reader.data()));
    let info = ShardInfo {
        path: f.to_path_buf(),
        bytes: reader.bytes(),
        sha256,
        episodes: reader.episodes().to_vec(),
        meta,
        payload_bytes: 0,
    };
    Ok(Found { rel, info, rows, spec, whole })
}

/// Removes an SQLite file and its WAL companions.
fn remove_db(file: &Path) {
    for suffix in ["", "-wal", "-shm"] {
        let mut p = file.as_os_str().to_owned();
        p.push(suffix);
        let _ = std::fs::remove_file(PathBuf::from(p));
    }
}

/// The coordinator's unit table from the shards: a shard holding exactly one unit of its
/// campaign marks that unit done; units below the last done one without a shard are pending.
async fn restore_units(index: &Index) -> sqlx::Result<()> {
    let rows = sqlx::query(
        "SELECT c.id, c.seed_start, c.seed_end, c.unit_size, s.id, MIN(e.seed), MAX(e.seed), COUNT(*) \
         FROM shards s JOIN campaigns c ON c.id = s.campaign_id JOIN episodes e ON e.shard_id = s.id GROUP BY s.id",
    )
    .fetch_all(index.pool())
    .await?;
    let mut done: std::collections::BTreeMap<i64, BTreeSet<i64>> = Default::default();
    let mut tx = index.pool().begin().await?;
    for r in rows {
        let (cid, start, end, size, shard): (i64, i64, i64, i64, i64) =
            (r.get(0), r.get(1), r.get(2), r.get(3), r.get(4));
        let (lo, hi, n): (i64, i64, i64) = (r.get(5), r.get(6), r.get(7));
        if size <= 0 || lo < start || (lo - start) % size != 0 {
            continue;
        }
        let unit = (lo - start) / size;
        let unit_end = (lo + size).min(end);
        if hi != unit_end - 1 || n != unit_end - lo || !done.entry(cid).or_default().insert(unit) {
            continue;
        }
        sqlx::query("INSERT INTO units (campaign_id, unit, state, attempts, shard_id, done_ms) VALUES (?, ?, 'done', 1, ?, 0)")
            .bind(cid)
            .bind(unit)
            .bind(shard)
            .execute(&mut *tx)
            .await?;
    }
    for (cid, units) in done {
        let next = units.last().map(|u| u + 1).unwrap_or(0);
        for u in (0..next).filter(|u| !units.contains(u)) {
            sqlx::query("INSERT INTO units (campaign_id, unit, state) VALUES (?, ?, 'pending')")
                .bind(cid)
                .bind(u)
                .execute(&mut *tx)
                .await?;
        }
        sqlx::query("UPDATE campaigns SET next_unit = ? WHERE id = ?")
            .bind(next)
            .bind(cid)
            .execute(&mut *tx)
            .await?;
    }
    tx.commit().await
}
