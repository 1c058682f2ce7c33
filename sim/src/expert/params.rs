//! The expert's parameters and their defaults (the measurements behind each default are in
//! `docs/experiments/`: `2026-12-20-expert-parameters.md` and the later `*-expert-*` records,
//! the latest of which holds the current figures).

use serde::{Deserialize, Serialize};

use super::{ChompParams, LandmarkParams, Variant};

/// The expert's parameters. Each field gives its meaning, unit and default, and what moving
/// it does; `--planner-params` overrides any of them by name. Where a magnitude of 0 means
/// "none" (no hold-off, no keep-away, no lunge), that is the mechanism's natural limit; the
/// mechanisms that are only on or off are in [`Ablations`].
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct ExpertParams {
    /// Which planner: `landmark` (default), `dense`, `destination`, `dense-foresight`, `sparse`
    /// (the paper's variants and baselines).
    pub variant: Variant,
    /// Replanning period P, in action steps (0.13 s each). Default 5. Smaller replans more
    /// often (slower, follows the object more closely).
    pub period: usize,
    /// Eq. 3's constant step length L over the 9-D joint vector, radians. Default 0.12. Larger
    /// moves the arm faster along each plan and makes the resampled path coarser: at 0.12
    /// about 2 % of the approach's end-effector steps exceed the learned policy's 0.06 m action
    /// bound (at most 0.08 m), at 0.11 about 1 %.
    pub step_length: f64,
    /// Candidate grasps considered per plan, nearest first. Default 100.
    pub max_grasps: usize,
    /// IK goals kept per plan for goal-set CHOMP. Default 12. More goals find more ways in, at
    /// the cost of IK solves per plan.
    pub max_goals: usize,
    /// Stand-off before the grasp along its approach axis, metres. Default 0.08.
    pub standoff: f64,
    /// Straight waypoints of the final approach from the stand-off onto the grasp. Default 5.
    pub approach_steps: usize,
    /// How far grasps must clear the human hand's capsules, metres. Default 0.01. Larger leaves
    /// fewer grasps and fewer human contacts.
    pub hand_margin: f64,
    /// The closing trigger: the hand within (metres, radians) of the grasp. Default
    /// (0.006, 0.1). Looser closes earlier and off the pads.
    pub grasp_tolerance: (f64, f64),
    /// Weight of approaching from the goal's side in the grasp order. Default 0.1 (0: distance
    /// only).
    pub retreat_preference: f64,
    /// Where fewer of the object's grasps than this clear the human hand (by `hand_margin`),
    /// more are sampled for the scene until this many do, or 10,000 samples at each of two
    /// depths are spent: a hand wrapped round a small object leaves few of its 150 grasps
    /// clear. Default 10 (0: the object's set only).
    #[serde(default = "ten")]
    pub min_clear_grasps: usize,
    /// Grasps whose closing line passes farther than this from the object's centre of mass are
    /// left out (they join only as a reserve), metres. Default 0.02. Larger admits grasps that
    /// let heavy objects turn.
    pub max_com_distance: f64,
    /// How far along the standard retreat the closed gripper must stay clear of the hand,
    /// metres. Default 0.2 (0: no check). Longer prefers grasps whose retreat goes nowhere
    /// near the hand.
    pub retreat_check: f64,
    /// Extra stand-off, metres, kept while no grasp would have a clear retreat for the next
    /// `hold_off_steps` action steps. Default 0.12 (0: never hold off).
    pub hold_off: f64,
    /// Action steps of clear retreat looked ahead for the hold-off. Default 3.
    pub hold_off_steps: usize,
    /// Margin by which the closed gripper must clear the hand along the retreat check, metres.
    /// Default 0.0005, the simulator's contact tolerance (`SimConfig::contact_tolerance`): a
    /// gap that small already counts as a touch. Larger passes over more grasps.
    pub retreat_margin: f64,
    /// While holding off: when the tip comes within the human's stop distance plus this of the
    /// object, step back rather than make the human stop where no retreat is clear, metres.
    /// Default 0.1 (0: off).
    pub keep_away: f64,
    /// How far a keep-away steps back along the approach axis, metres. Default 0.03.
    pub step_back: f64,
    /// While the human moves and no hold-off applies: where no grasp's retreat would clear
    /// the hand on the next action step, step back (`step_back`) when the tip comes within the
    /// stop distance plus this of the object, rather than stop the human there, metres.
    /// Default 0.1 (0: off).
    pub guard_unclear: f64,
    /// Where the object's resting pose has no clear retreat: aim this many action steps before
    /// the end of the clear window. Default 3 (0: aim at the landmark target as elsewhere).
    pub window_margin: usize,
    /// Once the human is at rest, a plan is followed to its end while the object stays within
    /// this (metres) and 0.1 rad of the pose it was made for. Default 0.01 (negative: replan
    /// every period).
    pub keep_plan: f64,
    /// While the human moves: times a new plan is remade towards where following it would
    /// make the human stop. Default 2 (0: off).
    pub stop_refinements: usize,
    /// While the human moves: no periodic replan while following the plan would still stop the
    /// human within this (metres) and 0.1 rad of the pose it was made for. Default 0.04 (0:
    /// off).
    pub keep_meeting: f64,
    /// The foresighted variants aim at least P steps ahead, and further by this share of the
    /// action steps left on the current plan. Default 0.5 (0: P steps, as the paper states).
    pub reach_ahead: f64,
    /// The foresighted variants aim at the earliest moment where some retreat clears the hand
    /// and the arm can reach a nearby grasp's stand-off by then: this many times the straight
    /// joint-space distance, in steps of L. Default 0.7 (0: off; below 1 the human stops
    /// before the arm arrives).
    pub intercept: f64,
    /// Where no such moment exists, the one missed by the fewest steps, if by no more than
    /// this many, is chased rather than given up for a later window. Default 3 (negative:
    /// never).
    pub near_miss: f64,
    /// The lunge: while the human moves in a clear window ending within this many action steps
    /// that the plan would not stop them in, the gripper steps straight at the object (at most
    /// 0.06 m a step) to stop them there. Default 30 (0: off).
    pub lunge_steps: usize,
    /// How far beyond the human's stop distance the tip may be for a lunge, metres. Default
    /// 0.45. Larger lunges from further away.
    pub lunge_reach: f64,
    /// While the human moves, grasps whose retreat clears the hand by this much more than
    /// `retreat_margin` come first, metres. Default 0.005 (0: off).
    pub robust_margin: f64,
    /// A final approach that ends no nearer the grasp than the last one (pushing the object
    /// ahead) closes where it is if within this behind the grasp, metres. Default 0.015 (0:
    /// never).
    pub stall_close: f64,
    /// Before the plan's end, close where the gripper is within this share of the grasp
    /// tolerance. Default 0.5 (0: only at the plan's end).
    pub early_close: f64,
    /// While lunging, the gripper turns about its tip towards the likely grasp by at most this
    /// per step, radians. Default 0.15 (0: the lunge only translates).
    pub lunge_turn: f64,
    /// Metres beyond the stop distance where the lunge's turn ends. Default 0.1.
    pub lunge_turn_until: f64,
    /// `destination` only: when its one plan arrives. Default `at_once` (at step L from the
    /// start); `slowed` (a step shorter than L) and `delayed` (held at the start, then at L)
    /// end it no sooner than the human's scripted motion, as GenH2R ran that baseline against
    /// a human who ignores the robot (`--benchmark simultaneous`).
    #[serde(default)]
    pub destination_timing: DestinationTiming,
    /// Mechanisms that can be switched off to measure what each one brings (by name in
    /// `--planner-params` like the rest, e.g. `{"reach_check": false}`).
    #[serde(flatten)]
    pub ablations: Ablations,
    /// The optimiser's settings (not overridable by `--planner-params`).
    #[serde(skip)]
    pub chomp: ChompParams,
    /// The landmark detector's settings (not overridable by `--planner-params`).
    #[serde(skip)]
    pub landmarks: LandmarkParams,
}

