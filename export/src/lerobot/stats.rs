//! `meta/stats.json`: each feature's minimum, maximum, mean, standard deviation and count,
//! per component over all frames (and the same per episode, in `meta/episodes/`). The cloud
//! is an unordered set, so its statistics reduce over its points as well (one value per
//! axis); frames where the camera had seen nothing are left out of them.

use std::collections::BTreeMap;

use serde::Serialize;

use super::features::Feature;
use super::frames::{Frames, Values};

/// Running sums for one feature.
#[derive(Clone)]
struct Running {
    min: Vec<f64>,
    max: Vec<f64>,
    sum: Vec<f64>,
    sum_sq: Vec<f64>,
    count: u64,
}

impl Running {
    /// `v`: frames of `dims`-wide components (a set's frames hold several such groups);
    /// frames not `seen` are skipped for a set.
    fn add<T: Copy>(&mut self, v: &[T], f: impl Fn(T) -> f64, dims: usize, unordered: bool, seen: &[bool]) {
        let per_frame = v.len() / seen.len().max(1);
        for (frame, &was_seen) in v.chunks_exact(per_frame.max(1)).zip(seen) {
            if unordered && !was_seen {
                continue;
            }
            for group in frame.chunks_exact(dims) {
                for (d, &x) in group.iter().enumerate() {
                    let x = f(x);
                    self.min[d] = self.min[d].min(x);
                    self.max[d] = self.max[d].max(x);
                    self.sum[d] += x;
                    self.sum_sq[d] += x * x;
                }
            }
            self.count += if unordered { (per_frame / dims) as u64 } else { 1 };
        }
    }
}

#[derive(Serialize)]
pub struct Summary {
    pub min: Vec<f64>,
    pub max: Vec<f64>,
    pub mean: Vec<f64>,
    pub std: Vec<f64>,
    pub count: [u64; 1],
}

pub struct Stats {
    features: Vec<(&'static str, bool, usize)>,
    running: Vec<Running>,
}

impl Stats {
    pub fn new(features: &[Feature]) -> Stats {
        let features: Vec<_> = features
            .iter()
            .map(|f| {
                // Components kept apart: a vector's each; a set's per-element ones.
                let dims = if f.unordered { f.shape[1..].iter().product() } else { f.width() };
                (f.name, f.unordered, dims)
            })
            .collect();
        let running = features
            .iter()
            .map(|&(_, _, d)| Running {
                min: vec![f64::INFINITY; d],
                max: vec![f64::NEG_INFINITY; d],
                sum: vec![0.0; d],
                sum_sq: vec![0.0; d],
                count: 0,
            })
            .collect();
        Stats { features, running }
    }

    /// Adds a placed episode's frames (every column, bookkeeping included).
    pub fn add(&mut self, frames: &Frames) {
        for ((col, &(_, unordered, dims)), r) in
            frames.columns.iter().zip(&self.features).zip(&mut self.running)
        {
            match col {
                Values::F32(v) => r.add(v, |x| x as f64, dims, unordered, &frames.seen),
                Values::I64(v) => r.add(v, |x| x as f64, dims, unordered, &frames.seen),
                Values::I8(v) => r.add(v, |x| x as f64, dims, unordered, &frames.seen),
            }
        }
    }

    /// Adds another set of statistics over the same features (an episode's, into the
    /// dataset's).
    pub fn merge(&mut self, other: &Stats) {
        for (r, o) in self.running.iter_mut().zip(&other.running) {
            for d in 0..r.min.len() {
                r.min[d] = r.min[d].min(o.min[d]);
                r.max[d] = r.max[d].max(o.max[d]);
                r.sum[d] += o.sum[d];
                r.sum_sq[d] += o.sum_sq[d];
            }
            r.count += o.count;
        }
    }

    pub fn finish(&self) -> BTreeMap<&'static str, Summary> {
        self.features
            .iter()
            .zip(&self.running)
            .map(|(&(name, _, _), r)| {
                let n = r.count.max(1) as f64;
                let mean: Vec<f64> = r.sum.iter().map(|s| s / n).collect();
                let std = r.sum_sq.iter().zip(&mean).map(|(q, m)| (q / n - m * m).max(0.0).sqrt()).collect();
                let empty = r.count == 0;
                let or0 = |v: &[f64]| if empty { vec![0.0; v.len()] } else { v.to_vec() };
                (name, Summary { min: or0(&r.min), max: or0(&r.max), mean, std, count: [r.count] })
            })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::lerobot::features;
    use crate::lerobot::frames::Frames;

    /// Two frames of a 2-point cloud (the first frame before anything was seen) and a state.
    #[test]
    fn clouds_reduce_over_points_and_unseen_frames_are_left_out() {
        let f: Vec<_> = features::all(Some(2))
            .into_iter()
            .filter(|f| matches!(f.name, "observation.state" | "observation.points"))
            .collect();
        let mut s = Stats::new(&f);
        let state = |a: f32| (0..9).map(|i| a + i as f32).collect::<Vec<f32>>();
        let frames = Frames {
            len: 2,
            columns: vec![
                Values::F32([state(0.0), state(2.0)].concat()),
                Values::F32(vec![0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0, 2.0, 3.0, 3.0, 4.0, 5.0]),
            ],
            seen: vec![false, true],
        };
        s.add(&frames);
        let out = s.finish();
        let st = &out["observation.state"];
        assert_eq!((st.min.len(), st.count), (9, [2]));
        assert_eq!((st.min[3], st.max[3], st.mean[3], st.std[3]), (3.0, 5.0, 4.0, 1.0));
        // Per axis over the seen frame's two points only: x in {1, 3}, y {2, 4}, z {3, 5}.
        let p = &out["observation.points"];
        assert_eq!(p.count, [2]);
        assert_eq!(
            (p.min.clone(), p.max.clone(), p.mean.clone()),
            (vec![1.0, 2.0, 3.0], vec![3.0, 4.0, 5.0], vec![2.0, 3.0, 4.0])
        );
        assert_eq!(p.std, vec![1.0; 3]);
    }
}
