//! Benchmark presets: which objects, which trajectories, and how the human behaves.

use serde::{Deserialize, Serialize};

/// How the human hand reacts to the robot.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Behaviour {
    /// GenH2R-Sim (A.1.2): the hand stops for good once the gripper tip is within the stop
    /// distance of the object; the robot may move from the start.
    Reactive,
    /// GenH2R's released simulator: the hand pauses while the gripper tip is within the stop
    /// distance of the object and resumes its motion when the tip moves away.
    Pausing,
    /// HandoverSim's non-reactive human: the motion plays to its end whatever the robot does.
    Simultaneous,
    /// The human completes the motion and holds still before the robot moves.
    Sequential,
}

impl Behaviour {
    pub fn name(self) -> &'static str {
        match self {
            Behaviour::Reactive => "reactive",
            Behaviour::Pausing => "pausing",
            Behaviour::Simultaneous => "simultaneous",
            Behaviour::Sequential => "sequential",
        }
    }
}

/// The random trajectory generator of A.1.1. Regions are `[lo, hi]` boxes in the world frame.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TrajectoryParams {
    pub start_lo: [f64; 3],
    pub start_hi: [f64; 3],
    pub activity_lo: [f64; 3],
    pub activity_hi: [f64; 3],
    /// Standard deviation of the Bezier key point around the segment midpoint.
    pub key_sigma: f64,
    pub speed: (f64, f64),
    pub angular_speed: (f64, f64),
    /// How many endpoints (segments) a trajectory has.
    pub endpoints: usize,
}

/// Table height H of HandoverSim and GenH2R-Sim.
pub const TABLE_HEIGHT: f64 = 0.92;

impl TrajectoryParams {
    /// A.1.1 exactly, with `endpoints` segments.
    pub fn genh2r(endpoints: usize) -> Self {
        let h = TABLE_HEIGHT;
        TrajectoryParams {
            start_lo: [0.3, 0.0, h + 0.1],
            start_hi: [0.9, 0.2, h + 0.3],
            activity_lo: [0.1, -0.3, h + 0.1],
            activity_hi: [1.1, 0.1, h + 0.7],
            key_sigma: 0.2,
            speed: (0.1, 0.2),
            angular_speed: (0.5, 1.0),
            endpoints,
        }
    }
}

/// A benchmark preset. Scene ids are `object_index * trajectories_per_object +
/// trajectory_index`; the split is by object index.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Preset {
    pub name: String,
    pub behaviour: Behaviour,
    pub num_objects: u64,
    pub trajectories_per_object: u64,
    pub trajectory: TrajectoryParams,
    /// A.1.2's distance between the gripper tip and the object's points that stops the human.
    pub stop_distance: f64,
    /// Which random streams the scenes draw from. Presets that share it share their scenes,
    /// so `t0`, `t0-pause`, `simultaneous` and `sequential` differ only in the human's
    /// behaviour.
    pub scene_family: String,
}

/// The default number of endpoints: two Bezier segments average about 8 s of motion with
/// A.1.1's regions and speeds (measured by `trajectories_last_about_eight_seconds`).
pub const DEFAULT_ENDPOINTS: usize = 2;

#[derive(Debug, thiserror::Error, PartialEq)]
pub enum PresetError {
    #[error("unknown benchmark preset '{0}' (known: t0, t0-pause, simultaneous, sequential)")]
    Unknown(String),
}

impl Preset {
    pub const NAMES: [&'static str; 4] = ["t0", "t0-pause", "simultaneous", "sequential"];

    pub fn by_name(name: &str) -> Result<Preset, PresetError> {
        let behaviour = match name {
            "t0" => Behaviour::Reactive,
            "t0-pause" => Behaviour::Pausing,
            "simultaneous" => Behaviour::Simultaneous,
            "sequential" => Behaviour::Sequential,
            other => return Err(PresetError::Unknown(other.to_string())),
        };
        Ok(Preset {
            name: name.to_string(),
            behaviour,
            num_objects: 100_000,
            trajectories_per_object: 20,
            // The hold setting plays only the first segment (about 4 s, like DexYCB's 3 s
            // handover motions): with the full 8 s the robot, which waits for the end, would
            // have 5 of the 13 s left. Same streams, so it is t0's motion cut at its first end.
            trajectory: TrajectoryParams::genh2r(if behaviour == Behaviour::Sequential {
                1
            } else {
                DEFAULT_ENDPOINTS
            }),
            stop_distance: 0.1,
            scene_family: "genh2r-sim-v1".to_string(),
        })
    }

    /// The number of scene ids: valid ids are `0..num_scenes()`.
    pub fn num_scenes(&self) -> u64 {
        self.num_objects * self.trajectories_per_object
    }
}
