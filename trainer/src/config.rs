//! Model and training configurations: the paper's (GPU-sized) and a small one that trains on a
//! laptop-class CPU. Both are written beside every checkpoint.

use serde::{Deserialize, Serialize};

use crate::flow::Features;

/// A model configuration that cannot be built: the field and what is wrong with it.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{field} {what}")]
pub struct ConfigError {
    pub field: String,
    pub what: &'static str,
}

fn invalid(field: impl Into<String>, what: &'static str) -> Result<(), ConfigError> {
    Err(ConfigError { field: field.into(), what })
}

/// One PointNet++ set-abstraction level: farthest-point centres, a ball query, a shared MLP.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SetAbstraction {
    /// Centres chosen by farthest-point sampling (at least 1, at most the level's input
    /// points). More centres see finer detail, at a linear cost.
    pub centres: usize,
    /// The ball query's radius around each centre, metres. Larger pools wider neighbourhoods
    /// (smoother, less local detail).
    pub radius: f32,
    /// Neighbours gathered per centre (at least 1; padded by repetition where fewer are in
    /// the ball).
    pub samples: usize,
    /// Widths of the shared MLP applied to each neighbour (non-empty, each at least 1); the
    /// last is the level's feature width.
    pub mlp: Vec<usize>,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ModelConfig {
    /// Points per observation fed to the network (a seeded subset of the recorded 1,024).
    /// Paper 1,024, small 512. Fewer train faster and see less of the object.
    pub points: usize,
    /// What each point carries besides its position: `flow` (the paper's scene flow from the
    /// previous frame) or a stack of past frames.
    pub features: Features,
    /// The first set-abstraction level (over the input points).
    pub sa1: SetAbstraction,
    /// The second level (over the first level's centres).
    pub sa2: SetAbstraction,
    /// The global level's shared MLP widths (max-pooled over the second level's centres;
    /// non-empty). Paper [256, 256, 512].
    pub global: Vec<usize>,
    /// Widths of the fully connected layers after the global feature, before the heads
    /// (may be empty). Paper [512, 1024, 512].
    pub fc: Vec<usize>,
    /// Future action steps (0.13 s each) the prediction head forecasts the object's motion
    /// over. Paper 3; 0 disables the head and its loss.
    pub prediction_steps: usize,
    /// Feed the end effector's last 3 measured motions (what the robot's own joint encoders
    /// tell it) to the fully connected layers beside the global point feature. Not in the
    /// paper; off in its configuration (and in checkpoints from before the option).
    #[serde(default)]
    pub proprioception: bool,
    /// Normalise the hidden activations of the global level (per centre) and of the fully
    /// connected layers (per sample) across channels, without a learnt gain or bias, before
    /// each ReLU. The paper's PointNet++ normalises (batch norm); without any normalisation the
    /// 12-layer stack learns slowly on CPU budgets. Not in the paper's text; off in both named
    /// configurations and in checkpoints from before the option.
    #[serde(default)]
    pub layer_norm: bool,
    /// What the action head learns (the paper's next step, or the grasp it leads to).
    /// Checkpoints from before the option learnt the next step.
    #[serde(default)]
    pub target: Target,
}

/// The action head's label.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Target {
    /// The expert's next 6-D egocentric motion (the paper's).
    #[default]
    Step,
    /// Where the expert's gripper closes on the object: that pose relative to the object, carried
    /// to the object's current pose, in the current end-effector frame. The policy then moves
    /// there through a stand-off ([`crate::policy::approach`]). The next step depends on the
    /// expert's plan, which one frame does not show; the grasp depends on the object's shape and
    /// where the hand holds it, which the cloud does show.
    Grasp,
}

impl ModelConfig {
    /// The paper's network (facts file): SA(32, 0.02, 64, [64, 64, 128]), SA(32, 0.04, 128,
    /// [128, 128, 256]), global [256, 256, 512], FC 512-1024-512.
    pub fn paper() -> ModelConfig {
        ModelConfig {
            points: 1024,
            features: Features::Flow,
            sa1: SetAbstraction { centres: 32, radius: 0.02, samples: 64, mlp: vec![64, 64, 128] },
            sa2: SetAbstraction { centres: 32, radius: 0.04, samples: 128, mlp: vec![128, 128, 256] },
            global: vec![256, 256, 512],
            fc: vec![512, 1024, 512],
            prediction_steps: 3,
            proprioception: false,
            layer_norm: false,
            target: Target::Step,
        }
    }

    /// A quarter-width network over half the points, a quarter of the first level's samples,
    /// radii doubled to cover the sparser cloud: about 100 times fewer operations per sample
    /// than the paper's, so that it trains on two CPU cores in minutes.
    pub fn small() -> ModelConfig {
        ModelConfig {
            points: 512,
            features: Features::Flow,
            sa1: SetAbstraction { centres: 32, radius: 0.04, samples: 16, mlp: vec![32, 32, 64] },
            sa2: SetAbstraction { centres: 16, radius: 0.08, samples: 16, mlp: vec![64, 64, 128] },
            global: vec![128, 128, 256],
            fc: vec![256, 256],
            prediction_steps: 3,
            proprioception: false,
            layer_norm: false,
            target: Target::Step,
        }
    }

    pub fn by_name(name: &str) -> Option<ModelConfig> {
        match name {
            "paper" => Some(ModelConfig::paper()),
            "small" => Some(ModelConfig::small()),
            _ => None,
        }
    }

