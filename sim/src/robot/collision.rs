//! Collision geometry of the Panda, derived from its public collision meshes (embedded):
//! a conservative sphere model per link (for fast signed distances in the planner and for
//! self-collision) and exact convex hulls (the gripper compound, physics colliders).

use std::sync::LazyLock;

use nalgebra::{Point3, Rotation3, Vector3};
use parry3d::shape::{Compound, ConvexPolyhedron, SharedShape};

use super::{FINGER_JOINT_Z, Link};
use crate::geometry;
use crate::mesh::Mesh;

macro_rules! asset {
    ($f:literal) => {
        ($f, include_bytes!(concat!("../../assets/panda/", $f)).as_slice())
    };
}

const MESHES: [(&str, &[u8]); 10] = [
    asset!("link0.obj"),
    asset!("link1.obj"),
    asset!("link2.obj"),
    asset!("link3.obj"),
    asset!("link4.obj"),
    asset!("link5.obj"),
    asset!("link6.obj"),
    asset!("link7.obj"),
    asset!("hand.obj"),
    asset!("finger.obj"),
];

/// Links with geometry, and how many spheres model each.
const SPHERES_PER_LINK: [(Link, usize); 11] = [
    (Link::Link0, 8),
    (Link::Link1, 8),
    (Link::Link2, 8),
    (Link::Link3, 8),
    (Link::Link4, 8),
    (Link::Link5, 10),
    (Link::Link6, 8),
    (Link::Link7, 6),
    (Link::Hand, 8),
    (Link::LeftFinger, 3),
    (Link::RightFinger, 3),
];

/// Added to every fitted radius so that the surface between samples is covered too.
const MARGIN: f64 = 0.003;

static LINK_MESHES: LazyLock<Vec<Mesh>> = LazyLock::new(|| {
    MESHES
        .iter()
        .map(|(name, bytes)| crate::import::parse_mesh(name, bytes).expect("embedded Panda mesh parses"))
        .collect()
});

/// The collision mesh of a link in its own frame, if the link has geometry.
pub fn link_mesh(link: Link) -> Option<Mesh> {
    let m = &*LINK_MESHES;
    match link {
        Link::Link0
        | Link::Link1
        | Link::Link2
        | Link::Link3
        | Link::Link4
        | Link::Link5
        | Link::Link6
        | Link::Link7 => Some(m[link.index()].clone()),
        Link::Hand => Some(m[8].clone()),
        Link::LeftFinger => Some(m[9].clone()),
        Link::RightFinger => {
            // The URDF turns the right finger's mesh half a turn about z.
            let r = Rotation3::from_axis_angle(&Vector3::z_axis(), std::f64::consts::PI);
            let mut f = m[9].clone();
            for v in &mut f.vertices {
                *v = r * *v;
            }
            Some(f)
        }
        _ => None,
    }
}

/// The convex hull of a link's collision mesh (link frame).
pub fn link_hull(link: Link) -> Option<ConvexPolyhedron> {
    let m = link_mesh(link)?;
    let pts: Vec<_> = m.vertices.iter().map(geometry::point).collect();
    ConvexPolyhedron::from_convex_hull(&pts)
}

#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Sphere {
    pub centre: Point3<f64>,
    pub radius: f64,
}

/// The spheres of one link, in the link frame.
#[derive(Clone, Debug)]
pub struct LinkSpheres {
    pub link: Link,
    pub spheres: Vec<Sphere>,
}

static SPHERES: LazyLock<Vec<LinkSpheres>> = LazyLock::new(|| {
    SPHERES_PER_LINK
        .iter()
        .map(|&(link, k)| {
            let mesh = link_mesh(link).expect("links in the table have meshes");
            LinkSpheres { link, spheres: fit_spheres(&surface_samples(&mesh, 0.005), k) }
        })
        .collect()
});

/// The conservative sphere model of the whole robot (fitted once, deterministically).
pub fn sphere_model() -> &'static [LinkSpheres] {
    &SPHERES
}

/// Points on the mesh surface no further apart than about `spacing`.
pub fn surface_samples(mesh: &Mesh, spacing: f64) -> Vec<Point3<f64>> {
    let mut out = mesh.vertices.clone();
    for t in &mesh.triangles {
        let [a, b, c] = t.map(|i| mesh.vertices[i as usize]);
        let longest = (b - a).norm().max((c - b).norm()).max((a - c).norm());
        let n = (longest / spacing).ceil().max(1.0) as usize;
        for i in 0..=n {
            for j in 0..=(n - i) {
                let (u, v) = (i as f64 / n as f64, j as f64 / n as f64);
                out.push(a + (b - a) * u + (c - a) * v);
            }
        }
    }
    out
}

