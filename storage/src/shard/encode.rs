//! Episodes to shard messages and back: one function per topic.

use std::sync::LazyLock;

use h2r_sim::camera::PointCloud;
use h2r_sim::mesh::Mesh;
use h2r_sim::robot::{self, Link};
use nalgebra::Point3;
use prost::Message;

use crate::pb::foxglove as fx;
use crate::pb::h2r::v1 as h2rpb;
use crate::pb::{self, pose, timestamp};
use crate::record::{Episode, Observations, Step, phase_to_pb};

pub const TOPIC_INFO: &str = "/episode/info";
pub const TOPIC_SCENE: &str = "/scene";
pub const TOPIC_TF: &str = "/tf";
pub const TOPIC_CLOUD: &str = "/camera/points";
pub const TOPIC_STATE: &str = "/robot/state";
pub const TOPIC_ACTION: &str = "/expert/action";
pub const TOPIC_OUTCOME: &str = "/episode/outcome";

/// Every channel of a shard: topic and schema, in channel-id order.
pub const CHANNELS: [(&str, &str); 7] = [
    (TOPIC_INFO, "h2r.v1.EpisodeInfo"),
    (TOPIC_SCENE, "foxglove.SceneUpdate"),
    (TOPIC_TF, "foxglove.FrameTransforms"),
    (TOPIC_CLOUD, "foxglove.PointCloud"),
    (TOPIC_STATE, "h2r.v1.RobotState"),
    (TOPIC_ACTION, "h2r.v1.ExpertAction"),
    (TOPIC_OUTCOME, "h2r.v1.EpisodeOutcome"),
];

/// Bytes per point of the cloud: x, y, z as little-endian f32, then the label byte.
pub const POINT_STRIDE: usize = 13;

/// One encoded message: channel index into [`CHANNELS`], log time, protobuf bytes.
pub struct Encoded {
    pub channel: usize,
    pub log_time: u64,
    pub data: Vec<u8>,
}

fn ns(t: f64) -> u64 {
    (t * 1e9).round().max(0.0) as u64
}

/// The messages of one episode whose log time starts at `base` (ns), in log-time order.
/// `Compact` leaves the clouds out, and the robot's meshes unless `first` (the shard's first
/// episode): they are the same in every episode.
pub fn encode_episode(e: &Episode, base: u64, observations: Observations, first: bool) -> Vec<Encoded> {
    let full = observations == Observations::Full;
    let mut out = Vec::with_capacity(4 * e.steps.len() + 3);
    let mut info = e.info.clone();
    info.timestamp = Some(timestamp(base));
    out.push(Encoded { channel: 0, log_time: base, data: info.encode_to_vec() });
    out.push(Encoded {
        channel: 1,
        log_time: base,
        data: scene_update(e, base, full || first).encode_to_vec(),
    });
    for s in &e.steps {
        let t = base + ns(s.time_s);
        out.push(Encoded { channel: 2, log_time: t, data: transforms(s, t).encode_to_vec() });
        if full {
            out.push(Encoded { channel: 3, log_time: t, data: cloud(&s.cloud, t).encode_to_vec() });
        }
        out.push(Encoded { channel: 4, log_time: t, data: state(e.info.seed, s, t).encode_to_vec() });
        out.push(Encoded { channel: 5, log_time: t, data: action(e.info.seed, s, t).encode_to_vec() });
    }
    let last = e.steps.last().map(|s| ns(s.time_s)).unwrap_or(0);
    let end = base + ns(e.outcome.time_s).max(last);
    let mut outcome = e.outcome.clone();
    outcome.timestamp = Some(timestamp(end));
    out.push(Encoded { channel: 6, log_time: end, data: outcome.encode_to_vec() });
    out
}

fn transforms(s: &Step, t: u64) -> fx::FrameTransforms {
    let q: robot::Joints = s.joints[..7].try_into().expect("7 arm joints");
    let fk = robot::fk(&q, s.joints[7]).in_frame(&robot::base_pose());
    // Every frame with a body: the chain up to the fingers (TCP and tip are only points).
    let links = Link::ALL.iter().filter(|l| !matches!(l, Link::Tcp | Link::Tip));
    let mut transforms: Vec<fx::FrameTransform> =
        links.map(|l| transform(l.name(), fk.pose(*l), t)).collect();
    transforms.push(transform("object", &s.object_pose, t));
    transforms.push(transform("human_hand", &s.hand_pose, t));
    fx::FrameTransforms { transforms }
}

