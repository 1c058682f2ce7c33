//! The foresighted expert (GenH2R 3.3 and A.2): OMG-Planner-style goal-set optimisation
//! towards the object's future pose, replanned at landmarks, executed along a path resampled
//! to a constant joint-space step (Eq. 3). Dense, destination, dense-with-foresight and sparse
//! planning are the paper's baselines and ablations.

mod chomp;
mod landmarks;
mod resample;

pub use chomp::{ChompParams, ChompResult, Obstacles, optimise};
pub use landmarks::{LandmarkParams, landmarks, next_after};
pub use resample::resample;

use std::sync::Arc;
use std::time::Instant;

use nalgebra::{Point3, Translation3, UnitQuaternion};
use serde::{Deserialize, Serialize};

use crate::grasps::{GraspSet, grasp_set};
use crate::hand::HandCapsule;
use crate::math::Pose;
use crate::policy::{Action, Motion, Observation, Policy, Privileged};
use crate::robot::{self, FINGER_MAX, IkOptions, Joints};
use crate::scene::{Scene, TABLE_HEIGHT};
use crate::world::{TABLE_CENTRE, TABLE_HALF};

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
            retreat_check: 0.06,
            chomp: ChompParams::default(),
            landmarks: LandmarkParams::default(),
        }
    }
}

/// The optimisation-based expert as a [`Policy`].
pub struct Expert {
    pub params: ExpertParams,
    grasps: Arc<GraspSet>,
    /// Grasps (indices) clear of the human hand; the hand is rigid in the object frame, so
    /// this holds for the whole episode.
    clear: Vec<usize>,
    landmarks: Vec<f64>,
    /// The resampled path being followed, and where along it the arm was last sent.
    plan: Vec<[f64; 9]>,
    cursor: usize,
    grasp: Option<usize>,
    last_plan_step: Option<u32>,
    planned_once: bool,
    /// Wall time of every optimised plan (goal-set CHOMP), milliseconds.
    pub plan_ms: Vec<f64>,
    /// Plans that found no reachable goal (diagnostics).
    pub failed_plans: usize,
    cache: Option<Arc<GraspSet>>,
}

impl Expert {
    pub fn new(params: ExpertParams) -> Expert {
        Expert {
            params,
            grasps: Arc::new(GraspSet { object_index: 0, grasps: Vec::new(), samples: 0 }),
            clear: Vec::new(),
            landmarks: Vec::new(),
            plan: Vec::new(),
            cursor: 0,
            grasp: None,
            last_plan_step: None,
            planned_once: false,
            plan_ms: Vec::new(),
            failed_plans: 0,
            cache: None,
        }
    }

    /// The resampled path being followed (9-D waypoints).
    pub fn current_plan(&self) -> &[[f64; 9]] {
        &self.plan
    }

    /// The grasp the current plan ends on.
    pub fn current_grasp(&self) -> Option<&crate::grasps::Grasp> {
        self.grasp.map(|g| &self.grasps.grasps[g])
    }

    /// Uses a grasp set computed elsewhere (workers cache one per object).
    pub fn with_grasps(mut self, grasps: Arc<GraspSet>) -> Expert {
        self.cache = Some(grasps);
        self
    }

    /// The object pose the plan aims at, given where the human is in its motion.
    fn target_pose(&self, p: &Privileged, step_dt: f64) -> Pose {
        if p.human_stopped {
            return p.object_pose;
        }
        let tau = p.motion_time;
        let future = match self.params.variant {
            Variant::Destination => p.scene.trajectory.duration(),
            v if v.foresight() => {
                let ahead = tau + self.params.period as f64 * step_dt;
                next_after(&self.landmarks, tau).map_or(ahead, |l| l.min(ahead))
            }
            _ => return p.object_pose,
        };
        // The scripted motion ahead, corrected by how far the simulated object sits from its
        // script now (the human's hold is a spring).
        let offset = p.object_pose.translation.vector - p.scene.object_pose(tau).translation.vector;
        let mut f = p.scene.object_pose(future);
        f.translation.vector += offset;
        f
    }

