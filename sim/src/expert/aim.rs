//! Where the expert aims: the object's pose at the moment a plan goes towards (landmarks,
//! the intercept with a clear window, the predicted stop), read off the scripted motion.

use super::{
    Expert, Planned, STEP_DT, Variant, next_after, script_offset, step_at, task_distance, tip_in_world,
};
use crate::math::Pose;
use crate::policy::Privileged;
use crate::robot::{self, FINGER_MAX, IkOptions, Joints};

impl Expert {
    /// The object pose the plan aims at, given where the human is in its motion, and for a pose
    /// ahead on the script its motion time.
    pub(super) fn target(&self, q: &Joints, p: &Privileged) -> (Pose, Option<f64>) {
        if p.human_stopped {
            return (p.object_pose, None);
        }
        let tau = p.motion_time;
        let future = match self.params.variant {
            Variant::Destination => p.scene.trajectory.duration(),
            v if v.foresight() => {
                // A freshly made plan still has its whole way to go: aiming only P steps
                // ahead chases a pose the arm cannot reach by then.
                let left = self.steps_left() as f64;
                let steps = (self.params.period as f64).max(self.params.reach_ahead * left);
                let t = self.capped_by_landmark(tau, tau + steps * STEP_DT);
                // First the earliest clear moment the arm can make. Failing that: where the
                // object comes to rest unclear, meet it late in a clear window; otherwise,
                // where no grasp's retreat would clear the hand at the target, aim at the
                // first moment ahead where one does: meeting the object earlier stops the
                // human there.
                if let Some(i) = self.intercept(q, p) {
                    i
                } else if let Some(w) = self.window_end(tau) {
                    w
                } else {
                    let k = step_at(t);
                    match self.state.clear_at.get(k..).and_then(|rest| rest.iter().position(|c| *c)) {
                        Some(0) | None => t,
                        Some(d) => (k + d) as f64 * STEP_DT,
                    }
                }
            }
            _ => return (p.object_pose, None),
        };
        (self.scripted_ahead(p, future), Some(future))
    }

    /// The earliest motion time, at least P steps ahead (every other step), where the object's
    /// pose leaves some candidate a clear retreat and the arm can reach the stand-off of one
    /// of the two grasps nearest the end effector there: `intercept` times the joint-space
    /// distance to its IK, in steps of L, within the steps until then; failing that, the
    /// moment it misses by the fewest steps, if by no more than `near_miss`. Not capped by
    /// the landmarks: a plan made towards the landmark's pose while the arm cannot be there
    /// by then chases the object (the cap cost 9 successes of 500 and 0.2 s).
    pub(super) fn intercept(&self, q: &Joints, p: &Privileged) -> Option<f64> {
        let factor = self.params.intercept;
        if factor <= 0.0 {
            return None;
        }
        let now = step_at(p.motion_time);
        let ee = p.base * robot::fk_link(q, robot::Link::Hand, FINGER_MAX);
        let ik = IkOptions { restarts: 0, ..Default::default() };
        let mut closest: Option<(f64, f64)> = None;
        let found = (now + self.params.period..self.state.clear_at.len())
            .step_by(2)
            .filter(|k| self.state.clear_at[*k])
            .find_map(|k| {
                let t = k as f64 * STEP_DT;
                let object = self.scripted_ahead(p, t);
                let mut near: Vec<(f64, usize)> = (0..self.grasps.candidates.len())
                    .filter(|i| !self.state.blocked.contains(i))
                    .map(|i| (task_distance(&(object * self.grasps.candidates[i].pose), &ee), i))
                    .collect();
                near.sort_by(|a, b| a.0.total_cmp(&b.0));
                let reach = near
                    .iter()
                    .take(2)
                    .filter_map(|(_, i)| {
                        let pre = self.behind_grasp(p, &object, *i, self.params.standoff);
                        let s = robot::solve_ik(&pre, q, &ik);
                        s.converged.then(|| robot::joint_distance(q, &s.q))
                    })
                    .fold(f64::INFINITY, f64::min);
                // Steps the arm would come late.
                let late = factor * reach / self.params.step_length - (k - now) as f64;
                if late.is_finite() && closest.is_none_or(|c| late < c.0) {
                    closest = Some((late, t));
                }
                (late <= 0.0).then_some(t)
            });
        found.or(closest.filter(|c| c.0 <= self.params.near_miss).map(|c| c.1))
    }

