//! The dataset index over gRPC: `QueryEpisodes` and `DatasetStats`, and the conversions
//! between the index's types and their protocol messages (both ways: the CLI prints what it
//! receives exactly as it prints a local query).

use h2r_proto::v1 as pb;
use h2r_storage::index::{Filter, IndexedEpisode, Stats, StatsGroup};
use tonic::Status;

use crate::book::Book;

/// Rows per `QueryEpisodes` reply when the request names none, and the most it may name.
pub const DEFAULT_PAGE: u32 = 1000;
pub const MAX_PAGE: u32 = 10_000;

pub fn filter_to(f: &Filter) -> pb::EpisodeFilter {
    pb::EpisodeFilter {
        campaign: f.campaign.clone(),
        split: f.split.clone(),
        status: f.status.clone(),
        planner: f.planner.clone(),
        preset: f.preset.clone(),
        object_family: f.family.clone(),
        min_time_s: f.min_time,
        max_time_s: f.max_time,
    }
}

pub fn filter_from(f: pb::EpisodeFilter) -> Filter {
    Filter {
        campaign: f.campaign,
        split: f.split,
        status: f.status,
        planner: f.planner,
        preset: f.preset,
        family: f.object_family,
        min_time: f.min_time_s,
        max_time: f.max_time_s,
        limit: None,
    }
}

pub fn episode_to(e: &IndexedEpisode) -> pb::IndexedEpisode {
    pb::IndexedEpisode {
        seed: e.seed,
        campaign: e.campaign.clone(),
        split: e.split.clone(),
        planner: e.planner.clone(),
        status: e.status.clone(),
        time_s: e.time_s,
        shard: e.shard.clone(),
        preset: e.preset.clone(),
        scene_id: e.scene_id,
        object_family: e.object_family.clone(),
        object_index: e.object_index,
        hand_side: e.hand_side.clone(),
        status_code: e.status_code,
        steps: e.steps,
        log_start: e.log_start,
        log_end: e.log_end,
        wall_s: e.wall_s,
    }
}

pub fn episode_from(e: pb::IndexedEpisode) -> IndexedEpisode {
    IndexedEpisode {
        seed: e.seed,
        campaign: e.campaign,
        split: e.split,
        planner: e.planner,
        status: e.status,
        time_s: e.time_s,
        shard: e.shard,
        preset: e.preset,
        scene_id: e.scene_id,
        object_family: e.object_family,
        object_index: e.object_index,
        hand_side: e.hand_side,
        status_code: e.status_code,
        steps: e.steps,
        log_start: e.log_start,
        log_end: e.log_end,
        wall_s: e.wall_s,
    }
}

pub fn stats_to(s: &Stats) -> pb::DatasetStatsResponse {
    pb::DatasetStatsResponse {
        campaigns: s.campaigns,
        shards: s.shards,
        shard_bytes: s.shard_bytes,
        episodes: s.episodes,
        outcomes: s.outcomes.clone().into_iter().collect(),
        success_rate: s.success_rate,
        groups: s
            .groups
            .iter()
            .map(|g| pb::StatsGroup {
                preset: g.preset.clone(),
                planner: g.planner.clone(),
                episodes: g.episodes,
                outcomes: g.outcomes.clone().into_iter().collect(),
                success_rate: g.success_rate,
                mean_success_time_s: g.mean_success_time_s,
                success_time_histogram: g.success_time_histogram.clone(),
            })
            .collect(),
    }
}

pub fn stats_from(s: pb::DatasetStatsResponse) -> Stats {
    Stats {
        campaigns: s.campaigns,
        shards: s.shards,
        shard_bytes: s.shard_bytes,
        episodes: s.episodes,
        outcomes: s.outcomes.into_iter().collect(),
        success_rate: s.success_rate,
        groups: s
            .groups
            .into_iter()
            .map(|g| StatsGroup {
                preset: g.preset,
                planner: g.planner,
                episodes: g.episodes,
                outcomes: g.outcomes.into_iter().collect(),
                success_rate: g.success_rate,
                mean_success_time_s: g.mean_success_time_s,
                success_time_histogram: g.success_time_histogram,
            })
            .collect(),
    }
}

fn index_error(e: h2r_storage::index::IndexError) -> Status {
    Status::internal(format!("index: {e}"))
}

/// One page of `QueryEpisodes`. The page token is `UPTO:OFFSET`: the newest row id when the
/// first page was served, and how many rows the pages so far held.
pub async fn query(book: &Book, r: pb::QueryEpisodesRequest) -> Result<pb::QueryEpisodesResponse, Status> {
    let size = match r.page_size {
        0 => DEFAULT_PAGE,
        n => n.min(MAX_PAGE),
    };
    let (upto, offset) = if r.page_token.is_empty() {
        (None, 0)
    } else {
        let bad = || {
            Status::invalid_argument(format!(
                "page_token '{}': not a token this coordinator gave",
                r.page_token
            ))
        };
        let (u, o) = r.page_token.split_once(':').ok_or_else(bad)?;
        (Some(u.parse::<i64>().map_err(|_| bad())?), o.parse::<u64>().map_err(|_| bad())?)
    };
    let mut f = filter_from(r.filter.unwrap_or_default());
    f.limit = Some(u64::from(size));
    let (rows, upto) = book.index.query_page(&f, upto, offset).await.map_err(index_error)?;
    // A full page may have more behind it; a short one is the last.
    let next_page_token = if rows.len() == size as usize {
        format!("{upto}:{}", offset + rows.len() as u64)
    } else {
        String::new()
    };
    Ok(pb::QueryEpisodesResponse { episodes: rows.iter().map(episode_to).collect(), next_page_token })
}

pub async fn stats(book: &Book, r: pb::DatasetStatsRequest) -> Result<pb::DatasetStatsResponse, Status> {
    let f = filter_from(r.filter.unwrap_or_default());
    Ok(stats_to(&book.index.stats(&f).await.map_err(index_error)?))
}
