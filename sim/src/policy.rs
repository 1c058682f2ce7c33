//! The policy interface: what a controller sees each action step and what it may do.

use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};

use crate::camera::PointCloud;
use crate::math::Pose;
use crate::robot::Joints;
use crate::scene::Scene;

/// Bounds of the 6-D egocentric action per step (GenH2R / Handover-Sim2real).
pub const MAX_DELTA_TRANSLATION: f64 = 0.06;
pub const MAX_DELTA_ROTATION: f64 = std::f64::consts::FRAC_PI_6;

/// What the policy sees at the start of an action step.
pub struct Observation<'a> {
    /// Episode time, seconds.
    pub time: f64,
    /// Physics frame.
    pub frame: u64,
    /// Action step index.
    pub step: u32,
    /// 7 arm joints and 2 fingers.
    pub joints: [f64; 9],
    /// `panda_hand` in the world.
    pub ee_pose: Pose,
    /// The egocentric cloud (end-effector frame), resampled; empty only before anything was seen.
    pub cloud: &'a PointCloud,
    /// The scene's truth, for experts; `None` for learned policies.
    pub privileged: Option<Privileged<'a>>,
}

/// Ground truth an expert may use.
pub struct Privileged<'a> {
    pub scene: &'a Scene,
    /// The simulated object pose and the human hand pose (world).
    pub object_pose: Pose,
    pub hand_pose: Pose,
    /// Where the playback is in the scene's motion, and whether the human has stopped.
    pub motion_time: f64,
    pub human_stopped: bool,
    /// The robot base in the world.
    pub base: Pose,
    /// Where the standard retreat takes the object.
    pub goal: nalgebra::Point3<f64>,
    /// How near `goal` the hand must come for success, and the standard retreat's step
    /// towards it per action (metres).
    pub goal_radius: f64,
    pub retreat_step: f64,
}

/// How the arm should move this step.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Motion {
    /// Keep the current joint targets.
    Hold,
    /// Joint-position targets.
    Joints(Joints),
    /// T_new = T_ee * delta: a translation and XYZ-Euler rotation in the end-effector frame,
    /// clipped to 0.06 and pi/6.
    Delta { translation: [f64; 3], rotation: [f64; 3] },
}

/// One action: a motion and whether to close the gripper (which starts the grasp and the
/// standard retreat; the policy is not asked again).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Action {
    pub motion: Motion,
    pub close_gripper: bool,
}

impl Action {
    pub fn hold() -> Action {
        Action { motion: Motion::Hold, close_gripper: false }
    }
}

/// The clipped delta as a pose in the end-effector frame.
pub fn delta_pose(translation: &[f64; 3], rotation: &[f64; 3]) -> Pose {
    let mut t = Vector3::from(*translation);
    if t.norm() > MAX_DELTA_TRANSLATION {
        t *= MAX_DELTA_TRANSLATION / t.norm();
    }
    let r = rotation.map(|a| a.clamp(-MAX_DELTA_ROTATION, MAX_DELTA_ROTATION));
    pose_from_components(&t.into(), &r)
}

/// A translation and XYZ-Euler angles as a pose, unclipped: the inverse of
/// [`delta_components`].
pub fn pose_from_components(translation: &[f64; 3], rotation: &[f64; 3]) -> Pose {
    // XYZ Euler (intrinsic x, then y, then z): R = Rx * Ry * Rz.
    let q = UnitQuaternion::from_axis_angle(&Vector3::x_axis(), rotation[0])
        * UnitQuaternion::from_axis_angle(&Vector3::y_axis(), rotation[1])
        * UnitQuaternion::from_axis_angle(&Vector3::z_axis(), rotation[2]);
    Isometry3::from_parts(Translation3::from(Vector3::from(*translation)), q)
}

/// The inverse of [`delta_pose`] (without clipping): the translation and the XYZ-Euler angles
/// of a pose, so that `delta_pose(t, r)` gives it back for angles within +-pi/2 about y.
pub fn delta_components(delta: &Pose) -> ([f64; 3], [f64; 3]) {
    let m = delta.rotation.to_rotation_matrix();
    let m = m.matrix();
    // R = Rx(a) Ry(b) Rz(c): m02 = sin b, m12 = -sin a cos b, m22 = cos a cos b,
    // m01 = -cos b sin c, m00 = cos b cos c.
    let b = m[(0, 2)].clamp(-1.0, 1.0).asin();
    let a = (-m[(1, 2)]).atan2(m[(2, 2)]);
    let c = (-m[(0, 1)]).atan2(m[(0, 0)]);
    let t = delta.translation.vector;
    ([t.x, t.y, t.z], [a, b, c])
}

/// A controller of the robot during one episode.
pub trait Policy {
    /// What the policy is called in records and reports.
    fn name(&self) -> String;
    /// Whether it needs [`Observation::privileged`].
    fn privileged(&self) -> bool {
        false
    }
    /// Called once before the first step.
    fn reset(&mut self, _scene: &Scene) {}
    fn act(&mut self, obs: &Observation) -> Action;
}

/// A boxed policy is a policy (for callers choosing one at run time).
impl Policy for Box<dyn Policy> {
    fn name(&self) -> String {
        (**self).name()
    }
    fn privileged(&self) -> bool {
        (**self).privileged()
    }
    fn reset(&mut self, scene: &Scene) {
        (**self).reset(scene)
    }
    fn act(&mut self, obs: &Observation) -> Action {
        (**self).act(obs)
    }
}

/// Does nothing, ever (the timeout baseline).
pub struct Idle;

impl Policy for Idle {
    fn name(&self) -> String {
        "idle".into()
    }
    fn act(&mut self, _obs: &Observation) -> Action {
        Action::hold()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn delta_components_invert_delta_pose() {
        for (t, r) in [
            ([0.01, -0.02, 0.03], [0.1, -0.2, 0.3]),
            ([0.0, 0.0, 0.0], [-0.5, 0.5, -0.5]),
            ([0.05, 0.0, 0.0], [0.0, 0.0, 0.0]),
        ] {
            let (t2, r2) = delta_components(&delta_pose(&t, &r));
            for i in 0..3 {
                assert!((t[i] - t2[i]).abs() < 1e-12, "translation {t:?} -> {t2:?}");
                assert!((r[i] - r2[i]).abs() < 1e-12, "rotation {r:?} -> {r2:?}");
            }
        }
    }
}
