//! Triangle meshes in double precision, and the builders the object library uses.
//!
//! A [`Mesh`] is the surface (for ray casting, export and hand placement); a [`ConvexPart`]
//! is a point set whose convex hull is one physics collider.

use nalgebra::{Point3, Vector3};
use serde::{Deserialize, Serialize};

/// An indexed triangle mesh, counter-clockwise triangles seen from outside.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Mesh {
    pub vertices: Vec<Point3<f64>>,
    pub triangles: Vec<[u32; 3]>,
}

/// A convex piece of an object, given by the points whose hull it is.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ConvexPart {
    pub points: Vec<Point3<f64>>,
}

/// Volume, centre of mass and axis-aligned bounds of a closed mesh.
#[derive(Clone, Copy, Debug)]
pub struct MeshProperties {
    pub volume: f64,
    pub centroid: Point3<f64>,
    pub aabb_min: Point3<f64>,
    pub aabb_max: Point3<f64>,
}

impl Mesh {
    /// Appends another mesh (its own connected component).
    pub fn append(&mut self, other: &Mesh) {
        let base = self.vertices.len() as u32;
        self.vertices.extend_from_slice(&other.vertices);
        self.triangles.extend(other.triangles.iter().map(|t| [t[0] + base, t[1] + base, t[2] + base]));
    }

    pub fn translate(&mut self, d: &Vector3<f64>) {
        for v in &mut self.vertices {
            *v += d;
        }
    }

    pub fn scale(&mut self, s: f64) {
        for v in &mut self.vertices {
            v.coords *= s;
        }
    }

    /// Signed volume and centroid by the divergence theorem (tetrahedra from the origin).
    pub fn properties(&self) -> MeshProperties {
        let mut vol = 0.0;
        let mut c = Vector3::zeros();
        for t in &self.triangles {
            let a = self.vertices[t[0] as usize].coords;
            let b = self.vertices[t[1] as usize].coords;
            let d = self.vertices[t[2] as usize].coords;
            let v6 = a.dot(&b.cross(&d));
            vol += v6;
            c += (a + b + d) * v6;
        }
        let volume = vol / 6.0;
        let centroid = if vol.abs() > 1e-18 { Point3::from(c / (4.0 * vol)) } else { self.vertex_mean() };
        let (aabb_min, aabb_max) = self.bounds();
        MeshProperties { volume, centroid, aabb_min, aabb_max }
    }

    fn vertex_mean(&self) -> Point3<f64> {
        let n = self.vertices.len().max(1) as f64;
        Point3::from(self.vertices.iter().fold(Vector3::zeros(), |a, v| a + v.coords) / n)
    }

    pub fn bounds(&self) -> (Point3<f64>, Point3<f64>) {
        let mut lo = Point3::new(f64::INFINITY, f64::INFINITY, f64::INFINITY);
        let mut hi = Point3::new(f64::NEG_INFINITY, f64::NEG_INFINITY, f64::NEG_INFINITY);
        for v in &self.vertices {
            lo = lo.inf(v);
            hi = hi.sup(v);
        }
        (lo, hi)
    }

    /// A box centred at the origin with the given half extents.
    pub fn cuboid(h: Vector3<f64>) -> Mesh {
        let vertices = (0..8)
            .map(|i| {
                Point3::new(
                    if i & 1 == 0 { -h.x } else { h.x },
                    if i & 2 == 0 { -h.y } else { h.y },
                    if i & 4 == 0 { -h.z } else { h.z },
                )
            })
            .collect();
        // Two triangles per face, wound outwards.
        let triangles = vec![
            [0, 2, 3],
            [0, 3, 1], // -z
            [4, 5, 7],
            [4, 7, 6], // +z
            [0, 1, 5],
            [0, 5, 4], // -y
            [2, 6, 7],
            [2, 7, 3], // +y
            [0, 4, 6],
            [0, 6, 2], // -x
            [1, 3, 7],
            [1, 7, 5], // +x
        ];
        Mesh { vertices, triangles }
    }

