//! Adam as the paper uses it (PyTorch's `Adam(lr, weight_decay)`: the L2 term is added to the
//! gradient). Written here rather than taken from candle-nn because candle-nn has only the
//! decoupled AdamW, and its moments cannot be read out for a checkpoint; a resumed run must
//! continue with the same moments to give the same weights.

use std::collections::BTreeMap;

use candle_core::backprop::GradStore;
use candle_core::{Result, Tensor, Var};

use crate::model::Params;

pub struct Adam {
    pub lr: f64,
    pub weight_decay: f64,
    pub beta1: f64,
    pub beta2: f64,
    pub eps: f64,
    /// Steps taken.
    pub t: u64,
    pub m: Params,
    pub v: Params,
}

impl Adam {
    pub fn new(vars: &BTreeMap<String, Var>, lr: f64, weight_decay: f64) -> Result<Adam> {
        let zeros = |_: ()| -> Result<Params> {
            vars.iter().map(|(k, v)| Ok((k.clone(), v.as_tensor().zeros_like()?))).collect()
        };
        Ok(Adam { lr, weight_decay, beta1: 0.9, beta2: 0.999, eps: 1e-8, t: 0, m: zeros(())?, v: zeros(())? })
    }

    pub fn step(&mut self, vars: &BTreeMap<String, Var>, grads: &GradStore) -> Result<()> {
        self.t += 1;
        let bc1 = 1.0 - self.beta1.powi(self.t as i32);
        let bc2 = 1.0 - self.beta2.powi(self.t as i32);
        for (name, var) in vars {
            // A parameter the loss does not reach (e.g. an unused head) keeps its value.
            let Some(g) = grads.get(var.as_tensor()) else { continue };
            let p = var.as_tensor();
            let g =
                if self.weight_decay > 0.0 { (g + p.affine(self.weight_decay, 0.0)?)? } else { g.clone() };
            let m = (self.m[name].affine(self.beta1, 0.0)? + g.affine(1.0 - self.beta1, 0.0)?)?;
            let v = (self.v[name].affine(self.beta2, 0.0)? + g.sqr()?.affine(1.0 - self.beta2, 0.0)?)?;
            let denom = v.affine(1.0 / bc2, 0.0)?.sqrt()?.affine(1.0, self.eps)?;
            let update = (m.affine(self.lr / bc1, 0.0)? / denom)?;
            var.set(&(p - update)?)?;
            let (m, v) = (m.detach(), v.detach());
            self.m.insert(name.clone(), m);
            self.v.insert(name.clone(), v);
        }
        Ok(())
    }

    /// The moments as one tensor map (`m.NAME`, `v.NAME`) for a checkpoint.
    pub fn state(&self) -> BTreeMap<String, Tensor> {
        let mut out = BTreeMap::new();
        for (k, t) in &self.m {
            out.insert(format!("m.{k}"), t.clone());
        }
        for (k, t) in &self.v {
            out.insert(format!("v.{k}"), t.clone());
        }
        out
    }

    /// Restores moments saved by [`Adam::state`]; `t` comes from the checkpoint's config.
    pub fn restore(
        &mut self,
        state: &std::collections::HashMap<String, Tensor>,
        t: u64,
    ) -> std::result::Result<(), String> {
        for (prefix, map) in [("m", &mut self.m), ("v", &mut self.v)] {
            for (k, cur) in map.iter_mut() {
                let s = state
                    .get(&format!("{prefix}.{k}"))
                    .ok_or(format!("optimiser state lacks {prefix}.{k}"))?;
                if s.dims() != cur.dims() {
                    return Err(format!(
                        "optimiser state {prefix}.{k} has shape {:?}, expected {:?}",
                        s.dims(),
                        cur.dims()
                    ));
                }
                *cur = s.clone();
            }
        }
        self.t = t;
        Ok(())
    }
}
