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
    /// The motion time at which the human stopped (for good, or paused until the next update).
    stopped_at: Option<f64>,
    motion_time: f64,
    /// Episode time spent paused, and the last update's episode time (pausing human).
    paused_for: f64,
    last_t: f64,
}

impl Playback {
    pub fn new(scene: &Scene) -> Playback {
        Playback {
            behaviour: scene.preset.behaviour,
            stop_distance: scene.preset.stop_distance,
            surface: SurfaceProximity::new(&scene.object),
            stopped_at: None,
            motion_time: 0.0,
            paused_for: 0.0,
            last_t: 0.0,
        }
    }

    /// Advances to episode time `t`. Returns the motion time whose poses now hold. Once the
    /// tip comes within the stop distance of the object (reactive preset), the motion time
    /// stays where it is for the rest of the episode; the pausing human holds it only until an
    /// update finds the tip farther away, and goes on from there.
    pub fn update(&mut self, scene: &Scene, t: f64, tip: Option<&Point3<f64>>) -> f64 {
        if self.behaviour == Behaviour::Pausing && self.stopped_at.is_some() {
            self.paused_for += t - self.last_t;
        }
        self.last_t = t;
        let tau = match (self.behaviour, self.stopped_at) {
            (Behaviour::Reactive, Some(s)) => s,
            _ => (t - self.paused_for).clamp(0.0, scene.trajectory.duration()),
        };
        self.motion_time = tau;
        let near =
            || tip.is_some_and(|tip| self.surface.within(&scene.object_pose(tau), tip, self.stop_distance));
        match self.behaviour {
            Behaviour::Reactive if self.stopped_at.is_none() && near() => self.stopped_at = Some(tau),
            Behaviour::Pausing => self.stopped_at = near().then_some(tau),
            _ => {}
        }
        tau
    }

    /// The motion time where the human stands stopped now, if they do.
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
