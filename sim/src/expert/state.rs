//! The expert's state, in the parts that change at different times: the grasps it may aim at
//! and the hand's shapes (fixed for an episode, built by `reset`), the plan it follows (changed
//! by every plan), and what it reports (diagnostics).

use std::borrow::Cow;
use std::sync::Arc;

use nalgebra::{Translation3, UnitQuaternion};

use super::{ExpertParams, LUNGE_HAND_MARGIN, landmarks};
use crate::grasps;
use crate::hand::{self, HandCapsule};
use crate::math::Pose;
use crate::robot::{self, FINGER_MAX, Joints};
use crate::scene::{Scene, SurfaceProximity};

/// A grasp the expert may aim at: a grasp of the set, or the same grasp turned half a turn
/// about the approach axis (the parallel jaw is symmetric, the set keeps one of the two).
#[derive(Clone)]
pub(super) struct Candidate {
    /// `panda_hand` in the object frame.
    pub pose: Pose,
    /// The gripper closed on the object at this grasp (shared by the two orientations).
    pub closed: Arc<parry3d::shape::Compound>,
}

/// The grasps the expert may aim at, in the order it draws on them. The hand is rigid in the
/// object frame, so which grasps clear it holds for the whole episode.
#[derive(Default)]
pub(super) struct GraspPool {
    /// Grasps clear of the human hand, each in both of its symmetric orientations.
    pub candidates: Vec<Candidate>,
    /// The grasps clear of the hand that the quality and centre-of-mass filters left out (in
    /// both orientations): drawn on once the human is at rest where no candidate's retreat
    /// clears, or from the start where none clears anywhere along the motion: a grasp that may
    /// twist out beats one whose retreat runs into the hand.
    pub reserve: Vec<Candidate>,
    /// The reserve grasps whose retreat did not clear the hand either, once the human came to
    /// rest: drawn on only where no candidate can be reached at all.
    pub leftover: Vec<Candidate>,
}

impl GraspPool {
    /// Grasps clear of the hand (with `hand_margin` if any are, else touching-clear; where
    /// fewer than `min_clear_grasps` of the object's set are, the ones sampled for this
    /// scene's hand after them), of those the better half by quality, and of those the ones
    /// whose closing line passes within `max_com_distance` of the centre of mass (at least the
    /// ten nearest): a grasp far from the centre of mass of a long object twists out of the
    /// fingers.
    pub fn for_scene(scene: &Scene, params: &ExpertParams) -> GraspPool {
        let hand = scene.hand.capsules_in_object();
        let set = &scene.grasps;
        // (Copied only where grasps are sampled: most scenes use the object's set as it is.)
        let mut grasps: Cow<[grasps::Grasp]> = Cow::Borrowed(&set.grasps);
        let mut clear = set.clear_of_hand(&hand, params.hand_margin);
        if clear.len() < params.min_clear_grasps {
            let known: Vec<grasps::Grasp> = clear.iter().map(|&i| grasps[i].clone()).collect();
            let extra = grasps::grasps_clear_of(
                &scene.object,
                &grasps::GraspParams::default(),
                &hand,
                params.hand_margin,
                &known,
                params.min_clear_grasps,
                &[scene.index.scene_id],
            );
            clear.extend(grasps.len()..grasps.len() + extra.len());
            grasps.to_mut().extend(extra);
        }
        if clear.is_empty() {
            clear = set.clear_of_hand(&hand, 0.0);
        }
        let all_clear = clear.clone();
        let keep = clear.len().div_ceil(2).max(clear.len().min(10));
        clear.truncate(keep);
        let com = |i: &usize| grasps[*i].com_distance();
        let near: Vec<usize> = clear.iter().copied().filter(|i| com(i) <= params.max_com_distance).collect();
        let chosen = if near.len() >= 10 {
            near
        } else {
            clear.sort_by(|a, b| com(a).total_cmp(&com(b)));
            clear.truncate(10);
            clear
        };
        let flip = Pose::from_parts(
            Translation3::identity(),
            UnitQuaternion::from_axis_angle(&nalgebra::Vector3::z_axis(), std::f64::consts::PI),
        );
        let both_ways = |i: &usize| {
            let g = &grasps[*i];
            let closed = Arc::new(robot::gripper_compound((g.width / 2.0).min(FINGER_MAX)));
            [Candidate { pose: g.pose, closed: closed.clone() }, Candidate { pose: g.pose * flip, closed }]
        };
        GraspPool {
            candidates: chosen.iter().flat_map(both_ways).collect(),
            reserve: all_clear.iter().filter(|i| !chosen.contains(i)).flat_map(both_ways).collect(),
            leftover: Vec::new(),
        }
    }
}

