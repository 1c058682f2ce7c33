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
    /// The Panda model: FK, IK success and latency, grasp-set generation.
    Robot(RobotArgs),
    /// The simulator: physics steps, camera frames, whole idle episodes.
    Sim(SimArgs),
    /// The expert over many scenes on all cores: S, T, AS, outcomes, plan times.
    Expert(super::bench_expert::Args),
    /// Shard writing throughput and random episode reads from a large shard.
    Shard(super::bench_storage::ShardArgs),
    /// The SQLite index at scale: insertion, filtered queries, stats.
    Index(super::bench_storage::IndexArgs),
    /// The coordinator's lease cycle over gRPC with simulated workers; campaign creation.
    Lease(super::bench_service::LeaseArgs),
    /// The coordinator's dashboard: its page and JSON API over HTTP with many campaigns.
    Dashboard(super::bench_service::DashboardArgs),
    /// The trainer's data path: reading and preparing episodes, assembling batches.
    Loader(super::bench_trainer::Args),
    /// The policy network: forward pass and training iteration times.
    Train(super::bench_trainer::Args),
    /// `h2r export lerobot` on a data directory: frames per second per core, bytes written.
    Export(super::export::BenchArgs),
}

#[derive(clap::Args, Debug)]
pub struct SimArgs {
    /// Scenes for the whole-episode measurement.
    #[arg(long, default_value_t = 10)]
    episodes: u64,
    #[arg(long, default_value = "t0")]
    benchmark: String,
    #[arg(long, value_enum, default_value_t)]
    format: Format,
}

#[derive(Serialize)]
struct SimBench {
    physics_steps_per_second: f64,
    physics_us_per_step: f64,
    camera_frames_per_second: f64,
    camera_ms_per_frame: f64,
    camera_points_before_resampling: usize,
    idle_episode_wall_s: Percentiles,
    episodes: u64,
}

fn sim_bench(a: SimArgs) -> anyhow::Result<()> {
    use h2r_sim::config::SimConfig;
    use h2r_sim::episode::{EpisodeOptions, observer_for, run_episode};
    use h2r_sim::policy::Idle;
    use h2r_sim::robot::{self, Link};
    use h2r_sim::world::World;
    use std::sync::Arc;
    let preset = Preset::by_name(&a.benchmark).with_context(|| format!("--benchmark {}", a.benchmark))?;
    let cfg = SimConfig::default();
    // Physics alone: a full 13 s of a real scene (human moving, arm holding still).
    let scene = Arc::new(scene::synthesize(&preset, 4321, &ObjectSource::Procedural)?);
    let mut world = World::new(scene.clone(), cfg.clone());
    let t = Instant::now();
    let mut steps = 0u64;
    while !world.done() {
        world.step();
        steps += 1;
    }
    let physics_s = t.elapsed().as_secs_f64();
    // The camera with the object filling a good part of the view: 0.3 m in front of it.
    let ee = robot::base_pose() * robot::fk_link(&robot::READY, Link::Hand, 0.04);
    let at = ee * h2r_sim::camera::mount() * nalgebra::Point3::new(0.0, 0.0, 0.3);
    let mut s = scene::synthesize(&preset, 4321, &ObjectSource::Procedural)?;
    s.trajectory = scene::Trajectory::stationary(&h2r_sim::math::Pose::translation(at.x, at.y, at.z));
    let s = Arc::new(s);
    let w = World::new(s.clone(), cfg.clone());
    let mut obs = observer_for(&s, &cfg);
    let frames = 300;
    let raw = h2r_sim::camera::Camera::new(cfg.camera.clone());
    let mesh = h2r_sim::geometry::trimesh(&s.object.mesh).expect("mesh");
    let caps = w.hand_capsules_world();
    let view = h2r_sim::camera::View {
        object_mesh: &mesh,
        object_bounds: s.object.mesh.bounds(),
        object_pose: w.object_pose(),
        hand: &caps,
    };
    let raw_points = raw.capture(&ee, &view).len();
    let t = Instant::now();
    for i in 0..frames {
        black_box(obs.observe(i, &w.link_pose(Link::Hand), &w.object_pose(), &w.hand_pose()));
    }
    let camera_s = t.elapsed().as_secs_f64() / frames as f64;
    // Whole episodes: 13 s at 1 kHz with a camera frame every action step, no planner.
    let mut walls = Vec::new();
    let stride = (preset.num_scenes() / a.episodes.max(1)).max(1);
    for i in 0..a.episodes {
        let scene = Arc::new(scene::synthesize(&preset, i * stride, &ObjectSource::Procedural)?);
        let t = Instant::now();
        black_box(run_episode(scene, &mut Idle, &EpisodeOptions { config: cfg.clone(), record: false }));
        walls.push(t.elapsed().as_secs_f64());
    }
    let rep = SimBench {
        physics_steps_per_second: steps as f64 / physics_s,
        physics_us_per_step: physics_s * 1e6 / steps as f64,
        camera_frames_per_second: 1.0 / camera_s,
        camera_ms_per_frame: camera_s * 1e3,
        camera_points_before_resampling: raw_points,
        idle_episode_wall_s: percentiles(walls),
        episodes: a.episodes,
    };
    match a.format {
        Format::Json => print_json(&rep),
        Format::Text => {
            println!("simulator on one core, preset {}", preset.name);
            println!(
                "  physics: {:.0} steps/s ({:.1} us/step)",
                rep.physics_steps_per_second, rep.physics_us_per_step
            );
            println!(
                "  camera: {:.0} frames/s ({:.2} ms/frame, {} points before resampling)",
                rep.camera_frames_per_second, rep.camera_ms_per_frame, rep.camera_points_before_resampling
            );
            println!(
                "  idle 13 s episode with camera: median {:.3} s, p99 {:.3} s over {} scenes",
                rep.idle_episode_wall_s.p50, rep.idle_episode_wall_s.p99, rep.episodes
            );
            Ok(())
        }
    }
}

