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

use super::features::{Dtype, Feature};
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

    /// From the statistics in the order of [`Summary::KEYS`], and the count.
    fn new([min, max, mean, std, q01, q10, q50, q90, q99]: [Vec<f64>; 9], count: u64) -> Summary {
        Summary { min, max, mean, std, count: [count], q01, q10, q50, q90, q99 }
    }
}

/// A value kept for an episode's statistics: ordered as the number it stands for.
trait Key: Copy + Ord {
    fn value(self) -> f64;
}

/// An f32 as the integer that orders as `f32::total_cmp` orders the floats, so that a
/// selection compares integers.
#[derive(Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
struct F32Key(i32);

impl F32Key {
    fn of(x: f32) -> F32Key {
        let b = x.to_bits() as i32;
        F32Key(b ^ (((b >> 31) as u32) >> 1) as i32)
    }
}

impl Key for F32Key {
    fn value(self) -> f64 {
        let k = self.0;
        f32::from_bits((k ^ (((k >> 31) as u32) >> 1) as i32) as u32) as f64
    }
}

impl Key for i64 {
    fn value(self) -> f64 {
        self as f64
    }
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

/// [`QUANTILES`] of `v` (reordered in place), by selection.
fn quantiles<K: Key>(v: &mut [K]) -> [f64; 5] {
    let n = v.len();
    let h = QUANTILES.map(|(q, _)| (n - 1) as f64 * q);
    let ranks = h.map(|h| h as usize);
    place(v, &ranks, 0);
    std::array::from_fn(|k| {
        let lo = ranks[k];
        // The next value lies between this rank and the next placed one (or the end).
        let upto = ranks.iter().copied().find(|&r| r > lo).unwrap_or(n - 1);
        let next = (h[k] > lo as f64).then(|| v[lo + 1..=upto].iter().copied().min()).flatten();
        between(v[lo].value(), next.map(Key::value), h[k])
    })
}

/// Puts the values of the increasing `ranks` at their places in `v` (which starts at rank
/// `base`), the middle rank first, so that each further selection needs only the part between
/// two placed ranks.
fn place<K: Ord>(v: &mut [K], ranks: &[usize], base: usize) {
    let Some(&r) = ranks.get(ranks.len() / 2) else { return };
    v.select_nth_unstable(r - base);
    let (left, right) = v.split_at_mut(r - base);
    place(left, &ranks[..ranks.partition_point(|&x| x < r)], base);
    place(&mut right[1..], &ranks[ranks.partition_point(|&x| x <= r)..], r + 1);
}

/// [`QUANTILES`] of integers spanning few values (labels, indices), counted.
fn counted_quantiles(v: &[i64], min: i64, max: i64) -> [f64; 5] {
    let n = v.len();
    let mut counts = vec![0u64; (max - min) as usize + 1];
    for &x in v {
        counts[(x - min) as usize] += 1;
    }
    // The value of rank r (0-based) from the cumulative counts.
    let at = |r: usize| {
        let mut seen = 0u64;
        for (i, &c) in counts.iter().enumerate() {
            seen += c;
            if seen > r as u64 {
                return (min + i as i64) as f64;
            }
        }
        max as f64
    };
    QUANTILES.map(|(q, _)| {
        let h = (n - 1) as f64 * q;
        let lo = h as usize;
        between(at(lo), (lo + 1 < n).then(|| at(lo + 1)), h)
    })
}

/// min, max, mean, std and the quantiles of a non-empty `v` (reordered in place), in the
/// order of [`Summary::KEYS`]; `counted` gives the quantiles instead of a selection where it
/// can.
fn summarise<K: Key>(v: &mut [K], counted: impl FnOnce(&[K], K, K) -> Option<[f64; 5]>) -> [f64; 9] {
    let n = v.len() as f64;
    let (mut min, mut max, mut sum, mut sum_sq) = (v[0], v[0], 0.0, 0.0);
    for &k in v.iter() {
        min = min.min(k);
        max = max.max(k);
        let x = k.value();
        sum += x;
        sum_sq += x * x;
    }
    let mean = sum / n;
    let std = (sum_sq / n - mean * mean).max(0.0).sqrt();
    let [q01, q10, q50, q90, q99] = counted(v, min, max).unwrap_or_else(|| quantiles(v));
    [min.value(), max.value(), mean, std, q01, q10, q50, q90, q99]
}

/// One episode's values of one feature, component by component.
enum Gathered {
    Floats(Vec<Vec<F32Key>>),
    Ints(Vec<Vec<i64>>),
}

/// Pushes `v`'s values onto `out`: `v` holds frames of `dims`-wide components (a set's frames
/// hold several such groups); frames not `seen` are skipped for a set.
fn gather<T: Copy, K>(out: &mut [Vec<K>], v: &[T], f: impl Fn(T) -> K, unordered: bool, seen: &[bool]) {
    let dims = out.len();
    let per_frame = v.len() / seen.len().max(1);
    for (frame, &was_seen) in v.chunks_exact(per_frame.max(1)).zip(seen) {
        if unordered && !was_seen {
            continue;
        }
        for group in frame.chunks_exact(dims) {
            for (d, &x) in group.iter().enumerate() {
                out[d].push(f(x));
            }
        }
    }
}

impl Gathered {
    /// Values per component, and components.
    fn shape(&self) -> (usize, usize) {
        match self {
            Gathered::Floats(c) => (c[0].len(), c.len()),
            Gathered::Ints(c) => (c[0].len(), c.len()),
        }
    }

