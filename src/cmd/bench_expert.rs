//! `h2r bench expert`: the expert over many scenes on all cores: S, T, AS, outcomes, plan
//! times, throughput.

use std::io::IsTerminal;
use std::sync::Arc;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::Instant;

use anyhow::Context;
use h2r_sim::config::SimConfig;
use h2r_sim::episode::{EpisodeOptions, run_episode};
use h2r_sim::expert::{Expert, ExpertParams, Variant};
use h2r_sim::objects::ObjectSource;
use h2r_sim::rules::{Outcome, metrics};
use h2r_sim::scene::{self, Preset, Split};
use serde::Serialize;

use super::bench::quantile;
use crate::output::{Format, print_json};

#[derive(clap::Args, Debug)]
pub struct Args {
    /// Half-open range: scene ids, or with --split the split's i-th scenes.
    #[arg(long)]
    seeds: String,
    #[arg(long, default_value = "t0")]
    benchmark: String,
    /// train, val or test.
    #[arg(long)]
    split: Option<String>,
    #[arg(long, default_value = "landmark")]
    planner: String,
    /// Episode threads (default: all cores).
    #[arg(long)]
    threads: Option<usize>,
    #[arg(long, value_enum, default_value_t)]
    format: Format,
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
    pub plan_ms: PlanMs,
    pub plans: usize,
    pub episode_wall_s_mean: f64,
    pub episodes_per_second: f64,
    pub seconds: f64,
    pub threads: usize,
}

pub fn run(a: Args) -> anyhow::Result<()> {
    let preset = Preset::by_name(&a.benchmark).with_context(|| format!("--benchmark {}", a.benchmark))?;
    let variant = Variant::parse(&a.planner).with_context(|| {
        format!(
            "--planner '{}': unknown (known: landmark, dense, destination, dense-foresight, sparse)",
            a.planner
        )
    })?;
    let split = match &a.split {
        None => None,
        Some(s) => {
            Some(Split::parse(s).with_context(|| format!("--split '{s}': expected train, val or test"))?)
        }
    };
    let ids = crate::seeds::scene_ids(&preset, crate::seeds::parse_range(&a.seeds)?, split)?;
    let threads =
        a.threads.unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get())).max(1);
    if threads == 0 {
        anyhow::bail!("--threads must be at least 1");
    }
    let cfg = SimConfig::default();
    let next = AtomicUsize::new(0);
    let bar = std::io::stderr().is_terminal().then(|| {
        let b = indicatif::ProgressBar::new(ids.len() as u64);
        b.set_style(
            indicatif::ProgressStyle::with_template("{bar:40} {pos}/{len} episodes  {per_sec}  eta {eta}")
                .expect("a valid template"),
        );
        b
    });
    let start = Instant::now();
    let results: Vec<(usize, Outcome, Vec<f64>, f64)> = std::thread::scope(|s| {
        let handles: Vec<_> = (0..threads)
            .map(|_| {
                s.spawn(|| {
                    let mut out = Vec::new();
                    loop {
                        let i = next.fetch_add(1, Ordering::Relaxed);
                        let Some(&id) = ids.get(i) else { break };
                        let scene = Arc::new(
                            scene::synthesize(&preset, id, &ObjectSource::Procedural).expect("ids checked"),
                        );
                        let mut expert = Expert::new(ExpertParams { variant, ..Default::default() });
                        let t = Instant::now();
                        let r = run_episode(
                            scene,
                            &mut expert,
                            &EpisodeOptions { config: cfg.clone(), record: false },
                        );
                        out.push((i, r.outcome, expert.plan_ms.clone(), t.elapsed().as_secs_f64()));
                        if let Some(b) = &bar {
                            b.inc(1);
                        }
                    }
                    out
                })
            })
            .collect();
        let mut all: Vec<_> = handles.into_iter().flat_map(|h| h.join().expect("episode thread")).collect();
        all.sort_by_key(|r| r.0);
        all
    });
    if let Some(b) = bar {
        b.finish_and_clear();
    }
    let seconds = start.elapsed().as_secs_f64();
    let outcomes: Vec<Outcome> = results.iter().map(|r| r.1).collect();
    let m = metrics(&outcomes, cfg.physics_dt, cfg.max_frames());
    let mut plans: Vec<f64> = results.iter().flat_map(|r| r.2.iter().copied()).collect();
    let rep = Report {
        n: m.n,
        benchmark: preset.name.clone(),
        planner: variant.name().to_string(),
        split: a.split.clone(),
        success_rate: m.success_rate,
        mean_time_s: m.mean_time_s,
        average_success: m.average_success,
        outcomes: Outcomes {
            success: m.successes,
            human_contact: m.human_contact,
            object_drop: m.object_drop,
            timeout: m.timeout,
        },
        plans: plans.len(),
        plan_ms: {
            plans.sort_by(f64::total_cmp);
            PlanMs { p50: quantile(&plans, 0.5), p99: quantile(&plans, 0.99) }
        },
        episode_wall_s_mean: results.iter().map(|r| r.3).sum::<f64>() / results.len().max(1) as f64,
        episodes_per_second: results.len() as f64 / seconds,
        seconds,
        threads,
    };
    match a.format {
        Format::Json => print_json(&rep),
        Format::Text => {
            print_table(&rep);
            Ok(())
        }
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
    println!("  plan {:.2} ms median, {:.2} ms p99 over {} plans", r.plan_ms.p50, r.plan_ms.p99, r.plans);
    println!(
        "  {:.2} episodes/s, {:.3} s per episode per thread, {:.1} s in all",
        r.episodes_per_second, r.episode_wall_s_mean, r.seconds
    );
}
