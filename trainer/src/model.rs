//! The forecast-aided point-cloud policy (paper A.3): PointNet++ over the grouped points, a
//! policy head for the 6-D egocentric action and a prediction head for the object's motion over
//! the next steps; and the losses (point matching on the gripper's control points).

use std::collections::BTreeMap;

use candle_core::{D, DType, Device, Result, Tensor, Var};
use rand::Rng;

use crate::config::{ModelConfig, Target};
use crate::dataset::FUTURE;
use crate::loader::Batch;

/// Gripper control points in the hand frame (facts file), as the columns of a 3 x 4 matrix.
pub const CONTROL_POINTS: [[f32; 3]; 4] =
    [[0.053, 0.0, 0.075], [-0.053, 0.0, 0.075], [0.053, 0.0, 0.105], [-0.053, 0.0, 0.105]];

/// Positions enter the network in decimetres and actions leave it in units of about their
/// spread in the demonstrations (1 cm, 0.05 rad): with both near unit scale, Adam's steps fit
/// the output's scale and the fit is several times faster than in metres and radians.
pub const POSITION_SCALE: f32 = 10.0;
pub const ACTION_SCALE: [f32; 6] = [0.01, 0.01, 0.01, 0.05, 0.05, 0.05];
/// The same for grasps (`Target::Grasp`), which lie up to half a metre and a half turn away.
pub const GRASP_SCALE: [f32; 6] = [0.1, 0.1, 0.1, 0.5, 0.5, 0.5];

/// The per-column input scales of the first level: offset, then the point features (position,
/// labels, and past positions or a one-hot time).
fn input_scales(cfg: &ModelConfig) -> Vec<f32> {
    use crate::flow::Features;
    let mut s = vec![POSITION_SCALE; 6];
    s.extend_from_slice(&[1.0, 1.0]);
    match cfg.features {
        Features::Flow => s.extend_from_slice(&[POSITION_SCALE; 3 * crate::flow::PAST]),
        Features::NoFlow => {}
        Features::FrameStack => s.extend_from_slice(&[1.0; crate::flow::PAST + 1]),
    }
    s
}

/// The network's parameters by name (`sa1.0.weight`, ...), in a fixed order.
pub type Params = BTreeMap<String, Tensor>;

/// The layer shapes of a configuration: (name, input width, output width), in order.
pub fn layers(cfg: &ModelConfig) -> Vec<(String, usize, usize)> {
    let c = cfg.features.channels();
    let mut out = Vec::new();
    let mut stack = |prefix: &str, input: usize, widths: &[usize]| {
        let mut w = input;
        for (i, &o) in widths.iter().enumerate() {
            out.push((format!("{prefix}.{i}"), w, o));
            w = o;
        }
        w
    };
    let c1 = stack("sa1", 3 + c, &cfg.sa1.mlp);
    let c2 = stack("sa2", 3 + c1, &cfg.sa2.mlp);
    let c3 = stack("global", 3 + c2, &cfg.global);
    let proprio = if cfg.proprioception { crate::sample::PROPRIO } else { 0 };
    let f = stack("fc", c3 + proprio, &cfg.fc);
    out.push(("action".into(), f, 6));
    if cfg.prediction_steps > 0 {
        out.push(("prediction".into(), f, 6 * cfg.prediction_steps));
    }
    out
}

/// Fresh parameters from a seed: He (Kaiming) uniform weights, U(-sqrt(6/in), sqrt(6/in)),
/// which keep the activations' scale through the ReLU stack (there is no normalisation layer),
/// and zero biases. (candle's CPU initialisers cannot be seeded, hence our own.)
pub fn init(cfg: &ModelConfig, seed: u64, device: &Device) -> Result<Params> {
    let mut rng = h2r_sim::rng::stream("trainer-init", &[seed]);
    let mut p = Params::new();
    for (name, i, o) in layers(cfg) {
        let bound = (6.0 / i as f32).sqrt();
        let w: Vec<f32> = (0..i * o).map(|_| rng.random_range(-bound..bound)).collect();
        p.insert(format!("{name}.weight"), Tensor::from_vec(w, (o, i), device)?);
        p.insert(format!("{name}.bias"), Tensor::zeros(o, DType::F32, device)?);
    }
    Ok(p)
}

