//! The lunge: while the human moves inside a closing clear window, the gripper steps
//! straight at the object (turning about its tip towards a grasp it can take) to make the
//! human stop there.

use nalgebra::Translation3;

use super::{Expert, LUNGE_AIM, STEP_DT, at_rest, step_at, task_distance, tip_in_world};
use crate::grasps;
use crate::math::Pose;
use crate::policy::{Motion, Observation, Privileged};
use crate::robot::{self, IkOptions, Joints};
use crate::scene::TABLE_HEIGHT;

impl Expert {
    /// The step straight towards the object that stops the human inside the clear window the
    /// object is in (see `lunge_steps`), if one is due and keeps the open gripper off the hand
    /// and the table.
    pub(super) fn lunge(&self, q: &Joints, obs: &Observation, p: &Privileged) -> Option<Motion> {
        let steps = self.params.lunge_steps;
        if steps == 0 || !self.params.variant.foresight() || at_rest(p) {
            return None;
        }
        let k = step_at(p.motion_time);
        let w = self.clear_run(k);
        if w == 0 || w > steps {
            return None;
        }
        let tip = tip_in_world(q, p);
        let object = self.scripted_ahead(p, p.motion_time + STEP_DT);
        let (nearest, d) = self.shapes.surface.nearest(&object, &tip)?;
        let stop = p.scene.preset.stop_distance;
        if d > stop + self.params.lunge_reach || d < 1e-6 {
            return None;
        }
        // Aim well inside the stop distance: the arm lags its targets.
        let go = d - LUNGE_AIM * stop;
        let max = crate::policy::MAX_DELTA_TRANSLATION;
        // The human stops partway through a step: the window must hold the step after it.
        let needed = (go / max).ceil().max(1.0) as usize;
        if w < needed + 1 {
            return None;
        }
        let step = (nearest - tip) * (go.clamp(0.0, max) / d);
        if (tip + step).z < TABLE_HEIGHT + 0.02 {
            return None;
        }
        let mut hand = obs.ee_pose;
        hand.translation.vector += step;
        // The turn ends `lunge_turn_until` beyond the stop distance: the last steps only
        // translate, towards an object whose pose by then is nearly the one it stops at.
        let turn_steps = ((d - stop - self.params.lunge_turn_until) / max).ceil();
        let turned = (self.params.lunge_turn > 0.0 && turn_steps >= 1.0)
            .then(|| self.lunge_turned(q, p, &hand, turn_steps as usize))
            .flatten();
        if let Some(t) = turned {
            hand = t;
        }
        if grasps::touches(&self.shapes.open, &(object.inverse() * hand), &self.shapes.lunge_caps) {
            return None;
        }
        // Last, as the dearest test (it follows the whole plan): no lunge where the plan
        // already stops the human inside the window.
        let window_end = (k + w - 1) as f64 * STEP_DT;
        if self.predicted_stop(p).is_some_and(|ts| ts <= window_end) {
            return None;
        }
        if turned.is_some() {
            // (Turning about the tip moves the hand a little more than the tip: the action's
            // bound clips it, as the episode would.)
            let (mut translation, rotation) =
                crate::policy::delta_components(&(obs.ee_pose.inverse() * hand));
            let n = nalgebra::Vector3::from(translation).norm();
            if n > max {
                translation = translation.map(|x| x * max / n);
            }
            return Some(Motion::Delta { translation, rotation });
        }
        let local = obs.ee_pose.rotation.inverse() * step;
        Some(Motion::Delta { translation: [local.x, local.y, local.z], rotation: [0.0; 3] })
    }

    /// The lunge's next hand pose `hand` turned about the gripper tip towards the grasp the arm
    /// is likely to take once the human stops, `steps` steps on: of the six grasps nearest
    /// `hand` whose standard retreat clears the hand there (by `robust_margin` more, where any
    /// does), the one whose stand-off IK lies nearest the arm's configuration `q`. It turns by
    /// that grasp's share of the rotation per step, at most `lunge_turn`. `None` where no such
    /// grasp has an IK.
    pub(super) fn lunge_turned(&self, q: &Joints, p: &Privileged, hand: &Pose, steps: usize) -> Option<Pose> {
        let object = self.scripted_ahead(p, p.motion_time + (steps + 1) as f64 * STEP_DT);
        let mut near: Vec<(f64, usize)> = (0..self.grasps.candidates.len())
            .filter(|i| !self.state.blocked.contains(i))
            .map(|i| (task_distance(&(object * self.grasps.candidates[i].pose), hand), i))
            .collect();
        near.sort_by(|a, b| a.0.total_cmp(&b.0));
        let check = self.params.retreat_check;
        let clearing = |caps: &[parry3d::shape::Capsule]| -> Vec<usize> {
            near.iter()
                .map(|(_, i)| *i)
                .filter(|i| {
                    self.retreat_clearance_of(&self.grasps.candidates[*i], &object, &p.goal, caps) >= check
                })
                .take(6)
                .collect()
        };
        let mut pool = clearing(&self.shapes.robust_caps);
        if pool.is_empty() {
            pool = clearing(&self.shapes.hand_caps);
        }
        let ik = IkOptions { restarts: 0, ..Default::default() };
        let (_, g) = pool
            .iter()
            .filter_map(|i| {
                let s = robot::solve_ik(&self.behind_grasp(p, &object, *i, self.params.standoff), q, &ik);
                s.converged.then(|| (robot::joint_distance(q, &s.q), *i))
            })
            .min_by(|a, b| a.0.total_cmp(&b.0))?;
        let want = (object * self.grasps.candidates[g].pose).rotation;
        let angle = hand.rotation.angle_to(&want);
        if angle < 1e-6 {
            return None;
        }
        let turn = (angle / steps as f64).min(self.params.lunge_turn);
        let rotation = hand.rotation.slerp(&want, turn / angle);
        let tip_local = nalgebra::Vector3::new(0.0, 0.0, robot::TIP_OFFSET);
        let tip = hand.translation.vector + hand.rotation * tip_local;
        Some(Pose::from_parts(Translation3::from(tip - rotation * tip_local), rotation))
    }
}
