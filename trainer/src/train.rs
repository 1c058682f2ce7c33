//! The training loop: batches from the loader, the losses, Adam; checkpoints (safetensors with
//! the configuration beside them), a loss log (CSV) and its plot (PNG), and resumption.
//!
//! A model directory holds `config.json` (the commit point: it names the weight and optimiser
//! files of the last complete checkpoint), `model-ITER.safetensors`,
//! `optimizer-ITER.safetensors`, `losses.csv` and `loss.png`. Every file is written under a
//! temporary name and renamed into place, `config.json` last, so an interrupted run leaves the
//! previous checkpoint whole.

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Instant;

use candle_core::{Device, Tensor};
use serde::{Deserialize, Serialize};

use crate::adam::Adam;
use crate::config::{ModelConfig, Target, TrainConfig};
use crate::dataset::Dataset;
use crate::loader::{BatchMaker, Loader};
use crate::model::{self, Model, Params};
use crate::plot;

pub const FORMAT: &str = "h2r-policy/1";

#[derive(Debug, thiserror::Error)]
pub enum TrainError {
    #[error("{path}: {source}")]
    Io { path: PathBuf, source: std::io::Error },
    #[error("{path}: {what}")]
    Invalid { path: PathBuf, what: String },
    #[error("tensor computation failed: {0}")]
    Tensor(#[from] candle_core::Error),
    #[error("{0}")]
    Config(String),
}

fn io(path: &Path) -> impl FnOnce(std::io::Error) -> TrainError + '_ {
    move |source| TrainError::Io { path: path.to_path_buf(), source }
}