    /// Already on the approach of the current grasp (between the stand-off and the grasp,
    /// aligned with it): only the straight final approach is left to plan.
    fn on_approach(&self, ee: &Pose, target: &Pose) -> Option<usize> {
        let g = self.grasp?;
        let grasp = target * self.grasps.grasps[g].pose;
        let local = grasp.inverse() * nalgebra::Point3::from(ee.translation.vector);
        let lateral = (local.x * local.x + local.y * local.y).sqrt();
        let aligned = grasp.rotation.angle_to(&ee.rotation) < 0.3;
        (aligned && lateral < 0.02 && local.z > -(self.params.standoff + 0.02) && local.z < 0.01).then_some(g)
    }

    /// The straight approach from the current configuration onto grasp `g`.
    fn approach_path(
        &self,
        q: &Joints,
        p: &Privileged,
        target: &Pose,
        g: usize,
        from_back: f64,
    ) -> Vec<Joints> {
        let base_inv = p.base.inverse();
        let grasp = target * self.grasps.grasps[g].pose;
        let mut path = vec![*q];
        let mut seed = *q;
        let n = self.params.approach_steps.max(1);
        for k in 1..=n {
            let back = from_back * (1.0 - k as f64 / n as f64);
            let pose = base_inv * (grasp * Pose::translation(0.0, 0.0, -back));
            let s = robot::solve_ik(&pose, &seed, &IkOptions { restarts: 0, ..Default::default() });
            if !s.converged {
                break;
            }
            seed = s.q;
            path.push(s.q);
        }
        path
    }

    fn set_plan(&mut self, path: &[Joints], grasp: usize) {
        let full: Vec<[f64; 9]> = path
            .iter()
            .map(|q| {
                let mut v = [FINGER_MAX; 9];
                v[..7].copy_from_slice(q);
                v
            })
            .collect();
        self.plan = resample(&full, self.params.step_length);
        self.cursor = 0;
        self.grasp = Some(grasp);
    }

    fn plan(&mut self, q: &Joints, p: &Privileged, target: &Pose) -> Planned {
        let base_inv = p.base.inverse();
        let ee = p.base * robot::fk_link(q, robot::Link::Hand, FINGER_MAX);
        if let Some(g) = self.on_approach(&ee, target) {
            let grasp = target * self.grasps.grasps[g].pose;
            let back = -(grasp.inverse() * nalgebra::Point3::from(ee.translation.vector)).z;
            let path = self.approach_path(q, p, target, g, back.max(0.0));
            self.set_plan(&path, g);
            return Planned::Approach;
        }
        let standoff =
            Pose::from_parts(Translation3::new(0.0, 0.0, -self.params.standoff), UnitQuaternion::identity());
        // Grasps nearest the end effector first (translation + 0.25 x rotation angle), with a
        // small preference for approaching from the goal's side, so that the standard retreat
        // pulls the object out along the approach rather than across the human hand.
        let to_goal = (p.goal.coords - target.translation.vector).normalize();
        let mut order: Vec<(f64, usize)> = self
            .clear
            .iter()
            .map(|&i| {
                let g = target * self.grasps.grasps[i].pose;
                let approach = g.rotation * nalgebra::Vector3::z();
                let d = (g.translation.vector - ee.translation.vector).norm()
                    + 0.25 * g.rotation.angle_to(&ee.rotation)
                    + self.params.retreat_preference * (1.0 + approach.dot(&to_goal));
                (d, i)
            })
            .collect();
        order.sort_by(|a, b| a.0.total_cmp(&b.0));
        order.truncate(self.params.max_grasps);
        // Goals: IK of each stand-off pose, seeded from the current configuration, for grasps
        // whose standard retreat (straight towards the goal) keeps the gripper off the hand.
        let hand_world =
            crate::hand::transform(&p.scene.hand.capsules(), &(target * p.scene.hand.object_to_hand));
        let mut goals: Vec<(Joints, usize)> = Vec::new();
        // A second pass without the retreat check when no grasp passes it.
        for check_retreat in [true, false] {
            for (_, i) in &order {
                if goals.len() >= self.params.max_goals {
                    break;
                }
                let g = &self.grasps.grasps[*i];
                if check_retreat && !self.retreat_clear(&(target * g.pose), g.width, &p.goal, &hand_world) {
                    continue;
                }
                let pre = base_inv * (target * g.pose * standoff);
                let s = robot::solve_ik(&pre, q, &IkOptions { restarts: 2, ..Default::default() });
                if s.converged && self.table_clear(&s.q, p) {
                    goals.push((s.q, *i));
                }
            }
            if !goals.is_empty() {
                break;
            }
        }
        if goals.is_empty() {
            return Planned::Failed;
        }
        let obstacles = self.obstacles(p, target);
        let configs: Vec<Joints> = goals.iter().map(|g| g.0).collect();
        let r = optimise(q, &configs, 0, &obstacles, &self.params.chomp);
        let grasp = goals[r.goal].1;
        // The stand-off approach: straight along the approach axis onto the grasp.
        let mut path = r.path;
        let end = *path.last().expect("path");
        path.extend(self.approach_path(&end, p, target, grasp, self.params.standoff).into_iter().skip(1));
        self.set_plan(&path, grasp);
        Planned::Optimised
    }