/// k spheres covering every sample: k-means (farthest-point start, fixed iterations), then
/// each radius grown to its farthest assigned sample plus the margin.
fn fit_spheres(samples: &[Point3<f64>], k: usize) -> Vec<Sphere> {
    let mean =
        Point3::from(samples.iter().fold(Vector3::zeros(), |a, p| a + p.coords) / samples.len() as f64);
    let mut centres = vec![
        *samples.iter().min_by(|a, b| (*a - mean).norm().total_cmp(&(*b - mean).norm())).expect("samples"),
    ];
    while centres.len() < k {
        let far = samples
            .iter()
            .max_by(|a, b| nearest(&centres, a).1.total_cmp(&nearest(&centres, b).1))
            .expect("samples");
        centres.push(*far);
    }
    let mut assign = vec![0usize; samples.len()];
    for _ in 0..20 {
        for (i, p) in samples.iter().enumerate() {
            assign[i] = nearest(&centres, p).0;
        }
        let mut sums = vec![(Vector3::zeros(), 0usize); k];
        for (i, p) in samples.iter().enumerate() {
            sums[assign[i]].0 += p.coords;
            sums[assign[i]].1 += 1;
        }
        for (c, (s, n)) in centres.iter_mut().zip(sums) {
            if n > 0 {
                *c = Point3::from(s / n as f64);
            }
        }
    }
    let mut radii = vec![0.0f64; k];
    for (i, p) in samples.iter().enumerate() {
        let a = nearest(&centres, p).0;
        assign[i] = a;
        radii[a] = radii[a].max((p - centres[a]).norm());
    }
    centres
        .into_iter()
        .zip(radii)
        .filter(|(_, r)| *r > 0.0)
        .map(|(centre, r)| Sphere { centre, radius: r + MARGIN })
        .collect()
}

fn nearest(centres: &[Point3<f64>], p: &Point3<f64>) -> (usize, f64) {
    centres
        .iter()
        .enumerate()
        .map(|(i, c)| (i, (p - c).norm_squared()))
        .min_by(|a, b| a.1.total_cmp(&b.1))
        .map(|(i, d)| (i, d.sqrt()))
        .expect("at least one centre")
}

/// The gripper (hand and both fingers at `finger` each) as one compound in the hand frame.
pub fn gripper_compound(finger: f64) -> Compound {
    static PARTS: LazyLock<[ConvexPolyhedron; 3]> = LazyLock::new(|| {
        [Link::Hand, Link::LeftFinger, Link::RightFinger].map(|l| link_hull(l).expect("gripper hulls"))
    });
    let [hand, left, right] = PARTS.clone();
    let at = |y: f64| geometry::pose(&crate::math::Pose::translation(0.0, y, FINGER_JOINT_Z));
    Compound::new(vec![
        (parry3d::math::Pose::IDENTITY, SharedShape::new(hand)),
        (at(finger), SharedShape::new(left)),
        (at(-finger), SharedShape::new(right)),
    ])
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_mesh_parses_and_has_volume() {
        for (link, _) in SPHERES_PER_LINK {
            let m = link_mesh(link).unwrap();
            assert!(m.triangles.len() >= 30, "{link:?}");
            let (lo, hi) = m.bounds();
            assert!((hi - lo).max() > 0.02, "{link:?}");
        }
    }

    #[test]
    fn spheres_cover_every_link_surface() {
        for ls in sphere_model() {
            let mesh = link_mesh(ls.link).unwrap();
            // Denser than the fitting samples: the coverage must hold between them too.
            for p in surface_samples(&mesh, 0.002) {
                let covered = ls.spheres.iter().any(|s| (p - s.centre).norm() <= s.radius + 1e-9);
                assert!(covered, "{:?}: {p:?} not covered", ls.link);
            }
        }
    }

    #[test]
    fn spheres_are_not_wildly_inflated() {
        for ls in sphere_model() {
            let mesh = link_mesh(ls.link).unwrap();
            let (lo, hi) = mesh.bounds();
            let diag = (hi - lo).norm();
            for s in &ls.spheres {
                assert!(s.radius < 0.6 * diag, "{:?} sphere {} vs diag {}", ls.link, s.radius, diag);
            }
        }
    }

    #[test]
    fn finger_meshes_sit_where_the_urdf_puts_them() {
        // The finger pads lie between z = 0 and 0.055 of each finger frame (HandoverSim's pad box).
        let l = link_mesh(Link::LeftFinger).unwrap();
        let (lo, hi) = l.bounds();
        assert!(lo.z > -0.01 && hi.z < 0.06, "{lo:?} {hi:?}");
        let r = link_mesh(Link::RightFinger).unwrap();
        let (rlo, rhi) = r.bounds();
        assert!((rlo.y + hi.y).abs() < 1e-9 && (rhi.y + lo.y).abs() < 1e-9);
    }
}