/// What a model directory's `config.json` holds.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct Checkpoint {
    pub format: String,
    pub h2r_version: String,
    pub model: ModelConfig,
    pub train: TrainConfig,
    /// Optimiser steps taken (= batches consumed).
    pub iteration: u64,
    pub epoch: u64,
    pub weights: String,
    pub optimizer: String,
    pub dataset: DatasetInfo,
    pub last_loss: Option<LossRow>,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct DatasetInfo {
    /// How the episodes were chosen (the index filters), for people.
    pub query: String,
    pub episodes: usize,
    pub samples: usize,
    pub fingerprint: String,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct LossRow {
    pub iteration: u64,
    pub loss: f64,
    pub action_loss: f64,
    pub prediction_loss: f64,
    pub samples_per_second: f64,
}

/// Where a run stands, for a progress display.
pub struct Progress {
    pub iteration: u64,
    pub iterations: u64,
    pub last: Option<LossRow>,
}

pub fn device() -> Device {
    #[cfg(feature = "cuda")]
    if let Ok(d) = Device::new_cuda(0) {
        return d;
    }
    Device::Cpu
}

/// Runs `write` on a temporary name beside `path`, then renames it into place.
pub fn write_atomic(
    path: &Path,
    write: impl FnOnce(&Path) -> Result<(), TrainError>,
) -> Result<(), TrainError> {
    let name = path.file_name().and_then(|n| n.to_str()).unwrap_or("file");
    let tmp = path.with_file_name(format!(".{name}.partial"));
    write(&tmp)?;
    std::fs::rename(&tmp, path).map_err(io(path))
}

/// Reads a model directory's checkpoint: configuration and weights.
pub fn load(dir: &Path, device: &Device) -> Result<(Checkpoint, Params), TrainError> {
    let cfg_path = dir.join("config.json");
    let text = std::fs::read_to_string(&cfg_path).map_err(io(&cfg_path))?;
    let ck: Checkpoint = serde_json::from_str(&text).map_err(|e| TrainError::Invalid {
        path: cfg_path.clone(),
        what: format!("not an h2r policy config: {e}"),
    })?;
    if ck.format != FORMAT {
        return Err(TrainError::Invalid {
            path: cfg_path,
            what: format!("format '{}', expected '{FORMAT}'", ck.format),
        });
    }
    ck.model.validate().map_err(|e| TrainError::Invalid { path: cfg_path.clone(), what: e.to_string() })?;
    let wpath = dir.join(&ck.weights);
    let params: Params = candle_core::safetensors::load(&wpath, device)
        .map_err(|e| TrainError::Invalid { path: wpath.clone(), what: format!("unreadable weights: {e}") })?
        .into_iter()
        .collect();
    model::check(&ck.model, &params).map_err(|what| TrainError::Invalid { path: wpath, what })?;
    Ok((ck, params))
}

fn save_tensors(path: &Path, map: impl IntoIterator<Item = (String, Tensor)>) -> Result<(), TrainError> {
    let map: HashMap<String, Tensor> = map.into_iter().collect();
    write_atomic(path, |tmp| {
        candle_core::safetensors::save(&map, tmp)
            .map_err(|e| TrainError::Invalid { path: tmp.to_path_buf(), what: e.to_string() })
    })
}

fn read_losses(path: &Path, upto: u64) -> Result<Vec<LossRow>, TrainError> {
    let Ok(mut r) = csv::Reader::from_path(path) else { return Ok(Vec::new()) };
    let mut rows = Vec::new();
    for row in r.deserialize::<LossRow>() {
        let row = row.map_err(|e| TrainError::Invalid { path: path.to_path_buf(), what: e.to_string() })?;
        if row.iteration <= upto {
            rows.push(row);
        }
    }
    Ok(rows)
}

fn write_losses(dir: &Path, rows: &[LossRow]) -> Result<(), TrainError> {
    let path = dir.join("losses.csv");
    write_atomic(&path, |tmp| {
        let bad = |e: csv::Error| TrainError::Invalid { path: tmp.to_path_buf(), what: e.to_string() };
        let mut w = csv::Writer::from_path(tmp).map_err(bad)?;
        for r in rows {
            w.serialize(r).map_err(bad)?;
        }
        w.flush().map_err(io(tmp))
    })?;
    let png = dir.join("loss.png");
    plot::loss_curves(&png, rows).map_err(|what| TrainError::Invalid { path: png, what })
}

/// What `train` needs besides the data.
pub struct TrainRequest<'a> {
    pub out: &'a Path,
    pub model: ModelConfig,
    pub train: TrainConfig,
    pub query: String,
    /// Continue the checkpoint in `out` (whose configuration then wins).
    pub resume: bool,
    /// On resume, the dataset is the checkpoint's grown by new episodes (a DAgger round), not
    /// another one: accept its new fingerprint.
    pub data_grown: bool,
}