    /// Checks that the network can be built: every count and width at least 1, radii
    /// positive, each level no wider than its input.
    pub fn validate(&self) -> Result<(), ConfigError> {
        let pos =
            |v: usize, field: String| if v == 0 { invalid(field, "must be at least 1") } else { Ok(()) };
        pos(self.points, "points".into())?;
        for (name, sa) in [("sa1", &self.sa1), ("sa2", &self.sa2)] {
            pos(sa.centres, format!("{name}.centres"))?;
            pos(sa.samples, format!("{name}.samples"))?;
            if sa.mlp.is_empty() || sa.mlp.contains(&0) {
                invalid(format!("{name}.mlp"), "must be non-empty widths")?;
            }
            if !(sa.radius.is_finite() && sa.radius > 0.0) {
                invalid(format!("{name}.radius"), "must be positive")?;
            }
        }
        if self.sa1.centres > self.points {
            invalid("sa1.centres", "exceed the points")?;
        }
        if self.sa2.centres > self.sa1.centres {
            invalid("sa2.centres", "exceed sa1.centres")?;
        }
        if self.global.is_empty() || self.global.contains(&0) {
            invalid("global", "must be non-empty widths")?;
        }
        if self.fc.contains(&0) {
            invalid("fc", "must be widths of at least 1")?;
        }
        if self.features == Features::FrameStack && !self.points.is_multiple_of(4) {
            invalid("points", "must be divisible by 4 for frame stacking")?;
        }
        Ok(())
    }
}

/// How the learning rate moves over a run.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum LrSchedule {
    /// The configured rate throughout (the paper states no schedule).
    #[default]
    Constant,
    /// Half a cosine from the configured rate down to zero at the last iteration. With the
    /// point-matching L1 loss, Adam's steps keep their size however close the fit is, so a
    /// constant rate stalls at a noise floor that only a falling rate gets below.
    Cosine,
}

impl LrSchedule {
    /// The rate for optimiser step `t` (0-based) of `iterations`.
    pub fn rate(self, base: f64, t: u64, iterations: u64) -> f64 {
        match self {
            LrSchedule::Constant => base,
            LrSchedule::Cosine => {
                let x = t as f64 / iterations.max(1) as f64;
                base * 0.5 * (1.0 + (std::f64::consts::PI * x.min(1.0)).cos())
            }
        }
    }
}

/// How a model is trained. Each field: meaning, unit, default, and what moving it does.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TrainConfig {
    /// Optimiser steps in the run. Default 80,000 (the paper's budget on a GPU).
    pub iterations: u64,
    /// Samples per optimiser step (at least 1). Default 256. Larger averages noisier
    /// gradients away at a linear cost per step.
    pub batch: usize,
    /// Adam's step size at the start of the run. Default 0.001 (the paper's). Larger learns
    /// faster and settles less.
    pub learning_rate: f64,
    /// How the rate moves over the run: `constant` (default) or `cosine` down to zero.
    /// Checkpoints without the field trained at a constant rate.
    #[serde(default)]
    pub lr_schedule: LrSchedule,
    /// L2 weight decay added to the gradient (PyTorch Adam's `weight_decay`, as the paper).
    /// Default 0.0001. Larger keeps weights small (less overfitting, slower fit).
    pub weight_decay: f64,
    /// Weight of the prediction loss beside the action loss (the paper's lambda). Default
    /// 0.1; 0 trains the action head alone.
    pub prediction_weight: f64,
    /// With proprioception: the share of samples (0 to 1) whose past motions are hidden in
    /// training, so that the policy does not lean on them alone. Default 0.
    #[serde(default)]
    pub proprio_dropout: f32,
    /// Seeds the weights' initialisation, the sample order and the point subsets: the same
    /// seed, data and configuration give the same weights. Default 0.
    pub seed: u64,
    /// Loader threads assembling batches ahead of the optimiser. Default 1. More help where
    /// decoding shards, not the network, is the bottleneck.
    pub loader_threads: usize,
    /// Optimiser steps between checkpoints (a resumed run continues from the last). Default
    /// 1,000.
    pub checkpoint_every: u64,
    /// Optimiser steps between rows of `losses.csv`. Default 10.
    pub log_every: u64,
}

impl Default for TrainConfig {
    fn default() -> Self {
        TrainConfig {
            iterations: 80_000,
            batch: 256,
            learning_rate: 1e-3,
            lr_schedule: LrSchedule::Constant,
            weight_decay: 1e-4,
            prediction_weight: 0.1,
            proprio_dropout: 0.0,
            seed: 0,
            loader_threads: 1,
            checkpoint_every: 1000,
            log_every: 10,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_cosine_rate_falls_from_the_base_to_zero_and_constant_stays() {
        let s = LrSchedule::Cosine;
        assert_eq!(s.rate(1e-3, 0, 100), 1e-3);
        assert!((s.rate(1e-3, 50, 100) - 5e-4).abs() < 1e-12);
        assert!(s.rate(1e-3, 100, 100).abs() < 1e-12);
        let rates: Vec<f64> = (0..=100).map(|t| s.rate(1e-3, t, 100)).collect();
        assert!(rates.windows(2).all(|w| w[1] < w[0]), "not falling: {rates:?}");
        // Past the end (a resumed run's extra steps never get there, but no negative rate).
        assert!(s.rate(1e-3, 150, 100).abs() < 1e-12);
        assert!((0..100).all(|t| LrSchedule::Constant.rate(1e-3, t, 100) == 1e-3));
    }

    #[test]
    fn a_configuration_from_before_schedules_reads_as_constant() {
        let mut json = serde_json::to_value(TrainConfig::default()).unwrap();
        json.as_object_mut().unwrap().remove("lr_schedule");
        let cfg: TrainConfig = serde_json::from_value(json).unwrap();
        assert_eq!(cfg.lr_schedule, LrSchedule::Constant);
        let cosine = TrainConfig { lr_schedule: LrSchedule::Cosine, ..TrainConfig::default() };
        assert_eq!(serde_json::to_value(&cosine).unwrap()["lr_schedule"], "cosine");
    }
}
