//! The hand-held object's trajectory (A.1.1): Bezier segments at constant arc speed, each with
//! a constant-rate turn about its own random axis.

use nalgebra::{Point3, Translation3, Unit, UnitQuaternion, Vector3};
use rand::Rng;
use rand_distr::{Distribution, Normal};
use serde::{Deserialize, Serialize};

use super::bezier::Bezier;
use super::preset::TrajectoryParams;
use crate::math::{self, Pose};

/// One segment: a Bezier curve traversed at `speed`, turning at `angular_speed` about `axis`.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct Segment {
    pub start_time: f64,
    pub end_time: f64,
    pub start: Point3<f64>,
    pub key: Point3<f64>,
    pub end: Point3<f64>,
    pub speed: f64,
    pub length: f64,
    /// World-frame rotation axis (unit).
    pub axis: Vector3<f64>,
    pub angular_speed: f64,
    /// Orientation when the segment starts.
    pub start_orientation: UnitQuaternion<f64>,
    #[serde(skip)]
    curve: Option<Bezier>,
}

impl Segment {
    fn curve(&self) -> &Bezier {
        self.curve.as_ref().expect("segments are built with their curve")
    }

    /// The object pose `tau` seconds after the segment starts (clamped to the segment).
    pub fn pose_at(&self, tau: f64) -> Pose {
        let tau = tau.clamp(0.0, self.end_time - self.start_time);
        let p = self.curve().point_at_length(self.speed * tau);
        let turn = UnitQuaternion::from_axis_angle(&Unit::new_unchecked(self.axis), self.angular_speed * tau);
        Pose::from_parts(Translation3::from(p.coords), turn * self.start_orientation)
    }
}

#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct Trajectory {
    pub segments: Vec<Segment>,
}

impl Trajectory {
    /// Draws a trajectory from `params` (every draw from `rng`, in a fixed order).
    pub fn sample<R: Rng>(params: &TrajectoryParams, rng: &mut R) -> Trajectory {
        let normal = Normal::new(0.0, params.key_sigma).expect("finite sigma");
        let mut pos = math::uniform_in_box(rng, params.start_lo, params.start_hi);
        let mut orientation = math::random_rotation(rng);
        let mut t = 0.0;
        let mut segments = Vec::with_capacity(params.endpoints);
        for _ in 0..params.endpoints {
            let end = math::uniform_in_box(rng, params.activity_lo, params.activity_hi);
            let mid = nalgebra::center(&pos, &end);
            let key = mid + Vector3::new(normal.sample(rng), normal.sample(rng), normal.sample(rng));
            let speed = rng.random_range(params.speed.0..=params.speed.1);
            let axis = math::random_unit_vector(rng).into_inner();
            let angular_speed = rng.random_range(params.angular_speed.0..=params.angular_speed.1);
            let curve = Bezier::new(pos, key, end);
            let length = curve.length();
            let duration = length / speed;
            let mut seg = Segment {
                start_time: t,
                end_time: t + duration,
                start: pos,
                key,
                end,
                speed,
                length,
                axis,
                angular_speed,
                start_orientation: orientation,
                curve: Some(curve),
            };
            orientation = seg.pose_at(duration).rotation;
            // Land exactly on the endpoint; the arc inversion is accurate to ~1e-12 anyway.
            seg.end = end;
            pos = end;
            t += duration;
            segments.push(seg);
        }
        Trajectory { segments }
    }

    /// An object that does not move: one segment of zero length (for tests and fixed scenes).
    pub fn stationary(pose: &Pose) -> Trajectory {
        let p = Point3::from(pose.translation.vector);
        Trajectory {
            segments: vec![Segment {
                start_time: 0.0,
                end_time: 0.0,
                start: p,
                key: p,
                end: p,
                speed: 0.0,
                length: 0.0,
                axis: Vector3::z(),
                angular_speed: 0.0,
                start_orientation: pose.rotation,
                curve: Some(Bezier::new(p, p, p)),
            }],
        }
    }

    /// A straight constant-speed motion from `a` to `b` without turning (for tests and fixed
    /// scenes); `None` when `a == b` or the speed is not positive.
    pub fn straight(
        a: &Point3<f64>,
        b: &Point3<f64>,
        speed: f64,
        orientation: &UnitQuaternion<f64>,
    ) -> Option<Trajectory> {
        let length = (b - a).norm();
        if length <= 0.0 || speed <= 0.0 {
            return None;
        }
        let key = nalgebra::center(a, b);
        Some(Trajectory {
            segments: vec![Segment {
                start_time: 0.0,
                end_time: length / speed,
                start: *a,
                key,
                end: *b,
                speed,
                length,
                axis: Vector3::z(),
                angular_speed: 0.0,
                start_orientation: *orientation,
                curve: Some(Bezier::new(*a, key, *b)),
            }],
        })
    }

    pub fn duration(&self) -> f64 {
        self.segments.last().map_or(0.0, |s| s.end_time)
    }

    /// The index of the segment active at `t` (the last one after the end).
    pub fn segment_at(&self, t: f64) -> usize {
        self.segments.partition_point(|s| s.end_time <= t).min(self.segments.len().saturating_sub(1))
    }

    /// The object's world pose at motion time `t`; before 0 it is the start, after the end
    /// the final pose.
    pub fn object_pose(&self, t: f64) -> Pose {
        let i = self.segment_at(t.max(0.0));
        let s = &self.segments[i];
        s.pose_at(t - s.start_time)
    }

    /// The segment end times: the trajectory's natural landmarks.
    pub fn segment_ends(&self) -> Vec<f64> {
        self.segments.iter().map(|s| s.end_time).collect()
    }
}