/// Trains (or continues training) a policy on `dataset`, checkpointing into `req.out`.
pub fn train(
    req: TrainRequest,
    dataset: Arc<Dataset>,
    progress: &mut dyn FnMut(&Progress),
) -> Result<(Checkpoint, Params), TrainError> {
    let dev = device();
    let out = req.out;
    std::fs::create_dir_all(out).map_err(io(out))?;
    let info = DatasetInfo {
        query: req.query.clone(),
        episodes: dataset.episodes.len(),
        samples: dataset.len(),
        fingerprint: dataset.fingerprint.clone(),
    };
    let existing = out.join("config.json").exists();
    let (mut ck, params, opt_state) = if req.resume {
        let (ck, params) = load(out, &dev)?;
        if ck.dataset.fingerprint != info.fingerprint && !req.data_grown {
            return Err(TrainError::Config(format!(
                "{}: the checkpoint was trained on other episodes ({} episodes, query '{}'); this query gives {} \
                 episodes. Resume with the same data and query, or train into a new directory",
                out.display(),
                ck.dataset.episodes,
                ck.dataset.query,
                info.episodes
            )));
        }
        let opath = out.join(&ck.optimizer);
        let state = candle_core::safetensors::load(&opath, &dev).map_err(|e| TrainError::Invalid {
            path: opath.clone(),
            what: format!("unreadable optimiser state: {e}"),
        })?;
        let mut ck = ck;
        ck.dataset = info.clone();
        // More iterations may be asked for on resume; the rest of the configuration is the run's.
        ck.train.iterations = req.train.iterations.max(ck.iteration);
        (ck, params, Some(state))
    } else {
        if existing {
            return Err(TrainError::Config(format!(
                "{} already holds a model; pass --resume to continue it, or choose another --out",
                out.display()
            )));
        }
        req.model.validate().map_err(|e| TrainError::Config(e.to_string()))?;
        if req.train.batch == 0 {
            return Err(TrainError::Config("--batch must be at least 1".into()));
        }
        let params = model::init(&req.model, req.train.seed, &dev)?;
        let ck = Checkpoint {
            format: FORMAT.into(),
            h2r_version: env!("CARGO_PKG_VERSION").into(),
            model: req.model.clone(),
            train: req.train.clone(),
            iteration: 0,
            epoch: 0,
            weights: String::new(),
            optimizer: String::new(),
            dataset: info.clone(),
            last_loss: None,
        };
        (ck, params, None)
    };
    if ck.model.target == Target::Grasp
        && let Some(ep) = dataset.episodes.iter().find(|e| !e.has_grasps())
    {
        return Err(TrainError::Config(format!(
            "episode {} of campaign {} never closed the gripper; the grasp target is where the expert \
             closed it (query status=success)",
            ep.seed, ep.campaign
        )));
    }
    let vars = model::to_vars(&params)?;
    let params = model::from_vars(&vars);
    let mut adam = Adam::new(&vars, ck.train.learning_rate, ck.train.weight_decay)?;
    if let Some(state) = opt_state {
        adam.restore(&state, ck.iteration)
            .map_err(|what| TrainError::Invalid { path: out.join(&ck.optimizer), what })?;
    }
    let mut rows = read_losses(&out.join("losses.csv"), ck.iteration)?;
    let maker = BatchMaker::new(dataset.clone(), ck.model.clone(), ck.train.batch, ck.train.seed)
        .with_proprio_dropout(ck.train.proprio_dropout);
    let mut loader = Loader::new(&maker, ck.iteration, ck.train.loader_threads);
    let mut window = (Instant::now(), 0u64);
    let (mut sum, mut sum_a, mut sum_p, mut n) = (0.0, 0.0, 0.0, 0u64);
    while ck.iteration < ck.train.iterations {
        let (_, batch) = loader.next_batch();
        adam.lr = ck.train.lr_schedule.rate(ck.train.learning_rate, ck.iteration, ck.train.iterations);
        let m = Model { cfg: &ck.model, params: &params };
        let o = m.forward(&batch, &dev)?;
        let l = model::losses(&o, &batch, ck.train.prediction_weight, &dev)?;
        let grads = l.total.backward()?;
        adam.step(&vars, &grads)?;
        ck.iteration += 1;
        sum += l.total.to_scalar::<f32>()? as f64;
        sum_a += l.action as f64;
        sum_p += l.prediction as f64;
        n += 1;
        window.1 += batch.size as u64;
        let last = ck.iteration == ck.train.iterations;
        if ck.iteration % ck.train.log_every.max(1) == 0 || last {
            let row = LossRow {
                iteration: ck.iteration,
                loss: sum / n as f64,
                action_loss: sum_a / n as f64,
                prediction_loss: sum_p / n as f64,
                samples_per_second: window.1 as f64 / window.0.elapsed().as_secs_f64().max(1e-9),
            };
            (sum, sum_a, sum_p, n) = (0.0, 0.0, 0.0, 0);
            window = (Instant::now(), 0);
            ck.last_loss = Some(row.clone());
            rows.push(row);
        }
        if ck.iteration % ck.train.checkpoint_every.max(1) == 0 || last {
            ck.epoch = maker.position(ck.iteration).0;
            checkpoint(out, &mut ck, &params, &adam, &rows)?;
        }
        progress(&Progress {
            iteration: ck.iteration,
            iterations: ck.train.iterations,
            last: ck.last_loss.clone(),
        });
    }
    Ok((ck, params))
}

