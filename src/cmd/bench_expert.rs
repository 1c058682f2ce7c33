//! `h2r bench expert`: the expert over many scenes on all cores: S, T, AS, outcomes, plan
//! times, throughput.

use std::io::IsTerminal;
use std::time::Instant;

use anyhow::Context;
use h2r_sim::batch::{Finished, run_scenes};
use h2r_sim::config::SimConfig;
use h2r_sim::episode::EpisodeOptions;
use h2r_sim::expert::{Expert, Variant};
use h2r_sim::rules::{Outcome, Status, metrics};
use h2r_sim::scene::{Preset, Split};
use serde::Serialize;

use super::bench::quantile;
use super::episode::OutcomeFields;
use crate::output::{Format, print_json};

/// Which scenes a closed-loop benchmark runs, and on how many threads.
#[derive(clap::Args, Debug)]
pub struct SceneSetArgs {
    /// Half-open range: scene ids, or with --split the split's i-th scenes.
    #[arg(long)]
    pub seeds: String,
    #[arg(long, default_value = "t0")]
    pub benchmark: String,
    /// train, val or test.
    #[arg(long)]
    pub split: Option<String>,
    /// Episode threads (default: all cores).
    #[arg(long)]
    pub threads: Option<usize>,
}

impl SceneSetArgs {
    /// The preset, the scene ids and the thread count.
    pub fn resolve(&self) -> anyhow::Result<(Preset, Vec<u64>, usize)> {
        let preset =
            Preset::by_name(&self.benchmark).with_context(|| format!("--benchmark {}", self.benchmark))?;
        let split = match &self.split {
            None => None,
            Some(s) => {
                Some(Split::parse(s).with_context(|| format!("--split '{s}': expected train, val or test"))?)
            }
        };
        let ids = crate::seeds::scene_ids(&preset, crate::seeds::parse_range(&self.seeds)?, split)?;
        let threads = self.threads.unwrap_or_else(super::train::cores);
        if threads == 0 {
            anyhow::bail!("--threads must be at least 1");
        }
        Ok((preset, ids, threads))
    }

    /// The range's first seed.
    pub fn first_seed(&self) -> anyhow::Result<u64> {
        Ok(crate::seeds::parse_range(&self.seeds)?.start)
    }
}

#[derive(clap::Args, Debug)]
pub struct Args {
    #[command(flatten)]
    scenes: SceneSetArgs,
    #[arg(long, default_value = "landmark")]
    planner: String,
    /// The expert's parameters as a JSON object, e.g. '{"retreat_check": 0.15}' (missing keys
    /// at their defaults), as `campaign create --planner-params` takes them.
    #[arg(long, default_value = "{}")]
    planner_params: String,
    #[command(flatten)]
    episodes: EpisodesArg,
    /// Also draw the run's accumulated success rate against time to success (S / T / AS in
    /// the legend) into this SVG file.
    #[arg(long, value_name = "FILE.svg")]
    plot: Option<std::path::PathBuf>,
    #[arg(long, value_enum, default_value_t)]
    format: Format,
}

/// `--episodes`: where a closed-loop benchmark lists its episodes.
#[derive(clap::Args, Debug)]
pub struct EpisodesArg {
    /// Also write one JSON line per episode, in seed order (scene, outcome, frame, steps,
    /// release, the link that touched the human; for the expert also the closing grasp's
    /// retreat clearance and its plans), for finding the scenes behind the figures. Never
    /// overwrites; the file appears complete or not at all.
    #[arg(long, value_name = "FILE.jsonl")]
    pub episodes: Option<std::path::PathBuf>,
}

impl EpisodesArg {
    /// Refuses the path before any episode runs.
    pub fn check(&self) -> anyhow::Result<()> {
        match &self.episodes {
            Some(p) => crate::output::check_new_file(p, "--episodes"),
            None => Ok(()),
        }
    }

    /// Writes the lines, if asked; `expert` gives the expert's part of an episode's line.
    pub fn write<T>(
        &self,
        scenes: &SceneSetArgs,
        results: &[Finished<T>],
        expert: &dyn Fn(&T) -> Option<ExpertFields>,
    ) -> anyhow::Result<()> {
        match &self.episodes {
            Some(path) => write_episodes(path, scenes.first_seed()?, results, expert),
            None => Ok(()),
        }
    }
}

