//! `h2r bench lease`: the coordinator's lease cycle over real gRPC on loopback, with simulated
//! workers that complete 1-seed units with tiny (step-less) shards; campaign creation at scale.

use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::Instant;

use h2r_proto::v1 as pb;
use h2r_storage::record::Episode;
use h2r_storage::shard::{ShardMeta, ShardOptions, ShardWriter};
use serde::Serialize;

use super::bench::{Percentiles, percentiles};
use crate::output::{Format, print_json};

#[derive(clap::Args, Debug)]
pub struct LeaseArgs {
    /// Units to cycle through: 2,000 of one seed each by default; with `--store` or
    /// `--intake`, 100 of `--seeds-per-unit` seeds (a full 32-episode shard is 13 MB).
    #[arg(long)]
    units: Option<u64>,
    /// Simulated workers (concurrent clients).
    #[arg(long, default_value_t = 8)]
    workers: usize,
    /// Compare the coordinator's CPU per unit with shards streamed through it and uploaded
    /// by workers to this S3 store (`s3://BUCKET/PREFIX`, reached with the `AWS_*`
    /// variables), with real-sized shards of `--seeds-per-unit` episodes; each coordinator
    /// its own process.
    #[arg(long)]
    store: Option<String>,
    /// Measure the coordinator's intake of real-sized shards of `--seeds-per-unit` episodes
    /// streamed through it, compact against full: its CPU per unit, and the shard megabytes it
    /// takes in per second of its CPU and of wall time; each coordinator its own process.
    #[arg(long, conflicts_with = "store")]
    intake: bool,
    /// Episodes per unit's shard for `--store` and `--intake` (copies of one real scripted
    /// episode; 32 is `campaign create`'s default unit).
    #[arg(long, default_value_t = 32)]
    seeds_per_unit: u64,
    #[arg(long, value_enum, default_value_t)]
    format: Format,
}

#[derive(Serialize)]
struct LeaseBench {
    units: u64,
    workers: usize,
    /// acquire + complete (shard upload, checks, durable index commit) per second.
    cycles_per_second: f64,
    seconds: f64,
    /// Creating a 1,000,000-seed campaign (32-seed units) over gRPC.
    create_1m_campaign_ms: f64,
    /// Process CPU time (coordinator and simulated workers together) per cycle, in ms: with
    /// `seconds`, how far the lease cycle is from using both cores.
    cpu_ms_per_cycle: f64,
    /// Size of each simulated worker's shard (bytes).
    shard_bytes: u64,
    /// Coordinator process resident memory after creating it (MiB; the process also ran this bench).
    rss_mib: f64,
}

/// CPU time (user + system) this process has used, from /proc (0 where unavailable).
fn cpu_seconds() -> f64 {
    cpu_seconds_of("self")
}

/// CPU time (user + system) process `pid` (or `self`) has used, from /proc (0 where
/// unavailable).
pub fn cpu_seconds_of(pid: &str) -> f64 {
    std::fs::read_to_string(format!("/proc/{pid}/stat"))
        .ok()
        .and_then(|s| {
            // Fields after the command name, which is in parentheses and may hold spaces.
            let rest = s.rsplit_once(')')?.1;
            let f: Vec<&str> = rest.split_whitespace().collect();
            Some((f.get(11)?.parse::<f64>().ok()? + f.get(12)?.parse::<f64>().ok()?) / 100.0)
        })
        .unwrap_or(0.0)
}

/// Resident memory of this process, from /proc (0 where unavailable).
pub fn rss_mib(field: &str) -> f64 {
    std::fs::read_to_string("/proc/self/status")
        .ok()
        .and_then(|s| {
            s.lines()
                .find(|l| l.starts_with(field))
                .and_then(|l| l.split_whitespace().nth(1)?.parse::<f64>().ok())
        })
        .map(|kb| kb / 1024.0)
        .unwrap_or(0.0)
}

