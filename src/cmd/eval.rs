//! `h2r eval`: a policy in closed loop on a benchmark's scenes, scored with the same metrics and
//! the same report as `h2r bench expert`, so the two compare line by line.

use std::path::PathBuf;
use std::sync::Arc;
use std::time::Instant;

use anyhow::Context;
use clap::ValueEnum;
use h2r_sim::batch::run_scenes;
use h2r_sim::config::SimConfig;
use h2r_sim::episode::EpisodeOptions;
use h2r_sim::policy::Policy;
use h2r_sim::scripted::ScriptedGrasp;
use h2r_trainer::policy::{CAGE_FAR, GraspTrigger, LearnedPolicy, StraightAtObject};
use h2r_trainer::train;

use super::bench_expert::{EpisodesArg, SceneSetArgs, print_table, progress_bar, report};
use crate::output::{Format, print_json};

#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, ValueEnum)]
pub enum Which {
    /// The network in --model.
    #[default]
    Model,
    /// The trivial baseline: straight at the object's centre, same grasp trigger.
    Straight,
    /// The privileged scripted grasp of `h2r episode --planner scripted` (a check of the scorer).
    Scripted,
}

#[derive(clap::Args, Debug)]
pub struct Args {
    /// A model directory written by `h2r train`.
    #[arg(long)]
    model: Option<PathBuf>,
    #[arg(long, value_enum, default_value_t)]
    policy: Which,
    /// Far edge (hand-frame z, metres) of the grasp trigger's box; the paper's is 0.11, which
    /// in this simulator closes about 2.5 cm short of the expert's grasps (`docs/training.md`).
    #[arg(long, default_value_t = CAGE_FAR)]
    cage_far: f32,
    #[command(flatten)]
    scenes: SceneSetArgs,
    #[command(flatten)]
    episodes: EpisodesArg,
    #[arg(long, value_enum, default_value_t)]
    format: Format,
}

pub fn run(a: Args) -> anyhow::Result<()> {
    let (preset, ids, threads) = a.scenes.resolve()?;
    if a.policy == Which::Model && a.model.is_none() {
        anyhow::bail!("--model MODEL_DIR is required (or --policy straight or scripted for a baseline)");
    }
    if !(a.cage_far > 0.07 && a.cage_far <= 0.2) {
        anyhow::bail!(
            "--cage-far {}: must be above 0.07 and at most 0.2 (metres along the hand's z)",
            a.cage_far
        );
    }
    a.episodes.check()?;
    let trigger = GraspTrigger { far: a.cage_far };
    let device = train::device();
    let learned = match (a.policy, &a.model) {
        (Which::Model, Some(dir)) => {
            let (ck, params) =
                train::load(dir, &device).with_context(|| format!("--model {}", dir.display()))?;
            Some((ck.model, Arc::new(params)))
        }
        _ => None,
    };
    let make = || -> Box<dyn Policy> {
        match (a.policy, &learned) {
            (Which::Model, Some((cfg, params))) => {
                Box::new(LearnedPolicy::new(cfg.clone(), params.clone(), device.clone(), trigger))
            }
            (Which::Scripted, _) => Box::new(ScriptedGrasp::default()),
            _ => Box::new(StraightAtObject { trigger }),
        }
    };
    let cfg = SimConfig::default();
    let opts = EpisodeOptions { config: cfg.clone(), record: false };
    let bar = progress_bar(ids.len());
    let start = Instant::now();
    let results = run_scenes(&preset, &ids, threads, &opts, &make, &|_, _| (), &|| {
        if let Some(b) = &bar {
            b.inc(1);
        }
    })?;
    if let Some(b) = bar {
        b.finish_and_clear();
    }
    a.episodes.write(&a.scenes, &results, &|_| None)?;
    let name = make().name();
    let rep = report(
        &results,
        &cfg,
        &preset.name,
        &name,
        a.scenes.split.clone(),
        start.elapsed().as_secs_f64(),
        threads,
    );
    match a.format {
        Format::Json => print_json(&rep),
        Format::Text => {
            print_table(&rep);
            Ok(())
        }
    }
}