/// The expert's own part of an `--episodes` line (absent for other policies).
#[derive(Serialize)]
pub struct ExpertFields {
    /// How far the standard retreat of the grasp the expert closed on clears the hand, with
    /// the object where it was at the close (metres; `retreat_check` means all the way; null
    /// where it never closed).
    pub closing_clearance: Option<f64>,
    /// Optimised plans.
    pub plans: usize,
}

/// One line of `--episodes`: deterministic (no wall times), so two runs compare with `diff`.
#[derive(Serialize)]
struct EpisodeLine {
    /// The seed (the split's i-th scene with --split).
    seed: u64,
    scene: u64,
    #[serde(flatten)]
    outcome: OutcomeFields,
    #[serde(skip_serializing_if = "Option::is_none")]
    expert: Option<ExpertFields>,
}

#[derive(Serialize)]
pub struct Outcomes {
    pub success: usize,
    pub human_contact: usize,
    pub object_drop: usize,
    pub timeout: usize,
}

#[derive(Serialize)]
pub struct PlanMs {
    pub p50: f64,
    pub p99: f64,
}

#[derive(Serialize)]
pub struct Report {
    pub n: usize,
    pub benchmark: String,
    pub planner: String,
    pub split: Option<String>,
    pub success_rate: f64,
    pub mean_time_s: f64,
    pub average_success: f64,
    pub outcomes: Outcomes,
    /// Episodes in which the human let go of the object to the robot (a grasp reached),
    /// whatever came after, and of those the ones ended by touching the human afterwards (in
    /// the close or the standard retreat).
    pub released: usize,
    pub contact_after_release: usize,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub plan_ms: Option<PlanMs>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub plans: Option<usize>,
    pub episode_wall_s_mean: f64,
    pub episodes_per_second: f64,
    pub seconds: f64,
    pub threads: usize,
}

pub fn run(a: Args) -> anyhow::Result<()> {
    let variant = Variant::parse(&a.planner).with_context(|| {
        format!(
            "--planner '{}': unknown (known: landmark, dense, destination, dense-foresight, sparse)",
            a.planner
        )
    })?;
    let params = h2r_worker::policies::expert_params(variant, &a.planner_params)
        .map_err(|e| anyhow::anyhow!("--planner-params '{}': {e}", a.planner_params))?;
    let (preset, ids, threads) = a.scenes.resolve()?;
    a.episodes.check()?;
    if let Some(p) = &a.plot {
        super::plot::check(p)?;
    }
    let cfg = SimConfig::default();
    let opts = EpisodeOptions { config: cfg.clone(), record: false };
    let bar = progress_bar(ids.len());
    let start = Instant::now();
    let results = run_scenes(
        &preset,
        &ids,
        threads,
        &opts,
        &|| Expert::new(params.clone()),
        &|e: &Expert, _| (e.diag.plan_ms.clone(), e.diag.closing_clearance),
        &|| {
            if let Some(b) = &bar {
                b.inc(1);
            }
        },
    )?;
    if let Some(b) = bar {
        b.finish_and_clear();
    }
    let seconds = start.elapsed().as_secs_f64();
    a.episodes.write(&a.scenes, &results, &|(plans, clearance)| {
        Some(ExpertFields { closing_clearance: *clearance, plans: plans.len() })
    })?;
    let mut plans: Vec<f64> = results.iter().flat_map(|r| r.extra.0.iter().copied()).collect();
    plans.sort_by(f64::total_cmp);
    let mut rep =
        report(&results, &cfg, &preset.name, variant.name(), a.scenes.split.clone(), seconds, threads);
    rep.plans = Some(plans.len());
    rep.plan_ms = Some(PlanMs { p50: quantile(&plans, 0.5), p99: quantile(&plans, 0.99) });
    if let Some(p) = &a.plot {
        let times: Vec<f64> = results
            .iter()
            .filter(|r| r.result.outcome.status == Status::Success)
            .map(|r| r.result.outcome.frame as f64 * cfg.physics_dt)
            .collect();
        let mean = (!times.is_empty()).then_some(rep.mean_time_s);
        let label =
            super::plot::legend(&format!("{} / {}", rep.benchmark, rep.planner), rep.success_rate, mean);
        super::plot::write(p, &[super::plot::from_times(label, times, results.len())])?;
    }
    match a.format {
        Format::Json => print_json(&rep),
        Format::Text => {
            print_table(&rep);
            Ok(())
        }
    }
}