/// Checks that `params` have exactly the shapes `cfg` needs.
pub fn check(cfg: &ModelConfig, params: &Params) -> std::result::Result<(), String> {
    let want = layers(cfg);
    if params.len() != 2 * want.len() {
        return Err(format!("{} tensors, the configuration needs {}", params.len(), 2 * want.len()));
    }
    for (name, i, o) in want {
        let w = params.get(&format!("{name}.weight")).ok_or(format!("{name}.weight is missing"))?;
        let b = params.get(&format!("{name}.bias")).ok_or(format!("{name}.bias is missing"))?;
        if w.dims() != [o, i] || b.dims() != [o] {
            return Err(format!(
                "{name}: shapes {:?} and {:?}, expected [{o}, {i}] and [{o}]",
                w.dims(),
                b.dims()
            ));
        }
    }
    Ok(())
}

/// The network's outputs for a batch.
pub struct Output {
    /// B x 6.
    pub action: Tensor,
    /// B x (6 * prediction_steps), or `None` without a prediction head.
    pub prediction: Option<Tensor>,
}

pub struct Model<'a> {
    pub cfg: &'a ModelConfig,
    pub params: &'a Params,
}

impl Model<'_> {
    fn linear(&self, name: &str, x: &Tensor) -> Result<Tensor> {
        let w = &self.params[&format!("{name}.weight")];
        let b = &self.params[&format!("{name}.bias")];
        // The bias as a rank-one product (ones x b) rather than a broadcast add: its gradient
        // is then a matrix product too, where candle's CPU backend would otherwise sum the
        // rows with a strided reduction that costs more than the layer itself.
        let ones = Tensor::ones((x.dim(0)?, 1), x.dtype(), x.device())?;
        x.matmul(&w.t()?)? + ones.matmul(&b.unsqueeze(0)?)?
    }

    fn mlp(&self, prefix: &str, n: usize, x: Tensor) -> Result<Tensor> {
        let mut x = x;
        for i in 0..n {
            x = self.linear(&format!("{prefix}.{i}"), &x)?;
            // Only where rows are few (per centre of the last level, per sample): normalising
            // the per-point levels too fits a little faster per iteration but costs 2.3 times
            // the iteration on CPU.
            if self.cfg.layer_norm && (prefix == "global" || prefix == "fc") {
                x = layer_norm(&x)?;
            }
            x = x.relu()?;
        }
        Ok(x)
    }

    pub fn forward(&self, batch: &Batch, device: &Device) -> Result<Output> {
        let cfg = self.cfg;
        let b = batch.size;
        let (m1, k1, m2, k2) = (cfg.sa1.centres, cfg.sa1.samples, cfg.sa2.centres, cfg.sa2.samples);
        let c = cfg.features.channels();
        let scales = Tensor::from_vec(input_scales(cfg), (1, 3 + c), device)?;
        let x = Tensor::from_slice(&batch.sa1, (b * m1 * k1, 3 + c), device)?.broadcast_mul(&scales)?;
        let h1 = self.mlp("sa1", cfg.sa1.mlp.len(), x)?;
        let h1 = h1.reshape((b * m1, k1, ()))?.max(1)?;
        let idx = Tensor::from_slice(&batch.sa2_index, b * m2 * k2, device)?;
        let off =
            (Tensor::from_slice(&batch.sa2_offset, (b * m2 * k2, 3), device)? * f64::from(POSITION_SCALE))?;
        let x2 = Tensor::cat(&[&off, &h1.index_select(&idx, 0)?], 1)?;
        let h2 = self.mlp("sa2", cfg.sa2.mlp.len(), x2)?.reshape((b * m2, k2, ()))?.max(1)?;
        let centres =
            (Tensor::from_slice(&batch.centres2, (b * m2, 3), device)? * f64::from(POSITION_SCALE))?;
        let x3 = Tensor::cat(&[&centres, &h2], 1)?;
        let g = self.mlp("global", cfg.global.len(), x3)?.reshape((b, m2, ()))?.max(1)?;
        let g = if cfg.proprioception {
            let p = Tensor::from_slice(&batch.proprio, (b, crate::sample::PROPRIO), device)?;
            Tensor::cat(&[&g, &p], 1)?
        } else {
            g
        };
        let f = self.mlp("fc", cfg.fc.len(), g)?;
        let action_scale = Tensor::from_slice(&ACTION_SCALE, (1, 6), device)?;
        let head_scale = match cfg.target {
            Target::Step => action_scale.clone(),
            Target::Grasp => Tensor::from_slice(&GRASP_SCALE, (1, 6), device)?,
        };
        let action = self.linear("action", &f)?.broadcast_mul(&head_scale)?;
        let prediction = if cfg.prediction_steps > 0 {
            let p = self.linear("prediction", &f)?.reshape((b, cfg.prediction_steps, 6))?;
            Some(p.broadcast_mul(&action_scale.unsqueeze(0)?)?.reshape((b, cfg.prediction_steps * 6))?)
        } else {
            None
        };
        Ok(Output { action, prediction })
    }
}

