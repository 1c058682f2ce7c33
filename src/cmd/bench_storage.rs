//! `h2r bench shard` and `h2r bench index`: storage throughput and latency on this machine.

use std::sync::Arc;
use std::time::Instant;

use h2r_sim::episode::{EpisodeOptions, run_episode};
use h2r_sim::objects::ObjectSource;
use h2r_sim::scene::{self, Preset};
use h2r_storage::campaign::CampaignSpec;
use h2r_storage::index::{EpisodeRow, Filter, Index};
use h2r_storage::record::{Episode, Observations, Provenance, from_sim};
use h2r_storage::shard::{EpisodeEntry, ShardInfo, ShardMeta, ShardOptions, ShardReader, ShardWriter};
use rand::{Rng, SeedableRng};
use serde::Serialize;

use super::bench::{Percentiles, percentiles};
use crate::output::{Format, print_json};

#[derive(clap::Args, Debug)]
pub struct ShardArgs {
    /// Size of the shard to write and then read from (MiB).
    #[arg(long, default_value_t = 256)]
    mib: u64,
    /// Random episode reads to time.
    #[arg(long, default_value_t = 100)]
    reads: usize,
    #[arg(long, value_enum, default_value_t)]
    format: Format,
}

#[derive(Serialize)]
struct ShardBench {
    episodes: usize,
    shard_bytes: u64,
    payload_bytes: u64,
    compression_ratio: f64,
    /// Uncompressed protobuf payload per second of encode + compress + write + hash + sync, one core.
    write_payload_mb_per_s: f64,
    write_seconds: f64,
    open_ms: f64,
    /// One episode by seed through the chunk index, decoded into typed steps.
    random_read_ms: Percentiles,
    steps_per_episode: f64,
}

/// A few real episodes (expert and scripted, recorded with clouds) to fill shards with.
fn real_episodes() -> anyhow::Result<Vec<Episode>> {
    let preset = Preset::by_name("t0")?;
    let mut out = Vec::new();
    for (seed, planner) in [(101, "landmark"), (202, "scripted"), (303, "landmark"), (404, "scripted")] {
        let scene = Arc::new(scene::synthesize(&preset, seed, &ObjectSource::Procedural)?);
        let (mut policy, params) = super::episode::make_policy(planner, "{}")?;
        let opts = EpisodeOptions::default();
        let r = run_episode(scene.clone(), policy.as_mut(), &opts);
        let prov = Provenance { campaign: "bench".into(), planner_params_json: params, wall_time_s: 0.0 };
        out.push(from_sim(&scene, &r, &opts.config, &prov));
    }
    Ok(out)
}

pub fn shard_bench(a: ShardArgs) -> anyhow::Result<()> {
    let base = real_episodes()?;
    let dir = tempfile::tempdir()?;
    let path = dir.path().join("bench.mcap");
    let meta = ShardMeta {
        campaign: "bench".into(),
        writer: "bench".into(),
        spec: None,
        unit: None,
        observations: Observations::Full,
    };
    let limit = a.mib << 20;
    let start = Instant::now();
    let mut w = ShardWriter::create(&path, meta, &ShardOptions::default())?;
    let mut seed = 0u64;
    while w.bytes_written() < limit {
        let mut e = base[seed as usize % base.len()].clone();
        e.info.seed = seed;
        e.info.scene_id = seed;
        e.outcome.seed = seed;
        w.append(&e)?;
        seed += 1;
    }
    let info = w.finish()?;
    let write_seconds = start.elapsed().as_secs_f64();
    let t = Instant::now();
    let r = ShardReader::open(&path)?;
    let open_ms = t.elapsed().as_secs_f64() * 1e3;
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
    let mut times = Vec::new();
    let mut steps = 0usize;
    for _ in 0..a.reads {
        let s = rng.random_range(0..seed);
        let t = Instant::now();
        let e = r.read_episode(s)?;
        times.push(t.elapsed().as_secs_f64() * 1e3);
        steps += e.steps.len();
    }
    let rep = ShardBench {
        episodes: info.episodes.len(),
        shard_bytes: info.bytes,
        payload_bytes: info.payload_bytes,
        compression_ratio: info.payload_bytes as f64 / info.bytes as f64,
        write_payload_mb_per_s: info.payload_bytes as f64 / 1e6 / write_seconds,
        write_seconds,
        open_ms,
        random_read_ms: percentiles(times),
        steps_per_episode: steps as f64 / a.reads.max(1) as f64,
    };
    if a.format == Format::Json {
        return print_json(&rep);
    }
    println!(
        "shard: {} episodes, {:.1} MiB on disk, {:.1} MiB payload (ratio {:.2})",
        rep.episodes,
        rep.shard_bytes as f64 / 1048576.0,
        rep.payload_bytes as f64 / 1048576.0,
        rep.compression_ratio
    );
    println!("  write {:.1} MB/s of payload ({:.1} s)", rep.write_payload_mb_per_s, rep.write_seconds);
    println!(
        "  open {:.2} ms; random episode read median {:.2} ms, p99 {:.2} ms ({:.0} steps each)",
        rep.open_ms, rep.random_read_ms.p50, rep.random_read_ms.p99, rep.steps_per_episode
    );
    Ok(())
}

