//! The object library: procedural objects that are a pure function of their index, and
//! object sets built from the user's own meshes.

use nalgebra::{Point3, Vector3};
use rand::Rng;
use serde::{Deserialize, Serialize};

use crate::mesh::{ConvexPart, Mesh};
use crate::rng;

/// The procedural families; `Imported` marks a user mesh.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Family {
    Box,
    Cylinder,
    Ellipsoid,
    Capsule,
    Bottle,
    Mug,
    Superquadric,
    ConvexHull,
    Imported,
}

impl Family {
    pub const PROCEDURAL: [Family; 8] = [
        Family::Box,
        Family::Cylinder,
        Family::Ellipsoid,
        Family::Capsule,
        Family::Bottle,
        Family::Mug,
        Family::Superquadric,
        Family::ConvexHull,
    ];

    pub fn name(self) -> &'static str {
        match self {
            Family::Box => "box",
            Family::Cylinder => "cylinder",
            Family::Ellipsoid => "ellipsoid",
            Family::Capsule => "capsule",
            Family::Bottle => "bottle",
            Family::Mug => "mug",
            Family::Superquadric => "superquadric",
            Family::ConvexHull => "convex_hull",
            Family::Imported => "imported",
        }
    }

    pub fn parse(s: &str) -> Option<Family> {
        Family::PROCEDURAL.into_iter().chain([Family::Imported]).find(|f| f.name() == s)
    }
}

/// One graspable object, in its own frame: origin at the centre of mass.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct Object {
    pub index: u64,
    pub family: Family,
    pub name: String,
    /// Extents of the axis-aligned bounding box in the object frame.
    pub dimensions: Vector3<f64>,
    pub mass: f64,
    pub friction: f64,
    pub mesh: Mesh,
    pub parts: Vec<ConvexPart>,
}

impl Object {
    /// Half the smallest box extent: the object fits a 0.08 m gripper across that axis.
    pub fn min_width(&self) -> f64 {
        self.dimensions.min()
    }

    /// The radius of the smallest origin-centred ball that holds the mesh.
    pub fn bounding_radius(&self) -> f64 {
        self.mesh.vertices.iter().map(|v| v.coords.norm()).fold(0.0, f64::max)
    }

    /// Up to `n` surface points, spread evenly over the vertex list (deterministic).
    pub fn surface_points(&self, n: usize) -> Vec<Point3<f64>> {
        let v = &self.mesh.vertices;
        if v.len() <= n {
            return v.clone();
        }
        (0..n).map(|i| v[i * v.len() / n]).collect()
    }

    /// Moves the frame to the centre of mass and fills in dimensions and mass.
    fn finish(mut self, density: f64) -> Object {
        let props = self.mesh.properties();
        let shift = -props.centroid.coords;
        self.mesh.translate(&shift);
        for p in &mut self.parts {
            for q in &mut p.points {
                *q += shift;
            }
        }
        self.dimensions = props.aabb_max - props.aabb_min;
        self.mass = (props.volume.abs() * density).clamp(0.03, 1.2);
        self
    }
}

/// Bounds on procedural sizes; every object has at least one extent under this opening.
pub const MAX_GRASP_WIDTH: f64 = 0.08;

