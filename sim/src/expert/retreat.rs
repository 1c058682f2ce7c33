//! Whether the standard retreat clears the human hand: per grasp, per moment of the
//! scripted motion, and the reserve grasp pools drawn on where no candidate's does.

use nalgebra::Point3;

use super::goals::behind;
use super::{Candidate, Expert, STEP_DT, at_rest};
use crate::grasps;
use crate::math::Pose;
use crate::policy::Privileged;
use crate::robot::{self, IkOptions};

impl Expert {
    /// `clear_at` over the whole scripted motion. Where no candidate's retreat clears at any
    /// step and some reserve grasp's does, the reserve joins the candidates from the start, as
    /// it would once the human came to rest (`draw_on_reserve`): the foresight then has its
    /// clear windows to aim at, rather than none.
    pub(super) fn foresee_clear_windows(&mut self, p: &Privileged) {
        let tr = &p.scene.trajectory;
        let n = (tr.duration() / STEP_DT).ceil() as usize + 1;
        let clear = |set: &[Candidate]| -> Vec<bool> {
            (0..n)
                .map(|k| {
                    let object = tr.object_pose(k as f64 * STEP_DT);
                    if self.params.ablations.reachable_windows {
                        self.any_clear_in_reach(set, &object, p)
                    } else {
                        self.any_clear_in(set, &object, &p.goal)
                    }
                })
                .collect()
        };
        let clear_at = clear(&self.grasps.candidates);
        // (The candidates clear nowhere, so the reserve's steps are the union's. A reserve that
        // clears nowhere either waits for the human to come to rest.)
        let reserve_clear = (!clear_at.iter().any(|c| *c) && !self.grasps.reserve.is_empty())
            .then(|| clear(&self.grasps.reserve))
            .filter(|r| r.iter().any(|c| *c));
        match reserve_clear {
            Some(r) => {
                self.state.clear_at = r;
                let reserve = std::mem::take(&mut self.grasps.reserve);
                self.grasps.candidates.extend(reserve);
            }
            None => self.state.clear_at = clear_at,
        }
    }

    /// Once the human is at rest where no candidate's standard retreat clears the hand, the
    /// reserve grasps whose retreat does join the candidates (once: the object stays put); the
    /// others are kept aside for `draw_on_leftover`.
    pub(super) fn draw_on_reserve(&mut self, p: &Privileged, target: &Pose) {
        if !at_rest(p) || self.grasps.reserve.is_empty() || self.any_retreat_clear(target, &p.goal) {
            return;
        }
        self.draw_clear_reserve(p, target);
    }

    /// The reserve grasps whose standard retreat clears the hand join the candidates, the
    /// others go aside for `draw_on_leftover` (once: the reserve is then spent). Returns
    /// whether any joined.
    pub(super) fn draw_clear_reserve(&mut self, p: &Privileged, target: &Pose) -> bool {
        let before = self.grasps.candidates.len();
        let check = self.params.retreat_check;
        let reserve = std::mem::take(&mut self.grasps.reserve);
        // Pairs of orientations stay together: candidates 2k and 2k + 1 share a grasp.
        for pair in reserve.chunks(2) {
            if self.retreat_clearance(&pair[0], target, &p.goal) >= check {
                self.grasps.candidates.extend_from_slice(pair);
            } else {
                self.grasps.leftover.extend_from_slice(pair);
            }
        }
        self.grasps.candidates.len() > before
    }

    /// Once the human is at rest where no candidate can be reached, every grasp still held
    /// back joins the candidates: the arm would otherwise stand until the episode times out,
    /// and a grasp that may twist out, or whose retreat may touch the hand, is still a chance.
    /// Returns whether any joined.
    pub(super) fn draw_on_leftover(&mut self, p: &Privileged) -> bool {
        if !at_rest(p) || (self.grasps.reserve.is_empty() && self.grasps.leftover.is_empty()) {
            return false;
        }
        let (reserve, leftover) =
            (std::mem::take(&mut self.grasps.reserve), std::mem::take(&mut self.grasps.leftover));
        self.grasps.candidates.extend(reserve.into_iter().chain(leftover));
        true
    }

    /// How far the gripper, closed on candidate `c` with the object at `object` (world) and
    /// carried towards the goal, goes before it touches the hand (`retreat_check` if it does
    /// not within that). Tested in the object frame, where the hand is rigid.
    pub(super) fn retreat_clearance(&self, c: &Candidate, object: &Pose, goal: &Point3<f64>) -> f64 {
        self.retreat_clearance_of(c, object, goal, &self.shapes.hand_caps)
    }

    /// `retreat_clearance` against the hand's capsules `caps`.
    pub(super) fn retreat_clearance_of(
        &self,
        c: &Candidate,
        object: &Pose,
        goal: &Point3<f64>,
        caps: &[parry3d::shape::Capsule],
    ) -> f64 {
        let check = self.params.retreat_check;
        let grasp = object * c.pose;
        let to_goal = goal.coords - grasp.translation.vector;
        if to_goal.norm() < 1e-6 || check <= 0.0 {
            return check;
        }
        let dir = object.rotation.inverse() * to_goal.normalize();
        // Samples a centimetre apart: a finger's capsule is about two across.
        let n = (check / 0.01).ceil().max(1.0) as usize;
        for k in 0..=n {
            let along = check * k as f64 / n as f64;
            let mut pose = c.pose;
            pose.translation.vector += dir * along;
            if grasps::touches(&c.closed, &pose, caps) {
                return along;
            }
        }
        check
    }

    /// Whether any candidate's retreat clears the hand with the object at `object`.
    pub(super) fn any_retreat_clear(&self, object: &Pose, goal: &Point3<f64>) -> bool {
        self.any_clear_in(&self.grasps.candidates, object, goal)
    }

    /// `any_clear_in`, counting only grasps whose stand-off the arm can reach in one of the
    /// two orientations (IK from the ready pose, the gripper above the table): a window whose
    /// only clear grasps are out of reach ends on a grasp whose retreat runs into the hand.
    fn any_clear_in_reach(&self, set: &[Candidate], object: &Pose, p: &Privileged) -> bool {
        let check = self.params.retreat_check;
        let reaches = |c: &Candidate| {
            let pose = behind(p, object, &c.pose, self.params.standoff);
            let s = robot::solve_ik(&pose, &robot::READY, &IkOptions { restarts: 2, ..Default::default() });
            s.converged && self.table_clear(&s.q, p)
        };
        set.chunks(2).any(|pair| {
            self.retreat_clearance(&pair[0], object, &p.goal) >= check && pair.iter().any(reaches)
        })
    }

    /// `any_retreat_clear` over the grasps `set` (pairs of orientations, as the candidates).
    pub(super) fn any_clear_in(&self, set: &[Candidate], object: &Pose, goal: &Point3<f64>) -> bool {
        // The two orientations of a grasp share their geometry: test one of each pair.
        let check = self.params.retreat_check;
        set.iter().step_by(2).any(|c| self.retreat_clearance(c, object, goal) >= check)
    }
}