#[derive(clap::Args, Debug)]
pub struct IndexArgs {
    /// Episode rows to insert.
    #[arg(long, default_value_t = 1_000_000)]
    episodes: u64,
    /// Episodes per shard (one shard per work unit).
    #[arg(long, default_value_t = 32)]
    per_shard: u64,
    /// Shards per transaction in the bulk insert (a coordinator commits one per unit).
    #[arg(long, default_value_t = 100)]
    shards_per_transaction: u64,
    /// Keep the index in this new directory instead of a temporary one.
    #[arg(long)]
    keep: Option<std::path::PathBuf>,
    #[arg(long, value_enum, default_value_t)]
    format: Format,
}

#[derive(Serialize)]
struct QueryTime {
    filter: String,
    rows: usize,
    ms: Percentiles,
}

#[derive(Serialize)]
struct IndexBench {
    episodes: u64,
    insert_seconds: f64,
    rows_per_second: f64,
    /// Separately: one durable transaction per shard, as the coordinator's intake commits.
    unit_commits_per_second: f64,
    queries: Vec<QueryTime>,
    /// The same filters through the coordinator's `QueryEpisodes` (one page of 1,000).
    remote_queries: Vec<QueryTime>,
    stats_ms: f64,
    stats_family_ms: f64,
    index_bytes: u64,
}

const FAMILIES: [&str; 8] =
    ["box", "cylinder", "ellipsoid", "capsule", "bottle", "mug", "superquadric", "hull"];

fn synthetic_shard(i: u64, per_shard: u64, rng: &mut impl Rng) -> (ShardInfo, Vec<EpisodeRow>) {
    let mut rows = Vec::new();
    let mut entries = Vec::new();
    for k in 0..per_shard {
        let seed = i * per_shard + k;
        let object = seed / 20;
        let status = match rng.random_range(0..100) {
            0..60 => "success",
            60..80 => "human_contact",
            80..85 => "object_drop",
            _ => "timeout",
        };
        let time_s = if status == "timeout" { 13.0 } else { rng.random_range(2.0..13.0) };
        let split = match object % 10 {
            0..8 => "train",
            8 => "val",
            _ => "test",
        };
        entries.push(EpisodeEntry {
            seed,
            ordinal: k as u32,
            log_start: k * 20_000_000_000,
            log_end: k * 20_000_000_000 + 13_000_000_000,
            status: status.into(),
            steps: 100,
        });
        rows.push(EpisodeRow {
            seed,
            scene_id: seed,
            split: split.into(),
            preset: "t0".into(),
            object_family: FAMILIES[(object % 8) as usize].into(),
            object_index: object,
            hand_side: if seed.is_multiple_of(2) { "left" } else { "right" }.into(),
            planner: "landmark".into(),
            status: status.into(),
            status_code: 1,
            time_s,
            steps: 100,
            log_start: entries[k as usize].log_start,
            log_end: entries[k as usize].log_end,
            wall_s: 1.0,
        });
    }
    let info = ShardInfo {
        path: format!("shards/u{i:08}.mcap").into(),
        bytes: 40 << 20,
        sha256: format!("{:064x}", i),
        episodes: entries,
        meta: ShardMeta::default(),
        payload_bytes: 0,
    };
    (info, rows)
}

