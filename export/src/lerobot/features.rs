//! What a LeRobot frame holds: each feature's name, dtype, shape and axis names, as
//! `meta/info.json` declares them and as the data files' Arrow schema stores them.

use std::sync::Arc;

use arrow_schema::{DataType, Field, Schema};
use serde::Serialize;

/// The element type of a feature (LeRobot's `dtype`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Dtype {
    Float32,
    Int64,
    Int8,
}

impl Dtype {
    fn arrow(self) -> DataType {
        match self {
            Dtype::Float32 => DataType::Float32,
            Dtype::Int64 => DataType::Int64,
            Dtype::Int8 => DataType::Int8,
        }
    }
}

/// One feature of `meta/info.json`.
#[derive(Clone, Debug, Serialize)]
pub struct Feature {
    #[serde(skip)]
    pub name: &'static str,
    pub dtype: Dtype,
    pub shape: Vec<usize>,
    /// The names of a vector's components (`null` for scalars and the point cloud).
    pub names: Option<Vec<String>>,
    /// Whether the first axis is an unordered set (the cloud's points): statistics reduce
    /// over it as well as over frames.
    #[serde(skip)]
    pub unordered: bool,
}

impl Feature {
    fn new(name: &'static str, dtype: Dtype, shape: &[usize], names: Option<Vec<String>>) -> Feature {
        Feature { name, dtype, shape: shape.to_vec(), names, unordered: false }
    }

    fn unordered(self) -> Feature {
        Feature { unordered: true, ..self }
    }

    /// Numbers per frame.
    pub fn width(&self) -> usize {
        self.shape.iter().product()
    }

    /// Shape `[1]` is a plain column; `[n]` a fixed-size list; `[n, m]` a list of lists (what
    /// `datasets` reads as `Sequence`, and casts to `Array2D` when LeRobot names that type).
    pub fn arrow(&self) -> Field {
        let mut t = self.dtype.arrow();
        if self.shape != [1] {
            for &d in self.shape.iter().rev() {
                t = DataType::FixedSizeList(Arc::new(Field::new("item", t, true)), d as i32);
            }
        }
        Field::new(self.name, t, true)
    }
}

/// The Panda's 7 arm joints and 2 fingers, in the order `/robot/state` records them.
pub const JOINTS: [&str; 9] = [
    "panda_joint1",
    "panda_joint2",
    "panda_joint3",
    "panda_joint4",
    "panda_joint5",
    "panda_joint6",
    "panda_joint7",
    "panda_finger_joint1",
    "panda_finger_joint2",
];

fn names(n: &[&str]) -> Option<Vec<String>> {
    Some(n.iter().map(|s| s.to_string()).collect())
}

/// Position then unit quaternion (x, y, z, w), in the world frame.
fn pose() -> Option<Vec<String>> {
    names(&["x", "y", "z", "qx", "qy", "qz", "qw"])
}

/// Every feature of an export, in column order: h2r's, then LeRobot's five bookkeeping
/// columns. `points`: the cloud's size, or `None` for an export without clouds.
pub fn all(points: Option<usize>) -> Vec<Feature> {
    let mut f = vec![
        Feature::new("observation.state", Dtype::Float32, &[9], names(&JOINTS)),
        Feature::new("observation.ee_pose", Dtype::Float32, &[7], pose()),
        Feature::new("observation.object_pose", Dtype::Float32, &[7], pose()),
        Feature::new("observation.hand_pose", Dtype::Float32, &[7], pose()),
        Feature::new(
            "action",
            Dtype::Float32,
            &[7],
            names(&["dx", "dy", "dz", "droll", "dpitch", "dyaw", "gripper"]),
        ),
        Feature::new("action.joint_targets", Dtype::Float32, &[9], names(&JOINTS)),
    ];
    if let Some(n) = points {
        f.push(Feature::new("observation.points", Dtype::Float32, &[n, 3], None).unordered());
        f.push(Feature::new("observation.point_labels", Dtype::Int8, &[n], None).unordered());
    }
    f.push(Feature::new("timestamp", Dtype::Float32, &[1], None));
    for name in ["frame_index", "episode_index", "index", "task_index"] {
        f.push(Feature::new(name, Dtype::Int64, &[1], None));
    }
    f
}

pub fn schema(features: &[Feature]) -> Arc<Schema> {
    Arc::new(Schema::new(features.iter().map(Feature::arrow).collect::<Vec<_>>()))
}