/// Each row of `x` (N x C) shifted to mean 0 and scaled to variance 1 across its channels.
fn layer_norm(x: &Tensor) -> Result<Tensor> {
    let centred = x.broadcast_sub(&x.mean_keepdim(1)?)?;
    let std = (centred.sqr()?.mean_keepdim(1)? + 1e-5)?.sqrt()?;
    centred.broadcast_div(&std)
}

/// The control points moved by 6-D motions `x` (N x 6: translation, XYZ-Euler angles with
/// R = Rx(a) Ry(b) Rz(c), as `sim::policy::delta_pose`): N x 3 x 4.
pub fn moved_control_points(x: &Tensor) -> Result<Tensor> {
    let n = x.dim(0)?;
    let col = |i: usize| x.narrow(1, i, 1);
    let (a, b, c) = (col(3)?, col(4)?, col(5)?);
    let (ca, sa, cb, sb, cc, sc) = (a.cos()?, a.sin()?, b.cos()?, b.sin()?, c.cos()?, c.sin()?);
    let m = [
        (&cb * &cc)?,
        (&cb * &sc)?.neg()?,
        sb.clone(),
        ((&sa * &sb)? * &cc)?.add(&(&ca * &sc)?)?,
        (&ca * &cc)?.sub(&((&sa * &sb)? * &sc)?)?,
        (&sa * &cb)?.neg()?,
        (&sa * &sc)?.sub(&((&ca * &sb)? * &cc)?)?,
        ((&ca * &sb)? * &sc)?.add(&(&sa * &cc)?)?,
        (&ca * &cb)?,
    ];
    let r = Tensor::cat(&m.iter().collect::<Vec<_>>(), 1)?.reshape((n, 3, 3))?;
    let pts: Vec<f32> = (0..3).flat_map(|row| CONTROL_POINTS.iter().map(move |p| p[row])).collect();
    let p = Tensor::from_vec(pts, (3, 4), x.device())?.to_dtype(x.dtype())?;
    let t = x.narrow(1, 0, 3)?.unsqueeze(2)?;
    r.broadcast_matmul(&p)?.broadcast_add(&t)
}

/// Mean L1 distance between the control points moved by `pred` and by `target` (N x 6 each).
pub fn point_matching_loss(pred: &Tensor, target: &Tensor) -> Result<Tensor> {
    (moved_control_points(pred)? - moved_control_points(target)?)?.abs()?.mean_all()
}

/// The losses of one batch.
pub struct Losses {
    pub total: Tensor,
    pub action: f32,
    pub prediction: f32,
}

pub fn losses(out: &Output, batch: &Batch, prediction_weight: f64, device: &Device) -> Result<Losses> {
    let b = batch.size;
    let target = Tensor::from_slice(&batch.actions, (b, 6), device)?;
    let action = point_matching_loss(&out.action, &target)?;
    let (total, prediction) = match &out.prediction {
        Some(p) => {
            let steps = p.dim(D::Minus1)? / 6;
            // The batch carries FUTURE steps; the head predicts the first `steps` of them.
            let future = Tensor::from_slice(&batch.future, (b, FUTURE, 6), device)?.narrow(1, 0, steps)?;
            let l = point_matching_loss(&p.reshape((b * steps, 6))?, &future.reshape((b * steps, 6))?)?;
            ((&action + l.affine(prediction_weight, 0.0)?)?, l.to_scalar::<f32>()?)
        }
        None => (action.clone(), 0.0),
    };
    Ok(Losses { action: action.to_scalar::<f32>()?, prediction, total })
}