/// Builds procedural object `index`. A pure function: the same index gives the same object.
pub fn procedural(index: u64) -> Object {
    let mut r = rng::stream("object", &[index]);
    let family = Family::PROCEDURAL[r.random_range(0..Family::PROCEDURAL.len())];
    let density: f64 = r.random_range(150.0..=900.0);
    let friction: f64 = r.random_range(0.5..=1.0);
    let (mesh, parts) = match family {
        Family::Box => {
            let h = Vector3::new(
                r.random_range(0.015..=0.035),
                r.random_range(0.02..=0.06),
                r.random_range(0.025..=0.10),
            );
            let m = Mesh::cuboid(h);
            let p = vec![ConvexPart { points: m.vertices.clone() }];
            (m, p)
        }
        Family::Cylinder => {
            let rad = r.random_range(0.015..=0.035);
            let hh = r.random_range(0.025..=0.10);
            lathe_object(&[(rad, -hh), (rad, hh)], 32)
        }
        Family::Ellipsoid => {
            let a = Vector3::new(
                r.random_range(0.015..=0.035),
                r.random_range(0.02..=0.05),
                r.random_range(0.025..=0.08),
            );
            let m = Mesh::parametric(16, 24, |u, v| {
                Point3::new(a.x * u.sin() * v.cos(), a.y * u.sin() * v.sin(), -a.z * u.cos())
            });
            let p = vec![ConvexPart { points: m.vertices.clone() }];
            (m, p)
        }
        Family::Capsule => {
            let rad = r.random_range(0.015..=0.03);
            let hh = r.random_range(0.02..=0.08);
            let mut profile = vec![(0.0, -hh - rad)];
            for k in 1..8 {
                let a = std::f64::consts::FRAC_PI_2 * k as f64 / 8.0;
                profile.push((rad * a.sin(), -hh - rad * a.cos()));
            }
            for k in 0..8 {
                let a = std::f64::consts::FRAC_PI_2 * k as f64 / 8.0;
                profile.push((rad * a.cos(), hh + rad * a.sin()));
            }
            profile.push((0.0, hh + rad));
            let m = Mesh::lathe(&profile, 24);
            let p = vec![ConvexPart { points: m.vertices.clone() }];
            (m, p)
        }
        Family::Bottle => {
            let body_r = r.random_range(0.022..=0.036);
            let body_h = r.random_range(0.08..=0.16);
            let neck_r = r.random_range(0.009..=0.015);
            let neck_h = r.random_range(0.025..=0.06);
            let shoulder = r.random_range(0.02..=0.04);
            let z0 = -(body_h + shoulder + neck_h) / 2.0;
            let mut profile = vec![(body_r * 0.92, z0), (body_r, z0 + 0.006), (body_r, z0 + body_h)];
            for k in 1..=4 {
                let s = k as f64 / 4.0;
                let rad = body_r + (neck_r - body_r) * (0.5 - 0.5 * (std::f64::consts::PI * s).cos());
                profile.push((rad, z0 + body_h + shoulder * s));
            }
            profile.push((neck_r, z0 + body_h + shoulder + neck_h));
            lathe_object(&profile, 24)
        }
        Family::Mug => mug(&mut r),
        Family::Superquadric => {
            let a = Vector3::new(
                r.random_range(0.015..=0.035),
                r.random_range(0.02..=0.05),
                r.random_range(0.025..=0.08),
            );
            let e1: f64 = r.random_range(0.3..=1.6);
            let e2: f64 = r.random_range(0.3..=1.6);
            // Signed power keeps the octant of the ellipsoid parametrisation.
            let sp = |x: f64, e: f64| x.signum() * x.abs().powf(e);
            let m = Mesh::parametric(20, 28, |u, v| {
                let lat = u - std::f64::consts::FRAC_PI_2;
                Point3::new(
                    a.x * sp(lat.cos(), e1) * sp(v.cos(), e2),
                    a.y * sp(lat.cos(), e1) * sp(v.sin(), e2),
                    a.z * sp(lat.sin(), e1),
                )
            });
            // Exponents below 2 keep the superquadric convex: one part.
            let p = vec![ConvexPart { points: m.vertices.clone() }];
            (m, p)
        }
        Family::ConvexHull => {
            let a = Vector3::new(
                r.random_range(0.015..=0.035),
                r.random_range(0.02..=0.05),
                r.random_range(0.025..=0.08),
            );
            let n = r.random_range(14..=28);
            let pts: Vec<Point3<f64>> = (0..n)
                .map(|_| {
                    let d = crate::math::random_unit_vector(&mut r);
                    let s: f64 = r.random_range(0.75..=1.0);
                    Point3::from(d.component_mul(&a) * s)
                })
                .collect();
            let m = hull_mesh(&pts);
            let p = vec![ConvexPart { points: m.vertices.clone() }];
            (m, p)
        }
        Family::Imported => unreachable!("not a procedural family"),
    };
    Object {
        index,
        family,
        name: format!("{}_{index}", family.name()),
        dimensions: Vector3::zeros(),
        mass: 0.0,
        friction,
        mesh,
        parts,
    }
    .finish(density)
}

/// A surface of revolution whose physics parts are the frusta between consecutive rings.
fn lathe_object(profile: &[(f64, f64)], segments: usize) -> (Mesh, Vec<ConvexPart>) {
    let mesh = Mesh::lathe(profile, segments);
    let ring = |(rad, z): (f64, f64)| -> Vec<Point3<f64>> {
        (0..segments)
            .map(|k| {
                let a = std::f64::consts::TAU * k as f64 / segments as f64;
                Point3::new(rad * a.cos(), rad * a.sin(), z)
            })
            .collect()
    };
    let parts = profile
        .windows(2)
        .map(|w| {
            let mut pts = ring(w[0]);
            pts.extend(ring(w[1]));
            ConvexPart { points: pts }
        })
        .collect();
    (mesh, parts)
}

fn mug<R: Rng>(r: &mut R) -> (Mesh, Vec<ConvexPart>) {
    let rad = r.random_range(0.026..=0.037);
    let hh = r.random_range(0.035..=0.055);
    let (mut mesh, mut parts) = lathe_object(&[(rad, -hh), (rad, hh)], 32);
    // The handle: a tube along a half ellipse on the +x side, its ends sunk into the wall.
    let reach = r.random_range(0.02..=0.03);
    let half_span = hh * r.random_range(0.55..=0.8);
    let tube_r = r.random_range(0.005..=0.007);
    let path: Vec<Point3<f64>> = (0..=8)
        .map(|k| {
            let a = std::f64::consts::PI * k as f64 / 8.0;
            Point3::new(rad - tube_r + reach * a.sin(), 0.0, half_span * a.cos())
        })
        .collect();
    mesh.append(&Mesh::tube(&path, tube_r, 10));
    // Physics: one box-ish hull per handle segment.
    for w in path.windows(2) {
        let mut pts = Vec::with_capacity(16);
        for c in w {
            for (dx, dy, dz) in [(1., 1., 1.), (1., -1., 1.), (-1., 1., 1.), (-1., -1., 1.)] {
                pts.push(c + Vector3::new(dx * tube_r, dy * tube_r, dz * 0.0));
                pts.push(c + Vector3::new(0.0, dy * tube_r, dx * tube_r));
            }
        }
        parts.push(ConvexPart { points: pts });
    }
    (mesh, parts)
}