    /// Whether the gripper, closed to `width` and carried from `grasp` (world) towards the goal
    /// for the first `retreat_check` metres, stays clear of the hand.
    fn retreat_clear(&self, grasp: &Pose, width: f64, goal: &Point3<f64>, hand: &[HandCapsule]) -> bool {
        let to_goal = goal.coords - grasp.translation.vector;
        if to_goal.norm() < 1e-6 || self.params.retreat_check <= 0.0 {
            return true;
        }
        let dir = to_goal.normalize();
        let caps: Vec<parry3d::shape::Capsule> = hand
            .iter()
            .map(|c| {
                parry3d::shape::Capsule::new(
                    crate::geometry::point(&c.a),
                    crate::geometry::point(&c.b),
                    c.radius as f32,
                )
            })
            .collect();
        let id = parry3d::math::Pose::IDENTITY;
        let gripper = robot::gripper_compound((width / 2.0).min(FINGER_MAX));
        (1..=4).all(|k| {
            let mut pose = *grasp;
            pose.translation.vector += dir * (self.params.retreat_check * k as f64 / 4.0);
            let pp = crate::geometry::pose(&pose);
            caps.iter().all(|c| {
                !parry3d::query::intersection_test(&pp, &gripper, &id, c)
                    .map(|x| x.intersecting)
                    .unwrap_or(true)
            })
        })
    }

    /// The gripper at a configuration stays above the table.
    fn table_clear(&self, q: &Joints, p: &Privileged) -> bool {
        let tip = p.base * robot::fk_link(q, robot::Link::Tip, FINGER_MAX);
        tip.translation.vector.z > TABLE_HEIGHT + 0.01
    }

