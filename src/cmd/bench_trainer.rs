//! `h2r bench loader` and `h2r bench train`: the trainer's data path and its network, measured
//! on a data directory's episodes.

use std::path::PathBuf;
use std::sync::Arc;
use std::time::Instant;

use anyhow::Context;
use h2r_trainer::adam::Adam;
use h2r_trainer::config::ModelConfig;
use h2r_trainer::loader::BatchMaker;
use h2r_trainer::model::{self, Model};
use h2r_trainer::train;
use serde::Serialize;

use super::train::{DEFAULT_QUERY, load_dataset};
use crate::output::{Format, print_json};

#[derive(clap::Args, Debug)]
pub struct Args {
    #[arg(long)]
    data: PathBuf,
    #[arg(long, default_value = DEFAULT_QUERY)]
    query: String,
    /// Network size: small or paper.
    #[arg(long, default_value = "small")]
    config: String,
    #[arg(long, default_value_t = 256)]
    batch: usize,
    /// Batches to time.
    #[arg(long, default_value_t = 10)]
    batches: u64,
    #[arg(long, value_enum, default_value_t)]
    format: Format,
}

#[derive(Serialize)]
struct LoaderBench {
    episodes: usize,
    samples: usize,
    /// Reading, decoding and preparing the episodes (flow by ICP), on one thread.
    read_samples_per_second: f64,
    /// Assembling batches (point choice, flow features, sampling and grouping), one thread.
    batch_samples_per_second: f64,
    /// One sample through the whole path on one core: 1 / (1/read + 1/batch).
    samples_per_second_per_core: f64,
}

#[derive(Serialize)]
struct TrainBench {
    config: String,
    batch: usize,
    parameters: usize,
    forward_ms: f64,
    /// Forward, losses, backward and the Adam step.
    iteration_ms: f64,
    samples_per_second: f64,
}

fn config(name: &str) -> anyhow::Result<ModelConfig> {
    ModelConfig::by_name(name).with_context(|| format!("--config '{name}': expected small or paper"))
}

pub fn loader(a: Args) -> anyhow::Result<()> {
    let cfg = config(&a.config)?;
    let t = Instant::now();
    let ds = Arc::new(load_dataset(&a.data, &a.query, None, 1)?);
    let read = ds.len() as f64 / t.elapsed().as_secs_f64();
    let mut maker = BatchMaker::new(ds.clone(), cfg, a.batch, 0);
    let t = Instant::now();
    for b in 0..a.batches {
        std::hint::black_box(maker.make(b));
    }
    let batch = (a.batches as usize * a.batch) as f64 / t.elapsed().as_secs_f64();
    let r = LoaderBench {
        episodes: ds.episodes.len(),
        samples: ds.len(),
        read_samples_per_second: read,
        batch_samples_per_second: batch,
        samples_per_second_per_core: 1.0 / (1.0 / read + 1.0 / batch),
    };
    match a.format {
        Format::Json => print_json(&r),
        Format::Text => {
            println!(
                "{} samples of {} episodes: read and prepared {:.0} samples/s, batched {:.0} samples/s, \
                 {:.0} samples/s per core end to end",
                r.samples,
                r.episodes,
                r.read_samples_per_second,
                r.batch_samples_per_second,
                r.samples_per_second_per_core
            );
            Ok(())
        }
    }
}

pub fn train(a: Args) -> anyhow::Result<()> {
    let cfg = config(&a.config)?;
    // A few batches are timed: the first episodes of the query are enough to draw them from.
    let ds = Arc::new(load_dataset(&a.data, &a.query, Some(64), super::train::cores())?);
    let dev = train::device();
    let params = model::init(&cfg, 0, &dev)?;
    let vars = model::to_vars(&params)?;
    let params = model::from_vars(&vars);
    let parameters = params.values().map(|t| t.elem_count()).sum();
    let mut adam = Adam::new(&vars, 1e-3, 1e-4)?;
    let mut maker = BatchMaker::new(ds, cfg.clone(), a.batch, 0);
    let batches: Vec<_> = (0..a.batches.max(2)).map(|b| maker.make(b)).collect();
    let m = Model { cfg: &cfg, params: &params };
    // The first pass allocates; time the rest.
    m.forward(&batches[0], &dev)?;
    let t = Instant::now();
    for b in &batches[1..] {
        std::hint::black_box(m.forward(b, &dev)?);
    }
    let forward_ms = 1e3 * t.elapsed().as_secs_f64() / (batches.len() - 1) as f64;
    let t = Instant::now();
    for b in &batches[1..] {
        let o = m.forward(b, &dev)?;
        let l = model::losses(&o, b, 0.1, &dev)?;
        adam.step(&vars, &l.total.backward()?)?;
    }
    let iteration_ms = 1e3 * t.elapsed().as_secs_f64() / (batches.len() - 1) as f64;
    let r = TrainBench {
        config: a.config.clone(),
        batch: a.batch,
        parameters,
        forward_ms,
        iteration_ms,
        samples_per_second: a.batch as f64 / (iteration_ms / 1e3),
    };
    match a.format {
        Format::Json => print_json(&r),
        Format::Text => {
            println!(
                "{} network ({} parameters), batch {}: forward {:.1} ms, training iteration {:.1} ms ({:.0} samples/s)",
                r.config, r.parameters, r.batch, r.forward_ms, r.iteration_ms, r.samples_per_second
            );
            Ok(())
        }
    }
}
