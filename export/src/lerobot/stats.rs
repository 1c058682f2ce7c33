//! `meta/stats.json`: each feature's minimum, maximum, mean, standard deviation, count and
//! quantiles (q01, q10, q50, q90, q99), per component. An episode's (its `stats/...` columns
//! in `meta/episodes/`) are exact over its frames; the dataset's are LeRobot's aggregate of
//! the episodes': min of minima, max of maxima, the pooled mean and standard deviation, and
//! each quantile the count-weighted mean of the episodes' (what LeRobot writes, and what
//! its `aggregate_stats` gives from the episodes table, not a quantile of the pooled frames).
//! The cloud is an unordered set, so its statistics reduce over its points as well (one value
//! per axis); frames where the camera had seen nothing are left out of them.

use std::collections::BTreeMap;

use serde::Serialize;

use super::features::Feature;
use super::frames::{Frames, Values};

/// The quantiles LeRobot's statistics carry, and their keys.
pub const QUANTILES: [(f64, &str); 5] =
    [(0.01, "q01"), (0.10, "q10"), (0.50, "q50"), (0.90, "q90"), (0.99, "q99")];

#[derive(Clone, Debug, Serialize)]
pub struct Summary {
    pub min: Vec<f64>,
    pub max: Vec<f64>,
    pub mean: Vec<f64>,
    pub std: Vec<f64>,
    pub count: [u64; 1],
    pub q01: Vec<f64>,
    pub q10: Vec<f64>,
    pub q50: Vec<f64>,
    pub q90: Vec<f64>,
    pub q99: Vec<f64>,
}

impl Summary {
    /// The statistic named `key` ("min", ..., "q99"; not "count").
    pub fn get(&self, key: &str) -> &[f64] {
        match key {
            "min" => &self.min,
            "max" => &self.max,
            "mean" => &self.mean,
            "std" => &self.std,
            "q01" => &self.q01,
            "q10" => &self.q10,
            "q50" => &self.q50,
            "q90" => &self.q90,
            "q99" => &self.q99,
            _ => panic!("no statistic {key}"),
        }
    }

    /// The statistics of `Summary::get`, in the episodes table's column order.
    pub const KEYS: [&'static str; 9] = ["min", "max", "mean", "std", "q01", "q10", "q50", "q90", "q99"];
}

/// `x`'s bits as an integer that orders as `f64::total_cmp` orders the floats (so a selection
/// compares integers), and back.
fn ordered(x: f64) -> i64 {
    let b = x.to_bits() as i64;
    b ^ (((b >> 63) as u64) >> 1) as i64
}

fn unordered(k: i64) -> f64 {
    f64::from_bits((k ^ (((k >> 63) as u64) >> 1) as i64) as u64)
}

/// The value at fractional rank `h` given the values at ranks floor(h) and floor(h) + 1:
/// linear interpolation between the closest ranks, numpy's default method.
fn between(x: f64, next: Option<f64>, h: f64) -> f64 {
    let t = h - h.floor();
    match next {
        Some(next) if t > 0.0 => x + (next - x) * t,
        _ => x,
    }
}

/// [`QUANTILES`] of `v` (reordered in place).
fn quantiles(v: &mut [f64]) -> [f64; 5] {
    let n = v.len();
    let (min, max) = v.iter().fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &x| (a.min(x), b.max(x)));
    // Small integers (labels, indices): counted, exactly, rather than selected.
    if max - min <= 4096.0 && v.iter().all(|x| x.fract() == 0.0) {
        let mut counts = vec![0u64; (max - min) as usize + 1];
        for &x in v.iter() {
            counts[(x - min) as usize] += 1;
        }
        // The value of rank r (0-based) from the cumulative counts.
        let at = |r: usize| {
            let mut seen = 0u64;
            for (i, &c) in counts.iter().enumerate() {
                seen += c;
                if seen > r as u64 {
                    return min + i as f64;
                }
            }
            max
        };
        return QUANTILES.map(|(q, _)| {
            let h = (n - 1) as f64 * q;
            let lo = h as usize;
            between(at(lo), (lo + 1 < n).then(|| at(lo + 1)), h)
        });
    }
    let mut keys: Vec<i64> = v.iter().map(|&x| ordered(x)).collect();
    let mut out = [0.0; 5];
    // Every value from the previous quantile's rank on is at least as large as it, so each
    // selection needs only that part.
    let mut from = 0;
    for (k, &(q, _)) in QUANTILES.iter().enumerate() {
        let h = (n - 1) as f64 * q;
        let lo = h as usize;
        let (_, &mut x, right) = keys[from..].select_nth_unstable(lo - from);
        let next = (h > lo as f64).then(|| right.iter().copied().min()).flatten();
        out[k] = between(unordered(x), next.map(unordered), h);
        from = lo;
    }
    out
}

/// One episode's values of one feature, component by component.
struct Values64 {
    per_component: Vec<Vec<f64>>,
}

