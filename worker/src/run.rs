//! The pull loop: lease a unit, run its episodes on K threads, write one shard, upload it while
//! the next unit runs.

use std::panic::AssertUnwindSafe;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU32, Ordering};
use std::time::{Duration, Instant};

use h2r_proto::v1 as pb;
use h2r_sim::episode::{EpisodeOptions, run_episode};
use h2r_sim::objects::ObjectSource;
use h2r_sim::scene::{Preset, SceneCache};
use h2r_storage::campaign::CampaignSpec;
use h2r_storage::record::{Episode, Observations, Provenance, VERSION, from_sim};
use h2r_storage::shard::{ShardMeta, ShardOptions, ShardWriter, UnitRange};
use tonic::Code;

use crate::client;
use crate::error::WorkerError;
use crate::policies::make_policy;

#[derive(Clone, Debug)]
pub struct WorkerConfig {
    pub target: client::Target,
    pub threads: usize,
    /// Where shards wait for upload: the worker makes a directory of its own in it, and removes
    /// only that (and `scratch` itself if it made it and it is left empty).
    pub scratch: PathBuf,
    /// Stop once the coordinator says every campaign is finished (else wait for more work).
    pub exit_when_drained: bool,
    pub hostname: String,
    /// Stream every shard through the coordinator, even where its lease offers an upload to
    /// the object store (a worker without the store's credentials or network path).
    pub stream_uploads: bool,
}

#[derive(Clone, Debug, Default)]
pub struct WorkerReport {
    pub units: u64,
    pub seeds: u64,
    pub duplicates: u64,
    pub failed: u64,
}

/// Runs until `stop` is set (the unit in hand is finished first) or, with
/// `exit_when_drained`, until there is no work left. Reconnects with backoff.
pub async fn run(cfg: WorkerConfig, stop: Arc<AtomicBool>) -> Result<WorkerReport, WorkerError> {
    // A configuration that cannot work is an error now, not a reason to retry forever.
    cfg.target.check()?;
    let scratch = cfg.scratch.clone();
    let made_scratch = !scratch.exists();
    let bad = |source| WorkerError::Scratch { path: scratch.clone(), source };
    std::fs::create_dir_all(&scratch).map_err(bad)?;
    // A directory no one else has (`keep`: not removed recursively when dropped).
    let own = tempfile::Builder::new().prefix("h2r-worker-").tempdir_in(&scratch).map_err(bad)?.keep();
    let cfg = WorkerConfig { scratch: own.clone(), ..cfg };
    let r = pull(&cfg, &stop).await;
    // Only what this worker made goes: its own directory once empty (a shard that was never
    // accepted stays there, and is named), then the scratch directory if it made that too.
    if let Err(e) = std::fs::remove_dir(&own) {
        tracing::warn!("{}: not removed ({e}): it holds shards that were not accepted", own.display());
    } else if made_scratch {
        let _ = std::fs::remove_dir(&scratch);
    }
    r
}

async fn pull(cfg: &WorkerConfig, stop: &Arc<AtomicBool>) -> Result<WorkerReport, WorkerError> {
    let mut report = WorkerReport::default();
    let mut backoff = Duration::from_millis(200);
    while !stop.load(Ordering::Relaxed) {
        match session(cfg, stop, &mut report).await {
            Ok(()) => return Ok(report),
            Err(Fatal(e)) => return Err(e),
            Err(Retry(e)) => {
                tracing::warn!("coordinator unreachable ({e}); retrying in {backoff:?}");
                tokio::time::sleep(backoff).await;
                backoff = (backoff * 2).min(Duration::from_secs(10));
            }
        }
    }
    Ok(report)
}

enum SessionError {
    /// The coordinator is away: reconnect.
    Retry(String),
    Fatal(WorkerError),
}
use SessionError::{Fatal, Retry};

fn classify(s: tonic::Status) -> SessionError {
    match s.code() {
        Code::Unavailable
        | Code::Unknown
        | Code::Cancelled
        | Code::DeadlineExceeded
        | Code::Aborted
        | Code::Internal
        // The coordinator could not store a shard (its disk is full): its trouble, not the unit's.
        | Code::ResourceExhausted => Retry(s.to_string()),
        _ => Fatal(WorkerError::Refused(s.message().to_string())),
    }
}

