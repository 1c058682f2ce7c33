//! The expert's parameters and their defaults (the measurements behind each default are in
//! `docs/experiments/2026-12-20-expert-parameters.md`).

use serde::{Deserialize, Serialize};

use super::{ChompParams, LandmarkParams, Variant};

/// The expert's parameters (defaults from the facts file).
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct ExpertParams {
    pub variant: Variant,
    /// Replanning period P in action steps.
    pub period: usize,
    /// Eq. 3's step length over the 9-D joint vector.
    pub step_length: f64,
    /// Candidate grasps considered per plan (nearest first) and IK goals kept.
    pub max_grasps: usize,
    pub max_goals: usize,
    /// Stand-off distance along the approach axis, and the approach waypoints after it.
    pub standoff: f64,
    pub approach_steps: usize,
    /// Margin by which grasps must clear the human hand.
    pub hand_margin: f64,
    /// Closing trigger: the hand within this of the grasp (metres, radians).
    pub grasp_tolerance: (f64, f64),
    /// Weight of approaching from the goal's side in the grasp order (0: distance only).
    pub retreat_preference: f64,
    /// Grasps whose closing line passes farther than this from the centre of mass are left out.
    pub max_com_distance: f64,
    /// How far along the standard retreat the gripper must stay clear of the hand (0: off).
    pub retreat_check: f64,
    /// Extra stand-off while no grasp would have a clear retreat for the next
    /// `hold_off_steps` action steps (0: never hold off).
    pub hold_off: f64,
    pub hold_off_steps: usize,
    /// Margin by which the closed gripper must clear the hand along the retreat check.
    pub retreat_margin: f64,
    /// While holding off: when the gripper tip comes within the human's stop distance plus
    /// this of the object, step back along the approach axis rather than make the human stop
    /// where no retreat is clear (0: off).
    pub keep_away: f64,
    /// How far the gripper steps back along its approach axis when it keeps away (metres).
    pub step_back: f64,
    /// Steps before the end of a clear window to aim at when the object's resting pose has
    /// no clear retreat (0: aim at the landmark target as everywhere else).
    pub window_margin: usize,
    /// Once the human is at rest (stopped, or their motion over), the plan is followed to its
    /// end while the object stays within this (metres) and 0.1 rad of the pose it was made for
    /// (negative: replan every period).
    pub keep_plan: f64,
    /// While the human moves, a new plan is simulated step by step to find where it would
    /// make the human stop; when that is more than a step from the moment aimed at, the plan
    /// is remade towards the stopping pose, at most this many times (0: off).
    pub stop_refinements: usize,
    /// While the human moves: no periodic replan while following the plan would still make
    /// the human stop within this (metres) and 0.1 rad of the pose it was made for (0: off).
    pub keep_meeting: f64,
    /// The foresighted variants aim at least P steps ahead, and further by this share of the
    /// action steps left on the current plan (0: P steps, as the paper states).
    pub reach_ahead: f64,
    /// Within the `stop_refinements`: a plan that would stop nobody on its way is remade
    /// towards the object's pose where it ends (false: left as it is).
    pub refine_to_arrival: bool,
    /// The foresighted variants aim at the earliest moment ahead where some retreat clears the
    /// hand and the arm can reach the stand-off of a grasp near the end effector by then:
    /// this many times the straight joint-space distance, in steps of L (0: off). Below 1:
    /// the human stops before the arm reaches the stand-off.
    pub intercept: f64,
    /// Where the arm can make no such moment, the one it misses by the fewest steps, if by no
    /// more than this: the object running away from an arm nearly on it is chased there, not
    /// given up for a later window (negative: never).
    pub near_miss: f64,
    /// While the human moves with the object where some grasp's standard retreat clears the
    /// hand, in a clear window that ends within this many action steps, and the plan would
    /// stop nobody inside it: the gripper steps straight towards the object (at most 0.06 m a
    /// step) to stop the human there, rather than let the object move on to where no retreat
    /// may clear or the arm must chase it (0: off).
    pub lunge_steps: usize,
    /// How far beyond the human's stop distance the gripper tip may be for a lunge (metres).
    pub lunge_reach: f64,
    /// While the human moves, grasps whose standard retreat clears the hand by this much more
    /// than `retreat_margin` come first among those whose retreat clears (0: off).
    pub robust_margin: f64,
    /// At the end of a final approach that brought the gripper no nearer the grasp than the
    /// last one (it pushes the object ahead of it), close where the gripper is within this
    /// (metres) behind the grasp and otherwise within the tolerance (0: never).
    pub stall_close: f64,
    /// Before the plan's end, close where the gripper is within this share of the grasp
    /// tolerance (0: only at the plan's end).
    pub early_close: f64,
    /// While the human moves (foresighted variants), the optimiser keeps each waypoint off the
    /// hand and object where they will be when the arm passes it, not only where they will be
    /// at the moment aimed at (false: the latter throughout).
    pub timed_obstacles: bool,
    /// While it lunges, the gripper turns about its tip towards the grasp it will likely take
    /// once the human stops, by at most this per step (radians; 0: the lunge only translates),
    /// and only while the tip is more than `lunge_turn_until` (metres) beyond the stop
    /// distance: a lunge that keeps the gripper's orientation leaves it to turn after the stop.
    pub lunge_turn: f64,
    /// Metres beyond the stop distance where the lunge's turn ends (see `lunge_turn`).
    pub lunge_turn_until: f64,
    /// A grasp's stand-off is a goal only where the straight final approach from it onto the
    /// grasp can be followed (false: the stand-off's IK alone).
    pub reach_check: bool,
    #[serde(skip)]
    pub chomp: ChompParams,
    #[serde(skip)]
    pub landmarks: LandmarkParams,
}

impl Default for ExpertParams {
    fn default() -> Self {
        ExpertParams {
            variant: Variant::Landmark,
            period: 5,
            step_length: 0.08,
            max_grasps: 100,
            max_goals: 12,
            standoff: 0.08,
            approach_steps: 5,
            hand_margin: 0.01,
            grasp_tolerance: (0.006, 0.1),
            retreat_preference: 0.1,
            max_com_distance: 0.02,
            retreat_check: 0.2,
            retreat_margin: 0.0,
            keep_away: 0.1,
            step_back: 0.03,
            window_margin: 3,
            keep_plan: 0.01,
            stop_refinements: 2,
            keep_meeting: 0.04,
            reach_ahead: 0.5,
            refine_to_arrival: true,
            intercept: 0.7,
            near_miss: 3.0,
            lunge_steps: 30,
            lunge_reach: 0.45,
            robust_margin: 0.005,
            stall_close: 0.015,
            early_close: 0.5,
            timed_obstacles: true,
            lunge_turn: 0.15,
            lunge_turn_until: 0.1,
            reach_check: true,
            hold_off: 0.12,
            hold_off_steps: 3,
            chomp: ChompParams::default(),
            landmarks: LandmarkParams::default(),
        }
    }
}
