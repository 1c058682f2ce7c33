//! The plan itself: goal-set optimisation towards the stand-offs of grasps ordered by
//! distance, with their IK goals, obstacles and the straight final approach.

use nalgebra::Point3;

use super::{
    DestinationTiming, Expert, ObstacleShapes, Obstacles, Planned, STEP_DT, Variant, at_rest, optimise_among,
    resample, task_distance,
};
use crate::hand::HandCapsule;
use crate::math::Pose;
use crate::policy::Privileged;
use crate::robot::{self, FINGER_MAX, IkOptions, Joints};
use crate::scene::TABLE_HEIGHT;
use crate::world::{TABLE_CENTRE, TABLE_HALF};

/// `panda_hand` in the robot base frame `back` metres behind `grasp` (in the object frame)
/// along its approach axis, with the object at `object`.
pub(super) fn behind(p: &Privileged, object: &Pose, grasp: &Pose, back: f64) -> Pose {
    p.base.inverse() * (object * grasp * Pose::translation(0.0, 0.0, -back))
}

impl Expert {
    /// Already on the approach of the current grasp (between the stand-off and the grasp,
    /// aligned with it): only the straight final approach is left to plan.
    pub(super) fn on_approach(&self, ee: &Pose, target: &Pose) -> Option<usize> {
        let g = self.state.grasp.filter(|g| !self.state.blocked.contains(g))?;
        let grasp = target * self.grasps.candidates[g].pose;
        let local = grasp.inverse() * nalgebra::Point3::from(ee.translation.vector);
        let lateral = (local.x * local.x + local.y * local.y).sqrt();
        let aligned = grasp.rotation.angle_to(&ee.rotation) < 0.3;
        (aligned && lateral < 0.02 && local.z > -(self.params.standoff + 0.02) && local.z < 0.01).then_some(g)
    }

    /// `panda_hand` in the robot base frame `back` metres behind candidate `i` along its
    /// approach axis, with the object at `object` (0: the grasp itself).
    pub(super) fn behind_grasp(&self, p: &Privileged, object: &Pose, i: usize, back: f64) -> Pose {
        behind(p, object, &self.grasps.candidates[i].pose, back)
    }

    /// The straight approach from the current configuration onto grasp `g`.
    pub(super) fn approach_path(
        &self,
        q: &Joints,
        p: &Privileged,
        target: &Pose,
        g: usize,
        from_back: f64,
    ) -> Vec<Joints> {
        let mut path = vec![*q];
        let mut seed = *q;
        let n = self.params.approach_steps.max(1);
        for k in 1..=n {
            let back = from_back * (1.0 - k as f64 / n as f64);
            let pose = self.behind_grasp(p, target, g, back);
            let s = robot::solve_ik(&pose, &seed, &IkOptions { restarts: 0, ..Default::default() });
            if !s.converged {
                break;
            }
            seed = s.q;
            path.push(s.q);
        }
        path
    }

    pub(super) fn set_plan(&mut self, path: &[Joints], grasp: usize, p: &Privileged) {
        let full: Vec<[f64; 9]> = path
            .iter()
            .map(|q| {
                let mut v = [FINGER_MAX; 9];
                v[..7].copy_from_slice(q);
                v
            })
            .collect();
        self.state.plan = resample(&full, self.params.step_length);
        if self.params.variant == Variant::Destination {
            // The action steps until the scripted motion ends, and the plan's.
            let left = ((p.scene.trajectory.duration() - p.motion_time) / STEP_DT).ceil().max(0.0) as usize;
            let steps = self.state.plan.len() - 1;
            match self.params.destination_timing {
                DestinationTiming::AtOnce => {}
                DestinationTiming::Slowed if steps < left => {
                    let length: f64 = path.windows(2).map(|w| robot::joint_distance(&w[0], &w[1])).sum();
                    self.state.plan = resample(&full, length / left as f64);
                }
                DestinationTiming::Delayed if steps < left => {
                    let start = self.state.plan[0];
                    self.state.plan.splice(0..0, std::iter::repeat_n(start, left - steps));
                }
                _ => {}
            }
        }
        self.state.cursor = 0;
        self.state.grasp = Some(grasp);
    }