/// A worker's shard of one-seed unit `seed` of `spec`, as the intake checks it (spec, unit).
fn tiny_shard(
    dir: &std::path::Path,
    spec: &h2r_storage::campaign::CampaignSpec,
    seed: u64,
) -> anyhow::Result<(h2r_proto::Bytes, String)> {
    let path = dir.join(format!("s{seed}.mcap"));
    let e = Episode::stepless(seed, &spec.name, &spec.planner);
    let meta = ShardMeta {
        campaign: spec.name.clone(),
        writer: "bench".into(),
        spec: Some(spec.clone()),
        unit: Some(h2r_storage::shard::UnitRange { index: seed, seed_start: seed, seed_end: seed + 1 }),
        observations: spec.observations,
    };
    let mut w = ShardWriter::create(&path, meta, &ShardOptions::default())?;
    w.append(&e)?;
    let info = w.finish()?;
    // The file stays until the bench ends: on ext4 without a journal, thousands of files
    // deleted just before the clock starts would make every file the coordinator creates scan
    // past their freshly freed inodes, a cost of this bench and not of the coordinator.
    Ok((std::fs::read(&path)?.into(), info.sha256))
}

pub fn lease_bench(a: LeaseArgs) -> anyhow::Result<()> {
    let real_shards = a.store.is_some() || a.intake;
    let units = a.units.unwrap_or(if real_shards { 100 } else { 2000 });
    if real_shards {
        anyhow::ensure!(
            a.seeds_per_unit >= 1 && units >= 1,
            "--units and --seeds-per-unit must be at least 1"
        );
    }
    if a.intake {
        let r = super::bench_store::intake_bench(units, a.seeds_per_unit, a.workers)?;
        if a.format == Format::Json {
            return print_json(&r);
        }
        println!(
            "{} units of {} episodes streamed through the coordinator by {} simulated workers:",
            r.units, r.seeds_per_unit, r.workers
        );
        for i in [&r.compact, &r.full] {
            println!(
                "  {:<7} {:>6} KB shards, coordinator CPU {:.2} ms a unit, {} MB per CPU second, \
                 {:.1} MB/s, {:.0} units/s",
                i.observations.name(),
                i.shard_bytes / 1000,
                i.coordinator_cpu_ms_per_unit,
                i.mb_per_cpu_second.map_or("(too little CPU to tell)".into(), |m| format!("{m:.1}")),
                i.mb_per_second,
                i.units_per_second
            );
        }
        return Ok(());
    }
    if let Some(url) = &a.store {
        let r = super::bench_store::store_bench(url, units, a.seeds_per_unit, a.workers)?;
        if a.format == Format::Json {
            return print_json(&r);
        }
        println!(
            "{} units of {} episodes ({} KB shards) by {} simulated workers: coordinator CPU per unit \
             {:.2} ms streamed, {:.2} ms with the S3 store ({:.0} %); {:.0} / {:.0} units/s",
            r.units,
            r.seeds_per_unit,
            r.shard_bytes / 1000,
            a.workers,
            r.streamed.coordinator_cpu_ms_per_unit,
            r.store.coordinator_cpu_ms_per_unit,
            r.cpu_ratio * 100.0,
            r.streamed.units_per_second,
            r.store.units_per_second
        );
        return Ok(());
    }
    super::block_on_multi(async move {
        let dir = tempfile::tempdir()?;
        let local = super::service::LocalCoordinator::start(dir.path().join("data"), false).await?;
        let url = local.url.clone();
        let mut admin = local.admin.clone();
        let spec = |name: &str, end: u64, unit: u64| h2r_storage::campaign::CampaignSpec {
            name: name.into(),
            preset: "t0".into(),
            planner: "idle".into(),
            planner_params: "{}".into(),
            seed_start: 0,
            seed_end: end,
            unit_size: unit,
            observations: Default::default(),
        };
        let create = |s| pb::CreateCampaignRequest { spec: Some(h2r_coordinator::service::spec_to(&s)) };
        let lease_spec = spec("lease", units, 1);
        admin.create_campaign(create(lease_spec.clone())).await?;
        let scratch = dir.path().join("scratch");
        std::fs::create_dir_all(&scratch)?;
        // The workers' shards are made before the clock starts: this measures the coordinator.
        let shards: Arc<Vec<(h2r_proto::Bytes, String)>> = Arc::new(
            (0..units).map(|s| tiny_shard(&scratch, &lease_spec, s)).collect::<anyhow::Result<_>>()?,
        );
        let done = Arc::new(AtomicU64::new(0));
        let (start, cpu_start) = (Instant::now(), cpu_seconds());
        let mut tasks = Vec::new();
        for i in 0..a.workers {
            let (url, done, shards) = (url.clone(), done.clone(), shards.clone());
            tasks.push(tokio::spawn(async move {
                let mut c = h2r_worker::client::worker(&h2r_worker::client::Target {
                    url: url.clone(),
                    ..Default::default()
                })
                .await
                .map_err(anyhow::Error::msg)?;
                let id = c
                    .register(pb::RegisterRequest {
                        hostname: format!("sim-{i}"),
                        threads: 1,
                        version: "bench".into(),
                    })
                    .await?
                    .into_inner()
                    .worker_id;
                loop {
                    let r = c
                        .acquire(pb::AcquireRequest { worker_id: id.clone(), max_units: 1 })
                        .await?
                        .into_inner();
                    let Some(l) = r.leases.into_iter().next() else { break };
                    let (bytes, sha256) = shards[l.seed_start as usize].clone();
                    let header = pb::CompleteHeader {
                        lease_id: l.lease_id,
                        sha256,
                        bytes: bytes.len() as u64,
                        outcomes: vec![],
                        ..Default::default()
                    };
                    let chunks = vec![
                        pb::CompleteChunk { part: Some(pb::complete_chunk::Part::Header(header)) },
                        pb::CompleteChunk { part: Some(pb::complete_chunk::Part::Data(bytes)) },
                    ];
                    c.complete(tokio_stream::iter(chunks)).await?;
                    done.fetch_add(1, Ordering::Relaxed);
                }
                anyhow::Ok(())
            }));
        }
        for t in tasks {
            t.await??;
        }
        let seconds = start.elapsed().as_secs_f64();
        let cpu_ms_per_cycle = (cpu_seconds() - cpu_start) * 1e3 / units as f64;
        anyhow::ensure!(done.load(Ordering::Relaxed) == units, "every unit completed once");
        let t = Instant::now();
        admin.create_campaign(create(spec("million", 1_000_000, 32))).await?;
        let create_1m_campaign_ms = t.elapsed().as_secs_f64() * 1e3;
        let rep = LeaseBench {
            units,
            workers: a.workers,
            cycles_per_second: units as f64 / seconds,
            seconds,
            cpu_ms_per_cycle,
            shard_bytes: shards.first().map_or(0, |s| s.0.len() as u64),
            create_1m_campaign_ms,
            rss_mib: rss_mib("VmRSS:"),
        };
        local.stop().await?;
        if a.format == Format::Json {
            return print_json(&rep);
        }
        println!(
            "lease cycles: {} one-seed units by {} simulated workers in {:.1} s: {:.0} acquire+complete/s, \
             {:.2} ms of CPU per cycle",
            rep.units, rep.workers, rep.seconds, rep.cycles_per_second, rep.cpu_ms_per_cycle
        );
        println!(
            "1,000,000-seed campaign created in {:.1} ms; process RSS {:.0} MiB",
            rep.create_1m_campaign_ms, rep.rss_mib
        );
        Ok(())
    })
}