impl Values64 {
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
                    self.per_component[d].push(f(x));
                }
            }
        }
    }

    /// `count`: frames (a vector) or points (a set).
    fn summary(mut self, count: u64) -> Summary {
        let n = self.per_component.first().map_or(0, Vec::len);
        let dims = self.per_component.len();
        let mut s = Summary {
            min: vec![0.0; dims],
            max: vec![0.0; dims],
            mean: vec![0.0; dims],
            std: vec![0.0; dims],
            count: [count],
            q01: vec![0.0; dims],
            q10: vec![0.0; dims],
            q50: vec![0.0; dims],
            q90: vec![0.0; dims],
            q99: vec![0.0; dims],
        };
        if n == 0 {
            return s;
        }
        for (d, v) in self.per_component.iter_mut().enumerate() {
            let (mut min, mut max, mut sum, mut sum_sq) = (f64::INFINITY, f64::NEG_INFINITY, 0.0, 0.0);
            for &x in v.iter() {
                min = min.min(x);
                max = max.max(x);
                sum += x;
                sum_sq += x * x;
            }
            let mean = sum / n as f64;
            (s.min[d], s.max[d], s.mean[d]) = (min, max, mean);
            s.std[d] = (sum_sq / n as f64 - mean * mean).max(0.0).sqrt();
            let [q01, q10, q50, q90, q99] = quantiles(v);
            (s.q01[d], s.q10[d], s.q50[d], s.q90[d], s.q99[d]) = (q01, q10, q50, q90, q99);
        }
        s
    }
}

/// One episode's statistics, gathered from its frames.
pub struct Stats {
    features: Vec<(&'static str, bool, usize)>,
    values: Vec<Values64>,
    counts: Vec<u64>,
}

/// Components kept apart per feature: a vector's each; a set's per-element ones.
fn components(features: &[Feature]) -> Vec<(&'static str, bool, usize)> {
    features
        .iter()
        .map(|f| {
            let dims = if f.unordered { f.shape[1..].iter().product() } else { f.width() };
            (f.name, f.unordered, dims)
        })
        .collect()
}

impl Stats {
    pub fn new(features: &[Feature]) -> Stats {
        let features = components(features);
        let values =
            features.iter().map(|&(_, _, d)| Values64 { per_component: vec![Vec::new(); d] }).collect();
        let counts = vec![0; features.len()];
        Stats { features, values, counts }
    }

    /// Adds an episode's frames from column `from` on (0 for the recorded ones, which a
    /// reading thread adds; their count for the bookkeeping that placing appends).
    pub fn add(&mut self, frames: &Frames, from: usize) {
        for (((col, &(_, unordered, dims)), v), count) in
            frames.columns.iter().zip(&self.features).zip(&mut self.values).zip(&mut self.counts).skip(from)
        {
            let before = v.per_component[0].len();
            match col {
                Values::F32(x) => v.add(x, |x| x as f64, dims, unordered, &frames.seen),
                Values::I64(x) => v.add(x, |x| x as f64, dims, unordered, &frames.seen),
                Values::I8(x) => v.add(x, |x| x as f64, dims, unordered, &frames.seen),
            }
            let added = (v.per_component[0].len() - before) as u64;
            // A set counts points (LeRobot counts what it reduced over); a vector frames.
            *count += if unordered { added } else { frames.len as u64 };
        }
    }

    pub fn finish(self) -> BTreeMap<&'static str, Summary> {
        self.features
            .iter()
            .zip(self.values)
            .zip(self.counts)
            .map(|((&(name, _, _), v), count)| (name, v.summary(count)))
            .collect()
    }
}

/// The dataset's statistics, aggregated from its episodes' as LeRobot's `aggregate_stats`
/// does.
pub struct Aggregate {
    names: Vec<&'static str>,
    min: Vec<Vec<f64>>,
    max: Vec<Vec<f64>>,
    /// Sums over episodes of count x mean, count x (std^2 + mean^2), count x each quantile.
    weighted_mean: Vec<Vec<f64>>,
    weighted_square: Vec<Vec<f64>>,
    weighted_quantiles: Vec<[Vec<f64>; 5]>,
    count: Vec<u64>,
}

impl Aggregate {
    pub fn new(features: &[Feature]) -> Aggregate {
        let c = components(features);
        let zeros = |d: usize| vec![0.0; d];
        Aggregate {
            names: c.iter().map(|x| x.0).collect(),
            min: c.iter().map(|x| vec![f64::INFINITY; x.2]).collect(),
            max: c.iter().map(|x| vec![f64::NEG_INFINITY; x.2]).collect(),
            weighted_mean: c.iter().map(|x| zeros(x.2)).collect(),
            weighted_square: c.iter().map(|x| zeros(x.2)).collect(),
            weighted_quantiles: c.iter().map(|x| std::array::from_fn(|_| zeros(x.2))).collect(),
            count: vec![0; c.len()],
        }
    }

    pub fn add(&mut self, episode: &BTreeMap<&'static str, Summary>) {
        for (i, name) in self.names.iter().enumerate() {
            let s = &episode[name];
            let n = s.count[0];
            if n == 0 {
                continue;
            }
            let w = n as f64;
            for d in 0..s.min.len() {
                self.min[i][d] = self.min[i][d].min(s.min[d]);
                self.max[i][d] = self.max[i][d].max(s.max[d]);
                self.weighted_mean[i][d] += w * s.mean[d];
                self.weighted_square[i][d] += w * (s.std[d] * s.std[d] + s.mean[d] * s.mean[d]);
                for (k, &(_, key)) in QUANTILES.iter().enumerate() {
                    self.weighted_quantiles[i][k][d] += w * s.get(key)[d];
                }
            }
            self.count[i] += n;
        }
    }