    pub(super) fn plan(&mut self, q: &Joints, p: &Privileged, target: &Pose, hold_off: bool) -> Planned {
        self.draw_on_reserve(p, target);
        let ee = p.base * robot::fk_link(q, robot::Link::Hand, FINGER_MAX);
        if !hold_off && let Some(g) = self.on_approach(&ee, target) {
            let grasp = target * self.grasps.candidates[g].pose;
            let back = -(grasp.inverse() * nalgebra::Point3::from(ee.translation.vector)).z;
            let path = self.approach_path(q, p, target, g, back.max(0.0));
            if path.len() > 1 {
                self.set_plan(&path, g, p);
                return Planned::Approach;
            }
            // Not one step of the approach is reachable: without this, the arm would stand
            // here, replanning the same approach, until the episode times out.
            self.state.blocked.push(g);
        }
        let back = self.params.standoff + if hold_off { self.params.hold_off } else { 0.0 };
        // Grasps nearest the end effector first (translation + 0.25 x rotation angle), with a
        // small preference for approaching from the goal's side, so that the standard retreat
        // pulls the object out along the approach rather than across the human hand.
        let to_goal = (p.goal.coords - target.translation.vector).normalize();
        let mut order: Vec<(f64, usize)> = (0..self.grasps.candidates.len())
            .filter(|i| !self.state.blocked.contains(i))
            .map(|i| {
                let g = target * self.grasps.candidates[i].pose;
                let approach = g.rotation * nalgebra::Vector3::z();
                let d =
                    task_distance(&g, &ee) + self.params.retreat_preference * (1.0 + approach.dot(&to_goal));
                (d, i)
            })
            .collect();
        order.sort_by(|a, b| a.0.total_cmp(&b.0));
        order.truncate(self.params.max_grasps);
        // Goals: IK of each stand-off pose, seeded from the current configuration, for grasps
        // whose standard retreat (straight towards the goal) keeps the gripper off the hand
        // for the whole check, by `robust_margin` first (retreats that cleared by less still
        // touched the hand: the gripper closes up to the grasp tolerance off the grasp, and the
        // object turns in the fingers); if none does, those that stay off it longest.
        // Clearances and IK are computed on demand and kept across the passes; the two
        // orientations of a grasp (candidates 2k and 2k + 1) share their clearance.
        let mut clearance: Vec<Option<f64>> = vec![None; self.grasps.candidates.len() / 2];
        let mut clear_of = |i: usize| {
            *clearance[i / 2]
                .get_or_insert_with(|| self.retreat_clearance(&self.grasps.candidates[i], target, &p.goal))
        };
        let mut robust: Vec<Option<bool>> = vec![None; self.grasps.candidates.len() / 2];
        let check = self.params.retreat_check;
        let mut robust_of = |i: usize| {
            *robust[i / 2].get_or_insert_with(|| {
                self.retreat_clearance_of(
                    &self.grasps.candidates[i],
                    target,
                    &p.goal,
                    &self.shapes.robust_caps,
                ) >= check
            })
        };
        let mut ik: Vec<Option<Option<(Joints, f64)>>> = vec![None; order.len()];
        // (Each goal with the stand-off it was solved for.)
        let mut goals: Vec<(Joints, usize, f64)> = Vec::new();
        // (Not once the human is at rest: the arm is then near the object, and a grasp that
        // clears by more elsewhere costs a detour around it.)
        let first = if self.params.robust_margin > 0.0 && !at_rest(p) { 0 } else { 1 };
        let mut chosen_pass = 4;
        for pass in first..4 {
            let threshold = match pass {
                0 | 1 => check,
                2 => order.iter().map(|(_, i)| clear_of(*i)).fold(0.0, f64::max) - 0.01,
                _ => f64::NEG_INFINITY,
            };
            for (j, (_, i)) in order.iter().enumerate() {
                if goals.len() >= self.params.max_goals {
                    break;
                }
                if clear_of(*i) < threshold || (pass == 0 && !robust_of(*i)) {
                    continue;
                }
                let solved =
                    *ik[j].get_or_insert_with(|| self.stand_off_ik(q, p, target, *i, back, hold_off));
                if let Some((g, b)) = solved {
                    goals.push((g, *i, b));
                }
            }
            if !goals.is_empty() {
                chosen_pass = pass;
                break;
            }
        }
        // At rest, where no candidate with a clear retreat can be reached: the reserve's
        // grasps whose retreat clears come before one whose retreat runs into the hand.
        if chosen_pass >= 2
            && at_rest(p)
            && self.params.ablations.reachable_clear_reserve
            && self.draw_clear_reserve(p, target)
        {
            return self.plan(q, p, target, hold_off);
        }
        if goals.is_empty() {
            // (Once at most: the reserve and the leftovers are then spent.)
            return if self.draw_on_leftover(p) {
                self.plan(q, p, target, hold_off)
            } else {
                Planned::Failed
            };
        }
        self.order_goals(q, p, target, &mut goals);
        let configs: Vec<Joints> = goals.iter().map(|g| g.0).collect();
        let obstacles = self.timed_obstacles(q, &configs[0], p, target);
        let r = optimise_among(q, &configs, 0, &obstacles, &self.params.chomp);
        let grasp = goals[r.goal].1;
        self.state.goal_q = Some(goals[r.goal].0);
        // The stand-off approach: straight along the approach axis onto the grasp (not while
        // holding off: the path ends further back).
        let mut path = r.path;
        if !hold_off {
            let end = *path.last().expect("path");
            path.extend(self.approach_path(&end, p, target, grasp, goals[r.goal].2).into_iter().skip(1));
        }
        self.set_plan(&path, grasp, p);
        Planned::Optimised
    }

