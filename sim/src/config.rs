//! The simulator's settings, with HandoverSim's and GenH2R-Sim's values as defaults.

use nalgebra::Point3;
use serde::{Deserialize, Serialize};

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SimConfig {
    /// Physics step, seconds. Default 0.001 (HandoverSim's 1 kHz). Larger is faster and lets
    /// contacts sink and jitter.
    pub physics_dt: f64,
    /// Physics steps per policy action. Default 130 (0.13 s at 1 ms, HandoverSim's).
    pub steps_per_action: u32,
    /// How long the gripper takes to close before the retreat starts, seconds. Default 0.5.
    pub close_time: f64,
    /// Episode limit (the timeout outcome), seconds. Default 13.
    pub time_limit: f64,
    /// Each finger's closing force, newtons. Default 20 (franka_description's). Harder
    /// squeezes push objects out of rapier's soft fingertip contacts.
    pub finger_force: f64,
    /// Rubber pads on the fingers' inner faces, modelled as a 2 x 2 patch of contacts (see
    /// `world::pads`). Default true; false leaves each finger its bare convex hull, about whose
    /// single contact point a curved object turns freely.
    #[serde(default = "pads_on")]
    pub finger_pads: bool,
    /// The pads' torsional friction coefficient, metres: the most torque about the closing
    /// axis per newton of squeeze (see `world::pad_friction`). Default 0.005 (a 5 mm patch; MuJoCo's
    /// default). 0 leaves only rapier's contacts, and objects held off their centre of mass
    /// turn out of the grip.
    #[serde(default = "pad_torsion")]
    pub finger_torsion: f64,
    /// The pads' friction coefficient against the object's slide along them: each finger
    /// holding the object resists the slide with at most this times `finger_force` newtons
    /// along each of the pad's two directions (see `world::pad_friction`). Default 0.5, the least of
    /// the objects' own coefficients (0.5-1.0): at 20 N a finger it holds 2 kg. 0 leaves only
    /// rapier's contacts, through which a held object creeps towards the fingertips under a
    /// steady load, and objects of 0.6 kg or more slide out; it is also what a configuration
    /// written before this setting existed reads as, so its episodes run as they did.
    #[serde(default)]
    pub finger_slip_friction: f64,
    /// How long a release or success condition must hold, seconds. Default 0.1 (HandoverSim's).
    pub hold_time: f64,
    /// GenH2R's release on drift: the object this far from its scripted pose is let go,
    /// metres. Default 0.03.
    pub drift_release: f64,
    /// Where the handed-over object goes (world frame, metres). Default (0.61, -0.20, 1.25).
    pub goal: Point3<f64>,
    /// How close `panda_hand` must come to `goal` for success, metres. Default 0.15.
    pub goal_radius: f64,
    /// The standard retreat's world-frame step towards the goal per action, metres. Default
    /// 0.03.
    pub retreat_step: f64,
    /// Contacts count when the gap is at most this, metres. Default 5e-4. Larger counts
    /// near-misses as touches (more human contacts, earlier releases).
    pub contact_tolerance: f64,
    /// The wrist camera.
    pub camera: CameraConfig,
}

impl Default for SimConfig {
    fn default() -> Self {
        SimConfig {
            physics_dt: 0.001,
            steps_per_action: 130,
            close_time: 0.5,
            time_limit: 13.0,
            finger_force: 20.0,
            finger_pads: true,
            finger_torsion: pad_torsion(),
            finger_slip_friction: pad_slip_friction(),
            hold_time: 0.1,
            drift_release: 0.03,
            goal: Point3::new(0.61, -0.20, 1.25),
            goal_radius: 0.15,
            retreat_step: 0.03,
            contact_tolerance: 5e-4,
            camera: CameraConfig::default(),
        }
    }
}

fn pads_on() -> bool {
    true
}

/// A uniform-pressure patch of radius a gives (2/3) mu a of torque per newton; a = 5 mm and
/// the grip's mu of about 1.4 make 0.0047 m. MuJoCo's default torsional friction is 0.005.
fn pad_torsion() -> f64 {
    0.005
}

fn pad_slip_friction() -> f64 {
    0.5
}

impl SimConfig {
    pub fn action_dt(&self) -> f64 {
        self.physics_dt * self.steps_per_action as f64
    }

    /// The episode limit in physics frames (F_max of the AS metric).
    pub fn max_frames(&self) -> u64 {
        (self.time_limit / self.physics_dt).round() as u64
    }
}

/// The egocentric wrist camera (HandoverSim / GenH2R values).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CameraConfig {
    /// Image size, pixels. Default 224 x 224.
    pub width: u32,
    pub height: u32,
    /// Focal lengths, pixels. Default 112 (a 90 degree field of view).
    pub fx: f64,
    pub fy: f64,
    /// Principal point, pixels. Default the image centre (112, 112).
    pub cx: f64,
    pub cy: f64,
    /// Depth range kept, metres. Default 0.035 to 2.
    pub near: f64,
    pub far: f64,
    /// Points per observation after resampling. Default 1,024.
    pub points: usize,
}

impl Default for CameraConfig {
    fn default() -> Self {
        CameraConfig {
            width: 224,
            height: 224,
            fx: 112.0,
            fy: 112.0,
            cx: 112.0,
            cy: 112.0,
            near: 0.035,
            far: 2.0,
            points: 1024,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_configuration_written_before_the_slip_friction_reads_without_it() {
        let on = SimConfig::default();
        assert!(on.finger_slip_friction > 0.0);
        let mut json = serde_json::to_value(&on).unwrap();
        json.as_object_mut().unwrap().remove("finger_slip_friction");
        let old: SimConfig = serde_json::from_value(json).unwrap();
        assert_eq!(old.finger_slip_friction, 0.0);
        assert_eq!(SimConfig { finger_slip_friction: on.finger_slip_friction, ..old }, on);
        let back: SimConfig = serde_json::from_str(&serde_json::to_string(&on).unwrap()).unwrap();
        assert_eq!(back, on);
    }
}