/// Parameters as trainable variables, and back.
pub fn to_vars(p: &Params) -> Result<BTreeMap<String, Var>> {
    p.iter().map(|(k, t)| Ok((k.clone(), Var::from_tensor(t)?))).collect()
}

pub fn from_vars(v: &BTreeMap<String, Var>) -> Params {
    v.iter().map(|(k, var)| (k.clone(), var.as_tensor().clone())).collect()
}

pub fn zeros_like(p: &Params) -> Result<Params> {
    p.iter().map(|(k, t)| Ok((k.clone(), t.zeros_like()?))).collect()
}

pub const DTYPE: DType = DType::F32;

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sample;

    fn synthetic_batch(cfg: &ModelConfig, n: usize) -> Batch {
        let c = cfg.features.channels();
        let mut batch = Batch::default();
        for s in 0..n {
            let mut r = h2r_sim::rng::stream("test-batch", &[s as u64]);
            let feats: Vec<f32> = (0..cfg.points * c).map(|_| r.random_range(-0.1..0.1)).collect();
            let a: [f32; 6] = std::array::from_fn(|i| {
                if i < 3 { r.random_range(-0.03..0.03) } else { r.random_range(-0.2..0.2) }
            });
            let proprio: [f32; sample::PROPRIO] = std::array::from_fn(|_| r.random_range(-1.0..1.0));
            batch.push(cfg, sample::group(cfg, &feats), &proprio, &a, &[a; 3]);
        }
        batch
    }

    #[test]
    fn the_moved_control_points_match_delta_pose() {
        let x = [0.01, -0.02, 0.03, 0.3, -0.2, 0.1];
        let t = Tensor::from_slice(&x.map(|v| v as f32), (1, 6), &Device::Cpu).unwrap();
        let m: Vec<Vec<f32>> = moved_control_points(&t).unwrap().squeeze(0).unwrap().to_vec2().unwrap();
        let pose = h2r_sim::policy::delta_pose(&[x[0], x[1], x[2]], &[x[3], x[4], x[5]]);
        for (j, p) in CONTROL_POINTS.iter().enumerate() {
            let q = pose * nalgebra::Point3::new(p[0] as f64, p[1] as f64, p[2] as f64);
            for i in 0..3 {
                assert!((m[i][j] as f64 - q[i]).abs() < 1e-6, "point {j} axis {i}: {} vs {}", m[i][j], q[i]);
            }
        }
    }

    #[test]
    fn the_loss_is_zero_for_identical_actions_and_grows_with_the_error() {
        let dev = Device::Cpu;
        let a = Tensor::from_slice(&[0.01f32, 0.02, -0.01, 0.1, -0.1, 0.2], (1, 6), &dev).unwrap();
        let loss = |b: &Tensor| point_matching_loss(&a, b).unwrap().to_scalar::<f32>().unwrap();
        assert!(loss(&a) < 1e-9);
        let mut last = 0.0;
        for e in [0.001f32, 0.005, 0.02, 0.05] {
            let b = (&a + Tensor::from_slice(&[e, 0.0, 0.0, 0.0, 0.0, e], (1, 6), &dev).unwrap()).unwrap();
            let l = loss(&b);
            assert!(l > last, "error {e}: loss {l} not above {last}");
            last = l;
        }
        // A pure translation error d moves every control point by d: the mean L1 is |d| / 3.
        let b =
            (&a + Tensor::from_slice(&[0.03f32, 0.0, 0.0, 0.0, 0.0, 0.0], (1, 6), &dev).unwrap()).unwrap();
        assert!((loss(&b) - 0.01).abs() < 1e-6);
    }

    #[test]
    fn one_training_step_lowers_the_loss_on_a_fixed_batch() {
        let dev = Device::Cpu;
        for layer_norm in [false, true] {
            let cfg = ModelConfig { layer_norm, ..ModelConfig::small() };
            let batch = synthetic_batch(&cfg, 8);
            let vars = to_vars(&init(&cfg, 3, &dev).unwrap()).unwrap();
            let params = from_vars(&vars);
            let loss = || {
                let o = Model { cfg: &cfg, params: &params }.forward(&batch, &dev).unwrap();
                losses(&o, &batch, 0.1, &dev).unwrap()
            };
            let value = |l: &Losses| l.total.to_scalar::<f32>().unwrap();
            // Adam's first step moves every parameter by about the learning rate; at a tenth of the
            // training rate that is a small step along the gradient, which must lower the loss.
            let mut adam = crate::adam::Adam::new(&vars, 1e-4, 1e-4).unwrap();
            let before = loss();
            adam.step(&vars, &before.total.backward().unwrap()).unwrap();
            let after = loss();
            assert!(value(&after) < value(&before), "loss {} -> {}", value(&before), value(&after));
            // And at the training rate, a few steps fit the fixed batch better.
            adam.lr = 1e-3;
            for _ in 0..10 {
                let l = loss();
                adam.step(&vars, &l.total.backward().unwrap()).unwrap();
            }
            assert!(value(&loss()) < 0.8 * value(&before), "loss {} -> {}", value(&before), value(&loss()));
        }
    }

    #[test]
    fn the_past_motions_reach_the_action_only_with_proprioception() {
        let dev = Device::Cpu;
        for on in [false, true] {
            let cfg = ModelConfig { proprioception: on, ..ModelConfig::small() };
            let params = init(&cfg, 4, &dev).unwrap();
            let fc_in = params["fc.0.weight"].dims()[1];
            assert_eq!(fc_in, cfg.global.last().unwrap() + if on { sample::PROPRIO } else { 0 });
            let batch = synthetic_batch(&cfg, 2);
            let mut moved = batch.clone();
            moved.proprio.iter_mut().for_each(|v| *v += 0.5);
            let out = |b: &Batch| -> Vec<f32> {
                let o = Model { cfg: &cfg, params: &params }.forward(b, &dev).unwrap();
                o.action.flatten_all().unwrap().to_vec1().unwrap()
            };
            assert_eq!(out(&batch) != out(&moved), on, "proprioception {on}");
        }
    }

    #[test]
    fn layer_norm_gives_each_row_zero_mean_and_unit_variance_and_needs_no_parameters() {
        let dev = Device::Cpu;
        let x = Tensor::from_slice(&[1.0f32, 2.0, 3.0, 6.0, -4.0, 0.0, 0.0, 4.0], (2, 4), &dev).unwrap();
        let y: Vec<Vec<f32>> = layer_norm(&x).unwrap().to_vec2().unwrap();
        // Row one: mean 3, variance 3.5.
        let s = 3.5f32.sqrt();
        for (got, want) in y[0].iter().zip([-2.0 / s, -1.0 / s, 0.0, 3.0 / s]) {
            assert!((got - want).abs() < 1e-4, "{:?}", y[0]);
        }
        for row in &y {
            let mean = row.iter().sum::<f32>() / 4.0;
            let var = row.iter().map(|v| (v - mean).powi(2)).sum::<f32>() / 4.0;
            assert!(mean.abs() < 1e-6 && (var - 1.0).abs() < 1e-3, "{row:?}");
        }
        // The option changes the network's output, not its parameters; an old configuration
        // (without the field) reads as off.
        let on = ModelConfig { layer_norm: true, ..ModelConfig::small() };
        let params = init(&on, 5, &dev).unwrap();
        assert!(check(&ModelConfig::small(), &params).is_ok());
        let batch = synthetic_batch(&on, 2);
        let out = |cfg: &ModelConfig| -> Vec<f32> {
            let o = Model { cfg, params: &params }.forward(&batch, &dev).unwrap();
            o.action.flatten_all().unwrap().to_vec1().unwrap()
        };
        assert_ne!(out(&on), out(&ModelConfig::small()));
        let mut old = serde_json::to_value(ModelConfig::small()).unwrap();
        old.as_object_mut().unwrap().remove("layer_norm");
        assert!(!serde_json::from_value::<ModelConfig>(old).unwrap().layer_norm);
    }

    #[test]
    fn parameters_have_the_configured_shapes() {
        let cfg = ModelConfig::paper();
        let p = init(&cfg, 0, &Device::Cpu).unwrap();
        assert!(check(&cfg, &p).is_ok());
        assert!(check(&ModelConfig::small(), &p).is_err());
        let n: usize = p.values().map(|t| t.elem_count()).sum();
        assert!(n > 1_000_000, "{n} parameters");
    }
}
