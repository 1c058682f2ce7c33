//! The boundary between the domain (nalgebra, f64) and parry3d/rapier3d (glam, f32).
//!
//! Everything that hands geometry to parry goes through here, so the precision change happens
//! in one place.

use nalgebra::{Point3, Vector3};
use parry3d::math::{Pose as PPose, Rot3, Vector as PVec};
use parry3d::shape::{Compound, ConvexPolyhedron, SharedShape, TriMesh};

use crate::math::Pose;
use crate::mesh::{ConvexPart, Mesh};

pub fn vec(v: &Vector3<f64>) -> PVec {
    PVec::new(v.x as f32, v.y as f32, v.z as f32)
}

pub fn point(p: &Point3<f64>) -> PVec {
    PVec::new(p.x as f32, p.y as f32, p.z as f32)
}

pub fn from_vec(v: PVec) -> Vector3<f64> {
    Vector3::new(v.x as f64, v.y as f64, v.z as f64)
}

pub fn pose(p: &Pose) -> PPose {
    let q = p.rotation.quaternion();
    let r = Rot3::from_xyzw(q.i as f32, q.j as f32, q.k as f32, q.w as f32).normalize();
    PPose::from_parts(vec(&p.translation.vector), r)
}

/// The mesh as a parry triangle mesh, or `None` when it has no triangles.
pub fn trimesh(mesh: &Mesh) -> Option<TriMesh> {
    let v = mesh.vertices.iter().map(point).collect();
    TriMesh::new(v, mesh.triangles.clone()).ok()
}

/// One convex collider per part; parts whose hull is degenerate are skipped.
pub fn convex_parts(parts: &[ConvexPart]) -> Vec<ConvexPolyhedron> {
    parts
        .iter()
        .filter_map(|p| {
            let pts: Vec<PVec> = p.points.iter().map(point).collect();
            ConvexPolyhedron::from_convex_hull(&pts)
        })
        .collect()
}

/// The parts as one compound shape in the object frame.
pub fn compound(parts: &[ConvexPart]) -> Option<Compound> {
    let shapes: Vec<(PPose, SharedShape)> =
        convex_parts(parts).into_iter().map(|c| (PPose::IDENTITY, SharedShape::new(c))).collect();
    if shapes.is_empty() { None } else { Some(Compound::new(shapes)) }
}

pub fn from_pose(p: &PPose) -> Pose {
    let q = p.rotation;
    Pose::from_parts(
        nalgebra::Translation3::new(p.translation.x as f64, p.translation.y as f64, p.translation.z as f64),
        nalgebra::UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(
            q.w as f64, q.x as f64, q.y as f64, q.z as f64,
        )),
    )
}
