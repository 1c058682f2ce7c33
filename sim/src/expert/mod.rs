//! The foresighted expert (GenH2R 3.3 and A.2): OMG-Planner-style goal-set optimisation
//! towards the object's future pose, replanned at landmarks, executed along a path resampled
//! to a constant joint-space step (Eq. 3). Dense, destination, dense-with-foresight and sparse
//! planning are the paper's baselines and ablations.
//!
//! Here: the expert's state and its `act` (close, lunge, keep away, replan, follow). Where
//! a plan aims is in `aim`, the plan itself (grasp order, IK goals, obstacles, the final
//! approach) in `goals`, whether a grasp's standard retreat clears the hand in `retreat`,
//! the lunge in `lunge`, the parameters in `params`, the state's parts in `state`.

mod aim;
mod chomp;
mod goals;
mod landmarks;
mod lunge;
mod params;
mod resample;
mod retreat;
mod state;

pub use chomp::{ChompParams, ChompResult, Obstacles, optimise, optimise_among};
pub use landmarks::{LandmarkParams, landmarks, next_after};
pub use params::{Ablations, DestinationTiming, ExpertParams};
pub use resample::resample;
pub use state::Diagnostics;
use state::{Candidate, GraspPool, HandShapes, PlanState};

use std::time::Instant;

use nalgebra::Point3;
use serde::{Deserialize, Serialize};

use crate::hand::HandCapsule;
use crate::math::Pose;
use crate::policy::{Action, Motion, Observation, Policy, Privileged};
use crate::robot::{self, FINGER_MAX, Joints};
use crate::scene::Scene;

/// The action period (HandoverSim holds each action for 0.13 s).
const STEP_DT: f64 = 0.13;
/// A lunge aims the gripper tip this share of the human's stop distance from the object.
const LUNGE_AIM: f64 = 0.7;
/// How far the open gripper must stay from the human hand at the end of a lunge's step.
const LUNGE_HAND_MARGIN: f64 = 0.01;

/// Which planner drives the expert.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Variant {
    /// Replan every P steps towards the pose at min(t + P, next landmark) (GenH2R).
    Landmark,
    /// Replan every step towards the current pose.
    Dense,
    /// Plan once, towards the final pose.
    Destination,
    /// Replan every step, towards the future pose as the landmark planner does.
    DenseForesight,
    /// Replan every P steps, towards the current pose.
    Sparse,
}

impl Variant {
    pub const ALL: [Variant; 5] =
        [Variant::Landmark, Variant::Dense, Variant::Destination, Variant::DenseForesight, Variant::Sparse];

    pub fn name(self) -> &'static str {
        match self {
            Variant::Landmark => "landmark",
            Variant::Dense => "dense",
            Variant::Destination => "destination",
            Variant::DenseForesight => "dense-foresight",
            Variant::Sparse => "sparse",
        }
    }

    pub fn parse(s: &str) -> Option<Variant> {
        Variant::ALL.into_iter().find(|v| v.name() == s)
    }

    fn period(self, p: usize) -> usize {
        match self {
            Variant::Landmark | Variant::Sparse => p,
            Variant::Dense | Variant::DenseForesight => 1,
            Variant::Destination => usize::MAX,
        }
    }

    fn foresight(self) -> bool {
        matches!(self, Variant::Landmark | Variant::DenseForesight)
    }
}

/// What a call to the planner produced.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Planned {
    /// No grasp had a reachable, clear goal.
    Failed,
    /// Already on a grasp's approach: only the straight final approach.
    Approach,
    /// A goal-set optimisation.
    Optimised,
}

/// The action step of the scripted motion at motion time `tau`.
fn step_at(tau: f64) -> usize {
    (tau / STEP_DT).round() as usize
}

