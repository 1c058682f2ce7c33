//! A scripted policy (not the expert): it reads the true object pose, picks a grasp from the
//! object's grasp set that is clear of the human hand, moves to a stand-off pose 0.08 behind it,
//! then onto it, and closes. It exists for the simulator's tests and for `h2r episode
//! --planner scripted`; the optimisation-based expert lives in `expert`.

use nalgebra::Translation3;

use std::sync::Arc;

use crate::grasps::GraspSet;
use crate::math::Pose;
use crate::policy::{Action, Motion, Observation, Policy};
use crate::robot::{self, Joints};
use crate::scene::Scene;

pub struct ScriptedGrasp {
    /// Take the clear grasp whose closing line passes farthest from the centre of mass (a
    /// test of the grip) instead of the nearest.
    off_centre: bool,
    grasps: Arc<GraspSet>,
    clear: Vec<usize>,
    chosen: Option<usize>,
    stage: u8,
}

impl Default for ScriptedGrasp {
    fn default() -> Self {
        ScriptedGrasp {
            off_centre: false,
            grasps: Arc::new(GraspSet { object_index: 0, grasps: Vec::new(), samples: 0 }),
            clear: Vec::new(),
            chosen: None,
            stage: 0,
        }
    }
}

impl ScriptedGrasp {
    /// Takes the clear grasp whose closing line passes farthest from the centre of mass.
    pub fn off_centre() -> ScriptedGrasp {
        ScriptedGrasp { off_centre: true, ..Default::default() }
    }
}

fn step_towards(from: &Pose, to: &Pose, max_t: f64, max_r: f64) -> Pose {
    let dt = to.translation.vector - from.translation.vector;
    let t = if dt.norm() > max_t { dt * (max_t / dt.norm()) } else { dt };
    let angle = from.rotation.angle_to(&to.rotation);
    let frac = if angle > max_r { max_r / angle } else { 1.0 };
    Pose::from_parts(Translation3::from(from.translation.vector + t), from.rotation.slerp(&to.rotation, frac))
}

fn close_to(a: &Pose, b: &Pose, dp: f64, dr: f64) -> bool {
    (a.translation.vector - b.translation.vector).norm() < dp && a.rotation.angle_to(&b.rotation) < dr
}

impl Policy for ScriptedGrasp {
    fn name(&self) -> String {
        "scripted".into()
    }

    fn privileged(&self) -> bool {
        true
    }

    fn reset(&mut self, scene: &Scene) {
        self.grasps = scene.grasps.clone();
        self.clear = self.grasps.clear_of_hand(&scene.hand.capsules_in_object(), 0.01);
        self.chosen = None;
        self.stage = 0;
    }

    fn act(&mut self, obs: &Observation) -> Action {
        let Some(p) = &obs.privileged else { return Action::hold() };
        let q: Joints = obs.joints[..7].try_into().expect("7 arm joints");
        let standoff =
            Pose::from_parts(Translation3::new(0.0, 0.0, -0.08), nalgebra::UnitQuaternion::identity());
        if self.chosen.is_none() {
            // The clear grasp nearest the end effector (translation + 0.25 x rotation angle),
            // or farthest from the centre of mass when off centre, whose stand-off pose IK
            // can reach.
            let mut order: Vec<(f64, usize)> = self
                .clear
                .iter()
                .map(|&i| {
                    let grasp = &self.grasps.grasps[i];
                    if self.off_centre {
                        return (-grasp.com_distance(), i);
                    }
                    let g = p.object_pose * grasp.pose;
                    let d = (g.translation.vector - obs.ee_pose.translation.vector).norm()
                        + 0.25 * g.rotation.angle_to(&obs.ee_pose.rotation);
                    (d, i)
                })
                .collect();
            order.sort_by(|a, b| a.0.total_cmp(&b.0));
            self.chosen = order
                .iter()
                .take(20)
                .find(|(_, i)| {
                    robot::hand_ik_in_world(
                        &p.base,
                        &(p.object_pose * self.grasps.grasps[*i].pose * standoff),
                        &q,
                    )
                    .is_some()
                })
                .map(|(_, i)| *i);
        }
        let Some(i) = self.chosen else { return Action::hold() };
        let grasp = p.object_pose * self.grasps.grasps[i].pose;
        let pre = grasp * standoff;
        if self.stage == 0 && close_to(&obs.ee_pose, &pre, 0.01, 0.05) {
            self.stage = 1;
        }
        if self.stage == 1 && close_to(&obs.ee_pose, &grasp, 0.004, 0.05) {
            return Action { motion: Motion::Hold, close_gripper: true };
        }
        let goal = if self.stage == 0 { pre } else { grasp };
        // Move in Cartesian steps (at most 0.05 m and 0.25 rad per action), each through IK
        // seeded from the current joints, so the arm sweeps a short, predictable path.
        let target = step_towards(&obs.ee_pose, &goal, 0.05, 0.25);
        match robot::hand_ik_in_world(&p.base, &target, &q) {
            Some(t) => Action { motion: Motion::Joints(t), close_gripper: false },
            None => Action::hold(),
        }
    }
}