    /// A surface of revolution about z from a profile of `(radius, z)` pairs with increasing
    /// z. An end whose radius is zero becomes a pole; otherwise it is closed by a flat cap.
    pub fn lathe(profile: &[(f64, f64)], segments: usize) -> Mesh {
        let mut m = Mesh::default();
        let mut rings: Vec<Ring> = Vec::with_capacity(profile.len());
        for &(r, z) in profile {
            if r <= 1e-12 {
                m.vertices.push(Point3::new(0.0, 0.0, z));
                rings.push(Ring::Pole(m.vertices.len() as u32 - 1));
            } else {
                let start = m.vertices.len() as u32;
                for k in 0..segments {
                    let a = std::f64::consts::TAU * k as f64 / segments as f64;
                    m.vertices.push(Point3::new(r * a.cos(), r * a.sin(), z));
                }
                rings.push(Ring::Circle(start));
            }
        }
        let s = segments as u32;
        for w in rings.windows(2) {
            match (w[0], w[1]) {
                (Ring::Circle(a), Ring::Circle(b)) => {
                    for k in 0..s {
                        let k1 = (k + 1) % s;
                        m.triangles.push([a + k, a + k1, b + k1]);
                        m.triangles.push([a + k, b + k1, b + k]);
                    }
                }
                (Ring::Pole(p), Ring::Circle(b)) => {
                    for k in 0..s {
                        m.triangles.push([p, b + (k + 1) % s, b + k]);
                    }
                }
                (Ring::Circle(a), Ring::Pole(p)) => {
                    for k in 0..s {
                        m.triangles.push([a + k, a + (k + 1) % s, p]);
                    }
                }
                (Ring::Pole(_), Ring::Pole(_)) => {}
            }
        }
        // Flat caps where the profile does not end on the axis.
        if let (Some(Ring::Circle(a)), Some(&(_, z))) = (rings.first().copied(), profile.first()) {
            m.vertices.push(Point3::new(0.0, 0.0, z));
            let c = m.vertices.len() as u32 - 1;
            for k in 0..s {
                m.triangles.push([c, a + (k + 1) % s, a + k]);
            }
        }
        if let (Some(Ring::Circle(b)), Some(&(_, z))) = (rings.last().copied(), profile.last()) {
            m.vertices.push(Point3::new(0.0, 0.0, z));
            let c = m.vertices.len() as u32 - 1;
            for k in 0..s {
                m.triangles.push([b + k, b + (k + 1) % s, c]);
            }
        }
        m
    }

    /// A closed parametric surface on a (stacks x slices) grid: `f(u, v)` with u in [0, pi]
    /// from the -z pole to the +z pole and v in [0, 2 pi).
    pub fn parametric(stacks: usize, slices: usize, f: impl Fn(f64, f64) -> Point3<f64>) -> Mesh {
        let mut m = Mesh::default();
        m.vertices.push(f(0.0, 0.0));
        for i in 1..stacks {
            let u = std::f64::consts::PI * i as f64 / stacks as f64;
            for j in 0..slices {
                let v = std::f64::consts::TAU * j as f64 / slices as f64;
                m.vertices.push(f(u, v));
            }
        }
        m.vertices.push(f(std::f64::consts::PI, 0.0));
        let s = slices as u32;
        let south = 0u32;
        let north = m.vertices.len() as u32 - 1;
        let ring = |i: usize| 1 + (i as u32) * s;
        for j in 0..s {
            m.triangles.push([south, ring(0) + (j + 1) % s, ring(0) + j]);
        }
        for i in 0..stacks.saturating_sub(2) {
            let (a, b) = (ring(i), ring(i + 1));
            for j in 0..s {
                let j1 = (j + 1) % s;
                m.triangles.push([a + j, a + j1, b + j1]);
                m.triangles.push([a + j, b + j1, b + j]);
            }
        }
        let last = ring(stacks - 2);
        for j in 0..s {
            m.triangles.push([last + j, last + (j + 1) % s, north]);
        }
        m
    }

