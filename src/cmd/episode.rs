//! `h2r episode`: one simulated handover episode and its outcome.

use std::sync::Arc;
use std::time::Instant;

use anyhow::{Context, bail};
use h2r_sim::episode::{EpisodeOptions, EpisodeResult, run_episode};
use h2r_sim::policy::Policy;
use h2r_storage::record::{Provenance, from_sim, release_name};
use h2r_storage::shard::{ShardMeta, ShardOptions, ShardWriter};
use serde::Serialize;

use crate::output::{Format, print_json};

#[derive(clap::Args, Debug)]
pub struct Args {
    #[command(flatten)]
    scene: super::SceneArgs,
    /// Who drives the robot: the expert's `landmark`, `dense`, `destination`,
    /// `dense-foresight` or `sparse` planning, `scripted` (a scripted grasp from the true
    /// object pose, for tests) or `idle` (never moves).
    #[arg(long, default_value = "landmark")]
    planner: String,
    /// The expert's parameters as a JSON object (missing keys at their defaults).
    #[arg(long, default_value = "{}")]
    planner_params: String,
    /// Write the episode, every step with its point cloud, as a one-episode MCAP shard.
    #[arg(long, value_name = "FILE.mcap")]
    record: Option<std::path::PathBuf>,
    /// What the recorded shard stores of each step's point cloud: `compact` (none; readers re-render each
    /// cloud exactly from the scene and the poses) or `full` (every cloud, for viewers).
    #[arg(long, default_value = "compact", value_parser = super::parse_observations)]
    observations: h2r_storage::record::Observations,

    #[arg(long, value_enum, default_value_t)]
    format: Format,
}

#[derive(Serialize)]
struct Report {
    seed: u64,
    benchmark: String,
    split: &'static str,
    planner: String,
    #[serde(flatten)]
    outcome: OutcomeFields,
    object_family: &'static str,
    wall_ms: f64,
    /// The shard written by `--record`.
    record: Option<Recorded>,
}

/// How an episode ended, as `h2r episode` and the `--episodes` lines of the closed-loop
/// benchmarks report it.
#[derive(Serialize)]
pub struct OutcomeFields {
    pub status: &'static str,
    pub status_code: u8,
    /// The physics frame at which the outcome was decided.
    pub frame: u64,
    pub time_s: f64,
    pub frames: u64,
    pub steps: u32,
    pub release: Option<&'static str>,
    pub release_frame: Option<u64>,
    /// The robot link that touched the human, for a human-contact outcome.
    pub contact_link: Option<&'static str>,
}

impl OutcomeFields {
    pub fn of(r: &EpisodeResult) -> OutcomeFields {
        OutcomeFields {
            status: r.outcome.status.name(),
            status_code: r.outcome.status.code(),
            frame: r.outcome.frame,
            time_s: r.time_s,
            frames: r.frames,
            steps: r.steps,
            release: r.release.map(|(why, _)| release_name(why)),
            release_frame: r.release.map(|(_, f)| f),
            contact_link: r.human_contact_link.map(|l| l.name()),
        }
    }
}

#[derive(Serialize)]
struct Recorded {
    path: String,
    bytes: u64,
    sha256: String,
}

/// The policy called `name` with `params` (JSON), and its parameters as recorded.
pub fn make_policy(name: &str, params: &str) -> anyhow::Result<(Box<dyn Policy>, String)> {
    h2r_worker::policies::make_policy(name, params)
        .map_err(|e| anyhow::anyhow!("--planner '{name}' --planner-params '{params}': {e}"))
}

pub fn run(a: Args) -> anyhow::Result<()> {
    let (mut policy, params) = make_policy(&a.planner, &a.planner_params)?;
    let (preset, scene) = a.scene.synthesize()?;
    if let Some(p) = &a.record {
        check_record_path(p)?;
    }
    let scene = Arc::new(scene);
    let start = Instant::now();
    let opts = EpisodeOptions { record: a.record.is_some(), ..Default::default() };
    let r = run_episode(scene.clone(), policy.as_mut(), &opts);
    let wall_ms = start.elapsed().as_secs_f64() * 1e3;
    let record = match &a.record {
        None => None,
        Some(path) => {
            let prov = Provenance {
                campaign: String::new(),
                planner_params_json: params,
                wall_time_s: wall_ms / 1e3,
            };
            let ep = from_sim(&scene, &r, &opts.config, &prov);
            let meta = ShardMeta {
                campaign: String::new(),
                writer: "h2r episode".into(),
                spec: None,
                unit: None,
                observations: a.observations,
            };
            let mut w = ShardWriter::create(path, meta, &ShardOptions::default())
                .with_context(|| format!("--record {}", path.display()))?;
            w.append(&ep)?;
            let info = w.finish()?;
            Some(Recorded { path: path.display().to_string(), bytes: info.bytes, sha256: info.sha256 })
        }
    };
    let rep = Report {
        seed: a.scene.seed,
        benchmark: preset.name.clone(),
        split: scene.index.split.name(),
        planner: r.policy.clone(),
        outcome: OutcomeFields::of(&r),
        object_family: scene.object.family.name(),
        wall_ms,
        record,
    };
    match a.format {
        Format::Json => print_json(&rep),
        Format::Text => {
            println!(
                "scene {} ({}, {}): {} (code {}) at {:.3} s after {} steps, planner {}, {:.0} ms wall",
                rep.seed,
                rep.benchmark,
                rep.split,
                rep.outcome.status,
                rep.outcome.status_code,
                rep.outcome.time_s,
                rep.outcome.steps,
                rep.planner,
                rep.wall_ms
            );
            if let Some(r) = &rep.record {
                println!("recorded {} ({} bytes, sha256 {})", r.path, r.bytes, r.sha256);
            }
            Ok(())
        }
    }
}

/// Refuses a record path before minutes of simulation are spent, not after.
fn check_record_path(p: &std::path::Path) -> anyhow::Result<()> {
    if p.extension().is_none_or(|e| e != "mcap") {
        bail!("--record {}: the file name must end in .mcap", p.display());
    }
    crate::output::check_new_file(p, "--record")
}
