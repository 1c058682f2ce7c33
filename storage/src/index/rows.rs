//! Episode rows: what the index keeps of each episode.

use serde::{Deserialize, Serialize};
use sqlx::{QueryBuilder, Sqlite, Transaction};

use crate::record::{EpisodeInfo, EpisodeOutcome};
use crate::shard::EpisodeEntry;

/// The index's columns for one episode (ids aside).
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct EpisodeRow {
    pub seed: u64,
    pub scene_id: u64,
    pub split: String,
    pub preset: String,
    pub object_family: String,
    pub object_index: u64,
    pub hand_side: String,
    pub planner: String,
    pub status: String,
    pub status_code: u32,
    pub time_s: f64,
    pub steps: u32,
    pub log_start: u64,
    pub log_end: u64,
    pub wall_s: f64,
}

impl EpisodeRow {
    pub fn new(info: &EpisodeInfo, outcome: &EpisodeOutcome, entry: &EpisodeEntry) -> EpisodeRow {
        let object = info.object.clone().unwrap_or_default();
        EpisodeRow {
            seed: info.seed,
            scene_id: info.scene_id,
            split: info.split.clone(),
            preset: info.preset.clone(),
            object_family: object.family,
            object_index: object.index,
            hand_side: info.hand.as_ref().map(|h| h.side.clone()).unwrap_or_default(),
            planner: info.planner.clone(),
            status: outcome.status.clone(),
            status_code: outcome.status_code,
            time_s: outcome.time_s,
            steps: entry.steps,
            log_start: entry.log_start,
            log_end: entry.log_end,
            wall_s: outcome.wall_time_s,
        }
    }
}

/// The rows of a shard's episodes, in its table order.
pub fn rows_of(summaries: &[(EpisodeInfo, EpisodeOutcome)], entries: &[EpisodeEntry]) -> Vec<EpisodeRow> {
    summaries.iter().zip(entries).map(|((i, o), e)| EpisodeRow::new(i, o, e)).collect()
}

/// A row as a query returns it: with its campaign and shard.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct IndexedEpisode {
    pub seed: i64,
    pub campaign: String,
    pub split: String,
    pub planner: String,
    pub status: String,
    pub time_s: f64,
    pub shard: String,
    pub preset: String,
    pub scene_id: i64,
    pub object_family: String,
    pub object_index: i64,
    pub hand_side: String,
    pub status_code: i64,
    pub steps: i64,
    pub log_start: i64,
    pub log_end: i64,
    pub wall_s: f64,
}

const COLUMNS: usize = 17;
const ROWS_PER_STATEMENT: usize = super::MAX_PARAMS / COLUMNS;

/// Inserts episode rows, each with its (campaign, shard), in as few statements as the
/// parameter limit allows.
pub(crate) async fn insert_episodes(
    tx: &mut Transaction<'_, Sqlite>,
    rows: &[(i64, i64, &EpisodeRow)],
) -> sqlx::Result<()> {
    for batch in rows.chunks(ROWS_PER_STATEMENT) {
        let mut q = QueryBuilder::<Sqlite>::new(
            "INSERT INTO episodes (campaign_id, shard_id, seed, scene_id, split, preset, object_family, object_index, \
             hand_side, planner, status, status_code, time_s, steps, log_start, log_end, wall_s) ",
        );
        q.push_values(batch, |mut b, &(campaign_id, shard_id, r)| {
            b.push_bind(campaign_id)
                .push_bind(shard_id)
                .push_bind(r.seed as i64)
                .push_bind(r.scene_id as i64)
                .push_bind(&r.split)
                .push_bind(&r.preset)
                .push_bind(&r.object_family)
                .push_bind(r.object_index as i64)
                .push_bind(&r.hand_side)
                .push_bind(&r.planner)
                .push_bind(&r.status)
                .push_bind(i64::from(r.status_code))
                .push_bind(r.time_s)
                .push_bind(i64::from(r.steps))
                .push_bind(r.log_start as i64)
                .push_bind(r.log_end as i64)
                .push_bind(r.wall_s);
        });
        q.build().execute(&mut **tx).await?;
    }
    Ok(())
}

/// Adds the rows, each with its campaign, to the per-group counts that `stats` reads.
pub(crate) async fn count_episodes(
    tx: &mut Transaction<'_, Sqlite>,
    rows: &[(i64, &EpisodeRow)],
) -> sqlx::Result<()> {
    // (campaign, preset, planner, split, status, second) -> (episodes, summed time)
    type Key<'a> = (i64, &'a str, &'a str, &'a str, &'a str, i64);
    let mut groups: std::collections::BTreeMap<Key, (i64, f64)> = Default::default();
    for &(campaign_id, r) in rows {
        let second = (r.time_s.max(0.0) as i64).min(super::query::BINS as i64 - 1);
        let g = groups.entry((campaign_id, &r.preset, &r.planner, &r.split, &r.status, second)).or_default();
        g.0 += 1;
        g.1 += r.time_s;
    }
    let groups: Vec<_> = groups.into_iter().collect();
    for batch in groups.chunks(super::MAX_PARAMS / 8) {
        let mut q = QueryBuilder::<Sqlite>::new(
            "INSERT INTO episode_counts (campaign_id, preset, planner, split, status, second, n, time_sum) ",
        );
        q.push_values(batch, |mut b, ((campaign_id, preset, planner, split, status, second), (n, sum))| {
            b.push_bind(*campaign_id)
                .push_bind(*preset)
                .push_bind(*planner)
                .push_bind(*split)
                .push_bind(*status)
                .push_bind(*second)
                .push_bind(*n)
                .push_bind(*sum);
        });
        q.push(
            " ON CONFLICT (campaign_id, preset, planner, split, status, second) \
             DO UPDATE SET n = n + excluded.n, time_sum = time_sum + excluded.time_sum",
        );
        q.build().execute(&mut **tx).await?;
    }
    Ok(())
}
