//! Running a policy to an outcome: observation, action, 130 physics steps, repeat; after the
//! policy closes the gripper, 0.5 s of closing and then HandoverSim's standard retreat.

use std::sync::Arc;

use nalgebra::{Point3, Translation3};
use serde::{Deserialize, Serialize};

use crate::camera::PointCloud;
use crate::config::SimConfig;
use crate::math::Pose;
use crate::observer::Observer;
use crate::policy::{Action, Motion, Observation, Policy, Privileged, delta_pose};
use crate::robot::{self, Joints, Link};
use crate::rules::Outcome;
use crate::scene::Scene;
use crate::world::{Gripper, Release, World};

/// What the runner is doing with the arm.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Phase {
    /// Before the robot may move (sequential preset).
    Wait,
    /// The policy is in control.
    Approach,
    /// The gripper is closing.
    Close,
    /// The standard retreat to the goal.
    Retreat,
}

/// Everything that happened in one action step.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct StepRecord {
    pub step: u32,
    pub time: f64,
    pub frame: u64,
    pub phase: Phase,
    pub joints: [f64; 9],
    pub ee_pose: Pose,
    pub object_pose: Pose,
    pub hand_pose: Pose,
    pub action: Action,
    pub joint_targets: Joints,
    /// The policy's action as a 6-D egocentric delta (what a learned policy imitates): the
    /// end-effector motion this step commands, in the end-effector frame.
    pub ee_delta: Pose,
    pub cloud: PointCloud,
}

#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct EpisodeResult {
    pub outcome: Outcome,
    pub release: Option<(Release, u64)>,
    /// The robot link that touched the human, for a human-contact outcome.
    pub human_contact_link: Option<Link>,
    /// Action steps taken.
    pub steps: u32,
    /// Physics frames simulated.
    pub frames: u64,
    pub time_s: f64,
    pub policy: String,
    pub records: Vec<StepRecord>,
}

pub struct EpisodeOptions {
    pub config: SimConfig,
    /// Keep a [`StepRecord`] per action step.
    pub record: bool,
}

impl Default for EpisodeOptions {
    fn default() -> Self {
        EpisodeOptions { config: SimConfig::default(), record: true }
    }
}

/// The wrist camera's observer for `scene` (its object and hand).
pub fn observer_for(scene: &Scene, config: &SimConfig) -> Observer {
    Observer::new(&scene.object.mesh, scene.hand.capsules(), config.camera.clone(), scene.index.scene_id)
        .expect("objects have triangles")
}

/// IK for a world-frame `panda_hand` target from the current joints, or `None` if unreachable.
pub fn hand_ik(world: &World, target_world: &Pose) -> Option<Joints> {
    robot::hand_ik_in_world(world.base(), target_world, &world.q)
}

/// The retreat's step: the IK descent from the current joints, exact or else position first,
/// accepted where it ends within `RETREAT_NEAR` of the target. No random restarts: a restart's
/// solution on another branch of the arm is a swing through other hand poses (it carried
/// objects away from the goal). Inexact, because near the elbow's limit the hand cannot keep
/// its orientation and holding still there left the object in the gripper until the episode
/// timed out (HandoverSim's IK answers with its nearest solution too).
fn retreat_ik(base: &Pose, q: &Joints, target_world: &Pose) -> Option<Joints> {
    let target = base.inverse() * target_world;
    let (position, rotation) = RETREAT_NEAR;
    // Exact where it can be, else position first (the goal is a position).
    [1.0, 0.01].into_iter().find_map(|rotation_weight| {
        let o = robot::IkOptions { restarts: 0, rotation_weight, ..Default::default() };
        let s = robot::solve_ik(&target, q, &o);
        (s.converged || (s.position_error <= position && s.rotation_error <= rotation)).then_some(s.q)
    })
}

/// How near (metres, radians) the retreat's inexact IK must come to its target.
const RETREAT_NEAR: (f64, f64) = (0.005, 0.3);