/// Whether the human has stopped for good: the reactive rule stopped them, or their scripted
/// motion is over (a human whose motion ends before the robot comes near stands as still).
fn at_rest(p: &Privileged) -> bool {
    p.human_stopped || p.motion_time >= p.scene.trajectory.duration() - 1e-9
}

/// How far the simulated object sits from its script now (the human's hold is a spring).
fn script_offset(p: &Privileged) -> nalgebra::Vector3<f64> {
    p.object_pose.translation.vector - p.scene.object_pose(p.motion_time).translation.vector
}

/// The gripper tip (the reactive human's measure) in the world at configuration `q`.
fn tip_in_world(q: &Joints, p: &Privileged) -> Point3<f64> {
    Point3::from((p.base * robot::fk_link(q, robot::Link::Tip, FINGER_MAX)).translation.vector)
}

/// The grasp order's distance between two end-effector poses: translation plus 0.25 times the
/// rotation angle.
fn task_distance(a: &Pose, b: &Pose) -> f64 {
    (a.translation.vector - b.translation.vector).norm() + 0.25 * a.rotation.angle_to(&b.rotation)
}

/// Whether pose `b` is within `metres` and 0.1 rad of pose `a`.
fn near_pose(a: &Pose, b: &Pose, metres: f64) -> bool {
    (a.translation.vector - b.translation.vector).norm() <= metres && a.rotation.angle_to(&b.rotation) <= 0.1
}

/// The human hand's capsules (hand frame) and the object's surface points (object frame) that
/// the optimiser's obstacles place.
struct ObstacleShapes {
    hand: Vec<HandCapsule>,
    object: Vec<Point3<f64>>,
}

impl ObstacleShapes {
    fn of(p: &Privileged) -> ObstacleShapes {
        ObstacleShapes { hand: p.scene.hand.capsules(), object: p.scene.object.surface_points(96) }
    }
}

/// The optimisation-based expert as a [`Policy`].
pub struct Expert {
    pub params: ExpertParams,
    grasps: GraspPool,
    shapes: HandShapes,
    state: PlanState,
    pub diag: Diagnostics,
}

impl Expert {
    pub fn new(params: ExpertParams) -> Expert {
        Expert {
            params,
            grasps: GraspPool::default(),
            shapes: HandShapes::empty(),
            state: PlanState::default(),
            diag: Diagnostics::default(),
        }
    }

    /// Plans afresh at the next `act`, from wherever the robot then is: a teacher labelling the
    /// states another policy drives into (DAgger) must not follow a plan made from elsewhere.
    pub fn replan_next(&mut self) {
        self.state.last_plan_step = None;
    }

    /// The resampled path being followed (9-D waypoints).
    pub fn current_plan(&self) -> &[[f64; 9]] {
        &self.state.plan
    }

    /// Per action step of the scripted motion: whether some candidate's standard retreat
    /// would clear the hand there, with its stand-off in the arm's reach where
    /// `reachable_windows` is on (diagnostics; empty before the first `act`).
    pub fn clear_windows(&self) -> &[bool] {
        &self.state.clear_at
    }

    /// The grasp the current plan ends on (`panda_hand` in the object frame).
    pub fn current_grasp(&self) -> Option<Pose> {
        self.state.grasp.map(|g| self.grasps.candidates[g].pose)
    }

    /// Whether to keep the gripper back from the object: the human stops for good where the
    /// robot comes near, and for the next `hold_off_steps` no grasp's retreat would clear
    /// the hand there.
    fn holding_off(&self, p: &Privileged) -> bool {
        // Once the human is at rest the object stays where it is: waiting cannot help.
        if at_rest(p) || self.params.hold_off <= 0.0 || self.state.clear_at.is_empty() {
            return false;
        }
        let k = step_at(p.motion_time);
        let end = (k + self.params.hold_off_steps + 1).min(self.state.clear_at.len());
        k < end && !self.state.clear_at[k..end].iter().any(|c| *c)
    }
}

impl Policy for Expert {
    fn name(&self) -> String {
        self.params.variant.name().to_string()
    }