#[derive(clap::Args, Debug)]
pub struct RobotArgs {
    /// Random reachable IK targets (from uniformly random joint configurations).
    #[arg(long, default_value_t = 5000)]
    ik_targets: u64,
    /// Objects for the grasp-set measurement.
    #[arg(long, default_value_t = 50)]
    objects: u64,
    #[arg(long, value_enum, default_value_t)]
    format: Format,
}

#[derive(Serialize)]
pub struct Percentiles {
    pub p50: f64,
    pub p99: f64,
    pub mean: f64,
}

/// The `q` quantile (nearest rank) of a sorted sample; 0 for an empty one.
pub fn quantile(sorted: &[f64], q: f64) -> f64 {
    if sorted.is_empty() {
        return 0.0;
    }
    sorted[((sorted.len() - 1) as f64 * q).round() as usize]
}

pub fn percentiles(mut v: Vec<f64>) -> Percentiles {
    v.sort_by(f64::total_cmp);
    Percentiles {
        p50: quantile(&v, 0.5),
        p99: quantile(&v, 0.99),
        mean: v.iter().sum::<f64>() / v.len() as f64,
    }
}

#[derive(Serialize)]
struct RobotBench {
    fk_all_links_ns: f64,
    jacobian_ns: f64,
    ik_targets: u64,
    ik_success_rate: f64,
    ik_us: Percentiles,
    grasp_objects: u64,
    grasp_set_ms: Percentiles,
    grasps_per_object: Percentiles,
    objects_with_100_grasps: u64,
}