#[derive(clap::Args, Debug)]
pub struct DashboardArgs {
    /// Campaigns in the book.
    #[arg(long, default_value_t = 100)]
    campaigns: u64,
    /// Units (of one seed) per campaign.
    #[arg(long, default_value_t = 100)]
    units: u64,
    /// Requests timed per endpoint.
    #[arg(long, default_value_t = 50)]
    requests: usize,
    #[arg(long, value_enum, default_value_t)]
    format: Format,
}

#[derive(Serialize)]
struct EndpointTime {
    path: String,
    bytes: usize,
    ms: Percentiles,
}

#[derive(Serialize)]
struct DashboardBench {
    campaigns: u64,
    units: u64,
    workers: usize,
    endpoints: Vec<EndpointTime>,
    /// From navigation start to the page's first complete render of its data (all its API
    /// calls answered and drawn), in headless Chromium; absent without a `chromium` binary.
    first_render_ms: Option<f64>,
}

/// The page's own measure of its first render (`data-first-render-ms`), loaded in headless
/// Chromium; `None` where no chromium runs.
fn first_render(addr: std::net::SocketAddr) -> Option<f64> {
    let profile = tempfile::tempdir().ok()?;
    let out = std::process::Command::new("chromium")
        .args(["--headless", "--no-sandbox", "--disable-gpu", "--virtual-time-budget=5000", "--dump-dom"])
        .arg(format!("--user-data-dir={}", profile.path().display()))
        .arg(format!("http://{addr}/"))
        .output()
        .ok()?;
    let dom = String::from_utf8_lossy(&out.stdout);
    let at = dom.find("data-first-render-ms=\"")? + "data-first-render-ms=\"".len();
    dom[at..].split('"').next()?.parse().ok()
}

