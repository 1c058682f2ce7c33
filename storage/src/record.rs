//! Typed episodes: what a shard holds for one episode, built from a simulated one and read back.

use h2r_sim::camera::PointCloud;
use h2r_sim::config::SimConfig;
use h2r_sim::episode::{EpisodeResult, Phase};
use h2r_sim::hand::capsule_mesh;
use h2r_sim::math::Pose;
use h2r_sim::mesh::Mesh;
use h2r_sim::policy::{Motion, delta_components};
use h2r_sim::robot::FINGER_MAX;
use h2r_sim::scene::Scene;
use h2r_sim::world::Release;

use crate::pb::{self, h2r::v1 as h2rpb};

pub use crate::pb::h2r::v1::{EpisodeInfo, EpisodeOutcome};

/// The h2r version that wrote a record.
pub const VERSION: &str = env!("CARGO_PKG_VERSION");
/// The git revision of the build (`unknown` outside a checkout).
pub const GIT_REVISION: &str = env!("H2R_GIT_REVISION");

/// What a shard stores of each step's point cloud.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Observations {
    /// No clouds: a reader re-renders each from the episode's geometry and the step's poses,
    /// bit for bit what the policy saw. The robot's meshes are written once per shard.
    #[default]
    Compact,
    /// Every step's cloud on `/camera/points` and the robot's meshes in every episode (the
    /// layout of shards before compact ones, for viewers that want the clouds recorded).
    Full,
}

impl Observations {
    pub const ALL: [Observations; 2] = [Observations::Compact, Observations::Full];

    pub fn name(self) -> &'static str {
        match self {
            Observations::Compact => "compact",
            Observations::Full => "full",
        }
    }

    pub fn parse(s: &str) -> Option<Observations> {
        Observations::ALL.into_iter().find(|o| o.name() == s)
    }

    /// What a record from before the choice existed holds: every cloud.
    pub fn legacy() -> Observations {
        Observations::Full
    }
}

/// Where an episode's clouds came from.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum CloudSource {
    /// As the policy saw them while the episode ran (simulated, or read from a full shard).
    Recorded,
    /// Re-rendered from a compact shard's geometry and poses.
    Rendered,
    /// Not read: the reader was asked for poses and actions only, and every cloud is empty.
    Skipped,
}

/// One action step of an episode.
#[derive(Clone, Debug)]
pub struct Step {
    pub step: u32,
    pub time_s: f64,
    pub frame: u64,
    pub phase: Phase,
    /// 7 arm joints and the 2 fingers.
    pub joints: [f64; 9],
    /// `panda_hand`, the object and the human hand in the world.
    pub ee_pose: Pose,
    pub object_pose: Pose,
    pub hand_pose: Pose,
    /// The 6-D egocentric action: translation, then XYZ-Euler angles, in the end-effector frame.
    pub ee_delta: [f64; 6],
    /// Joint-position targets after the step (7 arm joints, 2 fingers).
    pub joint_targets: [f64; 9],
    pub close_gripper: bool,
    /// hold, joints or delta: how the policy expressed its motion.
    pub motion: String,
    /// The egocentric cloud in the end-effector frame, labels as `sim::camera::Label`.
    pub cloud: PointCloud,
}

/// One episode as a shard holds it.
#[derive(Clone, Debug)]
pub struct Episode {
    pub info: EpisodeInfo,
    /// Whether the steps' clouds were recorded or re-rendered.
    pub clouds: CloudSource,
    /// The object's and the human hand's surfaces (object and hand frames), for viewers.
    pub geometry: Option<Geometry>,
    pub steps: Vec<Step>,
    pub outcome: EpisodeOutcome,
}

#[derive(Clone, Debug)]
pub struct Geometry {
    pub object: Mesh,
    pub hand: Mesh,
}

impl Episode {
    pub fn seed(&self) -> u64 {
        self.info.seed
    }

    /// A `t0` train-split episode of `seed` that timed out with no step recorded: the least a
    /// shard can hold, for measuring and testing the service without simulating.
    pub fn stepless(seed: u64, campaign: &str, planner: &str) -> Episode {
        Episode {
            info: EpisodeInfo {
                seed,
                scene_id: seed,
                campaign: campaign.into(),
                preset: "t0".into(),
                planner: planner.into(),
                split: "train".into(),
                ..Default::default()
            },
            clouds: CloudSource::Recorded,
            geometry: None,
            steps: vec![],
            outcome: EpisodeOutcome {
                seed,
                status: "timeout".into(),
                status_code: 8,
                time_s: 13.0,
                ..Default::default()
            },
        }
    }
}

/// What the simulator cannot know about an episode: who ran it and how.
#[derive(Clone, Debug, Default)]
pub struct Provenance {
    pub campaign: String,
    /// The planner's parameters as JSON.
    pub planner_params_json: String,
    /// Wall time of the simulation; 0 keeps records byte-identical across runs.
    pub wall_time_s: f64,
}