fn robot_bench(a: RobotArgs) -> anyhow::Result<()> {
    use h2r_sim::robot::{self, IkOptions, LOWER, Link, READY, UPPER};
    use rand::{Rng, SeedableRng};
    let reps = 200_000;
    let t = Instant::now();
    for i in 0..reps {
        let mut q = READY;
        q[0] = (i % 100) as f64 * 1e-3;
        black_box(robot::fk(black_box(&q), 0.04));
    }
    let fk_all_links_ns = t.elapsed().as_secs_f64() * 1e9 / reps as f64;
    let t = Instant::now();
    for i in 0..reps {
        let mut q = READY;
        q[0] = (i % 100) as f64 * 1e-3;
        black_box(robot::jacobian(black_box(&q), Link::Hand));
    }
    let jacobian_ns = t.elapsed().as_secs_f64() * 1e9 / reps as f64;
    let mut r = rand_chacha::ChaCha8Rng::seed_from_u64(42);
    let mut ok = 0u64;
    let mut times = Vec::with_capacity(a.ik_targets as usize);
    for k in 0..a.ik_targets {
        let q: [f64; 7] = std::array::from_fn(|i| r.random_range(LOWER[i]..=UPPER[i]));
        let target = robot::fk_link(&q, Link::Hand, 0.0);
        let t = Instant::now();
        let s = robot::solve_ik(&target, &READY, &IkOptions { seed: k, ..Default::default() });
        times.push(t.elapsed().as_secs_f64() * 1e6);
        ok += u64::from(s.converged);
    }
    let mut gms = Vec::new();
    let mut counts = Vec::new();
    for i in 0..a.objects {
        let o = ObjectSource::Procedural.object(i);
        let t = Instant::now();
        let set = h2r_sim::grasps::grasp_set(&o);
        gms.push(t.elapsed().as_secs_f64() * 1e3);
        counts.push(set.grasps.len() as f64);
    }
    let rich = counts.iter().filter(|c| **c >= 100.0).count() as u64;
    let rep = RobotBench {
        fk_all_links_ns,
        jacobian_ns,
        ik_targets: a.ik_targets,
        ik_success_rate: ok as f64 / a.ik_targets as f64,
        ik_us: percentiles(times),
        grasp_objects: a.objects,
        grasp_set_ms: percentiles(gms),
        grasps_per_object: percentiles(counts),
        objects_with_100_grasps: rich,
    };
    match a.format {
        Format::Json => print_json(&rep),
        Format::Text => {
            println!("Panda model on one core");
            println!("  FK, all 14 frames        {:>10.0} ns", rep.fk_all_links_ns);
            println!("  Jacobian (panda_hand)    {:>10.0} ns", rep.jacobian_ns);
            println!(
                "  IK ({} random reachable targets): {:.2} % solved, median {:.1} us, p99 {:.1} us",
                rep.ik_targets,
                100.0 * rep.ik_success_rate,
                rep.ik_us.p50,
                rep.ik_us.p99
            );
            println!(
                "  grasp sets ({} objects): median {:.1} ms, p99 {:.1} ms; median {:.0} grasps, {} objects with 100+",
                rep.grasp_objects,
                rep.grasp_set_ms.p50,
                rep.grasp_set_ms.p99,
                rep.grasps_per_object.p50,
                rep.objects_with_100_grasps
            );
            Ok(())
        }
    }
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
    Rate { scenes, seconds, scenes_per_second: scenes as f64 / seconds }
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
        Bench::Robot(a) => robot_bench(a),
        Bench::Sim(a) => sim_bench(a),
        Bench::Shard(a) => super::bench_storage::shard_bench(a),
        Bench::Index(a) => super::bench_storage::index_bench(a),
        Bench::Lease(a) => super::bench_service::lease_bench(a),
        Bench::Dashboard(a) => super::bench_service::dashboard_bench(a),
        Bench::Loader(a) => super::bench_trainer::loader(a),
        Bench::Train(a) => super::bench_trainer::train(a),
        Bench::Expert(a) => super::bench_expert::run(a),
        Bench::Export(a) => super::export::bench(a),
    }
}

fn scene_bench(a: SceneArgs) -> anyhow::Result<()> {
    let preset = Preset::by_name(&a.benchmark).with_context(|| format!("--benchmark {}", a.benchmark))?;
    // Spread the ids over the whole preset so that no cache favours the measurement.
    let stride = (preset.num_scenes() / a.n.max(1)).max(1);
    let idx = |i: u64| SceneIndex::of(&preset, (i * stride) % preset.num_scenes()).expect("in range");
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
        black_box(scene::synthesize(&preset, i * full_stride, &ObjectSource::Procedural).expect("in range"));
    });
    let object = std::sync::Arc::new(ObjectSource::Procedural.object(0));
    let grasps = std::sync::Arc::new(h2r_sim::grasps::grasp_set(&object));
    let with_cached_object = rate(a.n_full, |i| {
        let index = SceneIndex::of(&preset, i % preset.trajectories_per_object).expect("in range");
        black_box(scene::synthesize_with_object(&preset, index, object.clone(), grasps.clone()));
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
                ("object mesh + hand grasp + trajectory", &r.with_object_and_hand),
                ("hand grasp + trajectory (object and grasp set cached)", &r.with_cached_object),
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