/// One HTTP/1.1 GET on a fresh connection, as a browser's first fetch makes it: the body's
/// length.
fn get(addr: std::net::SocketAddr, path: &str) -> anyhow::Result<usize> {
    use std::io::{Read, Write};
    let mut s = std::net::TcpStream::connect(addr)?;
    write!(s, "GET {path} HTTP/1.1\r\nHost: {addr}\r\nConnection: close\r\n\r\n")?;
    let mut raw = Vec::new();
    s.read_to_end(&mut raw)?;
    anyhow::ensure!(
        raw.starts_with(b"HTTP/1.1 200"),
        "GET {path}: {}",
        String::from_utf8_lossy(&raw[..raw.len().min(80)])
    );
    Ok(raw.len())
}

pub fn dashboard_bench(a: DashboardArgs) -> anyhow::Result<()> {
    super::block_on_multi(async move {
        let dir = tempfile::tempdir()?;
        let http = std::net::TcpListener::bind("127.0.0.1:0")?.local_addr()?;
        let local =
            super::service::LocalCoordinator::start_with_http(dir.path().join("data"), false, Some(http))
                .await?;
        let mut admin = local.admin.clone();
        for c in 0..a.campaigns {
            let spec = h2r_storage::campaign::CampaignSpec {
                name: format!("c{c:03}"),
                preset: "t0".into(),
                planner: "idle".into(),
                planner_params: "{}".into(),
                seed_start: 0,
                seed_end: a.units,
                unit_size: 1,
                observations: Default::default(),
            };
            admin
                .create_campaign(pb::CreateCampaignRequest {
                    spec: Some(h2r_coordinator::service::spec_to(&spec)),
                })
                .await?;
        }
        // Ten workers holding ten units each: the workers page has rows and current units.
        let target = h2r_worker::client::Target { url: local.url.clone(), ..Default::default() };
        let workers = 10;
        for i in 0..workers {
            let mut w = h2r_worker::client::worker(&target).await?;
            let id = w
                .register(pb::RegisterRequest {
                    hostname: format!("host{i}"),
                    threads: 1,
                    version: "bench".into(),
                })
                .await?
                .into_inner()
                .worker_id;
            w.acquire(pb::AcquireRequest { worker_id: id, max_units: 10 }).await?;
        }
        let mut endpoints = Vec::new();
        for path in
            ["/", "/api/v1/campaigns", "/api/v1/workers", "/api/v1/throughput", "/api/v1/stats?campaign=c000"]
        {
            let mut times = Vec::new();
            let mut bytes = 0;
            for _ in 0..a.requests {
                let t = Instant::now();
                bytes = tokio::task::spawn_blocking(move || get(http, path)).await??;
                times.push(t.elapsed().as_secs_f64() * 1e3);
            }
            endpoints.push(EndpointTime { path: path.into(), bytes, ms: percentiles(times) });
        }
        let first_render_ms = tokio::task::spawn_blocking(move || first_render(http)).await?;
        local.stop().await?;
        let rep = DashboardBench {
            campaigns: a.campaigns,
            units: a.campaigns * a.units,
            workers,
            endpoints,
            first_render_ms,
        };
        if a.format == Format::Json {
            return print_json(&rep);
        }
        println!("dashboard: {} campaigns, {} units, {} workers", rep.campaigns, rep.units, rep.workers);
        for e in &rep.endpoints {
            println!(
                "  GET {:<30} {:>8} bytes, median {:.2} ms, p99 {:.2} ms",
                e.path, e.bytes, e.ms.p50, e.ms.p99
            );
        }
        match rep.first_render_ms {
            Some(ms) => println!("  the page's first render in headless Chromium: {ms:.1} ms"),
            None => println!("  (no chromium: the page's first render not measured)"),
        }
        Ok(())
    })
}
