//! Flow features (paper A.3): each point's positions in the past steps, from point-to-point
//! ICP between consecutive clouds in the world frame, separately for the object's and the
//! hand's points, expressed back in the current end-effector frame.
//!
//! The tracker registers each new cloud onto the previous one only (one ICP per label and
//! step) and composes: current -> t-2 = (t-1 -> t-2) * (current -> t-1). The same code runs in
//! the dataset and in the closed-loop policy, so training and evaluation see the same features.

use std::collections::VecDeque;

use h2r_sim::camera::{Label, PointCloud};
use h2r_sim::icp::{IcpOptions, IcpTarget};
use h2r_sim::math::Pose;
use nalgebra::Point3;

/// Past steps in the features (the paper's n = 3).
pub const PAST: usize = 3;
/// Labels with their own rigid motion: object, hand.
pub const LABELS: usize = 2;
/// ICP uses at most this many source points per label (every other point of a 1,024-point
/// cloud at most): a rigid motion has 6 unknowns, and fewer source points keep the loader fast.
const MAX_SOURCE: usize = 64;

/// Per label and past step k = 1..=PAST: the motion, in the current end-effector frame, that
/// carries a point of the current cloud to where it was k steps ago.
pub type PastMotions = [[Pose; PAST]; LABELS];

pub fn identity_motions() -> PastMotions {
    [[Pose::identity(); PAST]; LABELS]
}

/// The world-frame clouds of the last step and the world-frame motions to the past ones.
#[derive(Default)]
pub struct FlowTracker {
    opts: IcpOptions,
    /// World-frame points of the previous step, per label.
    previous: Option<[Vec<[f64; 3]>; LABELS]>,
    /// Per label, the world-frame motions of the last steps to their predecessors
    /// (t -> t-1, t-1 -> t-2, ...), newest first.
    history: [VecDeque<Pose>; LABELS],
}

fn split_world(cloud: &PointCloud, ee: &Pose) -> [Vec<[f64; 3]>; LABELS] {
    let mut out = [Vec::new(), Vec::new()];
    for (p, &l) in cloud.points.iter().zip(&cloud.labels) {
        let q = ee * Point3::new(p[0] as f64, p[1] as f64, p[2] as f64);
        let label = if l == Label::Hand as u8 { 1 } else { 0 };
        out[label].push([q.x, q.y, q.z]);
    }
    out
}

fn strided(points: &[[f64; 3]]) -> Vec<[f64; 3]> {
    let stride = points.len().div_ceil(MAX_SOURCE).max(1);
    points.iter().step_by(stride).copied().collect()
}

impl FlowTracker {
    /// Takes this step's cloud (end-effector frame) and the end effector's world pose, and gives
    /// the past motions of its points in the end-effector frame. Before there is a past (and
    /// for a label seen in only one of two clouds), a point stays where it is.
    pub fn push(&mut self, cloud: &PointCloud, ee: &Pose) -> PastMotions {
        let now = split_world(cloud, ee);
        for label in 0..LABELS {
            let step = match &self.previous {
                Some(prev) if !now[label].is_empty() => {
                    // Start from the last step's motion: the object moves smoothly, so this is
                    // close and ICP converges in a few iterations.
                    let guess = self.history[label].front().copied().unwrap_or_else(Pose::identity);
                    IcpTarget::new(&prev[label])
                        .map(|t| t.register(&strided(&now[label]), &guess, &self.opts).transform)
                        .unwrap_or_else(Pose::identity)
                }
                _ => Pose::identity(),
            };
            let h = &mut self.history[label];
            h.push_front(step);
            h.truncate(PAST);
        }
        self.previous = Some(now);
        let ee_inv = ee.inverse();
        let mut out = identity_motions();
        for (label, motions) in out.iter_mut().enumerate() {
            let mut world = Pose::identity();
            for (k, m) in motions.iter_mut().enumerate() {
                // Steps older than the episode repeat the oldest known position.
                if let Some(step) = self.history[label].get(k) {
                    world = step * world;
                }
                *m = ee_inv * world * ee;
            }
        }
        out
    }
}

/// One observation's point features: per point, its position (end-effector frame), the
/// one-hot label and (with flow) its past positions, `channels()` floats each.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Features {
    /// Position, one-hot label, 3 past positions: 14 channels (the paper's).
    Flow,
    /// Position and one-hot label: 5 channels (the "w/o flow" ablation).
    NoFlow,
    /// The current and the past 3 clouds, all moved into the current end-effector frame, a
    /// quarter of the points from each, with position, label and a one-hot time: 9 channels
    /// (the frame-stacking alternative to flow).
    FrameStack,
}

impl Features {
    pub fn channels(self) -> usize {
        match self {
            Features::Flow => 3 + LABELS + 3 * PAST,
            Features::NoFlow => 3 + LABELS,
            Features::FrameStack => 3 + LABELS + PAST + 1,
        }
    }
}

/// The (object, hand) one-hot of a camera label.
pub fn one_hot(label: u8) -> [f32; LABELS] {
    if label == Label::Hand as u8 { [0.0, 1.0] } else { [1.0, 0.0] }
}

