//! `h2r bench lease --store s3://...`: the coordinator's CPU per completed unit when workers
//! stream shards through it (to its disk) and when they upload to an S3 store themselves; and
//! `h2r bench lease --intake`: its intake of streamed shards in the compact layout against the
//! full one. Each coordinator is a process of its own whose CPU time is read from /proc;
//! real-sized shards.

use std::io::{BufRead, BufReader};
use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::time::Instant;

use h2r_proto::v1 as pb;
use h2r_storage::campaign::CampaignSpec;
use h2r_storage::record::{Episode, Observations};
use h2r_storage::shard::{ShardMeta, ShardOptions, ShardWriter, UnitRange};
use h2r_storage::store::Store;
use serde::Serialize;

#[derive(Serialize)]
pub struct PathFigures {
    /// Coordinator process CPU time (user + system) per completed unit, ms.
    pub coordinator_cpu_ms_per_unit: f64,
    pub units_per_second: f64,
}

#[derive(Serialize)]
pub struct StoreBench {
    pub units: u64,
    pub seeds_per_unit: u64,
    pub shard_bytes: u64,
    pub streamed: PathFigures,
    pub store: PathFigures,
    /// `store` CPU over `streamed` CPU.
    pub cpu_ratio: f64,
}

struct Coordinator(Child, String);

impl Drop for Coordinator {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

impl Coordinator {
    fn start(data: &Path, store: Option<&str>) -> anyhow::Result<Coordinator> {
        let exe = std::env::current_exe()?;
        let mut args = vec!["coordinator", "--listen", "127.0.0.1:0", "--lease-seconds", "600", "--data"];
        args.push(data.to_str().unwrap_or_default());
        if let Some(s) = store {
            args.extend(["--store", s]);
        }
        let mut child = Command::new(exe).args(&args).stdout(Stdio::piped()).stderr(Stdio::null()).spawn()?;
        let mut line = String::new();
        BufReader::new(child.stdout.as_mut().expect("piped")).read_line(&mut line)?;
        let addr = line.trim().strip_prefix("listening ").map(str::to_string);
        let addr = addr.ok_or_else(|| anyhow::anyhow!("the coordinator said {line:?}"))?;
        Ok(Coordinator(child, format!("http://{addr}")))
    }