    fn privileged(&self) -> bool {
        true
    }

    fn reset(&mut self, scene: &Scene) {
        self.grasps = GraspPool::for_scene(scene, &self.params);
        self.shapes = HandShapes::for_scene(scene, &self.params);
        self.state = PlanState::for_scene(scene, &self.params);
        self.diag = Diagnostics::default();
        // Fit the robot's sphere model now (once per process) rather than inside a plan.
        robot::sphere_model();
    }

    /// The first of these that applies acts: close on the grasp, lunge, keep away, then
    /// replan if due and follow the plan.
    fn act(&mut self, obs: &Observation) -> Action {
        let Some(p) = &obs.privileged else { return Action::hold() };
        self.shapes.place(&(p.object_pose.inverse() * p.hand_pose));
        if self.state.clear_at.is_empty() && self.params.variant.foresight() {
            self.foresee_clear_windows(p);
        }
        let q: Joints = obs.joints[..7].try_into().expect("7 arm joints");
        let exhausted = self.state.cursor + 1 >= self.state.plan.len();
        if let Some(close) = self.close_on_grasp(obs, p, exhausted) {
            return close;
        }
        if let Some(m) = self.lunge(&q, obs, p) {
            self.replan_next();
            return Action { motion: m, close_gripper: false };
        }
        if let Some(back) = self.keep_away(&q, p) {
            return back;
        }
        if self.replan_due(obs, p, exhausted) {
            self.replan(&q, obs, p);
        }
        self.follow()
    }
}

impl Expert {
    /// At the end of the path: close if the gripper is on the grasp of the object as it is now.
    /// (Before the plan's end too: the last waypoints of a final approach that is already on
    /// the grasp only wait for the arm to settle.)
    fn close_on_grasp(&mut self, obs: &Observation, p: &Privileged, exhausted: bool) -> Option<Action> {
        let g = self.state.grasp.filter(|_| exhausted || self.params.early_close > 0.0)?;
        // The hand in the frame of the grasp on the object as it is now: close only with
        // the contacts between the pads (tight along the approach axis).
        let grasp = p.object_pose * self.grasps.candidates[g].pose;
        let e = grasp.inverse() * nalgebra::Point3::from(obs.ee_pose.translation.vector);
        let lateral = (e.x * e.x + e.y * e.y).sqrt();
        let dr = grasp.rotation.angle_to(&obs.ee_pose.rotation);
        let (mut tp, tr) = self.params.grasp_tolerance;
        if !exhausted {
            tp *= self.params.early_close;
        }
        // A gripper that ends short of the grasp again, no nearer (by 2 mm) than at the last
        // plan's end, is pushing the object ahead of it: closing there holds it nearer the
        // fingertips (the pads are 5.5 cm long), where another plan would go round.
        let stalled = self.params.stall_close > 0.0
            && exhausted
            && e.z < 0.0
            && e.z > -self.params.stall_close
            && self.state.short_of.is_some_and(|(s, z)| s == g && e.z < z + 0.002);
        if exhausted {
            self.state.short_of = Some((g, e.z));
        }
        let on_grasp = lateral < tp && dr < tr && (e.z.abs() < tp || stalled);
        // (`destination` closes where its one plan ends.)
        let plan_over = exhausted && self.params.variant == Variant::Destination;
        if !(on_grasp || plan_over) {
            return None;
        }
        self.diag.closing_clearance =
            Some(self.retreat_clearance(&self.grasps.candidates[g], &p.object_pose, &p.goal));
        Some(Action { motion: Motion::Hold, close_gripper: true })
    }

