//! `h2r bench ...`: throughput measured on this machine, one core unless said otherwise.

use std::hint::black_box;
use std::time::Instant;

use anyhow::Context;
use h2r_sim::objects::ObjectSource;
use h2r_sim::scene::{self, Preset, SceneIndex};
use serde::Serialize;

use crate::output::{Format, print_json};

#[derive(clap::Subcommand, Debug)]
pub enum Bench {
    /// Scene synthesis: trajectories alone, with sampled poses, and with object and hand.
    Scene(SceneArgs),
}

#[derive(clap::Args, Debug)]
pub struct SceneArgs {
    /// How many scenes for the trajectory-only measurements.
    #[arg(long, default_value_t = 20_000)]
    n: u64,
    /// How many scenes for the full measurement (object mesh + hand grasp).
    #[arg(long, default_value_t = 200)]
    n_full: u64,
    #[arg(long, default_value = "t0")]
    benchmark: String,
    #[arg(long, value_enum, default_value_t)]
    format: Format,
}

#[derive(Serialize)]
struct Rate {
    scenes: u64,
    seconds: f64,
    scenes_per_second: f64,
}

fn rate(scenes: u64, f: impl FnMut(u64)) -> Rate {
    let mut f = f;
    let start = Instant::now();
    for i in 0..scenes {
        f(i);
    }
    let seconds = start.elapsed().as_secs_f64();
    Rate {
        scenes,
        seconds,
        scenes_per_second: scenes as f64 / seconds,
    }
}

#[derive(Serialize)]
struct SceneBench {
    benchmark: String,
    threads: usize,
    trajectory_only: Rate,
    trajectory_sampled_100hz: Rate,
    with_object_and_hand: Rate,
    with_cached_object: Rate,
}

pub fn run(b: Bench) -> anyhow::Result<()> {
    match b {
        Bench::Scene(a) => scene_bench(a),
    }
}

fn scene_bench(a: SceneArgs) -> anyhow::Result<()> {
    let preset =
        Preset::by_name(&a.benchmark).with_context(|| format!("--benchmark {}", a.benchmark))?;
    // Spread the ids over the whole preset so that no cache favours the measurement.
    let stride = (preset.num_scenes() / a.n.max(1)).max(1);
    let idx =
        |i: u64| SceneIndex::of(&preset, (i * stride) % preset.num_scenes()).expect("in range");
    let trajectory_only = rate(a.n, |i| {
        black_box(scene::synthesize_trajectory(&preset, &idx(i)));
    });
    let trajectory_sampled_100hz = rate(a.n, |i| {
        let tr = scene::synthesize_trajectory(&preset, &idx(i));
        let n = (tr.duration() / 0.01) as usize;
        for k in 0..=n {
            black_box(tr.object_pose(k as f64 * 0.01));
        }
    });
    let full_stride = (preset.num_scenes() / a.n_full.max(1)).max(1);
    let with_object_and_hand = rate(a.n_full, |i| {
        black_box(
            scene::synthesize(&preset, i * full_stride, &ObjectSource::Procedural)
                .expect("in range"),
        );
    });
    let object = std::sync::Arc::new(ObjectSource::Procedural.object(0));
    let with_cached_object = rate(a.n_full, |i| {
        let index = SceneIndex::of(&preset, i % preset.trajectories_per_object).expect("in range");
        black_box(scene::synthesize_with_object(
            &preset,
            index,
            object.clone(),
        ));
    });
    let r = SceneBench {
        benchmark: preset.name.clone(),
        threads: 1,
        trajectory_only,
        trajectory_sampled_100hz,
        with_object_and_hand,
        with_cached_object,
    };
    match a.format {
        Format::Json => print_json(&r),
        Format::Text => {
            println!("scene synthesis on one core, preset {}", r.benchmark);
            for (name, x) in [
                ("trajectory only", &r.trajectory_only),
                ("trajectory + 100 Hz samples", &r.trajectory_sampled_100hz),
                (
                    "object mesh + hand grasp + trajectory",
                    &r.with_object_and_hand,
                ),
                (
                    "hand grasp + trajectory (object cached)",
                    &r.with_cached_object,
                ),
            ] {
                println!(
                    "  {name:<42} {:>12.0} scenes/s  ({} in {:.3} s)",
                    x.scenes_per_second, x.scenes, x.seconds
                );
            }
            Ok(())
        }
    }
}