    /// The scripted pose at motion time `future`, corrected by the object's offset from its
    /// script now.
    pub(super) fn scripted_ahead(&self, p: &Privileged, future: f64) -> Pose {
        let mut f = p.scene.object_pose(future);
        f.translation.vector += script_offset(p);
        f
    }

    /// Following the current plan from its cursor, one waypoint per action step: the motion
    /// time at which the gripper tip would come within the human's stop distance of the
    /// object moving on its script (the human stops there for good).
    pub(super) fn predicted_stop(&self, p: &Privileged) -> Option<f64> {
        let end = p.scene.trajectory.duration();
        let stop = p.scene.preset.stop_distance;
        let offset = script_offset(p);
        self.state.plan.iter().skip(self.state.cursor + 1).enumerate().find_map(|(k, w)| {
            let tau = (p.motion_time + (k + 1) as f64 * STEP_DT).min(end);
            let q: Joints = w[..7].try_into().expect("9-D waypoint");
            let mut object = p.scene.object_pose(tau);
            object.translation.vector += offset;
            self.shapes.surface.within(&object, &tip_in_world(&q, p), stop).then_some(tau)
        })
    }

    /// Action steps left on the current plan after its cursor.
    pub(super) fn steps_left(&self) -> usize {
        self.state.plan.len().saturating_sub(self.state.cursor + 1)
    }

    /// Motion time `t`, but no later than the first landmark after motion time `tau`.
    pub(super) fn capped_by_landmark(&self, tau: f64, t: f64) -> f64 {
        next_after(&self.state.landmarks, tau).map_or(t, |l| l.min(t))
    }

    /// The motion time at which following the current plan from its cursor ends, capped by the
    /// next landmark.
    pub(super) fn plan_end(&self, p: &Privileged) -> f64 {
        let tau = p.motion_time;
        self.capped_by_landmark(tau, tau + self.steps_left() as f64 * STEP_DT)
    }

    /// The human stops for good where the arm comes near, so a plan aimed at the pose `aimed`
    /// seconds into the motion meets the object wherever following it stops the human: remakes
    /// the plan towards that stopping pose (up to `stop_refinements` times) while it is more
    /// than a step from the aim, unless no grasp's retreat would clear the hand there (the aim
    /// then came from the clear windows). A plan that stops nobody on its way reaches its goal
    /// only as it ends, where the object has moved on: with `refine_to_arrival`, it is remade
    /// towards the pose at its end (up to the next landmark) when that is later than the aim.
    /// Returns the last successful plan and its target.
    pub(super) fn refine_towards_stop(
        &mut self,
        q: &Joints,
        p: &Privileged,
        (mut planned, mut target): (Planned, Pose),
        mut aimed: f64,
    ) -> (Planned, Pose) {
        for _ in 0..self.params.stop_refinements {
            let ts = match self.predicted_stop(p) {
                Some(ts) => ts,
                None if self.params.ablations.refine_to_arrival => match self.plan_end(p) {
                    t if t > aimed + STEP_DT => t,
                    _ => break,
                },
                None => break,
            };
            let unclear = self.state.clear_at.get(step_at(ts)).is_some_and(|c| !c);
            if (ts - aimed).abs() <= STEP_DT || unclear {
                break;
            }
            let again = self.scripted_ahead(p, ts);
            match self.plan(q, p, &again, false) {
                Planned::Failed => break,
                done => (planned, target, aimed) = (done, again, ts),
            }
            if planned != Planned::Optimised {
                break;
            }
        }
        (planned, target)
    }

    /// Where the object comes to rest leaves no grasp a clear retreat: the motion time to meet
    /// the object at instead, `window_margin` steps before the end of the clear window that
    /// holds motion time `tau` or comes next. Meeting it there stops the human inside the
    /// window; the object comes towards the waiting gripper.
    pub(super) fn window_end(&self, tau: f64) -> Option<f64> {
        if self.params.window_margin == 0 || self.state.clear_at.last().is_none_or(|c| *c) {
            return None;
        }
        let now = step_at(tau);
        let a = now + self.state.clear_at.get(now..)?.iter().position(|c| *c)?;
        let b = a + self.clear_run(a) - 1;
        Some(b.saturating_sub(self.params.window_margin).max(a).max(now) as f64 * STEP_DT)
    }

    /// How many action steps of the scripted motion, from step `k` on, are clear (some
    /// candidate's standard retreat clears the hand there).
    pub(super) fn clear_run(&self, k: usize) -> usize {
        self.state.clear_at.get(k..).map_or(0, |c| c.iter().take_while(|c| **c).count())
    }
}