impl Default for ExpertParams {
    fn default() -> Self {
        ExpertParams {
            variant: Variant::Landmark,
            period: 5,
            step_length: 0.12,
            max_grasps: 100,
            max_goals: 12,
            standoff: 0.08,
            approach_steps: 5,
            hand_margin: 0.01,
            grasp_tolerance: (0.006, 0.1),
            retreat_preference: 0.1,
            max_com_distance: 0.02,
            min_clear_grasps: 10,
            retreat_check: 0.2,
            retreat_margin: 0.0005,
            keep_away: 0.1,
            step_back: 0.03,
            guard_unclear: 0.1,
            window_margin: 3,
            keep_plan: 0.01,
            stop_refinements: 2,
            keep_meeting: 0.04,
            reach_ahead: 0.5,
            intercept: 0.7,
            near_miss: 3.0,
            lunge_steps: 30,
            lunge_reach: 0.45,
            robust_margin: 0.005,
            stall_close: 0.015,
            early_close: 0.5,
            lunge_turn: 0.15,
            lunge_turn_until: 0.1,
            hold_off: 0.12,
            hold_off_steps: 3,
            destination_timing: DestinationTiming::AtOnce,
            ablations: Ablations::default(),
            chomp: ChompParams::default(),
            landmarks: LandmarkParams::default(),
        }
    }
}

/// When `destination`'s one plan arrives ([`ExpertParams::destination_timing`]).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum DestinationTiming {
    /// At the step length L from the start.
    #[default]
    AtOnce,
    /// Resampled to a shorter step so that its last step comes as the motion ends.
    Slowed,
    /// Held at its start, then at L, so that its last step comes as the motion ends.
    Delayed,
}

/// The expert's mechanisms that are either on or off. All are on by default; switching one
/// off measures what it brings (the expert's tests do, one by one).
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct Ablations {
    /// Within the stop refinements, a plan that would stop nobody is remade towards the
    /// object's pose where it ends. Default true; off, such a plan is kept as it is.
    pub refine_to_arrival: bool,
    /// While the human moves, CHOMP keeps each waypoint off the hand and object where they
    /// will be as the arm passes it. Default true; off, only where they are at the moment
    /// aimed at.
    pub timed_obstacles: bool,
    /// A stand-off is a goal only where the straight final approach from it onto the grasp
    /// can be followed (stepwise IK). Default true; off, the stand-off's IK alone decides, and
    /// the arm may reach a stand-off whose approach it cannot follow.
    pub reach_check: bool,
    /// At rest, where no candidate whose retreat clears the hand can be reached, the reserve
    /// grasps (left out by quality or centre of mass) whose retreat clears join before a
    /// candidate whose retreat is blocked is taken. Default true; off, they join only where
    /// no candidate's retreat clears at all.
    #[serde(default = "yes")]
    pub reachable_clear_reserve: bool,
    /// The clear windows (the moments of the motion where a grasp's retreat would clear the
    /// hand) count only grasps whose stand-off the arm can reach. Default true; off, any
    /// grasp whose retreat clears counts.
    #[serde(default = "yes")]
    pub reachable_windows: bool,
}

fn yes() -> bool {
    true
}

fn ten() -> usize {
    10
}

impl Default for Ablations {
    fn default() -> Self {
        Ablations {
            refine_to_arrival: true,
            timed_obstacles: true,
            reach_check: true,
            reachable_clear_reserve: true,
            reachable_windows: true,
        }
    }
}