/// The shapes the expert's clearance checks place: the human hand's capsules in the object
/// frame at three margins, the open gripper and the object's surface.
pub(super) struct HandShapes {
    /// The hand's capsules `retreat_margin` fatter: what a standard retreat must clear.
    pub hand_caps: Vec<parry3d::shape::Capsule>,
    /// The same, `LUNGE_HAND_MARGIN` fatter again: what the open gripper keeps off in a lunge.
    pub lunge_caps: Vec<parry3d::shape::Capsule>,
    /// The hand's capsules `robust_margin` fatter than `hand_caps`: what the preferred
    /// retreats clear.
    pub robust_caps: Vec<parry3d::shape::Capsule>,
    /// The open gripper (the lunge moves it).
    pub open: parry3d::shape::Compound,
    /// The object's surface as the human's stop rule measures it.
    pub surface: SurfaceProximity,
    /// The hand's capsules in the hand frame, and the margins the three sets add.
    hand: Vec<HandCapsule>,
    margins: [f64; 3],
    /// The hand in the object frame the capsules are placed at.
    placed_at: Option<Pose>,
}

impl HandShapes {
    /// No hand yet (before the first `reset`).
    pub fn empty() -> HandShapes {
        HandShapes {
            hand_caps: Vec::new(),
            lunge_caps: Vec::new(),
            robust_caps: Vec::new(),
            open: robot::gripper_compound(FINGER_MAX),
            surface: SurfaceProximity::default(),
            hand: Vec::new(),
            margins: [0.0; 3],
            placed_at: None,
        }
    }

    /// The shapes with the hand where the scene holds it on the object (until `place` moves it).
    pub fn for_scene(scene: &Scene, params: &ExpertParams) -> HandShapes {
        let m = params.retreat_margin;
        let mut shapes = HandShapes {
            surface: SurfaceProximity::new(&scene.object),
            hand: scene.hand.capsules(),
            margins: [m, m + LUNGE_HAND_MARGIN, m + params.robust_margin],
            ..HandShapes::empty()
        };
        shapes.place(&scene.hand.object_to_hand);
        shapes
    }

    /// Places the hand's capsules at `hand_in_object` (the hand's pose in the object frame).
    /// The simulated object hangs a few millimetres off its script in the human's spring-held
    /// grip while the hand follows the script: checks made with the hand rigid on the object
    /// as the scene places it miss a retreat that grazes the hand by that much.
    pub fn place(&mut self, hand_in_object: &Pose) {
        // (Unmoved but for rounding: the shapes stay as they are.)
        if self.placed_at.is_some_and(|at| {
            (at.translation.vector - hand_in_object.translation.vector).norm() < 1e-9
                && at.rotation.angle_to(&hand_in_object.rotation) < 1e-9
        }) {
            return;
        }
        let hand = hand::transform(&self.hand, hand_in_object);
        let [retreat, lunge, robust] = self.margins;
        self.hand_caps = grasps::inflated(&hand, retreat);
        self.lunge_caps = grasps::inflated(&hand, lunge);
        self.robust_caps = grasps::inflated(&hand, robust);
        self.placed_at = Some(*hand_in_object);
    }

    /// No hand at all, wherever it is placed (tests of situations without one).
    #[cfg(test)]
    pub fn remove_hand(&mut self) {
        self.hand.clear();
        self.hand_caps.clear();
        self.lunge_caps.clear();
        self.robust_caps.clear();
    }
}

/// The plan being followed and what the expert remembers of how it got there.
#[derive(Default)]
pub(super) struct PlanState {
    /// Per action step of the scripted motion: whether some candidate's standard retreat
    /// would clear the hand if the object were grasped there, its stand-off in reach where
    /// `reachable_windows` is on (filled at the first `act`).
    pub clear_at: Vec<bool>,
    /// The motion's landmark times, seconds.
    pub landmarks: Vec<f64>,
    /// The resampled path being followed (9-D waypoints), and where along it the arm was last
    /// sent.
    pub plan: Vec<[f64; 9]>,
    pub cursor: usize,
    /// The candidate the plan ends on.
    pub grasp: Option<usize>,
    /// The object pose the current plan was made for.
    pub planned_for: Option<Pose>,
    /// The configuration the last optimised plan was made towards (its grasp's stand-off).
    pub goal_q: Option<Joints>,
    /// Grasps whose straight final approach could not be followed from where the arm stood
    /// (IK fails along it): the optimisation leaves them out for the rest of the episode.
    pub blocked: Vec<usize>,
    /// The action step of the last plan; `None` plans at the next `act`.
    pub last_plan_step: Option<u32>,
    pub planned_once: bool,
    /// Where the gripper stood behind the grasp along its approach axis when the last plan
    /// ran out short of it (the grasp, metres).
    pub short_of: Option<(usize, f64)>,
}

impl PlanState {
    pub fn for_scene(scene: &Scene, params: &ExpertParams) -> PlanState {
        PlanState { landmarks: landmarks(&scene.trajectory, &params.landmarks), ..PlanState::default() }
    }
}

/// What the expert reports of an episode (read by the benchmark; no effect on its actions).
#[derive(Clone, Debug, Default)]
pub struct Diagnostics {
    /// Wall time of every optimised plan (the target's intercept search, goal-set CHOMP and
    /// its refinements towards the predicted stop), milliseconds.
    pub plan_ms: Vec<f64>,
    /// Plans that found no reachable goal.
    pub failed_plans: usize,
    /// At the close: how far the chosen grasp's standard retreat clears the hand, with the
    /// object where it is, metres (`retreat_check` means all the way).
    pub closing_clearance: Option<f64>,
}