    /// CPU seconds (user + system) the process has used.
    fn cpu_seconds(&self) -> f64 {
        super::bench_service::cpu_seconds_of(&self.0.id().to_string())
    }
}

/// The coordinator's intake of one layout's shards.
#[derive(Serialize)]
pub struct Intake {
    pub observations: Observations,
    /// Mean shard size, bytes.
    pub shard_bytes: u64,
    pub coordinator_cpu_ms_per_unit: f64,
    pub units_per_second: f64,
    /// Shard bytes taken in per second of the coordinator's CPU time, in MB (10^6 bytes);
    /// `None` when that time was below the resolution of /proc's clock ticks.
    pub mb_per_cpu_second: Option<f64>,
    /// Shard bytes taken in per second of wall time, in MB.
    pub mb_per_second: f64,
}

#[derive(Serialize)]
pub struct IntakeBench {
    pub units: u64,
    pub seeds_per_unit: u64,
    pub workers: usize,
    pub compact: Intake,
    pub full: Intake,
}

/// A campaign of `units` units of `seeds_per_unit` scripted `t0` seeds.
fn bench_spec(name: &str, units: u64, seeds_per_unit: u64, observations: Observations) -> CampaignSpec {
    CampaignSpec {
        name: name.into(),
        preset: "t0".into(),
        planner: "scripted".into(),
        planner_params: "{}".into(),
        seed_start: 0,
        seed_end: units * seeds_per_unit,
        unit_size: seeds_per_unit,
        observations,
    }
}

/// One real scripted episode (scene 0 of `t0`), recorded with its clouds: every episode of
/// the benches' shards is a copy of it.
fn template() -> anyhow::Result<Episode> {
    let preset = h2r_sim::scene::Preset::by_name("t0").map_err(anyhow::Error::msg)?;
    let scene = std::sync::Arc::new(
        h2r_sim::scene::synthesize(&preset, 0, &h2r_sim::objects::ObjectSource::Procedural)
            .map_err(anyhow::Error::msg)?,
    );
    let opts = h2r_sim::episode::EpisodeOptions::default();
    let r =
        h2r_sim::episode::run_episode(scene.clone(), &mut h2r_sim::scripted::ScriptedGrasp::default(), &opts);
    Ok(h2r_storage::record::from_sim(&scene, &r, &opts.config, &Default::default()))
}

/// Every unit's shard of `spec` and its SHA-256, written under `dir`.
fn unit_shards(
    dir: &Path,
    spec: &CampaignSpec,
    template: &Episode,
) -> anyhow::Result<Vec<(Vec<u8>, String)>> {
    (0..spec.units()).map(|u| unit_shard(dir, spec, u, template)).collect()
}

/// Unit `unit`'s shard of `spec`: copies of one real episode, renumbered to the unit's seeds.
fn unit_shard(
    dir: &Path,
    spec: &CampaignSpec,
    unit: u64,
    template: &Episode,
) -> anyhow::Result<(Vec<u8>, String)> {
    let seeds = spec.unit_seeds(unit);
    let path = dir.join(format!("u{unit}.mcap"));
    let meta = ShardMeta {
        campaign: spec.name.clone(),
        writer: "bench".into(),
        spec: Some(spec.clone()),
        unit: Some(UnitRange { index: unit, seed_start: seeds.start, seed_end: seeds.end }),
        observations: spec.observations,
    };
    let mut w = ShardWriter::create(&path, meta, &ShardOptions::default())?;
    for seed in seeds {
        let mut e = template.clone();
        (e.info.seed, e.info.scene_id, e.outcome.seed) = (seed, seed, seed);
        e.info.campaign = spec.name.clone();
        w.append(&e)?;
    }
    let info = w.finish()?;
    Ok((std::fs::read(&path)?, info.sha256))
}

/// One run of `units` units by `workers` simulated workers against `c`; with `store`, the
/// workers upload to it and complete by key. Returns the coordinator's figures.
async fn cycle(
    c: &Coordinator,
    spec: &CampaignSpec,
    shards: &[(Vec<u8>, String)],
    workers: usize,
    store: Option<Store>,
) -> anyhow::Result<PathFigures> {
    use md5::Digest;
    let target = h2r_worker::client::Target { url: c.1.clone(), ..Default::default() };
    let mut admin = h2r_worker::client::admin(&target).await?;
    admin
        .create_campaign(pb::CreateCampaignRequest { spec: Some(h2r_coordinator::service::spec_to(spec)) })
        .await?;
    let md5s: Vec<String> = shards.iter().map(|(b, _)| hex::encode(md5::Md5::digest(b))).collect();
    let (t, cpu) = (Instant::now(), c.cpu_seconds());
    let shards = std::sync::Arc::new((shards.to_vec(), md5s));
    let mut tasks = Vec::new();
    for i in 0..workers {
        let (target, shards, store) = (target.clone(), shards.clone(), store.clone());
        tasks.push(tokio::spawn(async move {
            let mut w = h2r_worker::client::worker(&target).await?;
            let reg =
                pb::RegisterRequest { hostname: format!("sim-{i}"), threads: 1, version: "bench".into() };
            let id = w.register(reg).await?.into_inner().worker_id;
            loop {
                let r =
                    w.acquire(pb::AcquireRequest { worker_id: id.clone(), max_units: 1 }).await?.into_inner();
                let Some(l) = r.leases.into_iter().next() else { break };
                let (bytes, sha256) = &shards.0[l.unit as usize];
                let mut header = pb::CompleteHeader {
                    lease_id: l.lease_id.clone(),
                    sha256: sha256.clone(),
                    bytes: bytes.len() as u64,
                    ..Default::default()
                };
                let mut chunks = Vec::new();
                match &store {
                    Some(s) => {
                        let o = s.put(&l.upload_key, bytes.clone()).await?;
                        (header.object_key, header.e_tag, header.md5) =
                            (l.upload_key.clone(), o.e_tag, shards.1[l.unit as usize].clone());
                    }
                    None => chunks.extend(bytes.chunks(h2r_proto::CHUNK_BYTES).map(|d| pb::CompleteChunk {
                        part: Some(pb::complete_chunk::Part::Data(h2r_proto::Bytes::copy_from_slice(d))),
                    })),
                }
                chunks.insert(0, pb::CompleteChunk { part: Some(pb::complete_chunk::Part::Header(header)) });
                let r = w.complete(tokio_stream::iter(chunks)).await?.into_inner();
                anyhow::ensure!(r.result == "accepted", "unit {} answered {}", l.unit, r.result);
            }
            anyhow::Ok(())
        }));
    }
    for t in tasks {
        t.await??;
    }
    let units = shards.0.len() as f64;
    Ok(PathFigures {
        coordinator_cpu_ms_per_unit: (c.cpu_seconds() - cpu) * 1e3 / units,
        units_per_second: units / t.elapsed().as_secs_f64(),
    })
}

pub fn store_bench(url: &str, units: u64, seeds_per_unit: u64, workers: usize) -> anyhow::Result<StoreBench> {
    let dir = tempfile::tempdir()?;
    // Compact, as workers write them.
    let spec = bench_spec("store-bench", units, seeds_per_unit, Observations::Compact);
    let shards = unit_shards(dir.path(), &spec, &template()?)?;
    let shard_bytes = mean_bytes(&shards);
    super::block_on_multi(async {
        let streamed = {
            let c = Coordinator::start(&dir.path().join("streamed"), None)?;
            cycle(&c, &spec, &shards, workers, None).await?
        };
        let store = {
            let c = Coordinator::start(&dir.path().join("store"), Some(url))?;
            cycle(&c, &spec, &shards, workers, Some(Store::open(url)?)).await?
        };
        Ok(StoreBench {
            units,
            seeds_per_unit,
            shard_bytes,
            cpu_ratio: store.coordinator_cpu_ms_per_unit / streamed.coordinator_cpu_ms_per_unit,
            streamed,
            store,
        })
    })
}

/// The mean size of `shards`, bytes.
fn mean_bytes(shards: &[(Vec<u8>, String)]) -> u64 {
    shards.iter().map(|s| s.0.len() as u64).sum::<u64>() / (shards.len() as u64).max(1)
}

pub fn intake_bench(units: u64, seeds_per_unit: u64, workers: usize) -> anyhow::Result<IntakeBench> {
    let dir = tempfile::tempdir()?;
    let template = template()?;
    let intake = |observations: Observations| -> anyhow::Result<Intake> {
        let sub = dir.path().join(observations.name());
        std::fs::create_dir_all(&sub)?;
        let spec = bench_spec("intake-bench", units, seeds_per_unit, observations);
        let shards = unit_shards(&sub, &spec, &template)?;
        let shard_bytes = mean_bytes(&shards);
        let f = super::block_on_multi(async {
            let c = Coordinator::start(&sub.join("data"), None)?;
            cycle(&c, &spec, &shards, workers, None).await
        })?;
        let mb_per_unit = shard_bytes as f64 / 1e6;
        Ok(Intake {
            observations,
            shard_bytes,
            mb_per_cpu_second: (f.coordinator_cpu_ms_per_unit > 0.0)
                .then(|| mb_per_unit * 1e3 / f.coordinator_cpu_ms_per_unit),
            mb_per_second: mb_per_unit * f.units_per_second,
            coordinator_cpu_ms_per_unit: f.coordinator_cpu_ms_per_unit,
            units_per_second: f.units_per_second,
        })
    };
    let compact = intake(Observations::Compact)?;
    let full = intake(Observations::Full)?;
    Ok(IntakeBench { units, seeds_per_unit, workers, compact, full })
}