/// The `--episodes` lines, written beside the target and renamed onto it once complete.
fn write_episodes<T>(
    path: &std::path::Path,
    first_seed: u64,
    results: &[Finished<T>],
    expert: &dyn Fn(&T) -> Option<ExpertFields>,
) -> anyhow::Result<()> {
    use std::io::Write;
    let mut text = String::new();
    for (i, r) in results.iter().enumerate() {
        let line = EpisodeLine {
            seed: first_seed + i as u64,
            scene: r.scene_id,
            outcome: OutcomeFields::of(&r.result),
            expert: expert(&r.extra),
        };
        text.push_str(&serde_json::to_string(&line)?);
        text.push('\n');
    }
    let mut partial = path.as_os_str().to_owned();
    partial.push(".partial");
    let partial = std::path::PathBuf::from(partial);
    let write = || -> std::io::Result<()> {
        let mut f = std::fs::File::create(&partial)?;
        f.write_all(text.as_bytes())?;
        f.sync_all()?;
        std::fs::rename(&partial, path)
    };
    write().map_err(|e| {
        let _ = std::fs::remove_file(&partial);
        anyhow::anyhow!("--episodes {}: {e}", path.display())
    })
}

/// A progress bar on a terminal, nothing otherwise.
pub fn progress_bar(n: usize) -> Option<indicatif::ProgressBar> {
    std::io::stderr().is_terminal().then(|| {
        let b = indicatif::ProgressBar::new(n as u64);
        b.set_style(
            indicatif::ProgressStyle::with_template("{bar:40} {pos}/{len} episodes  {per_sec}  eta {eta}")
                .expect("a valid template"),
        );
        b
    })
}

/// S, T, AS and the outcome counts of finished episodes (HandoverSim's metrics).
pub fn report<T>(
    results: &[Finished<T>],
    cfg: &SimConfig,
    benchmark: &str,
    policy: &str,
    split: Option<String>,
    seconds: f64,
    threads: usize,
) -> Report {
    let outcomes: Vec<Outcome> = results.iter().map(|r| r.result.outcome).collect();
    let m = metrics(&outcomes, cfg.physics_dt, cfg.max_frames());
    let released = results.iter().filter(|r| r.result.release.is_some());
    let contact_after_release =
        released.clone().filter(|r| r.result.outcome.status == Status::HumanContact).count();
    Report {
        n: m.n,
        benchmark: benchmark.to_string(),
        planner: policy.to_string(),
        split,
        success_rate: m.success_rate,
        mean_time_s: m.mean_time_s,
        average_success: m.average_success,
        outcomes: Outcomes {
            success: m.successes,
            human_contact: m.human_contact,
            object_drop: m.object_drop,
            timeout: m.timeout,
        },
        released: released.count(),
        contact_after_release,
        plans: None,
        plan_ms: None,
        episode_wall_s_mean: results.iter().map(|r| r.wall_s).sum::<f64>() / results.len().max(1) as f64,
        episodes_per_second: results.len() as f64 / seconds,
        seconds,
        threads,
    }
}

pub fn print_table(r: &Report) {
    println!("{} planning on {} ({} episodes, {} threads)", r.planner, r.benchmark, r.n, r.threads);
    println!(
        "  S  {:>6.2} %   T {:>5.2} s   AS {:>5.2} %",
        100.0 * r.success_rate,
        r.mean_time_s,
        100.0 * r.average_success
    );
    println!(
        "  success {}  human contact {}  object drop {}  timeout {}",
        r.outcomes.success, r.outcomes.human_contact, r.outcomes.object_drop, r.outcomes.timeout
    );
    println!(
        "  the human let go in {} episodes, {} of them ended by touching the human after",
        r.released, r.contact_after_release
    );
    if let (Some(p), Some(n)) = (&r.plan_ms, r.plans) {
        println!("  plan {:.2} ms median, {:.2} ms p99 over {n} plans", p.p50, p.p99);
    }
    println!(
        "  {:.2} episodes/s, {:.3} s per episode per thread, {:.1} s in all",
        r.episodes_per_second, r.episode_wall_s_mean, r.seconds
    );
}