    /// `count`: frames (a vector) or points (a set).
    fn summary(self, count: u64) -> Summary {
        let (n, dims) = self.shape();
        let per: Vec<[f64; 9]> = match self {
            _ if n == 0 => vec![[0.0; 9]; dims],
            Gathered::Floats(c) => c.into_iter().map(|mut v| summarise(&mut v, |_, _, _| None)).collect(),
            Gathered::Ints(c) => c
                .into_iter()
                .map(|mut v| {
                    summarise(&mut v, |v, min, max| {
                        (max - min <= 4096).then(|| counted_quantiles(v, min, max))
                    })
                })
                .collect(),
        };
        Summary::new(std::array::from_fn(|i| per.iter().map(|p| p[i]).collect()), count)
    }
}

/// One episode's statistics, gathered from its frames.
pub struct Stats {
    features: Vec<(&'static str, bool, usize)>,
    values: Vec<Gathered>,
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
        let components = components(features);
        let values = features
            .iter()
            .zip(&components)
            .map(|(f, &(_, _, d))| match f.dtype {
                Dtype::Float32 => Gathered::Floats(vec![Vec::new(); d]),
                Dtype::Int64 | Dtype::Int8 => Gathered::Ints(vec![Vec::new(); d]),
            })
            .collect();
        let features = components;
        let counts = vec![0; features.len()];
        Stats { features, values, counts }
    }

    /// Adds an episode's frames from column `from` on (0 for the recorded ones, which a
    /// reading thread adds; their count for the bookkeeping that placing appends).
    pub fn add(&mut self, frames: &Frames, from: usize) {
        for (((col, &(_, unordered, _)), g), count) in
            frames.columns.iter().zip(&self.features).zip(&mut self.values).zip(&mut self.counts).skip(from)
        {
            let before = g.shape().0;
            let seen = &frames.seen;
            match (col, &mut *g) {
                (Values::F32(x), Gathered::Floats(out)) => gather(out, x, F32Key::of, unordered, seen),
                (Values::I64(x), Gathered::Ints(out)) => gather(out, x, |x| x, unordered, seen),
                (Values::I8(x), Gathered::Ints(out)) => gather(out, x, |x| x as i64, unordered, seen),
                _ => unreachable!("a column's values are of its feature's dtype"),
            }
            let added = (g.shape().0 - before) as u64;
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
                let [q01, q10, q50, q90, q99] = self.weighted_quantiles[i].each_ref().map(|q| per(q));
                let stats = [or0(&self.min[i]), or0(&self.max[i]), mean, std, q01, q10, q50, q90, q99];
                (self.names[i], Summary::new(stats, n))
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

    /// Quantiles against a sort, on values with ties and in no order, for many lengths: floats
    /// (negative ones too), integers counted (a small range) and integers selected (a wide one).
    #[test]
    fn quantiles_interpolate_between_ranks_as_numpy_does() {
        for n in (1..60usize).chain([200, 1001]) {
            let v: Vec<f64> = (0..n).map(|i| ((i * 7919) % 13) as f64 - 6.5 * (i % 3) as f64).collect();
            let mut sorted = v.clone();
            sorted.sort_by(f64::total_cmp);
            let floats = Gathered::Floats(vec![v.iter().map(|&x| F32Key::of(x as f32)).collect()]);
            let counted = Gathered::Ints(vec![v.iter().map(|&x| (x * 2.0) as i64).collect()]);
            let selected = Gathered::Ints(vec![v.iter().map(|&x| (x * 2e6) as i64).collect()]);
            for (scale, s) in [(1.0, floats), (2.0, counted), (2e6, selected)] {
                let s = s.summary(n as u64);
                assert_eq!((s.min[0], s.max[0]), (sorted[0] * scale, sorted[n - 1] * scale));
                for (q, key) in QUANTILES {
                    let h = (n - 1) as f64 * q;
                    let (lo, t) = (h.floor() as usize, h - h.floor());
                    let at = |i: usize| sorted[i] * scale;
                    let want = if t > 0.0 { at(lo) + (at(lo + 1) - at(lo)) * t } else { at(lo) };
                    let got = s.get(key)[0];
                    assert!((got - want).abs() < 1e-9 * scale, "n {n} x{scale} {key}: {got} against {want}");
                }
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