async fn session(
    cfg: &WorkerConfig,
    stop_flag: &Arc<AtomicBool>,
    report: &mut WorkerReport,
) -> Result<(), SessionError> {
    let stop: &AtomicBool = stop_flag;
    let mut c = client::worker(&cfg.target).await.map_err(|e| match e {
        WorkerError::Connect { .. } => Retry(e.to_string()),
        e => Fatal(e),
    })?;
    let reg = c
        .register(pb::RegisterRequest {
            hostname: cfg.hostname.clone(),
            threads: cfg.threads as u32,
            version: VERSION.into(),
        })
        .await
        .map_err(classify)?
        .into_inner();
    tracing::info!(worker = %reg.worker_id, "registered");
    let mut idle = Duration::from_millis(100);
    // The previous unit's upload runs while the next unit's episodes do, so that the episode
    // threads do not wait on the network and the coordinator's intake; at most one is in flight.
    let mut uploading: Option<tokio::task::JoinHandle<Result<Uploaded, SessionError>>> = None;
    let result = async {
        while !stop.load(Ordering::Relaxed) {
            let resp = match c.acquire(pb::AcquireRequest { worker_id: reg.worker_id.clone(), max_units: 1 }).await
            {
                Ok(r) => r.into_inner(),
                // A coordinator that does not know this id (its index rebuilt): register again.
                Err(s) if s.code() == Code::NotFound => return Err(Retry(s.message().to_string())),
                Err(s) => return Err(classify(s)),
            };
            let Some(lease) = resp.leases.into_iter().next() else {
                if let Some(u) = uploading.take() {
                    // The unit in flight may be the campaign's last: wait for it, then ask again.
                    finished(u.await, report)?;
                    continue;
                }
                if resp.drained && cfg.exit_when_drained {
                    return Ok(());
                }
                tokio::time::sleep(idle).await;
                idle = (idle * 2).min(Duration::from_secs(2));
                continue;
            };
            idle = Duration::from_millis(100);
            let produced = work(cfg, &mut c, &lease, reg.heartbeat_seconds, report).await?;
            if let Some(u) = uploading.take() {
                finished(u.await, report)?;
            }
            if let Some(Produced { path, sha256, bytes, beating }) = produced {
                let mut c = c.clone();
                let stop = stop_flag.clone();
                let direct = !cfg.stream_uploads;
                uploading = Some(tokio::spawn(async move {
                    let started = Instant::now();
                    let outcome = upload(&mut c, &lease, &path, &sha256, bytes, direct, &stop).await;
                    drop(beating);
                    let outcome = match outcome {
                        Ok(r) => Ok(r),
                        // Refused for good: counted by `finished`; the session goes on.
                        Err(Fatal(e)) => Err(e),
                        // Stopped before it was accepted: the shard stays in the scratch directory.
                        Err(retry) => {
                            tracing::error!(lease = %lease.lease_id, shard = %path.display(), "stopped before the shard was accepted; it is kept");
                            return Err(retry);
                        }
                    };
                    let _ = std::fs::remove_file(&path);
                    Ok(Uploaded { lease, outcome, seconds: started.elapsed().as_secs_f64() })
                }));
            }
        }
        Ok(())
    }
    .await;
    // Stopping or failing, the unit in flight is finished first (or its error reported).
    if let Some(u) = uploading.take() {
        finished(u.await, report)?;
    }
    result
}

/// An upload that got an answer (or was refused for good).
struct Uploaded {
    lease: pb::Lease,
    outcome: Result<pb::CompleteResponse, WorkerError>,
    seconds: f64,
}

/// Counts a finished upload; a coordinator that went away ends the session.
fn finished(
    joined: Result<Result<Uploaded, SessionError>, tokio::task::JoinError>,
    report: &mut WorkerReport,
) -> Result<(), SessionError> {
    let u = joined.map_err(|e| Fatal(WorkerError::Task(e.to_string())))??;
    let lease = &u.lease;
    let r = match u.outcome {
        Ok(r) => r,
        // Refused (unknown lease, a check failed): the unit goes back to the queue by expiry;
        // this worker goes on with other units.
        Err(e) => {
            tracing::error!(lease = %lease.lease_id, "upload refused: {e:#}");
            report.failed += 1;
            return Ok(());
        }
    };
    report.units += 1;
    if r.result == "duplicate" {
        report.duplicates += 1;
    } else {
        report.seeds += lease.seed_end - lease.seed_start;
    }
    tracing::info!(
        campaign = %lease.campaign,
        unit = lease.unit,
        seeds = lease.seed_end - lease.seed_start,
        result = %r.result,
        upload_seconds = u.seconds,
        "unit uploaded"
    );
    Ok(())
}

/// The whole campaign a lease is a unit of, as the shard records it for `index rebuild`.
fn spec_of(l: &pb::Lease) -> CampaignSpec {
    CampaignSpec {
        name: l.campaign.clone(),
        preset: l.preset.clone(),
        planner: l.planner.clone(),
        planner_params: l.planner_params.clone(),
        seed_start: l.campaign_seed_start,
        seed_end: l.campaign_seed_end,
        unit_size: l.unit_size,
        observations: observations_of(l),
    }
}