pub fn phase_to_pb(p: Phase) -> h2rpb::Phase {
    match p {
        Phase::Wait => h2rpb::Phase::Wait,
        Phase::Approach => h2rpb::Phase::Approach,
        Phase::Close => h2rpb::Phase::Close,
        Phase::Retreat => h2rpb::Phase::Retreat,
    }
}

pub fn phase_from_pb(p: h2rpb::Phase) -> Option<Phase> {
    match p {
        h2rpb::Phase::Unspecified => None,
        h2rpb::Phase::Wait => Some(Phase::Wait),
        h2rpb::Phase::Approach => Some(Phase::Approach),
        h2rpb::Phase::Close => Some(Phase::Close),
        h2rpb::Phase::Retreat => Some(Phase::Retreat),
    }
}

pub fn release_name(r: Release) -> &'static str {
    match r {
        Release::Pads => "pads",
        Release::RobotContact => "robot_contact",
        Release::Drift => "drift",
    }
}

/// The record of a simulated episode (which must have been run with `record: true`).
pub fn from_sim(scene: &Scene, result: &EpisodeResult, config: &SimConfig, prov: &Provenance) -> Episode {
    let o = &scene.object;
    let info = EpisodeInfo {
        timestamp: None,
        campaign: prov.campaign.clone(),
        preset: scene.preset.name.clone(),
        scene_id: scene.index.scene_id,
        seed: scene.index.scene_id,
        split: scene.index.split.name().to_string(),
        object: Some(h2rpb::ObjectInfo {
            family: o.family.name().to_string(),
            index: o.index,
            name: o.name.clone(),
            size_x: o.dimensions.x,
            size_y: o.dimensions.y,
            size_z: o.dimensions.z,
            mass_kg: o.mass,
            friction: o.friction,
            vertices: o.mesh.vertices.len() as u32,
            triangles: o.mesh.triangles.len() as u32,
        }),
        hand: Some(h2rpb::HandInfo {
            side: scene.hand.side.name().to_string(),
            scale: scene.hand.scale,
            curls: scene.hand.curls.to_vec(),
            object_to_hand: Some(pb::pose(&scene.hand.object_to_hand)),
            capsules: scene
                .hand
                .capsules()
                .iter()
                .map(|c| h2rpb::HandCapsule {
                    ax: c.a.x,
                    ay: c.a.y,
                    az: c.a.z,
                    bx: c.b.x,
                    by: c.b.y,
                    bz: c.b.z,
                    radius: c.radius,
                })
                .collect(),
        }),
        planner: result.policy.clone(),
        planner_params_json: prov.planner_params_json.clone(),
        h2r_version: VERSION.to_string(),
        git_revision: GIT_REVISION.to_string(),
        sim_config_json: serde_json::to_string(config).unwrap_or_default(),
        trajectory_index: scene.index.trajectory_index,
        motion_duration_s: scene.trajectory.duration(),
    };
    let steps = result
        .records
        .iter()
        .map(|r| {
            let (t, e) = match &r.action.motion {
                Motion::Delta { translation, rotation } => (*translation, *rotation),
                _ => delta_components(&r.ee_delta),
            };
            let fingers = if matches!(r.phase, Phase::Close | Phase::Retreat) || r.action.close_gripper {
                0.0
            } else {
                FINGER_MAX
            };
            let mut targets = [fingers; 9];
            targets[..7].copy_from_slice(&r.joint_targets);
            Step {
                step: r.step,
                time_s: r.time,
                frame: r.frame,
                phase: r.phase,
                joints: r.joints,
                ee_pose: r.ee_pose,
                object_pose: r.object_pose,
                hand_pose: r.hand_pose,
                ee_delta: [t[0], t[1], t[2], e[0], e[1], e[2]],
                joint_targets: targets,
                close_gripper: r.action.close_gripper,
                motion: match r.action.motion {
                    Motion::Hold => "hold",
                    Motion::Joints(_) => "joints",
                    Motion::Delta { .. } => "delta",
                }
                .to_string(),
                cloud: r.cloud.clone(),
            }
        })
        .collect();
    let outcome = EpisodeOutcome {
        timestamp: None,
        seed: scene.index.scene_id,
        status: result.outcome.status.name().to_string(),
        status_code: u32::from(result.outcome.status.code()),
        frame: result.outcome.frame,
        time_s: result.time_s,
        steps: result.steps,
        frames: result.frames,
        release: result.release.map(|(r, _)| release_name(r).to_string()).unwrap_or_default(),
        release_frame: result.release.map(|(_, f)| f).unwrap_or(0),
        contact_link: result.human_contact_link.map(|l| l.name().to_string()).unwrap_or_default(),
        wall_time_s: prov.wall_time_s,
    };
    let geometry = Geometry { object: o.mesh.clone(), hand: capsule_mesh(&scene.hand.capsules()) };
    Episode { info, clouds: CloudSource::Recorded, geometry: Some(geometry), steps, outcome }
}