/// Runs `policy` on `scene` until an outcome.
pub fn run_episode(scene: Arc<Scene>, policy: &mut dyn Policy, opts: &EpisodeOptions) -> EpisodeResult {
    let cfg = &opts.config;
    policy.reset(&scene);
    let mut world = World::new(scene.clone(), cfg.clone());
    let mut observer = observer_for(&scene, cfg);
    let close_frames = (cfg.close_time / cfg.physics_dt).round() as u64;
    let start_frame = (scene.robot_start_time() / cfg.physics_dt).round() as u64;
    let mut phase = if start_frame > 0 { Phase::Wait } else { Phase::Approach };
    let mut close_until = 0;
    let mut records = Vec::new();
    let mut step = 0u32;
    while !world.done() {
        let cloud =
            observer.observe(step, &world.link_pose(Link::Hand), &world.object_pose(), &world.hand_pose());
        if phase == Phase::Wait && world.frame >= start_frame {
            phase = Phase::Approach;
        }
        if phase == Phase::Close && world.frame >= close_until {
            phase = Phase::Retreat;
        }
        let ee = world.link_pose(Link::Hand);
        let action = match phase {
            Phase::Wait | Phase::Close => Action::hold(),
            Phase::Approach => {
                let privileged = policy.privileged().then(|| Privileged {
                    scene: &scene,
                    object_pose: world.object_pose(),
                    hand_pose: world.hand_pose(),
                    motion_time: world.playback.motion_time(),
                    human_stopped: world.playback.stopped_at().is_some(),
                    base: *world.base(),
                    goal: cfg.goal,
                    goal_radius: cfg.goal_radius,
                    retreat_step: cfg.retreat_step,
                });
                let obs = Observation {
                    time: world.time(),
                    frame: world.frame,
                    step,
                    joints: world.joints9(),
                    ee_pose: ee,
                    cloud: &cloud,
                    privileged,
                };
                policy.act(&obs)
            }
            Phase::Retreat => {
                // Standard retreat: towards the goal, at most retreat_step per action.
                let to_goal = cfg.goal - Point3::from(ee.translation.vector);
                let d = if to_goal.norm() > cfg.retreat_step {
                    to_goal * (cfg.retreat_step / to_goal.norm())
                } else {
                    to_goal
                };
                let target = Pose::from_parts(Translation3::from(ee.translation.vector + d), ee.rotation);
                match retreat_ik(world.base(), &world.q, &target) {
                    Some(q) => Action { motion: Motion::Joints(q), close_gripper: false },
                    None => Action::hold(),
                }
            }
        };
        match &action.motion {
            Motion::Hold => {}
            Motion::Joints(q) => world.set_joint_targets(*q),
            Motion::Delta { translation, rotation } => {
                let target = ee * delta_pose(translation, rotation);
                if let Some(q) = hand_ik(&world, &target) {
                    world.set_joint_targets(q);
                }
            }
        }
        if phase == Phase::Approach && action.close_gripper {
            world.set_joint_targets(world.q);
            world.set_gripper(Gripper::Close);
            phase = Phase::Close;
            close_until = world.frame + close_frames;
        }
        let record = opts.record.then(|| {
            let target_ee = world.base() * robot::fk_link(&world.q_target, Link::Hand, 0.0);
            StepRecord {
                step,
                time: world.time(),
                frame: world.frame,
                phase,
                joints: world.joints9(),
                ee_pose: ee,
                object_pose: world.object_pose(),
                hand_pose: world.hand_pose(),
                action: action.clone(),
                joint_targets: world.q_target,
                ee_delta: ee.inverse() * target_ee,
                cloud: cloud.clone(),
            }
        });
        for _ in 0..cfg.steps_per_action {
            world.step();
            if world.done() {
                break;
            }
        }
        if let Some(r) = record {
            records.push(r);
        }
        step += 1;
    }
    let outcome = world.outcome.expect("the loop ends on an outcome");
    EpisodeResult {
        outcome,
        release: world.release,
        human_contact_link: world.human_contact_link,
        steps: step,
        frames: world.frame,
        time_s: world.time(),
        policy: policy.name(),
        records,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::robot::LOWER;

    #[test]
    fn the_retreat_steps_on_where_the_hand_cannot_keep_its_orientation() {
        // The elbow folded to its limit; 3 cm along -x is out of reach at this orientation.
        let base = Pose::translation(0.2, -0.1, 0.7);
        let q = [-0.11, -1.36, -1.13, LOWER[3], 1.32, 2.07, 1.27];
        let mut target = base * robot::fk_link(&q, Link::Hand, 0.0);
        target.translation.vector.x -= 0.03;
        let exact = robot::solve_ik(
            &(base.inverse() * target),
            &q,
            &robot::IkOptions { restarts: 0, ..Default::default() },
        );
        assert!(!exact.converged);
        let step = retreat_ik(&base, &q, &target).expect("a step");
        let reached = base * robot::fk_link(&step, Link::Hand, 0.0);
        assert!((reached.translation.vector - target.translation.vector).norm() <= RETREAT_NEAR.0);
        assert!(reached.rotation.angle_to(&target.rotation) <= RETREAT_NEAR.1);
        // Where nothing near is reachable, the arm holds.
        let far = Pose::translation(3.0, 0.0, 0.7);
        assert!(retreat_ik(&base, &q, &far).is_none());
    }
}