/// What the lease's campaign stores of the clouds (a coordinator from before the choice
/// sends nothing: its campaigns were full; an unknown name is kept full, losing nothing).
fn observations_of(l: &pb::Lease) -> Observations {
    Observations::parse(&l.observations).unwrap_or_else(Observations::legacy)
}

/// A lease's heartbeats, which stop when this is dropped.
struct Beating(tokio::task::JoinHandle<()>);

impl Drop for Beating {
    fn drop(&mut self) {
        self.0.abort();
    }
}

/// Heartbeats `lease_id` every `heartbeat_s` seconds, with the seeds done so far.
fn heartbeats(mut c: client::Worker, lease_id: String, heartbeat_s: u32, done: Arc<AtomicU32>) -> Beating {
    Beating(tokio::spawn(async move {
        let mut tick = tokio::time::interval(Duration::from_secs(u64::from(heartbeat_s.max(1))));
        tick.tick().await;
        loop {
            tick.tick().await;
            let r = c
                .heartbeat(pb::HeartbeatRequest {
                    lease_id: lease_id.clone(),
                    seeds_done: done.load(Ordering::Relaxed),
                })
                .await;
            match r {
                Ok(r) if r.get_ref().lost => {
                    tracing::warn!(lease = %lease_id, "lease lost; finishing anyway (the coordinator decides)")
                }
                Ok(_) => {}
                Err(e) => tracing::warn!(lease = %lease_id, "heartbeat failed: {}", e.message()),
            }
        }
    }))
}

/// A unit's shard, written and waiting for upload; its lease is heartbeaten until it is
/// answered, however long the previous unit's upload takes.
struct Produced {
    path: PathBuf,
    sha256: String,
    bytes: u64,
    beating: Beating,
}

/// One leased unit's episodes, with heartbeats, written to a shard in the scratch directory;
/// `None` when the unit failed (and was reported failed).
async fn work(
    cfg: &WorkerConfig,
    c: &mut client::Worker,
    lease: &pb::Lease,
    heartbeat_s: u32,
    report: &mut WorkerReport,
) -> Result<Option<Produced>, SessionError> {
    let started = Instant::now();
    let done = Arc::new(AtomicU32::new(0));
    let beating = heartbeats(c.clone(), lease.lease_id.clone(), heartbeat_s, done.clone());
    let path = cfg.scratch.join(format!("{}-{:08}-{}.mcap", lease.campaign, lease.unit, lease.lease_id));
    let (threads, l, p, d) = (cfg.threads, lease.clone(), path.clone(), done.clone());
    let result = tokio::task::spawn_blocking(move || produce(&l, threads, &p, &d)).await;
    let result = result.unwrap_or_else(|e| Err(format!("episode pool panicked: {e}")));
    match result {
        Ok((sha256, bytes)) => {
            tracing::debug!(lease = %lease.lease_id, seconds = started.elapsed().as_secs_f64(), "unit produced");
            Ok(Some(Produced { path, sha256, bytes, beating }))
        }
        Err(error) => {
            drop(beating);
            tracing::error!(lease = %lease.lease_id, "unit failed: {error}");
            report.failed += 1;
            let _ = std::fs::remove_file(&path);
            c.fail(pb::FailRequest { lease_id: lease.lease_id.clone(), error }).await.map_err(classify)?;
            Ok(None)
        }
    }
}

/// Tries after a stop before an unaccepted shard is left in the scratch directory.
const TRIES_AFTER_STOP: u32 = 3;

/// Streams the shard until the coordinator answers it: through transport errors and a
/// coordinator that cannot store it (a full disk), while the caller heartbeats the lease, so
/// that the wait costs the unit no attempt (the coordinator's fencing makes a repeat harmless).
/// Gives up on a refusal, or a few tries after `stop`.
async fn upload(
    c: &mut client::Worker,
    lease: &pb::Lease,
    path: &Path,
    sha256: &str,
    bytes: u64,
    direct: bool,
    stop: &AtomicBool,
) -> Result<pb::CompleteResponse, SessionError> {
    let data = h2r_proto::Bytes::from(
        std::fs::read(path)
            .map_err(|source| Fatal(WorkerError::Shard { path: path.to_path_buf(), source }))?,
    );
    let mut header = pb::CompleteHeader {
        lease_id: lease.lease_id.clone(),
        sha256: sha256.into(),
        bytes,
        ..Default::default()
    };
    if direct && !lease.upload_key.is_empty() {
        match upload_to_store(lease, data.clone()).await {
            Ok((e_tag, md5)) => {
                header.object_key = lease.upload_key.clone();
                header.e_tag = e_tag;
                header.md5 = md5;
            }
            Err(e) => {
                tracing::warn!(lease = %lease.lease_id, "uploading to {} failed ({e}); streaming the shard instead", lease.store_url)
            }
        }
    }
    let mut delay = Duration::from_millis(200);
    let mut after_stop = 0;
    loop {
        let mut chunks =
            vec![pb::CompleteChunk { part: Some(pb::complete_chunk::Part::Header(header.clone())) }];
        if header.object_key.is_empty() {
            chunks.extend((0..data.len()).step_by(h2r_proto::CHUNK_BYTES).map(|i| {
                let d = data.slice(i..(i + h2r_proto::CHUNK_BYTES).min(data.len()));
                pb::CompleteChunk { part: Some(pb::complete_chunk::Part::Data(d)) }
            }));
        }
        match c.complete(tokio_stream::iter(chunks)).await {
            Ok(r) => break Ok(r.into_inner()),
            Err(s) => match classify(s) {
                Retry(e) => {
                    if stop.load(Ordering::Relaxed) {
                        after_stop += 1;
                        if after_stop > TRIES_AFTER_STOP {
                            break Err(Retry(format!("stopped; the upload was not accepted: {e}")));
                        }
                    }
                    tracing::warn!(lease = %lease.lease_id, "upload not accepted yet ({e}); keeping the shard, retrying in {delay:?}");
                    tokio::time::sleep(delay).await;
                    delay = (delay * 2).min(Duration::from_secs(10));
                }
                fatal => break Err(fatal),
            },
        }
    }
}