    /// A tube of radius `r` along a polyline (closed by flat caps at both ends).
    pub fn tube(path: &[Point3<f64>], r: f64, segments: usize) -> Mesh {
        let mut m = Mesh::default();
        let n = path.len();
        let s = segments as u32;
        let mut prev_normal: Option<Vector3<f64>> = None;
        for i in 0..n {
            let tangent = if i == 0 {
                path[1] - path[0]
            } else if i == n - 1 {
                path[n - 1] - path[n - 2]
            } else {
                path[i + 1] - path[i - 1]
            }
            .normalize();
            // Parallel transport of the normal keeps the tube untwisted.
            let normal = match prev_normal {
                Some(p) => (p - tangent * tangent.dot(&p)).normalize(),
                None => crate::math::any_perpendicular(&tangent).into_inner(),
            };
            prev_normal = Some(normal);
            let binormal = tangent.cross(&normal);
            for k in 0..segments {
                let a = std::f64::consts::TAU * k as f64 / segments as f64;
                m.vertices.push(path[i] + (normal * a.cos() + binormal * a.sin()) * r);
            }
        }
        for i in 0..(n as u32 - 1) {
            let (a, b) = (i * s, (i + 1) * s);
            for k in 0..s {
                let k1 = (k + 1) % s;
                m.triangles.push([a + k, a + k1, b + k1]);
                m.triangles.push([a + k, b + k1, b + k]);
            }
        }
        m.vertices.push(path[0]);
        let c0 = m.vertices.len() as u32 - 1;
        m.vertices.push(path[n - 1]);
        let c1 = m.vertices.len() as u32 - 1;
        let last = (n as u32 - 1) * s;
        for k in 0..s {
            m.triangles.push([c0, (k + 1) % s, k]);
            m.triangles.push([last + k, last + (k + 1) % s, c1]);
        }
        m
    }
}

#[derive(Clone, Copy)]
enum Ring {
    Pole(u32),
    Circle(u32),
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cuboid_volume_and_centroid() {
        let p = Mesh::cuboid(Vector3::new(0.01, 0.02, 0.03)).properties();
        assert!((p.volume - 0.02 * 0.04 * 0.06).abs() < 1e-12);
        assert!(p.centroid.coords.norm() < 1e-12);
    }

    #[test]
    fn lathe_cylinder_volume_approaches_pi_r2_h() {
        let m = Mesh::lathe(&[(0.02, -0.05), (0.02, 0.05)], 256);
        let v = m.properties().volume;
        let exact = std::f64::consts::PI * 0.02f64.powi(2) * 0.1;
        assert!((v - exact).abs() / exact < 1e-3, "{v} vs {exact}");
    }

    #[test]
    fn parametric_sphere_volume() {
        let r = 0.03;
        let m = Mesh::parametric(64, 128, |u, v| {
            Point3::new(r * u.sin() * v.cos(), r * u.sin() * v.sin(), -r * u.cos())
        });
        let exact = 4.0 / 3.0 * std::f64::consts::PI * r.powi(3);
        let got = m.properties().volume;
        assert!((got - exact).abs() / exact < 2e-3, "{got} vs {exact}");
    }

    #[test]
    fn tube_volume() {
        let path: Vec<_> = (0..5).map(|i| Point3::new(0.0, 0.0, 0.01 * i as f64)).collect();
        let m = Mesh::tube(&path, 0.005, 128);
        let exact = std::f64::consts::PI * 0.005f64.powi(2) * 0.04;
        let got = m.properties().volume;
        assert!((got - exact).abs() / exact < 1e-3, "{got} vs {exact}");
    }
}
