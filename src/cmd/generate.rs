//! `h2r generate`: the embedded default. A coordinator on a loopback port and K workers in one
//! process, writing into `--out`; run again, it resumes where it stopped.

use std::io::IsTerminal;
use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use anyhow::{Context, bail};
use h2r_proto::v1 as pb;
use h2r_storage::index::{Filter, Index};
use serde::Serialize;

use super::service::{LocalCoordinator, cores, scratch_dir, signalled, status_json};
use crate::output::{Format, print_json};

/// The campaign `generate` runs in its directory.
pub const CAMPAIGN: &str = "generate";

#[derive(clap::Args, Debug)]
pub struct Args {
    /// The data directory to write (created if needed; resumed if it holds this campaign).
    #[arg(long)]
    out: PathBuf,
    /// Half-open seed range A..B (scene ids of the preset).
    #[arg(long, default_value = "0..64")]
    seeds: String,
    #[arg(long, default_value = "t0")]
    benchmark: String,
    #[arg(long, default_value = "landmark")]
    planner: String,
    /// The expert's parameters as a JSON object (missing keys at their defaults).
    #[arg(long, default_value = "{}")]
    planner_params: String,
    /// Worker tasks, one episode thread each (default: all cores).
    #[arg(long)]
    workers: Option<usize>,
    /// Seeds per work unit (and shard). Default: a 64th of the seeds, 1 to 32, so that small
    /// runs keep every worker busy to the end.
    #[arg(long)]
    unit_size: Option<u64>,
    /// What shards store of each step's point cloud: `compact` (none; readers re-render each
    /// cloud exactly from the scene and the poses) or `full` (every cloud, for viewers).
    #[arg(long, default_value = "compact", value_parser = super::parse_observations)]
    observations: h2r_storage::record::Observations,
    #[arg(long, value_enum, default_value_t)]
    format: Format,
}

#[derive(Serialize)]
struct Report {
    out: String,
    campaign: String,
    seeds: u64,
    done: u64,
    parked: u64,
    episodes_indexed: u64,
    success_rate: f64,
    shards: u64,
    shard_bytes: u64,
    seconds: f64,
    seeds_per_second: f64,
}

pub fn run(a: Args) -> anyhow::Result<()> {
    let range = crate::seeds::parse_range(&a.seeds)?;
    h2r_sim::scene::Preset::by_name(&a.benchmark).with_context(|| format!("--benchmark {}", a.benchmark))?;
    h2r_worker::policies::make_policy(&a.planner, &a.planner_params).map_err(|e| {
        anyhow::anyhow!("--planner {} --planner-params '{}': {e}", a.planner, a.planner_params)
    })?;
    let workers = a.workers.unwrap_or_else(cores);
    if workers == 0 {
        bail!("--workers must be at least 1");
    }
    let unit_size = a.unit_size.unwrap_or(((range.end - range.start) / 64).clamp(1, 32));
    if unit_size == 0 {
        bail!("--unit-size must be at least 1");
    }
    std::fs::create_dir_all(&a.out).with_context(|| format!("--out {}", a.out.display()))?;
    super::block_on_multi(async move {
        let local = LocalCoordinator::start(a.out.clone(), true).await?;
        let url = local.url.clone();
        let mut admin = local.admin.clone();
        let spec = pb::CampaignSpec {
            name: CAMPAIGN.into(),
            preset: a.benchmark.clone(),
            planner: a.planner.clone(),
            planner_params: a.planner_params.clone(),
            seed_start: range.start,
            seed_end: range.end,
            unit_size,
            observations: a.observations.name().into(),
        };
        admin.create_campaign(pb::CreateCampaignRequest { spec: Some(spec) }).await.map_err(|s| {
            anyhow::anyhow!(
                "--out {}: {} (use a new --out for a different campaign)",
                a.out.display(),
                s.message()
            )
        })?;
        let stop = Arc::new(AtomicBool::new(false));
        {
            let stop = stop.clone();
            tokio::spawn(async move {
                signalled().await;
                eprintln!("stopping: finishing the units in hand; run again to resume");
                stop.store(true, Ordering::Relaxed);
            });
        }
        let start = Instant::now();
        let mut tasks = Vec::new();
        for i in 0..workers {
            let cfg = h2r_worker::WorkerConfig {
                target: h2r_worker::client::Target { url: url.clone(), ..Default::default() },
                threads: 1,
                scratch: scratch_dir(&a.out, i),
                exit_when_drained: true,
                hostname: format!("generate-{i}"),
                stream_uploads: true,
            };
            tasks.push(tokio::spawn(h2r_worker::run(cfg, stop.clone())));
        }
        let bar = std::io::stderr().is_terminal().then(|| {
            let b = indicatif::ProgressBar::new(range.end - range.start);
            b.set_style(
                indicatif::ProgressStyle::with_template("{bar:40} {pos}/{len} seeds  {per_sec}  eta {eta}")
                    .expect("a valid template"),
            );
            b
        });
        while !tasks.iter().all(|t| t.is_finished()) {
            tokio::time::sleep(Duration::from_millis(250)).await;
            if let Some(b) = &bar
                && let Ok(r) = admin.status(pb::StatusRequest { campaign: CAMPAIGN.into() }).await
                && let Some(c) = r.into_inner().campaigns.first()
            {
                b.set_position(c.seeds.as_ref().map(|s| s.done).unwrap_or(0));
            }
        }
        if let Some(b) = bar {
            b.finish_and_clear();
        }
        for t in tasks {
            t.await.context("worker task")??;
        }
        let st = admin
            .status(pb::StatusRequest { campaign: CAMPAIGN.into() })
            .await
            .map_err(|s| anyhow::anyhow!("{}", s.message()))?;
        let st = status_json(st.into_inner());
        local.stop().await?;
        // The workers removed their own directories; what is left empty goes.
        for i in 0..workers {
            let _ = std::fs::remove_dir(scratch_dir(&a.out, i));
        }
        let _ = std::fs::remove_dir(a.out.join(".scratch"));
        let c = &st.campaigns[0];
        let index = Index::open_existing(&a.out).await?;
        let stats = index.stats(&Filter { campaign: Some(CAMPAIGN.into()), ..Default::default() }).await?;
        index.close().await;
        let seconds = start.elapsed().as_secs_f64();
        let rep = Report {
            out: a.out.display().to_string(),
            campaign: CAMPAIGN.into(),
            seeds: c.seeds.total,
            done: c.seeds.done,
            parked: c.seeds.parked,
            episodes_indexed: stats.episodes,
            success_rate: stats.success_rate,
            shards: stats.shards,
            shard_bytes: stats.shard_bytes,
            seconds,
            seeds_per_second: stats.episodes as f64 / seconds,
        };
        if a.format == Format::Json {
            print_json(&rep)?;
        } else {
            println!(
                "{}: {}/{} seeds done ({} parked), {} episodes indexed in {} shards ({:.1} MiB), success {:.1} %, {:.1} s",
                rep.out,
                rep.done,
                rep.seeds,
                rep.parked,
                rep.episodes_indexed,
                rep.shards,
                rep.shard_bytes as f64 / 1048576.0,
                100.0 * rep.success_rate,
                rep.seconds
            );
        }
        if rep.parked > 0 {
            bail!("{} seeds are parked after repeated failures (see `h2r status`)", rep.parked);
        }
        if rep.done < rep.seeds && stop.load(Ordering::Relaxed) {
            bail!(
                "interrupted: {} of {} seeds done; run the same command again to resume",
                rep.done,
                rep.seeds
            );
        }
        Ok(())
    })
}