/// Writes the flow features of `points` (end-effector frame) with `labels` into `out`
/// (`points.len() * 14` floats).
pub fn flow_features(points: &[[f32; 3]], labels: &[u8], motions: &PastMotions, out: &mut Vec<f32>) {
    let m: Vec<[[f32; 12]; PAST]> = motions.iter().map(|per| per.map(|p| compact(&p))).collect();
    for (p, &l) in points.iter().zip(labels) {
        let label = usize::from(l == Label::Hand as u8);
        out.extend_from_slice(p);
        out.extend_from_slice(&one_hot(l));
        for mk in &m[label] {
            out.extend_from_slice(&apply(mk, p));
        }
    }
}

/// A pose as a row-major 3x4 matrix in f32, for applying it to many points.
pub fn compact(p: &Pose) -> [f32; 12] {
    let r = p.rotation.to_rotation_matrix();
    let m = r.matrix();
    let t = p.translation.vector;
    let mut o = [0f32; 12];
    for i in 0..3 {
        for j in 0..3 {
            o[i * 4 + j] = m[(i, j)] as f32;
        }
        o[i * 4 + 3] = t[i] as f32;
    }
    o
}

pub fn apply(m: &[f32; 12], p: &[f32; 3]) -> [f32; 3] {
    let mut q = [0f32; 3];
    for (i, qi) in q.iter_mut().enumerate() {
        *qi = m[i * 4] * p[0] + m[i * 4 + 1] * p[1] + m[i * 4 + 2] * p[2] + m[i * 4 + 3];
    }
    q
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Translation3, UnitQuaternion, Vector3};

    /// A camera-like view of a box: `n` random points on its surface (a fresh sample each
    /// call, as each camera frame is), in the end-effector frame.
    fn object_cloud(pose: &Pose, ee: &Pose, seed: u64) -> PointCloud {
        use rand::{Rng, SeedableRng};
        let mut r = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        let half = [0.04, 0.025, 0.015];
        let points = (0..600)
            .map(|_| {
                let mut p: [f64; 3] = std::array::from_fn(|i| r.random_range(-half[i]..half[i]));
                let axis = r.random_range(0..3);
                p[axis] = if r.random_bool(0.5) { half[axis] } else { -half[axis] };
                let q = ee.inverse() * (pose * Point3::from(p));
                [q.x as f32, q.y as f32, q.z as f32]
            })
            .collect();
        PointCloud { points, labels: vec![Label::Object as u8; 600] }
    }

    #[test]
    fn the_past_positions_follow_the_true_motion() {
        let ee = Pose::from_parts(
            Translation3::new(0.3, 0.0, 0.5),
            UnitQuaternion::from_euler_angles(3.0, 0.1, 0.2),
        );
        let step = Pose::from_parts(
            Translation3::new(0.01, 0.005, -0.004),
            UnitQuaternion::from_axis_angle(
                &nalgebra::Unit::new_normalize(Vector3::new(0.2, 1.0, 0.1)),
                0.05,
            ),
        );
        let mut tracker = FlowTracker::default();
        let mut pose = Pose::from_parts(Translation3::new(0.5, 0.1, 0.3), UnitQuaternion::identity());
        let mut poses = vec![pose];
        let mut motions = identity_motions();
        for _ in 0..5 {
            motions = tracker.push(&object_cloud(&pose, &ee, poses.len() as u64), &ee);
            // The motion is the object's own (about its centre), as a handed-over object moves.
            pose *= step;
            poses.push(pose);
        }
        // After the last push the current pose is poses[4]; k steps back is poses[4 - k].
        let now = poses[4];
        let p_obj = Point3::new(0.04, 0.0, 0.0);
        let p_ee = ee.inverse() * (now * p_obj);
        for k in 1..=PAST {
            let truth = ee.inverse() * (poses[4 - k] * p_obj);
            let est = motions[0][k - 1] * p_ee;
            assert!((est - truth).norm() < 3e-3, "k={k}: {est} vs {truth}");
        }
        // The hand saw nothing: its points stay put.
        assert!(motions[1][2].translation.vector.norm() < 1e-12 && motions[1][2].rotation.angle() < 1e-9);
    }

    #[test]
    fn the_first_step_has_no_motion_and_the_features_have_14_channels() {
        let ee = Pose::identity();
        let cloud = object_cloud(
            &Pose::from_parts(Translation3::new(0.0, 0.0, 0.3), UnitQuaternion::identity()),
            &ee,
            0,
        );
        let m = FlowTracker::default().push(&cloud, &ee);
        let mut f = Vec::new();
        flow_features(&cloud.points[..2], &cloud.labels[..2], &m, &mut f);
        assert_eq!(f.len(), 2 * Features::Flow.channels());
        assert_eq!(Features::Flow.channels(), 14);
        // Position, object one-hot, and three past positions equal to the position.
        let p = cloud.points[0];
        assert_eq!(&f[..5], &[p[0], p[1], p[2], 1.0, 0.0]);
        for k in 0..PAST {
            for i in 0..3 {
                assert!((f[5 + 3 * k + i] - p[i]).abs() < 1e-6);
            }
        }
    }
}