pub fn index_bench(a: IndexArgs) -> anyhow::Result<()> {
    super::block_on(async move {
        let tmp = tempfile::tempdir()?;
        let dir = match &a.keep {
            Some(d) => {
                anyhow::ensure!(!d.exists(), "--keep {}: already exists", d.display());
                d.clone()
            }
            None => tmp.path().to_path_buf(),
        };
        let index = Index::open(&dir).await?;
        let spec = CampaignSpec {
            name: "bench".into(),
            preset: "t0".into(),
            planner: "landmark".into(),
            planner_params: "{}".into(),
            seed_start: 0,
            seed_end: a.episodes,
            unit_size: a.per_shard,
            observations: Observations::default(),
        };
        let cid = index.ensure_campaign(&spec).await?;
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
        let shards = a.episodes.div_ceil(a.per_shard);
        let start = Instant::now();
        let mut i = 0;
        while i < shards {
            let mut tx = index.pool().begin().await?;
            for _ in 0..a.shards_per_transaction.min(shards - i) {
                let (info, rows) = synthetic_shard(i, a.per_shard, &mut rng);
                h2r_storage::index::add_shard_tx(&mut tx, &dir, cid, &info, &rows).await?;
                i += 1;
            }
            tx.commit().await?;
        }
        let insert_seconds = start.elapsed().as_secs_f64();
        // The coordinator's pattern: one durable commit per unit (timed over 200 units).
        let t = Instant::now();
        let units = 200;
        for j in 0..units {
            let (info, rows) = synthetic_shard(shards + j, a.per_shard, &mut rng);
            index.add_shard(cid, &info, &rows).await?;
        }
        let unit_commits_per_second = units as f64 / t.elapsed().as_secs_f64();
        let filters: Vec<(&str, Filter)> = vec![
            (
                "campaign bench, split train, status success, limit 1000",
                Filter {
                    campaign: Some("bench".into()),
                    split: Some("train".into()),
                    status: Some("success".into()),
                    limit: Some(1000),
                    ..Default::default()
                },
            ),
            (
                "split test, status success, planner landmark, limit 1000",
                Filter {
                    split: Some("test".into()),
                    status: Some("success".into()),
                    planner: Some("landmark".into()),
                    limit: Some(1000),
                    ..Default::default()
                },
            ),
            (
                "family mug, status success, time 5..6 s, limit 1000",
                Filter {
                    family: Some("mug".into()),
                    status: Some("success".into()),
                    min_time: Some(5.0),
                    max_time: Some(6.0),
                    limit: Some(1000),
                    ..Default::default()
                },
            ),
        ];
        let mut queries = Vec::new();
        for (name, f) in &filters {
            let mut times = Vec::new();
            let mut rows = 0;
            for _ in 0..20 {
                let t = Instant::now();
                rows = index.query(f).await?.len();
                times.push(t.elapsed().as_secs_f64() * 1e3);
            }
            queries.push(QueryTime { filter: (*name).into(), rows, ms: percentiles(times) });
        }
        let t = Instant::now();
        let st = index.stats(&Filter::default()).await?;
        let stats_ms = t.elapsed().as_secs_f64() * 1e3;
        // A filter the kept counts cannot answer: a pass over the family's episodes.
        let t = Instant::now();
        index.stats(&Filter { family: Some("mug".into()), ..Default::default() }).await?;
        let stats_family_ms = t.elapsed().as_secs_f64() * 1e3;
        anyhow::ensure!(st.episodes == a.episodes.div_ceil(a.per_shard) * a.per_shard + units * a.per_shard);
        index.close().await;
        let index_bytes = std::fs::metadata(dir.join("index.sqlite"))?.len();
        // The same queries from a coordinator serving this index, over gRPC on loopback: one
        // page of 1,000 rows (the `QueryEpisodes` that `index query --coordinator` sends).
        let coordinator = super::service::LocalCoordinator::start(dir.clone(), false).await?;
        let mut admin = coordinator.admin.clone();
        let mut remote_queries = Vec::new();
        for (name, f) in &filters {
            let mut times = Vec::new();
            let mut rows = 0;
            for _ in 0..20 {
                let req = h2r_proto::v1::QueryEpisodesRequest {
                    filter: Some(h2r_coordinator::dataset::filter_to(f)),
                    page_size: 1000,
                    page_token: String::new(),
                };
                let t = Instant::now();
                rows = admin.query_episodes(req).await?.into_inner().episodes.len();
                times.push(t.elapsed().as_secs_f64() * 1e3);
            }
            remote_queries.push(QueryTime { filter: (*name).into(), rows, ms: percentiles(times) });
        }
        coordinator.stop().await?;
        let rep = IndexBench {
            episodes: st.episodes,
            insert_seconds,
            rows_per_second: (shards * a.per_shard) as f64 / insert_seconds,
            unit_commits_per_second,
            queries,
            remote_queries,
            stats_ms,
            stats_family_ms,
            index_bytes,
        };
        if a.format == Format::Json {
            return print_json(&rep);
        }
        println!(
            "index: {} episode rows inserted in {:.1} s ({:.0} rows/s, {} shards per transaction)",
            rep.episodes, rep.insert_seconds, rep.rows_per_second, a.shards_per_transaction
        );
        println!("  durable one-unit commits: {:.0}/s", rep.unit_commits_per_second);
        for q in &rep.queries {
            println!(
                "  query [{}]: {} rows, median {:.2} ms, p99 {:.2} ms",
                q.filter, q.rows, q.ms.p50, q.ms.p99
            );
        }
        for q in &rep.remote_queries {
            println!(
                "  over gRPC [{}]: {} rows, median {:.2} ms, p99 {:.2} ms",
                q.filter, q.rows, q.ms.p50, q.ms.p99
            );
        }
        println!(
            "  stats over all rows: {:.1} ms; with a family filter: {:.0} ms; index file {:.1} MiB",
            rep.stats_ms,
            rep.stats_family_ms,
            rep.index_bytes as f64 / 1048576.0
        );
        Ok(())
    })
}