    /// The human hand (at the target pose), the object and the table, in the base frame.
    fn obstacles(&self, p: &Privileged, target: &Pose) -> Obstacles {
        let base_inv = p.base.inverse();
        let hand_pose = base_inv * target * p.scene.hand.object_to_hand;
        let caps: Vec<HandCapsule> = crate::hand::transform(&p.scene.hand.capsules(), &hand_pose);
        let obj = base_inv * target;
        let points = p.scene.object.surface_points(96).into_iter().map(|q| obj * q).collect();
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

impl Policy for Expert {
    fn name(&self) -> String {
        self.params.variant.name().to_string()
    }

    fn privileged(&self) -> bool {
        true
    }

    fn reset(&mut self, scene: &Scene) {
        self.grasps = match &self.cache {
            Some(g) if g.object_index == scene.object.index => g.clone(),
            _ => Arc::new(grasp_set(&scene.object)),
        };
        // Grasps clear of the hand (with the margin if any are, else touching-clear), and of
        // those the better half by quality: a grasp far from the centre of mass of a long
        // object twists out of the fingers.
        let hand = scene.hand.capsules_in_object();
        let mut clear = self.grasps.clear_of_hand(&hand, self.params.hand_margin);
        if clear.is_empty() {
            clear = self.grasps.clear_of_hand(&hand, 0.0);
        }
        let keep = clear.len().div_ceil(2).max(clear.len().min(10));
        clear.truncate(keep);
        // A long object held far from its centre of mass twists out of the pads: keep the
        // grasps whose closing line passes near it (at least the ten nearest).
        let com = |i: &usize| self.grasps.grasps[*i].com_distance();
        let near: Vec<usize> =
            clear.iter().copied().filter(|i| com(i) <= self.params.max_com_distance).collect();
        self.clear = if near.len() >= 10 {
            near
        } else {
            clear.sort_by(|a, b| com(a).total_cmp(&com(b)));
            clear.truncate(10);
            clear
        };
        self.landmarks = landmarks(&scene.trajectory, &self.params.landmarks);
        self.plan.clear();
        self.cursor = 0;
        self.grasp = None;
        self.last_plan_step = None;
        self.planned_once = false;
        self.plan_ms.clear();
        self.failed_plans = 0;
        // Fit the robot's sphere model now (once per process) rather than inside a plan.
        robot::sphere_model();
    }

    fn act(&mut self, obs: &Observation) -> Action {
        let Some(p) = &obs.privileged else { return Action::hold() };
        let q: Joints = obs.joints[..7].try_into().expect("7 arm joints");
        let exhausted = self.cursor + 1 >= self.plan.len();
        // At the end of the path: close if the gripper is on the grasp of the object as it is now.
        if exhausted && let Some(g) = self.grasp {
            // The hand in the frame of the grasp on the object as it is now: close only with
            // the contacts between the pads (tight along the approach axis).
            let grasp = p.object_pose * self.grasps.grasps[g].pose;
            let e = grasp.inverse() * nalgebra::Point3::from(obs.ee_pose.translation.vector);
            let lateral = (e.x * e.x + e.y * e.y).sqrt();
            let dr = grasp.rotation.angle_to(&obs.ee_pose.rotation);
            let (tp, tr) = self.params.grasp_tolerance;
            if (lateral < tp && e.z.abs() < tp && dr < tr) || self.params.variant == Variant::Destination {
                return Action { motion: Motion::Hold, close_gripper: true };
            }
        }
        let period = self.params.variant.period(self.params.period);
        let due = match self.last_plan_step {
            None => true,
            Some(s) => {
                (obs.step - s) as usize >= period
                    || (exhausted && self.params.variant != Variant::Destination)
            }
        };
        if due && !(self.params.variant == Variant::Destination && self.planned_once) {
            let target = self.target_pose(p, 0.13);
            let t = Instant::now();
            let planned = self.plan(&q, p, &target);
            if planned == Planned::Optimised {
                self.plan_ms.push(t.elapsed().as_secs_f64() * 1e3);
            }
            self.last_plan_step = Some(obs.step);
            self.planned_once |= planned != Planned::Failed;
            self.failed_plans += usize::from(planned == Planned::Failed);
        }
        if self.cursor + 1 < self.plan.len() {
            self.cursor += 1;
            let next: Joints = self.plan[self.cursor][..7].try_into().expect("9-D waypoint");
            return Action { motion: Motion::Joints(next), close_gripper: false };
        }
        Action::hold()
    }
}
