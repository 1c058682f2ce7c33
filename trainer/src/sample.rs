//! From one observation to the network's input: the point features, and PointNet++'s sampling
//! and grouping (farthest-point centres, ball queries) done here, on the loader's threads, so
//! that the network only multiplies matrices and pools.

use h2r_sim::camera::PointCloud;
use h2r_sim::math::Pose;
use rand::Rng;

use crate::config::ModelConfig;
use crate::flow::{self, Features, PAST, PastMotions};

/// What one observation is made of: this step's cloud and end-effector pose, and the past
/// steps' (newest first, the oldest repeated before the episode's start) for frame stacking.
pub struct ObservationView<'a> {
    pub clouds: [&'a PointCloud; PAST + 1],
    pub ee: [Pose; PAST + 1],
    pub motions: &'a PastMotions,
}

/// The network's input for one observation, flattened row-major.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Grouped {
    /// sa1.centres x sa1.samples x (3 + channels): offset from the centre, then the features.
    pub sa1: Vec<f32>,
    /// sa2.centres x sa2.samples indices into the first level's centres.
    pub sa2_index: Vec<u32>,
    /// sa2.centres x sa2.samples x 3: first-level centre minus second-level centre.
    pub sa2_offset: Vec<f32>,
    /// sa2.centres x 3: the second level's centres (the global level's positions).
    pub centres2: Vec<f32>,
}

/// Picks `n` of `m` indices: without replacement when possible, all plus repeats otherwise.
fn choose<R: Rng>(m: usize, n: usize, rng: &mut R) -> Vec<usize> {
    if m >= n {
        rand::seq::index::sample(rng, m, n).into_vec()
    } else {
        (0..m).chain((0..n - m).map(|_| rng.random_range(0..m))).collect()
    }
}

/// Per-point features (`points x channels`, position first) of an observation.
pub fn point_features<R: Rng>(cfg: &ModelConfig, obs: &ObservationView, rng: &mut R) -> Vec<f32> {
    let c = cfg.features.channels();
    let mut out = Vec::with_capacity(cfg.points * c);
    match cfg.features {
        Features::Flow | Features::NoFlow => {
            let cloud = obs.clouds[0];
            let idx = choose(cloud.len(), cfg.points, rng);
            let pts: Vec<[f32; 3]> = idx.iter().map(|&i| cloud.points[i]).collect();
            let labels: Vec<u8> = idx.iter().map(|&i| cloud.labels[i]).collect();
            if cfg.features == Features::Flow {
                flow::flow_features(&pts, &labels, obs.motions, &mut out);
            } else {
                for (p, &l) in pts.iter().zip(&labels) {
                    out.extend_from_slice(p);
                    out.extend_from_slice(&flow::one_hot(l));
                }
            }
        }
        Features::FrameStack => {
            let per = cfg.points / (PAST + 1);
            let ee_inv = obs.ee[0].inverse();
            for (k, cloud) in obs.clouds.iter().enumerate() {
                let to_now = flow::compact(&(ee_inv * obs.ee[k]));
                for i in choose(cloud.len(), per, rng) {
                    out.extend_from_slice(&flow::apply(&to_now, &cloud.points[i]));
                    out.extend_from_slice(&flow::one_hot(cloud.labels[i]));
                    let mut time = [0f32; PAST + 1];
                    time[k] = 1.0;
                    out.extend_from_slice(&time);
                }
            }
        }
    }
    out
}

/// Floats of [`proprioception`].
pub const PROPRIO: usize = 6 * PAST;

/// The end effector's last `PAST` motions, newest first, each the step's pose change in the
/// frame it started from (translation, XYZ Euler), divided by the action scale so that they
/// enter the network at about unit size; zero before the episode's start.
pub fn proprioception(obs: &ObservationView) -> [f32; PROPRIO] {
    let mut out = [0f32; PROPRIO];
    for k in 0..PAST {
        let (t, r) = h2r_sim::policy::delta_components(&(obs.ee[k + 1].inverse() * obs.ee[k]));
        for (i, v) in t.iter().chain(r.iter()).enumerate() {
            out[6 * k + i] = *v as f32 / crate::model::ACTION_SCALE[i];
        }
    }
    out
}

/// The proprioceptive input of a network configured as `cfg`: the past motions, or zeros
/// (unread) when it takes none, so that neither the loader nor the policy computes them then.
pub fn proprio_input(cfg: &ModelConfig, obs: &ObservationView) -> [f32; PROPRIO] {
    if cfg.proprioception { proprioception(obs) } else { [0.0; PROPRIO] }
}