fn transform(child: &str, p: &h2r_sim::math::Pose, t: u64) -> fx::FrameTransform {
    let fx::Pose { position, orientation } = pose(p);
    fx::FrameTransform {
        timestamp: Some(timestamp(t)),
        parent_frame_id: "world".into(),
        child_frame_id: child.into(),
        translation: position,
        rotation: orientation,
    }
}

fn cloud(c: &PointCloud, t: u64) -> fx::PointCloud {
    let mut data = Vec::with_capacity(c.points.len() * POINT_STRIDE);
    for (p, l) in c.points.iter().zip(&c.labels) {
        for v in p {
            data.extend_from_slice(&v.to_le_bytes());
        }
        data.push(*l);
    }
    let field = |name: &str, offset: u32, ty: fx::packed_element_field::NumericType| fx::PackedElementField {
        name: name.into(),
        offset,
        r#type: ty as i32,
    };
    use fx::packed_element_field::NumericType::{Float32, Uint8};
    fx::PointCloud {
        timestamp: Some(timestamp(t)),
        frame_id: Link::Hand.name().into(),
        pose: Some(pose(&h2r_sim::math::Pose::identity())),
        point_stride: POINT_STRIDE as u32,
        fields: vec![
            field("x", 0, Float32),
            field("y", 4, Float32),
            field("z", 8, Float32),
            field("label", 12, Uint8),
        ],
        data,
    }
}

fn state(seed: u64, s: &Step, t: u64) -> h2rpb::RobotState {
    h2rpb::RobotState {
        timestamp: Some(timestamp(t)),
        seed,
        step: s.step,
        time_s: s.time_s,
        frame: s.frame,
        phase: phase_to_pb(s.phase) as i32,
        joints: s.joints.to_vec(),
        ee_pose: Some(pose(&s.ee_pose)),
        object_pose: Some(pose(&s.object_pose)),
        hand_pose: Some(pose(&s.hand_pose)),
    }
}

fn action(seed: u64, s: &Step, t: u64) -> h2rpb::ExpertAction {
    h2rpb::ExpertAction {
        timestamp: Some(timestamp(t)),
        seed,
        step: s.step,
        ee_delta: s.ee_delta.to_vec(),
        joint_targets: s.joint_targets.to_vec(),
        close_gripper: s.close_gripper,
        motion: s.motion.clone(),
    }
}

fn color(r: f64, g: f64, b: f64, a: f64) -> Option<fx::Color> {
    Some(fx::Color { r, g, b, a })
}

fn triangles(mesh: &Mesh, c: Option<fx::Color>) -> fx::TriangleListPrimitive {
    fx::TriangleListPrimitive {
        pose: Some(pose(&h2r_sim::math::Pose::identity())),
        points: mesh.vertices.iter().map(|p| fx::Point3 { x: p.x, y: p.y, z: p.z }).collect(),
        color: c,
        colors: vec![],
        indices: mesh.triangles.iter().flatten().copied().collect(),
    }
}

fn entity(id: &str, frame: &str, t: u64) -> fx::SceneEntity {
    fx::SceneEntity {
        timestamp: Some(timestamp(t)),
        frame_id: frame.into(),
        id: id.into(),
        frame_locked: true,
        ..Default::default()
    }
}

/// Grid of the robot's display vertices (m): 1/4096, a quarter of a millimetre. A vertex on
/// it is a double whose low mantissa bits are zero, which zstd compresses: a one-episode
/// shard is 17 % smaller than with the hulls' own coordinates.
const ROBOT_GRID: f64 = 4096.0;

