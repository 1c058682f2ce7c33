//! Filtered episode queries and summary statistics.

use std::collections::BTreeMap;

use serde::Serialize;
use sqlx::{QueryBuilder, Row, Sqlite};

use super::{Index, IndexedEpisode, Result};

/// Which episodes: every set field must match.
#[derive(Clone, Debug, Default)]
pub struct Filter {
    pub campaign: Option<String>,
    pub split: Option<String>,
    pub status: Option<String>,
    pub planner: Option<String>,
    pub preset: Option<String>,
    pub family: Option<String>,
    pub min_time: Option<f64>,
    pub max_time: Option<f64>,
    pub limit: Option<u64>,
}

impl Filter {
    /// Appends the WHERE clause; returns whether there was one.
    fn push_where(&self, q: &mut QueryBuilder<Sqlite>) -> bool {
        let mut first = true;
        let mut and = |q: &mut QueryBuilder<Sqlite>| {
            q.push(if first { " WHERE " } else { " AND " });
            first = false;
        };
        if let Some(c) = &self.campaign {
            and(q);
            q.push("e.campaign_id = (SELECT id FROM campaigns WHERE name = ").push_bind(c.clone()).push(")");
        }
        for (col, v) in [
            ("e.split", &self.split),
            ("e.status", &self.status),
            ("e.planner", &self.planner),
            ("e.preset", &self.preset),
            ("e.object_family", &self.family),
        ] {
            if let Some(v) = v {
                and(q);
                q.push(col).push(" = ").push_bind(v.clone());
            }
        }
        if let Some(t) = self.min_time {
            and(q);
            q.push("e.time_s >= ").push_bind(t);
        }
        if let Some(t) = self.max_time {
            and(q);
            q.push("e.time_s <= ").push_bind(t);
        }
        !first
    }
}

/// Counts and success times of one (preset, planner) group.
#[derive(Clone, Debug, Default, Serialize)]
pub struct StatsGroup {
    pub preset: String,
    pub planner: String,
    pub episodes: u64,
    pub outcomes: BTreeMap<String, u64>,
    pub success_rate: f64,
    /// Mean time to success over the successes.
    pub mean_success_time_s: Option<f64>,
    /// Successes by whole seconds of time to success: `[n in 0..1 s, n in 1..2 s, ...]`.
    pub success_time_histogram: Vec<u64>,
}

#[derive(Clone, Debug, Default, Serialize)]
pub struct Stats {
    pub campaigns: u64,
    pub shards: u64,
    pub shard_bytes: u64,
    pub episodes: u64,
    pub outcomes: BTreeMap<String, u64>,
    pub success_rate: f64,
    pub groups: Vec<StatsGroup>,
}

/// Histogram bins: 0..1 s up to 12..13 s (the episode limit), later times in the last.
pub(crate) const BINS: usize = 13;

impl Index {
    /// Episodes matching `f`, with their campaign and shard.
    pub async fn query(&self, f: &Filter) -> Result<Vec<IndexedEpisode>> {
        self.select(f, None).await
    }

    /// One page of the episodes matching `f` (its `limit` is the page size): the rows
    /// after the first `offset`, among those indexed up to row id `upto` (`None`: the newest
    /// now). Returns the page and the `upto` to pass for the next one: pages over one `upto`
    /// never repeat or miss a row, whatever is indexed meanwhile.
    pub async fn query_page(
        &self,
        f: &Filter,
        upto: Option<i64>,
        offset: u64,
    ) -> Result<(Vec<IndexedEpisode>, i64)> {
        let upto = match upto {
            Some(u) => u,
            None => sqlx::query("SELECT COALESCE(MAX(id), 0) FROM episodes")
                .fetch_one(self.pool())
                .await
                .map_err(self.db())?
                .get(0),
        };
        Ok((self.select(f, Some((upto, offset))).await?, upto))
    }