fn checkpoint(
    out: &Path,
    ck: &mut Checkpoint,
    params: &Params,
    adam: &Adam,
    rows: &[LossRow],
) -> Result<(), TrainError> {
    let old = (ck.weights.clone(), ck.optimizer.clone());
    ck.weights = format!("model-{:08}.safetensors", ck.iteration);
    ck.optimizer = format!("optimizer-{:08}.safetensors", ck.iteration);
    save_tensors(&out.join(&ck.weights), params.iter().map(|(k, t)| (k.clone(), t.clone())))?;
    save_tensors(&out.join(&ck.optimizer), adam.state())?;
    write_losses(out, rows)?;
    let cfg_path = out.join("config.json");
    let json = serde_json::to_string_pretty(ck).expect("the checkpoint serialises");
    write_atomic(&cfg_path, |tmp| std::fs::write(tmp, json + "\n").map_err(io(tmp)))?;
    for f in [old.0, old.1] {
        if !f.is_empty() && f != ck.weights && f != ck.optimizer {
            let _ = std::fs::remove_file(out.join(f));
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::loader::tests::synthetic_dataset;

    fn request(out: &Path, iterations: u64, resume: bool) -> TrainRequest<'_> {
        let train = TrainConfig {
            iterations,
            batch: 4,
            checkpoint_every: 2,
            log_every: 1,
            loader_threads: 2,
            // Constant: this test stops a run by giving it fewer iterations, which would also
            // shorten a cosine schedule (a run killed and resumed with the same --iterations
            // keeps its schedule: the rate is a function of the iteration and the total only).
            lr_schedule: crate::config::LrSchedule::Constant,
            ..Default::default()
        };
        TrainRequest {
            out,
            model: ModelConfig::small(),
            train,
            query: "test".into(),
            resume,
            data_grown: false,
        }
    }

    fn outputs(cfg: &ModelConfig, params: &Params, ds: &Arc<Dataset>) -> Vec<f32> {
        let batch = BatchMaker::new(ds.clone(), cfg.clone(), 5, 99).make(0);
        let o = Model { cfg, params }.forward(&batch, &Device::Cpu).unwrap();
        o.action.flatten_all().unwrap().to_vec1().unwrap()
    }

    #[test]
    fn a_checkpoint_round_trip_gives_the_same_outputs() {
        let dir = tempfile::tempdir().unwrap();
        let ds = Arc::new(synthetic_dataset(3, 5));
        let (ck, params) = train(request(dir.path(), 3, false), ds.clone(), &mut |_| {}).unwrap();
        assert_eq!(ck.iteration, 3);
        let (loaded_ck, loaded) = load(dir.path(), &Device::Cpu).unwrap();
        assert_eq!(loaded_ck.iteration, 3);
        assert_eq!(outputs(&ck.model, &params, &ds), outputs(&loaded_ck.model, &loaded, &ds));
        // The log has a row per iteration and the plot is a PNG.
        let csv = std::fs::read_to_string(dir.path().join("losses.csv")).unwrap();
        assert_eq!(csv.lines().count(), 1 + 3);
        assert_eq!(&std::fs::read(dir.path().join("loss.png")).unwrap()[..4], b"\x89PNG");
        // Only the last checkpoint's files remain, and no temporary files.
        let names: Vec<String> = std::fs::read_dir(dir.path())
            .unwrap()
            .map(|e| e.unwrap().file_name().into_string().unwrap())
            .collect();
        assert!(names.iter().all(|n| !n.starts_with('.')), "{names:?}");
        assert_eq!(names.iter().filter(|n| n.starts_with("model-")).count(), 1, "{names:?}");
    }

    #[test]
    fn resuming_gives_the_same_weights_as_an_uninterrupted_run() {
        let ds = Arc::new(synthetic_dataset(3, 5));
        let straight = tempfile::tempdir().unwrap();
        let (_, a) = train(request(straight.path(), 6, false), ds.clone(), &mut |_| {}).unwrap();
        let split = tempfile::tempdir().unwrap();
        train(request(split.path(), 3, false), ds.clone(), &mut |_| {}).unwrap();
        let (ck, b) = train(request(split.path(), 6, true), ds.clone(), &mut |_| {}).unwrap();
        assert_eq!(ck.iteration, 6);
        for (k, t) in &a {
            let (x, y): (Vec<f32>, Vec<f32>) =
                (t.flatten_all().unwrap().to_vec1().unwrap(), b[k].flatten_all().unwrap().to_vec1().unwrap());
            assert_eq!(x, y, "{k} differs after resuming");
        }
        let rows = |d: &Path| std::fs::read_to_string(d.join("losses.csv")).unwrap().lines().count();
        assert_eq!(rows(straight.path()), rows(split.path()));
    }

    #[test]
    fn an_existing_model_is_kept_and_other_data_cannot_resume_it() {
        let dir = tempfile::tempdir().unwrap();
        let ds = Arc::new(synthetic_dataset(2, 4));
        train(request(dir.path(), 2, false), ds.clone(), &mut |_| {}).unwrap();
        let before = std::fs::read(dir.path().join("config.json")).unwrap();
        let e = train(request(dir.path(), 4, false), ds, &mut |_| {}).unwrap_err().to_string();
        assert!(e.contains("already holds a model") && e.contains("--resume"), "{e}");
        let e = train(request(dir.path(), 4, true), Arc::new(synthetic_dataset(3, 4)), &mut |_| {})
            .unwrap_err()
            .to_string();
        assert!(e.contains("other episodes"), "{e}");
        assert_eq!(before, std::fs::read(dir.path().join("config.json")).unwrap());
    }

    #[test]
    fn the_grasp_target_learns_the_grasps_and_refuses_an_episode_that_never_closed() {
        let dir = tempfile::tempdir().unwrap();
        let grasp = |out| TrainRequest {
            model: ModelConfig { target: Target::Grasp, ..ModelConfig::small() },
            ..request(out, 2, false)
        };
        let (ck, params) = train(grasp(dir.path()), Arc::new(synthetic_dataset(2, 4)), &mut |_| {}).unwrap();
        assert_eq!(load(dir.path(), &Device::Cpu).unwrap().0.model.target, Target::Grasp);
        // The grasp head's outputs are on the grasps' scale (decimetres), not the steps'.
        let step = ModelConfig::small();
        let big = |o: Vec<f32>| o.chunks(6).map(|a| a[0].abs()).sum::<f32>();
        let ds = Arc::new(synthetic_dataset(2, 4));
        assert!(big(outputs(&ck.model, &params, &ds)) > 5.0 * big(outputs(&step, &params, &ds)));
        let mut eps = synthetic_dataset(2, 4).episodes;
        eps[1].grasps.clear();
        let other = tempfile::tempdir().unwrap();
        let e = train(grasp(other.path()), Arc::new(Dataset::from_episodes(eps).unwrap()), &mut |_| {})
            .unwrap_err()
            .to_string();
        assert!(e.contains("episode 1") && e.contains("never closed"), "{e}");
        assert!(!other.path().join("config.json").exists());
    }

    #[test]
    fn a_damaged_checkpoint_is_refused_with_its_name() {
        let dir = tempfile::tempdir().unwrap();
        train(request(dir.path(), 2, false), Arc::new(synthetic_dataset(2, 4)), &mut |_| {}).unwrap();
        let (ck, _) = load(dir.path(), &Device::Cpu).unwrap();
        let weights = dir.path().join(&ck.weights);
        let bytes = std::fs::read(&weights).unwrap();
        std::fs::write(&weights, &bytes[..bytes.len() / 2]).unwrap();
        let e = load(dir.path(), &Device::Cpu).unwrap_err().to_string();
        assert!(e.contains(&ck.weights), "{e}");
        std::fs::write(dir.path().join("config.json"), "{").unwrap();
        let e = load(dir.path(), &Device::Cpu).unwrap_err().to_string();
        assert!(e.contains("config.json") && e.contains("not an h2r policy config"), "{e}");
    }
}