/// The robot's links as the simulator sees them, the same in every episode: the convex hulls
/// the physics uses (a small fraction of the full collision meshes' bytes, in every episode),
/// for display only (nothing reads them back).
static ROBOT_ENTITIES: LazyLock<Vec<(String, fx::TriangleListPrimitive)>> = LazyLock::new(|| {
    let snap = |v: f32| (f64::from(v) * ROBOT_GRID).round() / ROBOT_GRID;
    Link::ALL
        .iter()
        .filter_map(|l| {
            let (points, tris) = robot::link_hull(*l)?.to_trimesh();
            let mesh = Mesh {
                vertices: points.iter().map(|p| Point3::new(snap(p.x), snap(p.y), snap(p.z))).collect(),
                triangles: tris,
            };
            Some((l.name().to_string(), triangles(&mesh, color(0.9, 0.9, 0.92, 1.0))))
        })
        .collect()
});

/// Entity ids of the scene update that carry the episode's own geometry.
pub const OBJECT_ENTITY: &str = "object";
pub const HAND_ENTITY: &str = "human_hand";

/// The episode's scene: the table, the object and the hand, and the robot's links if `robot`.
/// With the robot, the update replaces everything the previous episode showed; without, only
/// the previous object and hand (the robot stays as the shard's first episode drew it).
fn scene_update(e: &Episode, t: u64, robot: bool) -> fx::SceneUpdate {
    let mut entities = Vec::new();
    let mut table = entity("table", "world", t);
    table.cubes.push(fx::CubePrimitive {
        pose: Some(pose(&h2r_sim::math::Pose::translation(0.61, 0.28, 0.92 - 0.015))),
        size: Some(fx::Vector3 { x: 1.2, y: 1.5, z: 0.03 }),
        color: color(0.55, 0.42, 0.3, 1.0),
    });
    entities.push(table);
    if let Some(g) = &e.geometry {
        let mut o = entity(OBJECT_ENTITY, "object", t);
        o.triangles.push(triangles(&g.object, color(0.2, 0.5, 0.9, 1.0)));
        entities.push(o);
        let mut h = entity(HAND_ENTITY, "human_hand", t);
        h.triangles.push(triangles(&g.hand, color(0.95, 0.75, 0.6, 1.0)));
        entities.push(h);
    }
    if robot {
        for (frame, tri) in ROBOT_ENTITIES.iter() {
            let mut r = entity(&format!("robot/{frame}"), frame, t);
            r.triangles.push(tri.clone());
            entities.push(r);
        }
    }
    let deletion = |r#type: fx::scene_entity_deletion::Type, id: &str| fx::SceneEntityDeletion {
        timestamp: Some(timestamp(t)),
        r#type: r#type as i32,
        id: id.into(),
    };
    use fx::scene_entity_deletion::Type::{All, MatchingId};
    let deletions = if robot {
        vec![deletion(All, "")]
    } else {
        vec![deletion(MatchingId, OBJECT_ENTITY), deletion(MatchingId, HAND_ENTITY)]
    };
    fx::SceneUpdate { deletions, entities }
}

/// A mesh back from a triangle-list primitive.
pub fn mesh_of(t: &fx::TriangleListPrimitive) -> Mesh {
    Mesh {
        vertices: t.points.iter().map(|p| Point3::new(p.x, p.y, p.z)).collect(),
        triangles: t.indices.chunks_exact(3).map(|c| [c[0], c[1], c[2]]).collect(),
    }
}

/// The cloud back from Foxglove's packed layout; `None` when the layout is not h2r's.
pub fn cloud_of(c: &fx::PointCloud) -> Option<PointCloud> {
    if c.point_stride as usize != POINT_STRIDE || !c.data.len().is_multiple_of(POINT_STRIDE) {
        return None;
    }
    let n = c.data.len() / POINT_STRIDE;
    let mut points = Vec::with_capacity(n);
    let mut labels = Vec::with_capacity(n);
    for p in c.data.chunks_exact(POINT_STRIDE) {
        let f = |i: usize| f32::from_le_bytes(p[i..i + 4].try_into().expect("4 bytes"));
        points.push([f(0), f(4), f(8)]);
        labels.push(p[12]);
    }
    Some(PointCloud { points, labels })
}

pub use pb::from_pose;
