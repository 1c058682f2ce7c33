//! The `h2r` subcommands (the contract of ARCHITECTURE.md).

mod bench;
mod bench_expert;
mod bench_service;
mod bench_storage;
mod bench_store;
mod bench_trainer;
mod episode;
mod eval;
mod export;
mod generate;
mod grasps;
mod index;
mod plot;
mod robot;
mod scene;
mod service;
mod shard;
mod train;

use clap::{Parser, Subcommand};

#[derive(Parser, Debug)]
#[command(name = "h2r", version, about = "Human-to-robot handover demonstrations at scale (GenH2R)")]
pub struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand, Debug)]
enum Command {
    /// Print a synthesized scene: object, hand grasp, segments, sampled poses.
    Scene(scene::Args),
    /// The Panda's kinematics.
    #[command(subcommand)]
    Robot(robot::Robot),
    /// An object's parallel-jaw grasp set.
    Grasps(grasps::Args),
    /// Simulate one handover episode to its outcome.
    Episode(episode::Args),
    /// The embedded default: a coordinator and K workers in one process, writing --out.
    Generate(generate::Args),
    /// The coordinator service.
    Coordinator(service::CoordinatorArgs),
    /// A worker process.
    Worker(service::WorkerArgs),
    /// Queue, list and cancel campaigns.
    #[command(subcommand)]
    Campaign(service::Campaign),
    /// Campaign progress.
    Status(service::StatusArgs),
    /// The dataset index of a data directory.
    #[command(subcommand)]
    Index(index::IndexCmd),
    /// MCAP shards.
    #[command(subcommand)]
    Shard(shard::Shard),
    /// Learn the forecast-aided point-cloud policy from a data directory.
    Train(train::Args),
    /// Score a learned policy (or a baseline) in closed loop on a benchmark's scenes.
    Eval(eval::Args),
    /// The dataset in other tools' formats.
    #[command(subcommand)]
    Export(export::Export),
    /// Benchmarks measured on this machine.
    #[command(subcommand)]
    Bench(bench::Bench),
}

impl Cli {
    /// Long-running services log their progress at info level by default.
    pub fn is_service(&self) -> bool {
        matches!(self.command, Command::Coordinator(_) | Command::Worker(_))
    }
}

pub fn run(cli: Cli) -> anyhow::Result<()> {
    match cli.command {
        Command::Scene(a) => scene::run(a),
        Command::Robot(r) => robot::run(r),
        Command::Grasps(g) => grasps::run(g),
        Command::Episode(e) => episode::run(e),
        Command::Generate(g) => generate::run(g),
        Command::Coordinator(c) => service::coordinator(c),
        Command::Worker(w) => service::worker(w),
        Command::Campaign(c) => service::campaign(c),
        Command::Status(s) => service::status(s),
        Command::Index(c) => index::run(c),
        Command::Shard(s) => shard::run(s),
        Command::Train(t) => train::run(t),
        Command::Eval(e) => eval::run(e),
        Command::Export(e) => export::run(e),
        Command::Bench(b) => bench::run(b),
    }
}

/// `--observations compact|full`.
pub fn parse_observations(s: &str) -> Result<h2r_storage::record::Observations, String> {
    h2r_storage::record::Observations::parse(s).ok_or_else(|| format!("'{s}': expected compact or full"))
}

/// Runs async client code (the index, RPCs) on a single-threaded tokio runtime.
pub fn block_on<F: std::future::Future>(f: F) -> F::Output {
    tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .expect("a tokio runtime starts")
        .block_on(f)
}

/// Runs the services on a multi-threaded runtime (episodes themselves run on blocking threads).
pub fn block_on_multi<F: std::future::Future>(f: F) -> F::Output {
    tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()
        .expect("a tokio runtime starts")
        .block_on(f)
}

/// Which scene: shared by every command that simulates one scene.
#[derive(clap::Args, Debug, Clone)]
pub struct SceneArgs {
    /// Scene id inside the preset (0 .. objects x trajectories per object).
    #[arg(long)]
    pub seed: u64,
    /// Benchmark preset: t0, simultaneous or sequential.
    #[arg(long, default_value = "t0")]
    pub benchmark: String,
    #[command(flatten)]
    pub objects: ObjectArgs,
}

impl SceneArgs {
    /// The preset and the synthesized scene, with errors that name the flag.
    pub fn synthesize(&self) -> anyhow::Result<(h2r_sim::scene::Preset, h2r_sim::scene::Scene)> {
        use anyhow::Context;
        let preset = h2r_sim::scene::Preset::by_name(&self.benchmark)
            .with_context(|| format!("--benchmark {}", self.benchmark))?;
        let objects = self.objects.source()?;
        let scene = h2r_sim::scene::synthesize(&preset, self.seed, &objects)
            .with_context(|| format!("--seed {}", self.seed))?;
        Ok((preset, scene))
    }
}

/// Object-source flags shared by every command that builds scenes.
#[derive(clap::Args, Debug, Clone)]
pub struct ObjectArgs {
    /// A directory of OBJ/STL meshes to use instead of the procedural library.
    #[arg(long, value_name = "DIR")]
    pub objects: Option<std::path::PathBuf>,
    /// Size range (largest extent, metres) that imported meshes are scaled to.
    #[arg(long, value_name = "MIN,MAX", default_value = "0.08,0.2")]
    pub object_size: String,
}

impl ObjectArgs {
    pub fn source(&self) -> anyhow::Result<h2r_sim::objects::ObjectSource> {
        let size = crate::mesh_dir::parse_size(&self.object_size)?;
        match &self.objects {
            None => Ok(h2r_sim::objects::ObjectSource::Procedural),
            Some(dir) => crate::mesh_dir::load(dir, size),
        }
    }
}