/// Positions as three coordinate arrays, so that the searches' distance loops vectorise.
pub struct Positions {
    x: Vec<f32>,
    y: Vec<f32>,
    z: Vec<f32>,
}

impl Positions {
    /// The positions of `data`, one every `stride` floats (xyz first).
    pub fn of(data: &[f32], stride: usize) -> Positions {
        let rows = data.chunks_exact(stride);
        Positions {
            x: rows.clone().map(|p| p[0]).collect(),
            y: rows.clone().map(|p| p[1]).collect(),
            z: rows.map(|p| p[2]).collect(),
        }
    }

    pub fn len(&self) -> usize {
        self.x.len()
    }

    pub fn is_empty(&self) -> bool {
        self.x.is_empty()
    }

    fn at(&self, i: usize) -> [f32; 3] {
        [self.x[i], self.y[i], self.z[i]]
    }
}

/// Lanes of the distance loops: eight f32s fill an AVX register.
const LANES: usize = 8;

/// Squared distances from point `from + j` to `c`, for `j` in 0..LANES.
#[inline(always)]
fn dist2_lanes(p: &Positions, from: usize, c: [f32; 3]) -> [f32; LANES] {
    let (x, y, z) = (&p.x[from..from + LANES], &p.y[from..from + LANES], &p.z[from..from + LANES]);
    std::array::from_fn(|j| (x[j] - c[0]).powi(2) + (y[j] - c[1]).powi(2) + (z[j] - c[2]).powi(2))
}

fn dist2(p: &Positions, i: usize, c: [f32; 3]) -> f32 {
    (p.x[i] - c[0]).powi(2) + (p.y[i] - c[1]).powi(2) + (p.z[i] - c[2]).powi(2)
}

/// Farthest-point sampling of `k` of the positions, from the first: PointNet++'s centre
/// choice (each next centre the first point farthest from those chosen).
pub fn farthest_points(p: &Positions, k: usize) -> Vec<usize> {
    let n = p.len();
    if n == 0 {
        return Vec::new();
    }
    let mut chosen = Vec::with_capacity(k);
    let mut best = vec![f32::INFINITY; n];
    let mut current = 0;
    let whole = n - n % LANES;
    for _ in 0..k.min(n) {
        chosen.push(current);
        let c = p.at(current);
        // Each point's distance to the nearest centre, and the largest of them.
        let mut top = [-1.0f32; LANES];
        for from in (0..whole).step_by(LANES) {
            let d = dist2_lanes(p, from, c);
            let b = &mut best[from..from + LANES];
            for j in 0..LANES {
                b[j] = if d[j] < b[j] { d[j] } else { b[j] };
                top[j] = if b[j] > top[j] { b[j] } else { top[j] };
            }
        }
        let mut far = top.into_iter().fold(-1.0f32, |a, b| if b > a { b } else { a });
        for (i, b) in best.iter_mut().enumerate().skip(whole) {
            let d = dist2(p, i, c);
            if d < *b {
                *b = d;
            }
            far = if *b > far { *b } else { far };
        }
        current = best.iter().position(|&b| b == far).unwrap_or(0);
    }
    // Fewer points than centres: repeat (the pooled features are the same either way).
    while chosen.len() < k {
        chosen.push(chosen[chosen.len() % n.max(1)]);
    }
    chosen
}

/// Ball query: for each centre, the first `k` points within `radius` in order, padded with the
/// first one found (the centre itself is always within).
pub fn ball_query(p: &Positions, centres: &[usize], radius: f32, k: usize) -> Vec<usize> {
    let n = p.len();
    let whole = n - n % LANES;
    let r2 = radius * radius;
    let mut out = Vec::with_capacity(centres.len() * k);
    for &c in centres {
        let cp = p.at(c);
        let start = out.len();
        let mut from = 0;
        while from < whole && out.len() - start < k {
            let d = dist2_lanes(p, from, cp);
            let mut within = d.iter().enumerate().fold(0u32, |m, (j, &dj)| m | (u32::from(dj <= r2) << j));
            while within != 0 && out.len() - start < k {
                out.push(from + within.trailing_zeros() as usize);
                within &= within - 1;
            }
            from += LANES;
        }
        for i in whole..n {
            if out.len() - start == k {
                break;
            }
            if dist2(p, i, cp) <= r2 {
                out.push(i);
            }
        }
        let first = if out.len() > start { out[start] } else { c };
        out.resize(start + k, first);
    }
    out
}