    /// Sorts IK goals (configuration, candidate, stand-off) by the action steps they take:
    /// the travel from `q` at L (a wrist turned the other way is close in task space and far
    /// in joint space) plus the standard retreat's from the grasp, with the object at
    /// `target`, to within the goal radius (3 cm a step, about the arm's pace at L). The
    /// optimiser starts from the first.
    pub(super) fn order_goals(
        &self,
        q: &Joints,
        p: &Privileged,
        target: &Pose,
        goals: &mut [(Joints, usize, f64)],
    ) {
        let steps = |g: &(Joints, usize, f64)| {
            let at = target * self.grasps.candidates[g.1].pose;
            let retreat = ((at.translation.vector - p.goal.coords).norm() - p.goal_radius).max(0.0);
            robot::joint_distance(q, &g.0) / self.params.step_length + retreat / p.retreat_step
        };
        goals.sort_by(|a, b| steps(a).total_cmp(&steps(b)));
    }

    /// A goal for candidate `i` with the object at `target`: the IK of its stand-off `back`
    /// metres behind the grasp, seeded from `q` (two restarts), above the table; and the
    /// stand-off it was solved for. The grasp the current plan ends on is first solved from
    /// that plan's goal and, where its stand-off has moved out of reach, at half the distance
    /// (not while holding off): the object has moved a little since that plan was made, and
    /// a solve from the arm's configuration alone lands on another branch of the arm or
    /// fails, and the arm turns to another grasp (test scene 45, after the human stopped:
    /// 13 action steps lost).
    pub(super) fn stand_off_ik(
        &self,
        q: &Joints,
        p: &Privileged,
        target: &Pose,
        i: usize,
        back: f64,
        hold_off: bool,
    ) -> Option<(Joints, f64)> {
        let current = self.state.grasp == Some(i);
        let solve = |back: f64, seed: &Joints, restarts: usize| {
            let pre = self.behind_grasp(p, target, i, back);
            let s = robot::solve_ik(&pre, seed, &IkOptions { restarts, ..Default::default() });
            (s.converged && self.table_clear(&s.q, p) && self.approach_reaches(&s.q, p, target, i, back))
                .then_some((s.q, back))
        };
        let previous = self.state.goal_q.filter(|_| current);
        previous.and_then(|g| solve(back, &g, 0)).or_else(|| solve(back, q, 2)).or_else(|| {
            (current && !hold_off).then(|| solve(back / 2.0, &previous.unwrap_or(*q), 0)).flatten()
        })
    }