/// The convex hull of points as a mesh (parry's quickhull).
pub fn hull_mesh(points: &[Point3<f64>]) -> Mesh {
    let pts: Vec<_> = points.iter().map(crate::geometry::point).collect();
    let (v, t) = parry3d::transformation::convex_hull(&pts);
    Mesh {
        vertices: v.into_iter().map(|p| Point3::new(p.x as f64, p.y as f64, p.z as f64)).collect(),
        triangles: t,
    }
}

/// How to scale imported meshes: each object's largest extent is drawn from this range.
#[derive(Clone, Copy, Debug, Serialize, Deserialize)]
pub struct SizeRange {
    pub min: f64,
    pub max: f64,
}

impl Default for SizeRange {
    fn default() -> Self {
        SizeRange { min: 0.08, max: 0.2 }
    }
}

/// A user mesh before scaling, with the name of the file it came from.
#[derive(Clone, Debug)]
pub struct SourceMesh {
    pub name: String,
    pub mesh: Mesh,
    pub parts: Vec<ConvexPart>,
}

/// Where a preset's objects come from.
#[derive(Clone, Debug)]
pub enum ObjectSource {
    Procedural,
    Meshes { meshes: Vec<SourceMesh>, size: SizeRange },
}

impl ObjectSource {
    /// Object `index` of this source (meshes are reused cyclically, each time rescaled).
    pub fn object(&self, index: u64) -> Object {
        match self {
            ObjectSource::Procedural => procedural(index),
            ObjectSource::Meshes { meshes, size } => {
                let src = &meshes[(index % meshes.len() as u64) as usize];
                let mut r = rng::stream("imported-object", &[index]);
                let target = r.random_range(size.min..=size.max);
                let (lo, hi) = src.mesh.bounds();
                let s = target / (hi - lo).max().max(1e-9);
                let mut mesh = src.mesh.clone();
                mesh.scale(s);
                let parts = src
                    .parts
                    .iter()
                    .map(|p| ConvexPart { points: p.points.iter().map(|q| q * s).collect() })
                    .collect();
                Object {
                    index,
                    family: Family::Imported,
                    name: src.name.clone(),
                    dimensions: Vector3::zeros(),
                    mass: 0.0,
                    friction: r.random_range(0.5..=1.0),
                    mesh,
                    parts,
                }
                .finish(r.random_range(150.0..=900.0))
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_family_appears_and_is_graspable() {
        let mut seen = std::collections::HashSet::new();
        for i in 0..400 {
            let o = procedural(i);
            seen.insert(o.family);
            assert!(o.min_width() < MAX_GRASP_WIDTH, "{} too wide: {:?}", o.name, o.dimensions);
            assert!(o.mass > 0.0 && o.mass <= 1.2);
            assert!((0.5..=1.0).contains(&o.friction));
            let p = o.mesh.properties();
            assert!(p.volume > 0.0, "{} has inward-facing triangles", o.name);
            assert!(p.centroid.coords.norm() < 1e-9, "{} frame not at its centroid", o.name);
            assert!(!o.parts.is_empty());
        }
        assert_eq!(seen.len(), Family::PROCEDURAL.len());
    }

    #[test]
    fn objects_are_pure_functions_of_the_index() {
        for i in [0, 1, 77, 123_456] {
            let a = procedural(i);
            let b = procedural(i);
            assert_eq!(a.mesh, b.mesh);
            assert_eq!(a.mass, b.mass);
        }
        assert_ne!(procedural(1).mesh, procedural(2).mesh);
    }

    #[test]
    fn meshes_are_closed_manifolds_for_parry() {
        for i in 0..64 {
            let o = procedural(i);
            let tm = crate::geometry::trimesh(&o.mesh).expect("mesh");
            assert!(tm.num_triangles() > 0);
            assert!(crate::geometry::compound(&o.parts).is_some(), "{}", o.name);
        }
    }

    #[test]
    fn imported_meshes_are_scaled_into_range() {
        let src = SourceMesh {
            name: "cube.obj".into(),
            mesh: Mesh::cuboid(Vector3::new(1.0, 2.0, 3.0)),
            parts: vec![ConvexPart { points: Mesh::cuboid(Vector3::new(1.0, 2.0, 3.0)).vertices }],
        };
        let size = SizeRange { min: 0.1, max: 0.15 };
        let set = ObjectSource::Meshes { meshes: vec![src], size };
        for i in 0..20 {
            let o = set.object(i);
            let m = o.dimensions.max();
            assert!((0.1 - 1e-9..=0.15 + 1e-9).contains(&m), "{m}");
            assert_eq!(o.family, Family::Imported);
        }
    }
}
