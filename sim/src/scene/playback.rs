//! Playing a scene's human side against the robot, with A.1.2's reactive stop.

use nalgebra::Point3;

use super::{Behaviour, Scene, SurfaceProximity};
use crate::math::Pose;

/// The human's state during an episode. Call [`Playback::update`] once per control step with
/// the gripper tip's world position.
#[derive(Clone, Debug)]
pub struct Playback {
    behaviour: Behaviour,
    stop_distance: f64,
    surface: SurfaceProximity,
    /// The motion time at which the human stopped for good.
    stopped_at: Option<f64>,
    motion_time: f64,
}

impl Playback {
    pub fn new(scene: &Scene) -> Playback {
        Playback {
            behaviour: scene.preset.behaviour,
            stop_distance: scene.preset.stop_distance,
            surface: SurfaceProximity::new(&scene.object),
            stopped_at: None,
            motion_time: 0.0,
        }
    }

    /// Advances to episode time `t`. Returns the motion time whose poses now hold. Once the
    /// tip comes within the stop distance of the object (reactive preset), the motion time
    /// stays where it is for the rest of the episode.
    pub fn update(&mut self, scene: &Scene, t: f64, tip: Option<&Point3<f64>>) -> f64 {
        let tau = match self.stopped_at {
            Some(s) => s,
            None => t.clamp(0.0, scene.trajectory.duration()),
        };
        self.motion_time = tau;
        if self.behaviour == Behaviour::Reactive
            && self.stopped_at.is_none()
            && let Some(tip) = tip
            && self.surface.within(&scene.object_pose(tau), tip, self.stop_distance)
        {
            self.stopped_at = Some(tau);
        }
        tau
    }

    pub fn stopped_at(&self) -> Option<f64> {
        self.stopped_at
    }

    pub fn motion_time(&self) -> f64 {
        self.motion_time
    }

    pub fn object_pose(&self, scene: &Scene) -> Pose {
        scene.object_pose(self.motion_time)
    }

    pub fn hand_pose(&self, scene: &Scene) -> Pose {
        scene.hand_pose_for(&self.object_pose(scene))
    }
}
