//! One episode's frames as columns, in the order of [`super::features::all`].

use std::sync::Arc;

use arrow_array::{ArrayRef, FixedSizeListArray, Float32Array, Int8Array, Int64Array, RecordBatch};
use arrow_schema::{ArrowError, DataType, Schema};
use h2r_storage::record::{Episode, Step};

use super::features::Feature;
use h2r_sim::math::Pose;

/// A column's numbers, flat (frames times the feature's width).
pub enum Values {
    F32(Vec<f32>),
    I64(Vec<i64>),
    I8(Vec<i8>),
}

/// An episode's frames, before its place in the dataset is known.
pub struct Frames {
    pub len: usize,
    /// The columns in feature order: h2r's, then LeRobot's five bookkeeping ones once
    /// [`Frames::place`] has appended them.
    pub columns: Vec<Values>,
    /// Per frame: whether the camera had seen anything yet (an empty cloud is written as zeros
    /// labelled -1, and left out of the statistics).
    pub seen: Vec<bool>,
}

/// The label of a cloud slot that holds no point (the camera had seen nothing yet).
pub const NO_POINT: i8 = -1;

fn pose(p: &Pose, out: &mut Vec<f32>) {
    let t = p.translation.vector;
    let q = p.rotation.quaternion();
    out.extend([t.x, t.y, t.z, q.i, q.j, q.k, q.w].map(|v| v as f32));
}

/// The frames of `ep`; `points` is the cloud size when clouds are exported. Every recorded
/// step is a frame, from the first action step to the end of the retreat.
pub fn of_episode(ep: &Episode, points: Option<usize>) -> Result<Frames, String> {
    let n = ep.steps.len();
    let mut f32s: Vec<Vec<f32>> = [9, 7, 7, 7, 7, 9].iter().map(|w| Vec::with_capacity(n * w)).collect();
    let mut cloud = Vec::with_capacity(points.map_or(0, |p| n * p * 3));
    let mut labels = Vec::with_capacity(points.map_or(0, |p| n * p));
    let mut seen = Vec::with_capacity(n);
    for s in &ep.steps {
        let Step { joints, ee_pose, object_pose, hand_pose, ee_delta, joint_targets, close_gripper, .. } = s;
        f32s[0].extend(joints.map(|v| v as f32));
        pose(ee_pose, &mut f32s[1]);
        pose(object_pose, &mut f32s[2]);
        pose(hand_pose, &mut f32s[3]);
        f32s[4].extend(ee_delta.map(|v| v as f32));
        f32s[4].push(if *close_gripper { 1.0 } else { 0.0 });
        f32s[5].extend(joint_targets.map(|v| v as f32));
        seen.push(!s.cloud.is_empty());
        if let Some(p) = points {
            if s.cloud.is_empty() {
                cloud.resize(cloud.len() + p * 3, 0.0);
                labels.resize(labels.len() + p, NO_POINT);
            } else if s.cloud.len() != p {
                return Err(format!("step {} has {} points, not {p}", s.step, s.cloud.len()));
            } else {
                cloud.extend(s.cloud.points.iter().flatten());
                labels.extend(s.cloud.labels.iter().map(|&l| l as i8));
            }
        }
    }
    let mut columns: Vec<Values> = f32s.into_iter().map(Values::F32).collect();
    if points.is_some() {
        columns.push(Values::F32(cloud));
        columns.push(Values::I8(labels));
    }
    Ok(Frames { len: n, columns, seen })
}

/// Where an episode lands in the dataset.
pub struct Placement {
    pub episode_index: i64,
    /// The dataset-wide index of its first frame.
    pub first: i64,
    /// Seconds between frames.
    pub dt: f64,
}

impl Frames {
    /// Appends LeRobot's bookkeeping columns: timestamp, frame_index, episode_index, index and
    /// task_index (one task).
    pub fn place(mut self, at: &Placement) -> Frames {
        let k = 0..self.len as i64;
        self.columns.extend([
            Values::F32(k.clone().map(|i| (i as f64 * at.dt) as f32).collect()),
            Values::I64(k.clone().collect()),
            Values::I64(vec![at.episode_index; self.len]),
            Values::I64(k.map(|i| at.first + i).collect()),
            Values::I64(vec![0; self.len]),
        ]);
        self
    }

    /// The placed frames as one record batch of `schema` (built from `features`).
    pub fn into_batch(self, features: &[Feature], schema: &Arc<Schema>) -> Result<RecordBatch, ArrowError> {
        let columns: Vec<ArrayRef> =
            self.columns.into_iter().zip(features).map(|(v, f)| array(v, f)).collect::<Result<_, _>>()?;
        RecordBatch::try_new(schema.clone(), columns)
    }
}

fn array(v: Values, f: &Feature) -> Result<ArrayRef, ArrowError> {
    let mut a: ArrayRef = match v {
        Values::F32(x) => Arc::new(Float32Array::from(x)),
        Values::I64(x) => Arc::new(Int64Array::from(x)),
        Values::I8(x) => Arc::new(Int8Array::from(x)),
    };
    // The list levels from the outermost in; wrapped from the innermost out.
    let mut levels = Vec::new();
    let mut t = f.arrow().data_type().clone();
    while let DataType::FixedSizeList(item, size) = t {
        t = item.data_type().clone();
        levels.push((item, size));
    }
    for (item, size) in levels.into_iter().rev() {
        a = Arc::new(FixedSizeListArray::try_new(item, size, a, None)?);
    }
    Ok(a)
}
