//! Scenes: an object, the human's holding grasp, and the object's trajectory, as GenH2R-Sim
//! synthesizes them (A.1.1), plus playback with the reactive human (A.1.2).

mod bezier;
mod cache;
mod playback;
mod preset;
mod proximity;
#[cfg(test)]
mod tests;
mod trajectory;

pub use bezier::Bezier;
pub use cache::SceneCache;
pub use playback::Playback;
pub use preset::{Behaviour, DEFAULT_ENDPOINTS, Preset, PresetError, TABLE_HEIGHT, TrajectoryParams};
pub use proximity::SurfaceProximity;
pub use trajectory::{Segment, Trajectory};

use std::sync::Arc;

use serde::{Deserialize, Serialize};

use crate::grasps::{GraspSet, grasp_set};
use crate::hand::{self, HandGrasp};
use crate::math::Pose;
use crate::objects::{Object, ObjectSource};
use crate::rng;

/// Train, validation or test, by object index (index mod 10: < 8, 8, 9).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Split {
    Train,
    Val,
    Test,
}

impl Split {
    pub fn of_object(index: u64) -> Split {
        match index % 10 {
            8 => Split::Val,
            9 => Split::Test,
            _ => Split::Train,
        }
    }

    pub fn name(self) -> &'static str {
        match self {
            Split::Train => "train",
            Split::Val => "val",
            Split::Test => "test",
        }
    }

    pub fn parse(s: &str) -> Option<Split> {
        [Split::Train, Split::Val, Split::Test].into_iter().find(|x| x.name() == s)
    }
}

#[derive(Debug, thiserror::Error, PartialEq)]
pub enum SceneError {
    #[error(transparent)]
    Preset(#[from] PresetError),
    #[error("scene id {id} is outside preset '{preset}' (valid ids: 0..{count})")]
    OutOfRange { id: u64, preset: String, count: u64 },
}

/// Where a scene id points inside a preset.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct SceneIndex {
    pub scene_id: u64,
    pub object_index: u64,
    pub trajectory_index: u64,
    pub split: Split,
}

impl SceneIndex {
    pub fn of(preset: &Preset, scene_id: u64) -> Result<SceneIndex, SceneError> {
        if scene_id >= preset.num_scenes() {
            return Err(SceneError::OutOfRange {
                id: scene_id,
                preset: preset.name.clone(),
                count: preset.num_scenes(),
            });
        }
        let object_index = scene_id / preset.trajectories_per_object;
        Ok(SceneIndex {
            scene_id,
            object_index,
            trajectory_index: scene_id % preset.trajectories_per_object,
            split: Split::of_object(object_index),
        })
    }
}

/// A synthesized scene: everything needed to play the human's side of an episode.
#[derive(Clone, Debug)]
pub struct Scene {
    pub preset: Preset,
    pub index: SceneIndex,
    pub object: Arc<Object>,
    /// The robot's grasp set of the object (the hand is placed to leave some of it clear).
    pub grasps: Arc<GraspSet>,
    pub hand: HandGrasp,
    pub trajectory: Trajectory,
}

/// The trajectory of a scene alone (no object or hand): the cheap part of synthesis.
pub fn synthesize_trajectory(preset: &Preset, index: &SceneIndex) -> Trajectory {
    let mut r = rng::stream(
        &format!("{}/trajectory", preset.scene_family),
        &[index.object_index, index.trajectory_index],
    );
    Trajectory::sample(&preset.trajectory, &mut r)
}

/// Robot grasps (of the set, with a 1 cm margin) a holding grasp must leave clear: a hand
/// that covers every robot grasp makes a scene no robot can hand over.
pub const MIN_CLEAR_ROBOT_GRASPS: usize = 8;

/// The human's holding grasp for a scene's object, leaving at least
/// [`MIN_CLEAR_ROBOT_GRASPS`] of `grasps` clear (all of them when the set is smaller), or as
/// many as any attempt does.
pub fn synthesize_hand(preset: &Preset, index: &SceneIndex, object: &Object, grasps: &GraspSet) -> HandGrasp {
    let mut r =
        rng::stream(&format!("{}/hand", preset.scene_family), &[index.object_index, index.trajectory_index]);
    let needed = MIN_CLEAR_ROBOT_GRASPS.min(grasps.grasps.len());
    let robot_clear = |h: &HandGrasp| grasps.clear_of_hand(&h.capsules_in_object(), 0.01).len();
    let offered: Vec<_> = grasps.grasps.iter().map(|g| g.pose.rotation * nalgebra::Vector3::z()).collect();
    hand::sample_grasp(object, &robot_clear, needed, &offered, &mut r)
}

/// A whole scene, with the object taken from `objects` (callers may cache objects and their
/// grasp sets and pass them through [`synthesize_with_object`] instead).
pub fn synthesize(preset: &Preset, scene_id: u64, objects: &ObjectSource) -> Result<Scene, SceneError> {
    let index = SceneIndex::of(preset, scene_id)?;
    let object = Arc::new(objects.object(index.object_index));
    let grasps = Arc::new(grasp_set(&object));
    Ok(synthesize_with_object(preset, index, object, grasps))
}

/// A scene from its object and the object's grasp set (`grasp_set(&object)`).
pub fn synthesize_with_object(
    preset: &Preset,
    index: SceneIndex,
    object: Arc<Object>,
    grasps: Arc<GraspSet>,
) -> Scene {
    let trajectory = synthesize_trajectory(preset, &index);
    let hand = synthesize_hand(preset, &index, &object, &grasps);
    Scene { preset: preset.clone(), index, object, grasps, hand, trajectory }
}

impl Scene {
    /// Object pose at motion time `t` (open loop: no reaction to the robot).
    pub fn object_pose(&self, t: f64) -> Pose {
        self.trajectory.object_pose(t)
    }

    /// The hand pose that goes with an object pose: A.1.1's hand = object * T_object^hand.
    pub fn hand_pose_for(&self, object_pose: &Pose) -> Pose {
        object_pose * self.hand.object_to_hand
    }

    /// When the robot may start moving: at once, except in the sequential setting.
    pub fn robot_start_time(&self) -> f64 {
        match self.preset.behaviour {
            Behaviour::Sequential => self.trajectory.duration(),
            _ => 0.0,
        }
    }
}