    pub fn finish(&self) -> BTreeMap<&'static str, Summary> {
        (0..self.names.len())
            .map(|i| {
                let n = self.count[i];
                let per = |v: &[f64]| -> Vec<f64> {
                    if n == 0 { vec![0.0; v.len()] } else { v.iter().map(|x| x / n as f64).collect() }
                };
                let or0 = |v: &[f64]| if n == 0 { vec![0.0; v.len()] } else { v.to_vec() };
                let mean = per(&self.weighted_mean[i]);
                let std = per(&self.weighted_square[i])
                    .iter()
                    .zip(&mean)
                    .map(|(sq, m)| (sq - m * m).max(0.0).sqrt())
                    .collect();
                let q = &self.weighted_quantiles[i];
                let summary = Summary {
                    min: or0(&self.min[i]),
                    max: or0(&self.max[i]),
                    mean,
                    std,
                    count: [n],
                    q01: per(&q[0]),
                    q10: per(&q[1]),
                    q50: per(&q[2]),
                    q90: per(&q[3]),
                    q99: per(&q[4]),
                };
                (self.names[i], summary)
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
        s.add(&frames, 0);
        let out = s.finish();
        let st = &out["observation.state"];
        assert_eq!((st.min.len(), st.count), (9, [2]));
        assert_eq!((st.min[3], st.max[3], st.mean[3], st.std[3]), (3.0, 5.0, 4.0, 1.0));
        // Halfway between the two frames' values, and a fifth of the way at q10 (3 + 2 x 0.1).
        assert_eq!((st.q50[3], st.q99[3]), (4.0, 4.98));
        assert!((st.q10[3] - 3.2).abs() < 1e-12);
        // Per axis over the seen frame's two points only: x in {1, 3}, y {2, 4}, z {3, 5}.
        let p = &out["observation.points"];
        assert_eq!(p.count, [2]);
        assert_eq!(
            (p.min.clone(), p.max.clone(), p.mean.clone(), p.q50.clone()),
            (vec![1.0, 2.0, 3.0], vec![3.0, 4.0, 5.0], vec![2.0, 3.0, 4.0], vec![2.0, 3.0, 4.0])
        );
        assert_eq!(p.std, vec![1.0; 3]);
    }

    /// Quantiles against a sort, on values with ties and in no order, for many lengths.
    #[test]
    fn quantiles_interpolate_between_ranks_as_numpy_does() {
        for n in 1..60usize {
            let v: Vec<f64> = (0..n).map(|i| ((i * 7919) % 13) as f64 - 0.5 * (i % 3) as f64).collect();
            let mut sorted = v.clone();
            sorted.sort_by(f64::total_cmp);
            let s = Values64 { per_component: vec![v] }.summary(n as u64);
            for (q, key) in QUANTILES {
                let h = (n - 1) as f64 * q;
                let (lo, t) = (h.floor() as usize, h - h.floor());
                let want = if t > 0.0 { sorted[lo] + (sorted[lo + 1] - sorted[lo]) * t } else { sorted[lo] };
                assert!(
                    (s.get(key)[0] - want).abs() < 1e-12,
                    "n {n} {key}: {} against {want}",
                    s.get(key)[0]
                );
            }
        }
    }

    /// The dataset's figures from two episodes' as LeRobot's aggregate gives them.
    #[test]
    fn the_aggregate_weights_episodes_by_their_counts() {
        let f: Vec<_> = features::all(None).into_iter().filter(|f| f.name == "observation.state").collect();
        let episode = |values: &[f32]| {
            let mut s = Stats::new(&f);
            let col: Vec<f32> = values.iter().flat_map(|&a| std::iter::repeat_n(a, 9)).collect();
            s.add(
                &Frames {
                    len: values.len(),
                    columns: vec![Values::F32(col)],
                    seen: vec![false; values.len()],
                },
                0,
            );
            s.finish()
        };
        let (a, b) = (episode(&[0.0, 2.0]), episode(&[4.0, 4.0, 4.0, 4.0, 4.0, 4.0]));
        let mut agg = Aggregate::new(&f);
        agg.add(&a);
        agg.add(&b);
        let out = agg.finish();
        let s = &out["observation.state"];
        assert_eq!((s.count, s.min[0], s.max[0]), ([8], 0.0, 4.0));
        // Mean (0 + 2 + 6 x 4) / 8 = 3.25; E[x^2] = (4 + 96) / 8 = 12.5.
        assert_eq!(s.mean[0], 3.25);
        assert!((s.std[0] - (12.5f64 - 3.25 * 3.25).sqrt()).abs() < 1e-12);
        // q50: (2 x 1 + 6 x 4) / 8.
        assert_eq!(s.q50[0], 3.25);
    }
}