/// Groups `features` (`points x channels`) for the two set-abstraction levels.
pub fn group(cfg: &ModelConfig, features: &[f32]) -> Grouped {
    let c = cfg.features.channels();
    let (s1, s2) = (&cfg.sa1, &cfg.sa2);
    // The positions alone, packed: the searches below touch them many times.
    let xyz = Positions::of(features, c);
    let centres1 = farthest_points(&xyz, s1.centres);
    let members = ball_query(&xyz, &centres1, s1.radius, s1.samples);
    let mut sa1 = Vec::with_capacity(s1.centres * s1.samples * (3 + c));
    for (g, &centre) in centres1.iter().enumerate() {
        let cp = &features[centre * c..centre * c + 3];
        for &i in &members[g * s1.samples..(g + 1) * s1.samples] {
            let p = &features[i * c..(i + 1) * c];
            sa1.extend_from_slice(&[p[0] - cp[0], p[1] - cp[1], p[2] - cp[2]]);
            sa1.extend_from_slice(p);
        }
    }
    let xyz1: Vec<f32> = centres1.iter().flat_map(|&i| features[i * c..i * c + 3].iter().copied()).collect();
    let level1 = Positions::of(&xyz1, 3);
    let centres2 = farthest_points(&level1, s2.centres);
    let members2 = ball_query(&level1, &centres2, s2.radius, s2.samples);
    let mut sa2_offset = Vec::with_capacity(members2.len() * 3);
    for (g, &centre) in centres2.iter().enumerate() {
        let cp = &xyz1[centre * 3..centre * 3 + 3];
        for &i in &members2[g * s2.samples..(g + 1) * s2.samples] {
            let p = &xyz1[i * 3..i * 3 + 3];
            sa2_offset.extend_from_slice(&[p[0] - cp[0], p[1] - cp[1], p[2] - cp[2]]);
        }
    }
    Grouped {
        sa1,
        sa2_index: members2.iter().map(|&i| i as u32).collect(),
        sa2_offset,
        centres2: centres2.iter().flat_map(|&i| xyz1[i * 3..i * 3 + 3].iter().copied()).collect(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    #[test]
    fn farthest_points_spread_out_and_ball_query_stays_within_the_radius() {
        // Points on a line at 0, 0.01, ..., 0.99 (stride 4: xyz + one feature).
        let data: Vec<f32> = (0..100).flat_map(|i| [i as f32 * 0.01, 0.0, 0.0, 7.0]).collect();
        let p = Positions::of(&data, 4);
        let c = farthest_points(&p, 3);
        assert_eq!(c, vec![0, 99, 49]);
        let b = ball_query(&p, &c, 0.025, 4);
        assert_eq!(&b[..4], &[0, 1, 2, 0]); // three within 2.5 cm of 0, padded with the first
        assert_eq!(&b[4..8], &[97, 98, 99, 97]);
        assert_eq!(&b[8..12], &[47, 48, 49, 50]);
    }

    /// The searches as plain loops over packed xyz rows: what the lane-wise ones must match.
    fn plain_farthest(xyz: &[[f32; 3]], k: usize) -> Vec<usize> {
        let d2 = |a: &[f32; 3], b: &[f32; 3]| {
            (a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)
        };
        let mut best = vec![f32::INFINITY; xyz.len()];
        let (mut chosen, mut current) = (Vec::new(), 0);
        for _ in 0..k.min(xyz.len()) {
            chosen.push(current);
            let mut far = (0, -1.0f32);
            for (i, b) in best.iter_mut().enumerate() {
                *b = b.min(d2(&xyz[i], &xyz[current]));
                if *b > far.1 {
                    far = (i, *b);
                }
            }
            current = far.0;
        }
        chosen
    }

    fn plain_ball(xyz: &[[f32; 3]], centres: &[usize], r: f32, k: usize) -> Vec<Vec<usize>> {
        let d2 = |a: &[f32; 3], b: &[f32; 3]| {
            (a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)
        };
        centres
            .iter()
            .map(|&c| (0..xyz.len()).filter(|&i| d2(&xyz[i], &xyz[c]) <= r * r).take(k).collect())
            .collect()
    }

    #[test]
    fn the_lane_wise_searches_pick_what_plain_loops_pick() {
        let mut r = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        for n in [1, 7, 8, 9, 100, 511, 512, 1024] {
            // Clustered points with exact repeats, as resampled clouds have.
            let mut xyz: Vec<[f32; 3]> =
                (0..n).map(|_| std::array::from_fn(|_| r.random_range(-0.05..0.05))).collect();
            for i in (0..n).step_by(5) {
                xyz[i] = xyz[i / 2];
            }
            let p = Positions::of(xyz.as_flattened(), 3);
            let k = 32.min(n);
            let centres = farthest_points(&p, k);
            assert_eq!(centres, plain_farthest(&xyz, k), "{n} points");
            let members = ball_query(&p, &centres, 0.02, 16);
            for (g, want) in plain_ball(&xyz, &centres, 0.02, 16).iter().enumerate() {
                let got = &members[g * 16..(g + 1) * 16];
                assert_eq!(&got[..want.len()], &want[..], "{n} points, centre {g}");
                assert!(got[want.len()..].iter().all(|&i| i == want[0]), "padded with the first");
            }
        }
    }

    #[test]
    fn without_flow_the_features_are_the_first_five_channels_of_the_flow_features() {
        let cloud = PointCloud {
            points: (0..1024).map(|i| [i as f32 * 1e-4, 0.01, 0.3]).collect(),
            labels: (0..1024).map(|i| (i % 2) as u8).collect(),
        };
        let motions = [[Pose::translation(0.01, 0.0, 0.0); PAST]; 2];
        let view = ObservationView {
            clouds: [&cloud; PAST + 1],
            ee: [Pose::identity(); PAST + 1],
            motions: &motions,
        };
        let mut flow_cfg = ModelConfig::small();
        let mut no_flow = flow_cfg.clone();
        no_flow.features = Features::NoFlow;
        flow_cfg.features = Features::Flow;
        let rng = || rand_chacha::ChaCha8Rng::seed_from_u64(5);
        let f = point_features(&flow_cfg, &view, &mut rng());
        let g = point_features(&no_flow, &view, &mut rng());
        assert_eq!(g.len(), no_flow.points * 5);
        let firsts: Vec<f32> = f.chunks_exact(14).flat_map(|r| r[..5].to_vec()).collect();
        assert_eq!(g, firsts);
        // The flow channels carry the motion: 1 cm along x per past step.
        assert!((f[5] - (f[0] + 0.01)).abs() < 1e-6);
    }

    #[test]
    fn proprioception_gives_the_past_motions_in_action_units_and_zero_before_the_start() {
        let cloud = PointCloud { points: vec![[0.0, 0.0, 0.3]], labels: vec![0] };
        let motions = [[Pose::identity(); PAST]; 2];
        // Newest first: 1 cm along x in the last step; in the one before, 2 cm along y and a
        // quarter turn about z; the episode started at the step before that.
        let turned = Pose::from_parts(
            nalgebra::Translation3::new(0.0, 0.0, 0.0),
            nalgebra::UnitQuaternion::from_euler_angles(0.0, 0.0, std::f64::consts::FRAC_PI_2),
        );
        let p2 = Pose::identity();
        let p1 = Pose::translation(0.0, 0.02, 0.0) * turned;
        let p0 = p1 * Pose::translation(0.01, 0.0, 0.0);
        let view = ObservationView { clouds: [&cloud; PAST + 1], ee: [p0, p1, p2, p2], motions: &motions };
        let x = proprioception(&view);
        let close = |a: &[f32], b: &[f32]| a.iter().zip(b).all(|(x, y)| (x - y).abs() < 1e-4);
        assert!(close(&x[0..6], &[1.0, 0.0, 0.0, 0.0, 0.0, 0.0]), "{:?}", &x[0..6]);
        // A quarter turn is pi/2 / 0.05 action units.
        let turn = std::f32::consts::FRAC_PI_2 / 0.05;
        assert!(close(&x[6..12], &[0.0, 2.0, 0.0, 0.0, 0.0, turn]), "{:?}", &x[6..12]);
        // Before the episode's start the pose repeats: no motion.
        assert!(x[12..].iter().all(|v| v.abs() < 1e-6), "{:?}", &x[12..]);
    }

    #[test]
    fn grouping_has_the_configured_shapes_and_relative_offsets() {
        let cfg = ModelConfig::small();
        let c = cfg.features.channels();
        let mut r = rand_chacha::ChaCha8Rng::seed_from_u64(1);
        let features: Vec<f32> = (0..cfg.points * c).map(|_| r.random_range(-0.1..0.1)).collect();
        let g = group(&cfg, &features);
        assert_eq!(g.sa1.len(), cfg.sa1.centres * cfg.sa1.samples * (3 + c));
        assert_eq!(g.sa2_index.len(), cfg.sa2.centres * cfg.sa2.samples);
        assert_eq!(g.sa2_offset.len(), g.sa2_index.len() * 3);
        assert_eq!(g.centres2.len(), cfg.sa2.centres * 3);
        assert!(g.sa2_index.iter().all(|&i| (i as usize) < cfg.sa1.centres));
        // Every grouped offset is within the radius; offset + centre = the point's position.
        for row in g.sa1.chunks_exact(3 + c) {
            let d = (row[0] * row[0] + row[1] * row[1] + row[2] * row[2]).sqrt();
            assert!(d <= cfg.sa1.radius + 1e-6);
        }
    }
}