    /// Whether the straight final approach from stand-off `q` (`back` behind candidate `i`)
    /// can be followed onto the grasp itself (`reach_check`; true wherever the check is off). A
    /// stand-off in reach whose grasp is not is a dead end: the arm gets there, finds the
    /// approach blocked and plans again from there, at the edge of its reach.
    fn approach_reaches(&self, q: &Joints, p: &Privileged, target: &Pose, i: usize, back: f64) -> bool {
        !self.params.ablations.reach_check
            || back <= 0.0
            || self.approach_path(q, p, target, i, back).len() == self.params.approach_steps.max(1) + 1
    }

    /// The gripper at a configuration stays above the table.
    pub(super) fn table_clear(&self, q: &Joints, p: &Privileged) -> bool {
        let tip = p.base * robot::fk_link(q, robot::Link::Tip, FINGER_MAX);
        tip.translation.vector.z > TABLE_HEIGHT + 0.01
    }

    /// The obstacles per waypoint of a plan from `q` towards `goal` (CHOMP's waypoints): while
    /// the human moves (foresighted variants), the hand and object where the script puts them
    /// as the arm passes each waypoint, taking the straight path's length in steps of L spread
    /// evenly over the waypoints, and no later than the moment whose pose is aimed at; else
    /// the hand and object at `target` throughout. The moving hand swept into arm links that
    /// a plan kept off its pose at the target moment only.
    pub(super) fn timed_obstacles(
        &self,
        q: &Joints,
        goal: &Joints,
        p: &Privileged,
        target: &Pose,
    ) -> Vec<Obstacles> {
        let shapes = ObstacleShapes::of(p);
        let at_target = self.obstacles(p, &shapes, target);
        if !self.params.ablations.timed_obstacles || !self.params.variant.foresight() || at_rest(p) {
            return vec![at_target];
        }
        // The moment aimed at: where the script comes nearest the target.
        let duration = p.scene.trajectory.duration();
        let (mut aimed, mut nearest) = (p.motion_time, f64::INFINITY);
        let mut tau = p.motion_time;
        while tau <= duration {
            let d = (self.scripted_ahead(p, tau).translation.vector - target.translation.vector).norm();
            if d < nearest {
                (aimed, nearest) = (tau, d);
            }
            tau += STEP_DT;
        }
        let t = self.params.chomp.waypoints.max(3);
        let steps = robot::joint_distance(q, goal) / self.params.step_length;
        let mut out: Vec<Obstacles> = (0..t - 1)
            .map(|i| {
                let tau = (p.motion_time + steps * i as f64 / (t - 1) as f64 * STEP_DT).min(aimed);
                self.obstacles(p, &shapes, &self.scripted_ahead(p, tau))
            })
            .collect();
        out.push(at_target);
        out
    }

    /// The human hand (at the target pose), the object and the table, in the base frame,
    /// placing `shapes` (built once per plan: the timed obstacles place them 30 times).
    pub(super) fn obstacles(&self, p: &Privileged, shapes: &ObstacleShapes, target: &Pose) -> Obstacles {
        let base_inv = p.base.inverse();
        let hand_pose = base_inv * target * p.scene.hand.object_to_hand;
        let caps: Vec<HandCapsule> = crate::hand::transform(&shapes.hand, &hand_pose);
        let obj = base_inv * target;
        let points = shapes.object.iter().map(|q| obj * q).collect();
        let lo = Point3::new(
            TABLE_CENTRE[0] - TABLE_HALF[0],
            TABLE_CENTRE[1] - TABLE_HALF[1],
            TABLE_CENTRE[2] - 2.0 * TABLE_HALF[2],
        );
        let hi =
            Point3::new(TABLE_CENTRE[0] + TABLE_HALF[0], TABLE_CENTRE[1] + TABLE_HALF[1], TABLE_CENTRE[2]);
        // The base only turns about z, so the table's box stays axis-aligned in its frame.
        let (a, b) = (base_inv * lo, base_inv * hi);
        Obstacles {
            capsules: caps.iter().map(|c| (c.a, c.b, c.radius)).collect(),
            points,
            boxes: vec![(a.inf(&b), a.sup(&b))],
        }
    }
}
