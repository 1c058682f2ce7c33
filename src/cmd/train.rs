//! `h2r train`: learn the forecast-aided point-cloud policy from a data directory's episodes.

use std::io::IsTerminal;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Instant;

use anyhow::Context;
use h2r_sim::expert::ExpertParams;
use h2r_sim::scene::{Preset, Split};
use h2r_trainer::config::{LrSchedule, ModelConfig, Target, TrainConfig};
use h2r_trainer::dagger::{self, Collect};
use h2r_trainer::dataset::Dataset;
use h2r_trainer::flow::Features;
use h2r_trainer::policy::GraspTrigger;
use h2r_trainer::train::{self, TrainRequest};
use serde::Serialize;

use crate::output::{Format, print_json};

pub const DEFAULT_QUERY: &str = "split=train,status=success";

#[derive(clap::Args, Debug)]
pub struct Args {
    /// The data directory (index.sqlite and shards/).
    #[arg(long)]
    data: PathBuf,
    /// The model directory (checkpoints, config.json, losses.csv, loss.png).
    #[arg(long)]
    out: PathBuf,
    /// Which episodes: KEY=VALUE[,...] with the keys of `h2r index query` (campaign, split,
    /// status, planner, benchmark, family, min-time, max-time).
    #[arg(long, default_value = DEFAULT_QUERY)]
    query: String,
    /// Network size: small (trains on a CPU) or paper (the paper's PointNet++, for a GPU).
    #[arg(long, default_value = "small")]
    config: String,
    #[arg(long, default_value_t = 2000)]
    iterations: u64,
    #[arg(long, default_value_t = 256)]
    batch: usize,
    #[arg(long, default_value_t = 1e-3)]
    lr: f64,
    /// How the rate falls over the run: cosine (from --lr to zero at the last iteration) or
    /// constant (the paper's text names no schedule).
    #[arg(long, value_enum, default_value_t = Schedule::Cosine)]
    lr_schedule: Schedule,
    /// Ablation: position and label only (no ICP flow).
    #[arg(long)]
    no_flow: bool,
    /// Ablation: no prediction head and loss.
    #[arg(long)]
    no_prediction: bool,
    /// Also feed the end effector's last 3 measured motions to the network (not in the paper).
    #[arg(long)]
    proprioception: bool,
    /// Normalise the global and fully connected layers' activations across channels before
    /// each ReLU (not in the paper's text; its PointNet++ uses batch norm).
    #[arg(long)]
    layer_norm: bool,
    /// With --proprioception: the share of training samples whose past motions are hidden.
    #[arg(long, default_value_t = 0.0, requires = "proprioception")]
    proprio_dropout: f32,
    /// DAgger rounds after the first training: each runs the policy on a share of
    /// --dagger-seeds with the expert labelling the states it reaches, adds them to the data
    /// (in memory) and trains --dagger-iterations more.
    #[arg(long, default_value_t = 0, requires = "dagger_seeds")]
    dagger_rounds: usize,
    /// The benchmark's train-split scenes for DAgger (A..B: the split's i-th scenes), shared
    /// equally among the rounds.
    #[arg(long)]
    dagger_seeds: Option<String>,
    /// Iterations per DAgger round (default: --iterations).
    #[arg(long)]
    dagger_iterations: Option<u64>,
    /// The benchmark the DAgger scenes come from.
    #[arg(long, default_value = "t0")]
    benchmark: String,
    /// What the action head learns: step (the expert's next motion, the paper's) or grasp
    /// (where the expert's gripper closes, in the current hand frame; the policy goes there
    /// through the expert's stand-off).
    #[arg(long, value_enum, default_value_t = TargetArg::Step)]
    target: TargetArg,
    /// Ablation: stack the past 3 clouds instead of flow.
    #[arg(long, conflicts_with = "no_flow")]
    frame_stack: bool,
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Threads assembling batches (the network uses the cores it finds as well).
    #[arg(long, default_value_t = 1)]
    loader_threads: usize,
    /// Threads reading and preparing the episodes at start.
    #[arg(long)]
    read_threads: Option<usize>,
    #[arg(long, default_value_t = 500)]
    checkpoint_every: u64,
    /// Continue the checkpoint in --out (up to --iterations in all).
    #[arg(long)]
    resume: bool,
    #[arg(long, value_enum, default_value_t)]
    format: Format,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
enum TargetArg {
    Step,
    Grasp,
}

#[derive(Clone, Copy, Debug, clap::ValueEnum)]
enum Schedule {
    Constant,
    Cosine,
}

impl From<Schedule> for LrSchedule {
    fn from(s: Schedule) -> LrSchedule {
        match s {
            Schedule::Constant => LrSchedule::Constant,
            Schedule::Cosine => LrSchedule::Cosine,
        }
    }
}

#[derive(Serialize)]
struct Round {
    round: usize,
    scenes: usize,
    /// The policy's successes on the round's scenes before it learnt from them.
    successes: usize,
    samples: usize,
    collect_seconds: f64,
}

#[derive(Serialize)]
struct Summary {
    model: String,
    iterations: u64,
    episodes: usize,
    samples: usize,
    loss: Option<f64>,
    action_loss: Option<f64>,
    prediction_loss: Option<f64>,
    load_seconds: f64,
    train_seconds: f64,
    samples_per_second: f64,
    dagger: Vec<Round>,
}

/// The episodes of `query` in `data` (at most `limit`), read and prepared on `threads` threads.
pub fn load_dataset(data: &Path, query: &str, limit: Option<u64>, threads: usize) -> anyhow::Result<Dataset> {
    let rows = super::index::query_rows(data, query, limit)?;
    Dataset::load(data, &rows, threads)
        .with_context(|| format!("--data {} --query '{query}'", data.display()))
}

pub fn cores() -> usize {
    std::thread::available_parallelism().map_or(1, |n| n.get())
}

pub fn run(a: Args) -> anyhow::Result<()> {
    let mut model = ModelConfig::by_name(&a.config)
        .with_context(|| format!("--config '{}': expected small or paper", a.config))?;
    if a.no_flow {
        model.features = Features::NoFlow;
    }
    if a.frame_stack {
        model.features = Features::FrameStack;
    }
    if a.no_prediction {
        model.prediction_steps = 0;
    }
    if a.proprioception {
        model.proprioception = true;
    }
    if a.layer_norm {
        model.layer_norm = true;
    }
    model.target = match a.target {
        TargetArg::Step => Target::Step,
        TargetArg::Grasp => Target::Grasp,
    };
    if model.target == Target::Grasp && a.dagger_rounds > 0 {
        // The shadowing expert labels states with its next step, not with a grasp.
        anyhow::bail!(
            "--dagger-rounds: DAgger relabels with the expert's next step; use it with --target step"
        );
    }
    if a.batch == 0 {
        anyhow::bail!("--batch must be at least 1");
    }
    if !(0.0..=1.0).contains(&a.proprio_dropout) {
        anyhow::bail!("--proprio-dropout {}: expected a share between 0 and 1", a.proprio_dropout);
    }
    if !(a.lr.is_finite() && a.lr > 0.0) {
        anyhow::bail!("--lr {}: expected a positive number", a.lr);
    }
    let cfg = TrainConfig {
        iterations: a.iterations,
        batch: a.batch,
        learning_rate: a.lr,
        lr_schedule: a.lr_schedule.into(),
        proprio_dropout: a.proprio_dropout,
        seed: a.seed,
        loader_threads: a.loader_threads.max(1),
        checkpoint_every: a.checkpoint_every.max(1),
        ..TrainConfig::default()
    };
    let dagger_scenes = match &a.dagger_seeds {
        Some(s) if a.dagger_rounds > 0 => {
            let preset =
                Preset::by_name(&a.benchmark).with_context(|| format!("--benchmark {}", a.benchmark))?;
            let ids = crate::seeds::scene_ids(&preset, crate::seeds::parse_range(s)?, Some(Split::Train))
                .with_context(|| format!("--dagger-seeds {s}"))?;
            if ids.len() < a.dagger_rounds {
                anyhow::bail!("--dagger-seeds {s}: {} scenes for {} rounds", ids.len(), a.dagger_rounds);
            }
            Some((preset, ids))
        }
        _ => None,
    };
    let t0 = Instant::now();
    let mut dataset = load_dataset(&a.data, &a.query, None, a.read_threads.unwrap_or_else(cores))?;
    if model.target == Target::Grasp {
        // A success without a close does happen (the object wedged between the open fingers
        // is carried to the goal by the human's own motion); it shows no grasp to learn.
        let before = dataset.episodes.len();
        let episodes: Vec<_> = dataset.episodes.into_iter().filter(|e| e.has_grasps()).collect();
        if episodes.len() < before {
            tracing::warn!(
                left_out = before - episodes.len(),
                "episodes that never closed the gripper left out"
            );
        }
        dataset = Dataset::from_episodes(episodes).with_context(|| {
            format!("--query '{}' --target grasp: no episode closed the gripper", a.query)
        })?;
    }
    let dataset = Arc::new(dataset);
    let load_seconds = t0.elapsed().as_secs_f64();
    tracing::info!(episodes = dataset.episodes.len(), samples = dataset.len(), load_seconds, "dataset ready");
    let bar = std::io::stderr().is_terminal().then(|| {
        let b = indicatif::ProgressBar::new(a.iterations);
        b.set_style(
            indicatif::ProgressStyle::with_template("{bar:40} {pos}/{len} iterations  {msg}  eta {eta}")
                .expect("a valid template"),
        );
        b
    });
    let t1 = Instant::now();
    let mut progress = |p: &train::Progress| {
        if let Some(b) = &bar {
            b.set_length(p.iterations);
            b.set_position(p.iteration);
            if let Some(l) = &p.last {
                b.set_message(format!("loss {:.4} ({:.0} samples/s)", l.loss, l.samples_per_second));
            }
        }
    };
    let context = || format!("training into {}", a.out.display());
    let req = TrainRequest {
        out: &a.out,
        model,
        train: cfg.clone(),
        query: a.query.clone(),
        resume: a.resume,
        // Resuming a DAgger run: its earlier rounds' samples were held in memory only, so the
        // checkpoint's data was the query's grown by them; the new rounds grow it again.
        data_grown: a.resume && dagger_scenes.is_some(),
    };
    let (mut ck, mut params) = train::train(req, dataset.clone(), &mut progress).with_context(context)?;
    let mut dataset = dataset;
    let mut rounds = Vec::new();
    if let Some((preset, ids)) = &dagger_scenes {
        let per = ids.len() / a.dagger_rounds;
        for r in 0..a.dagger_rounds {
            let t = Instant::now();
            let c = Collect {
                preset,
                scene_ids: &ids[r * per..(r + 1) * per],
                threads: cores(),
                model: &ck.model,
                params: Arc::new(params),
                device: train::device(),
                trigger: GraspTrigger::default(),
                expert: ExpertParams::default(),
                name: format!("dagger-{}", r + 1),
            };
            let (new, outcome) = dagger::collect(&c, &|| ()).context("running a DAgger round")?;
            let round = Round {
                round: r + 1,
                scenes: outcome.episodes,
                successes: outcome.successes,
                samples: outcome.samples,
                collect_seconds: t.elapsed().as_secs_f64(),
            };
            tracing::info!(
                round = round.round,
                scenes = round.scenes,
                successes = round.successes,
                samples = round.samples,
                "DAgger round collected"
            );
            rounds.push(round);
            let mut episodes = match Arc::try_unwrap(dataset) {
                Ok(d) => d.episodes,
                Err(shared) => shared.episodes.clone(),
            };
            episodes.extend(new);
            dataset = Arc::new(Dataset::from_episodes(episodes)?);
            let more = a.dagger_iterations.unwrap_or(a.iterations);
            let req = TrainRequest {
                out: &a.out,
                model: ck.model.clone(),
                train: TrainConfig { iterations: ck.iteration + more, ..cfg.clone() },
                query: format!("{} + {} DAgger rounds", a.query, r + 1),
                resume: true,
                data_grown: true,
            };
            (ck, params) = train::train(req, dataset.clone(), &mut progress).with_context(context)?;
        }
    }
    if let Some(b) = bar {
        b.finish_and_clear();
    }
    let train_seconds = t1.elapsed().as_secs_f64();
    let s = Summary {
        model: a.out.display().to_string(),
        iterations: ck.iteration,
        episodes: dataset.episodes.len(),
        samples: dataset.len(),
        loss: ck.last_loss.as_ref().map(|l| l.loss),
        action_loss: ck.last_loss.as_ref().map(|l| l.action_loss),
        prediction_loss: ck.last_loss.as_ref().map(|l| l.prediction_loss),
        load_seconds,
        train_seconds,
        samples_per_second: ck.last_loss.as_ref().map_or(0.0, |l| l.samples_per_second),
        dagger: rounds,
    };
    match a.format {
        Format::Json => print_json(&s),
        Format::Text => {
            println!(
                "trained {} iterations on {} samples of {} episodes in {:.1} s (read in {:.1} s); loss {:.5} \
                 (action {:.5}, prediction {:.5}); model in {}",
                s.iterations,
                s.samples,
                s.episodes,
                s.train_seconds,
                s.load_seconds,
                s.loss.unwrap_or(f64::NAN),
                s.action_loss.unwrap_or(f64::NAN),
                s.prediction_loss.unwrap_or(f64::NAN),
                s.model
            );
            Ok(())
        }
    }
}