    async fn select(&self, f: &Filter, page: Option<(i64, u64)>) -> Result<Vec<IndexedEpisode>> {
        // SQLite builds one JSON array of all rows: sqlx's SQLite driver hands rows one by one
        // across threads, which costs more than the query itself for thousands of rows.
        let mut q = QueryBuilder::<Sqlite>::new(
            "SELECT COALESCE(json_group_array(json_object('seed', seed, 'campaign', campaign, 'split', split, \
             'planner', planner, 'status', status, 'time_s', time_s, 'shard', shard, 'preset', preset, \
             'scene_id', scene_id, 'object_family', object_family, 'object_index', object_index, \
             'hand_side', hand_side, 'status_code', status_code, 'steps', steps, 'log_start', log_start, \
             'log_end', log_end, 'wall_s', wall_s)), '[]') FROM (\
             SELECT e.seed, c.name AS campaign, e.split, e.planner, e.status, e.time_s, s.path AS shard, \
             e.preset, e.scene_id, e.object_family, e.object_index, e.hand_side, e.status_code, e.steps, \
             e.log_start, e.log_end, e.wall_s FROM episodes e JOIN campaigns c ON c.id = e.campaign_id \
             JOIN shards s ON s.id = e.shard_id",
        );
        let filtered = f.push_where(&mut q);
        // No ORDER BY: rows come in the order of the index SQLite picks (deterministic for a
        // given set of rows), so a LIMIT stops early instead of sorting every match. A page
        // bounds the row ids, so that later rows cannot shift the order between pages.
        if let Some((upto, _)) = page {
            q.push(if filtered { " AND " } else { " WHERE " }).push("e.id <= ").push_bind(upto);
        }
        let limit = f.limit.map_or(-1, |n| n.min(i64::MAX as u64) as i64);
        q.push(" LIMIT ").push_bind(limit);
        if let Some((_, offset)) = page {
            q.push(" OFFSET ").push_bind(offset.min(i64::MAX as u64) as i64);
        }
        q.push(")");
        let row = q.build().fetch_one(self.pool()).await.map_err(self.db())?;
        let json: String = row.get(0);
        serde_json::from_str(&json).map_err(|e| super::IndexError::Invalid {
            path: self.file().to_path_buf(),
            what: format!("query result is not the expected JSON: {e}"),
        })
    }

    pub async fn stats(&self, f: &Filter) -> Result<Stats> {
        let rows = if f.family.is_none() && f.min_time.is_none() && f.max_time.is_none() {
            // The kept counts answer filters on their own columns.
            let mut q = QueryBuilder::<Sqlite>::new(
                "SELECT e.preset, e.planner, e.status, e.second, SUM(e.n), SUM(e.time_sum) FROM episode_counts e",
            );
            f.push_where(&mut q);
            q.push(" GROUP BY 1, 2, 3, 4");
            q.build().fetch_all(self.pool()).await.map_err(self.db())?
        } else {
            let mut q = QueryBuilder::<Sqlite>::new(
                "SELECT e.preset, e.planner, e.status, MIN(CAST(e.time_s AS INTEGER), ",
            );
            q.push(BINS as i64 - 1);
            q.push(") AS bin, COUNT(*), SUM(e.time_s) FROM episodes e");
            f.push_where(&mut q);
            q.push(" GROUP BY 1, 2, 3, 4");
            q.build().fetch_all(self.pool()).await.map_err(self.db())?
        };
        let mut groups: BTreeMap<(String, String), (StatsGroup, f64)> = BTreeMap::new();
        let mut st = Stats::default();
        for r in rows {
            let (preset, planner, status): (String, String, String) = (r.get(0), r.get(1), r.get(2));
            let (bin, n, sum): (i64, i64, f64) = (r.get(3), r.get(4), r.get(5));
            let (g, time_sum) = groups.entry((preset.clone(), planner.clone())).or_insert_with(|| {
                (
                    StatsGroup {
                        preset,
                        planner,
                        success_time_histogram: vec![0; BINS],
                        ..Default::default()
                    },
                    0.0,
                )
            });
            g.episodes += n as u64;
            *g.outcomes.entry(status.clone()).or_default() += n as u64;
            *st.outcomes.entry(status.clone()).or_default() += n as u64;
            st.episodes += n as u64;
            if status == "success" {
                g.success_time_histogram[bin.clamp(0, BINS as i64 - 1) as usize] += n as u64;
                *time_sum += sum;
            }
        }
        for (_, (mut g, time_sum)) in groups {
            let s = g.outcomes.get("success").copied().unwrap_or(0);
            g.success_rate = if g.episodes > 0 { s as f64 / g.episodes as f64 } else { 0.0 };
            g.mean_success_time_s = (s > 0).then(|| time_sum / s as f64);
            st.groups.push(g);
        }
        let s = st.outcomes.get("success").copied().unwrap_or(0);
        st.success_rate = if st.episodes > 0 { s as f64 / st.episodes as f64 } else { 0.0 };
        let r = sqlx::query(
            "SELECT (SELECT COUNT(*) FROM campaigns), COUNT(*), COALESCE(SUM(bytes), 0) FROM shards",
        )
        .fetch_one(self.pool())
        .await
        .map_err(self.db())?;
        st.campaigns = r.get::<i64, _>(0) as u64;
        st.shards = r.get::<i64, _>(1) as u64;
        st.shard_bytes = r.get::<i64, _>(2) as u64;
        Ok(st)
    }
}