    /// While holding off: a step back along the approach axis where the tip comes within the
    /// stop distance plus `keep_away` of the object; likewise, within `guard_unclear`, where
    /// the human would stop on the next step with no retreat clear.
    fn keep_away(&mut self, q: &Joints, p: &Privileged) -> Option<Action> {
        // How far beyond the stop distance to keep the tip: each rule by its own margin (0: off).
        let margin = if self.holding_off(p) {
            self.params.keep_away
        } else if !at_rest(p) && self.state.clear_at.get(step_at(p.motion_time) + 1).is_some_and(|c| !c) {
            self.params.guard_unclear
        } else {
            0.0
        };
        if margin <= 0.0 {
            return None;
        }
        let tip = tip_in_world(q, p);
        let near = p.scene.preset.stop_distance + margin;
        if !self.shapes.surface.within(&p.object_pose, &tip, near) {
            return None;
        }
        self.replan_next();
        let back = [0.0, 0.0, -self.params.step_back];
        Some(Action { motion: Motion::Delta { translation: back, rotation: [0.0; 3] }, close_gripper: false })
    }

    /// Whether to plan now: the first time, at the end of a plan, and every period, unless the
    /// current plan still holds (the human at rest and the object where it expects it) or,
    /// while the human moves, still meets the object where it was made for.
    fn replan_due(&self, obs: &Observation, p: &Privileged, exhausted: bool) -> bool {
        if self.params.variant == Variant::Destination && self.state.planned_once {
            return false;
        }
        let period = self.params.variant.period(self.params.period);
        // A fresh optimisation from wherever the arm is would take another way.
        let holds = at_rest(p)
            && !exhausted
            && self.state.planned_for.is_some_and(|f| near_pose(&f, &p.object_pose, self.params.keep_plan));
        // (Evaluated only when a periodic replan is due: it follows the whole plan.)
        let meets = || {
            self.params.keep_meeting > 0.0
                && self.params.variant.foresight()
                && !at_rest(p)
                && !exhausted
                && !self.holding_off(p)
                && self.state.planned_for.is_some_and(|f| {
                    self.predicted_stop(p).is_some_and(|ts| {
                        near_pose(&f, &self.scripted_ahead(p, ts), self.params.keep_meeting)
                    })
                })
        };
        match self.state.last_plan_step {
            None => true,
            Some(_) if holds => false,
            Some(s) => {
                (exhausted && self.params.variant != Variant::Destination)
                    || ((obs.step - s) as usize >= period && !meets())
            }
        }
    }

    /// Plans towards where the object will be (`target`), refined towards where the plan
    /// would make the human stop, and records the plan's time and outcome.
    fn replan(&mut self, q: &Joints, obs: &Observation, p: &Privileged) {
        // (The target's intercept search is part of the plan's time.)
        let t = Instant::now();
        let (mut target, aimed) = self.target(q, p);
        // (`clear_at` is only computed for the foresighted variants.)
        let hold_off = self.holding_off(p);
        let mut planned = self.plan(q, p, &target, hold_off);
        if self.params.variant.foresight()
            && planned == Planned::Optimised
            && !hold_off
            && !at_rest(p)
            && let Some(aimed) = aimed
        {
            (planned, target) = self.refine_towards_stop(q, p, (planned, target), aimed);
        }
        self.state.planned_for = (planned != Planned::Failed && !hold_off).then_some(target);
        if planned == Planned::Optimised {
            self.diag.plan_ms.push(t.elapsed().as_secs_f64() * 1e3);
        }
        self.state.last_plan_step = Some(obs.step);
        self.state.planned_once |= planned != Planned::Failed;
        self.diag.failed_plans += usize::from(planned == Planned::Failed);
    }

    /// The plan's next waypoint, or hold at its end.
    fn follow(&mut self) -> Action {
        if self.state.cursor + 1 >= self.state.plan.len() {
            return Action::hold();
        }
        self.state.cursor += 1;
        let next: Joints = self.state.plan[self.state.cursor][..7].try_into().expect("9-D waypoint");
        Action { motion: Motion::Joints(next), close_gripper: false }
    }
}

#[cfg(test)]
mod tests;