/// Puts the shard at the lease's upload key with this worker's own credentials (`AWS_*`);
/// returns the store's tag for it and the bytes' hex MD5.
async fn upload_to_store(lease: &pb::Lease, data: h2r_proto::Bytes) -> Result<(String, String), String> {
    use md5::Digest;
    let md5 = hex::encode(md5::Md5::digest(&data));
    let store = h2r_storage::store::Store::open(&lease.store_url).map_err(|e| e.to_string())?;
    let object = store.put(&lease.upload_key, data).await.map_err(|e| e.to_string())?;
    Ok((object.e_tag, md5))
}

/// The process's recent objects: consecutive seeds share their object (20 trajectories each),
/// so a unit and the next few reuse what the last built, across the workers of `generate` too.
static SCENES: std::sync::LazyLock<SceneCache> =
    std::sync::LazyLock::new(|| SceneCache::new(ObjectSource::Procedural));

/// Runs the unit's episodes on `threads` threads and writes them, in seed order, to `path`.
fn produce(
    lease: &pb::Lease,
    threads: usize,
    path: &Path,
    done: &AtomicU32,
) -> Result<(String, u64), String> {
    let preset = Preset::by_name(&lease.preset).map_err(|e| e.to_string())?;
    make_policy(&lease.planner, &lease.planner_params).map_err(|e| e.to_string())?;
    let seeds: Vec<u64> = (lease.seed_start..lease.seed_end).collect();
    let episodes = h2r_sim::batch::par_try_map(&seeds, threads, &|&seed| {
        let r = std::panic::catch_unwind(AssertUnwindSafe(|| episode(&SCENES, &preset, lease, seed)))
            .unwrap_or_else(|p| {
                let msg = p
                    .downcast_ref::<String>()
                    .cloned()
                    .or_else(|| p.downcast_ref::<&str>().map(|s| s.to_string()));
                Err(format!("seed {seed}: panic: {}", msg.unwrap_or_default()))
            });
        done.fetch_add(1, Ordering::Relaxed);
        r
    })?;
    let meta = ShardMeta {
        campaign: lease.campaign.clone(),
        writer: "h2r worker".into(),
        spec: Some(spec_of(lease)),
        unit: Some(UnitRange { index: lease.unit, seed_start: lease.seed_start, seed_end: lease.seed_end }),
        observations: observations_of(lease),
    };
    let mut w = ShardWriter::create(path, meta, &ShardOptions::default()).map_err(|e| e.to_string())?;
    for e in &episodes {
        w.append(e).map_err(|e| e.to_string())?;
    }
    let info = w.finish().map_err(|e| e.to_string())?;
    Ok((info.sha256, info.bytes))
}

fn episode(scenes: &SceneCache, preset: &Preset, lease: &pb::Lease, seed: u64) -> Result<Episode, String> {
    let scene = Arc::new(scenes.scene(preset, seed).map_err(|e| format!("seed {seed}: {e}"))?);
    let (mut policy, params) =
        make_policy(&lease.planner, &lease.planner_params).map_err(|e| e.to_string())?;
    let opts = EpisodeOptions::default();
    let t = Instant::now();
    let r = run_episode(scene.clone(), policy.as_mut(), &opts);
    let prov = Provenance {
        campaign: lease.campaign.clone(),
        planner_params_json: params,
        wall_time_s: t.elapsed().as_secs_f64(),
    };
    Ok(from_sim(&scene, &r, &opts.config, &prov))
}
