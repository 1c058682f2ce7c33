//! `h2r episode`: one simulated handover episode and its outcome.

use std::sync::Arc;
use std::time::Instant;

use anyhow::bail;
use h2r_sim::episode::{EpisodeOptions, run_episode};
use h2r_sim::expert::{Expert, ExpertParams, Variant};
use h2r_sim::policy::{Idle, Policy};
use h2r_sim::scripted::ScriptedGrasp;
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
    #[arg(long, value_enum, default_value_t)]
    format: Format,
}

#[derive(Serialize)]
struct Report {
    seed: u64,
    benchmark: String,
    split: &'static str,
    planner: String,
    status: &'static str,
    status_code: u8,
    /// The physics frame at which the outcome was decided.
    frame: u64,
    time_s: f64,
    frames: u64,
    steps: u32,
    release: Option<&'static str>,
    release_frame: Option<u64>,
    /// The robot link that touched the human, for a human-contact outcome.
    contact_link: Option<&'static str>,
    object_family: &'static str,
    wall_ms: f64,
}

pub fn make_policy(name: &str) -> anyhow::Result<Box<dyn Policy>> {
    if let Some(variant) = Variant::parse(name) {
        return Ok(Box::new(Expert::new(ExpertParams { variant, ..Default::default() })));
    }
    match name {
        "scripted" => Ok(Box::new(ScriptedGrasp::default())),
        "idle" => Ok(Box::new(Idle)),
        other => bail!(
            "--planner '{other}': unknown planner (known: landmark, dense, destination, dense-foresight, sparse, scripted, idle)"
        ),
    }
}

pub fn run(a: Args) -> anyhow::Result<()> {
    let mut policy = make_policy(&a.planner)?;
    let (preset, scene) = a.scene.synthesize()?;
    let scene = Arc::new(scene);
    let start = Instant::now();
    let r =
        run_episode(scene.clone(), policy.as_mut(), &EpisodeOptions { record: false, ..Default::default() });
    let wall_ms = start.elapsed().as_secs_f64() * 1e3;
    let rep = Report {
        seed: a.scene.seed,
        benchmark: preset.name.clone(),
        split: scene.index.split.name(),
        planner: r.policy.clone(),
        status: r.outcome.status.name(),
        status_code: r.outcome.status.code(),
        frame: r.outcome.frame,
        time_s: r.time_s,
        frames: r.frames,
        steps: r.steps,
        release: r.release.map(|(why, _)| match why {
            h2r_sim::world::Release::Pads => "pads",
            h2r_sim::world::Release::RobotContact => "robot_contact",
            h2r_sim::world::Release::Drift => "drift",
        }),
        release_frame: r.release.map(|(_, f)| f),
        contact_link: r.human_contact_link.map(|l| l.name()),
        object_family: scene.object.family.name(),
        wall_ms,
    };
    match a.format {
        Format::Json => print_json(&rep),
        Format::Text => {
            println!(
                "scene {} ({}, {}): {} (code {}) at {:.3} s after {} steps, planner {}, {:.0} ms wall",
                rep.seed,
                rep.benchmark,
                rep.split,
                rep.status,
                rep.status_code,
                rep.time_s,
                rep.steps,
                rep.planner,
                rep.wall_ms
            );
            Ok(())
        }
    }
}
