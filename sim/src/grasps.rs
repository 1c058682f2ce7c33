//! Parallel-jaw grasp sets: antipodal grasps sampled on an object's mesh, kept only where the
//! open gripper does not collide with the object, scored, de-duplicated and sorted.

use nalgebra::{Point3, Translation3, Unit, UnitQuaternion, Vector3};
use parry3d::query::{Ray, RayCast};
use parry3d::shape::{Capsule, Compound, TriMesh};
use rand::Rng;
use serde::{Deserialize, Serialize};

use crate::geometry;
use crate::hand::HandCapsule;
use crate::math::{self, Pose};
use crate::objects::Object;
use crate::rng;
use crate::robot::{self, FINGER_MAX};

/// One grasp: where `panda_hand` goes in the object frame, and how wide the object is there.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct Grasp {
    /// The `panda_hand` frame in the object frame (closing along its y, approaching along z).
    pub pose: Pose,
    /// Object width between the two contacts (the finger opening at the grasp).
    pub width: f64,
    /// Quality in [0, 1]: friction-cone alignment, contact area, nearness to the centre of mass.
    pub score: f64,
    pub contacts: [Point3<f64>; 2],
}

impl Grasp {
    /// Distance from the object's centre of mass (its frame origin) to the closing line.
    pub fn com_distance(&self) -> f64 {
        let y = self.pose.rotation * Vector3::y();
        let c = nalgebra::center(&self.contacts[0], &self.contacts[1]).coords;
        (c - y * y.dot(&c)).norm()
    }
}

#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct GraspSet {
    pub object_index: u64,
    pub grasps: Vec<Grasp>,
    /// Samples drawn to build the set.
    pub samples: usize,
}

/// Parameters of the sampler.
#[derive(Clone, Debug)]
pub struct GraspParams {
    pub target: usize,
    pub max_samples: usize,
    /// Friction coefficient of the cone test.
    pub mu: f64,
    /// Where the contacts sit along the hand's z (the finger pads span 0.0584 .. 0.1134).
    pub depth: (f64, f64),
    /// Two grasps closer than this (metres, radians) are the same grasp.
    pub distinct: (f64, f64),
    /// With fewer grasps than `few` after `max_samples`, another round of as many samples
    /// with the contacts at `deep_depth`, further towards the fingertips: a round object as
    /// wide as the open gripper fits between the fingers only with the palm further back.
    pub few: usize,
    pub deep_depth: (f64, f64),
}

impl Default for GraspParams {
    fn default() -> Self {
        GraspParams {
            target: 150,
            max_samples: 10000,
            mu: 0.5,
            depth: (0.085, 0.1),
            distinct: (0.01, 0.26),
            few: 8,
            deep_depth: (0.1, 0.108),
        }
    }
}

const MAX_WIDTH: f64 = 2.0 * FINGER_MAX - 0.004;
/// Free space kept between the palm and the object at a grasp.
pub const PALM_CLEARANCE: f64 = 0.006;

struct Sampler<'a> {
    object: &'a Object,
    mesh: TriMesh,
    compound: Compound,
    gripper: Compound,
    cumulative_area: Vec<f64>,
}

impl<'a> Sampler<'a> {
    fn new(object: &'a Object) -> Self {
        let mesh = geometry::trimesh(&object.mesh).expect("objects have triangles");
        let compound = geometry::compound(&object.parts).expect("objects have convex parts");
        let mut acc = 0.0;
        let cumulative_area = object
            .mesh
            .triangles
            .iter()
            .map(|t| {
                let [a, b, c] = t.map(|i| object.mesh.vertices[i as usize]);
                acc += 0.5 * (b - a).cross(&(c - a)).norm();
                acc
            })
            .collect();
        Sampler { object, mesh, compound, gripper: robot::gripper_compound(FINGER_MAX), cumulative_area }
    }

    fn surface_point<R: Rng>(&self, r: &mut R) -> (Point3<f64>, Vector3<f64>) {
        let total = *self.cumulative_area.last().expect("triangles");
        let x = r.random_range(0.0..total);
        let i = self.cumulative_area.partition_point(|&a| a <= x).min(self.cumulative_area.len() - 1);
        let [a, b, c] = self.object.mesh.triangles[i].map(|k| self.object.mesh.vertices[k as usize]);
        let (mut u, mut v): (f64, f64) = (r.random(), r.random());
        if u + v > 1.0 {
            (u, v) = (1.0 - u, 1.0 - v);
        }
        let n = (b - a).cross(&(c - a));
        (a + (b - a) * u + (c - a) * v, n.normalize())
    }

    /// The far side of the object from `p` along `dir` (inside the object): distance, point and
    /// outward normal there.
    fn through(&self, p: &Point3<f64>, dir: &Vector3<f64>) -> Option<(f64, Point3<f64>, Vector3<f64>)> {
        let start = p + dir * 1e-4;
        let ray = Ray::new(geometry::point(&start), geometry::vec(dir));
        let hit = self.mesh.cast_local_ray_and_get_normal(&ray, 0.2, false)?;
        let t = hit.time_of_impact as f64;
        // parry turns the normal against the ray; the outward normal at an exit points along it.
        let mut n = geometry::from_vec(hit.normal).normalize();
        if n.dot(dir) < 0.0 {
            n = -n;
        }
        Some((t + 1e-4, start + dir * t, n))
    }

    fn collides(&self, hand_pose: &Pose) -> bool {
        parry3d::query::intersection_test(
            &geometry::pose(hand_pose),
            &self.gripper,
            &parry3d::math::Pose::IDENTITY,
            &self.compound,
        )
        .map(|i| i.intersecting)
        .unwrap_or(true)
    }

    /// Fraction of parallel probes around the contact line that find the same width: a proxy
    /// for the area the pads would touch.
    fn contact_area(
        &self,
        p1: &Point3<f64>,
        d: &Vector3<f64>,
        width: f64,
        x: &Vector3<f64>,
        z: &Vector3<f64>,
    ) -> f64 {
        let mut hits = 0;
        let offsets = [(0.004, 0.0), (-0.004, 0.0), (0.0, 0.004), (0.0, -0.004)];
        for (a, b) in offsets {
            let q = p1 + x * a + z * b - d * 0.01;
            let ray = Ray::new(geometry::point(&q), geometry::vec(d));
            if let Some(h1) = self.mesh.cast_local_ray(&ray, 0.03, true) {
                let entry = q + d * h1 as f64;
                if let Some((w, _, _)) = self.through(&entry, d)
                    && (w - width).abs() < 0.002
                {
                    hits += 1;
                }
            }
        }
        hits as f64 / offsets.len() as f64
    }
}

/// The grasp set of `object` (deterministic: the same object gives the same set).
pub fn grasp_set(object: &Object) -> GraspSet {
    grasp_set_with(object, &GraspParams::default())
}

pub fn grasp_set_with(object: &Object, params: &GraspParams) -> GraspSet {
    let s = Sampler::new(object);
    let mut r = rng::stream("grasps", &[object.index]);
    let mut grasps: Vec<Grasp> = Vec::new();
    let mut samples = 0;
    for round in 0..2 {
        let depth = match round {
            0 => params.depth,
            _ if grasps.len() < params.few => params.deep_depth,
            _ => break,
        };
        samples += s.sample(params, depth, params.target, &mut r, &mut grasps, |_| true);
    }
    grasps.sort_by(|a, b| b.score.total_cmp(&a.score));
    GraspSet { object_index: object.index, grasps, samples }
}

/// Grasps of `object` beyond `known` (its set's grasps that already clear the hand) whose
/// open gripper stays `margin` clear of the human hand's `hand` capsules (object frame), until
/// `wanted` clear ones are known: for a hand wrapped round a small object, where few of the
/// set's grasps clear it. Drawn from the stream of `key` (deterministic), at the set's depth
/// and then at the fingertips' (`deep_depth`: the palm further back, off the hand's fingers),
/// best first.
pub fn grasps_clear_of(
    object: &Object,
    params: &GraspParams,
    hand: &[HandCapsule],
    margin: f64,
    known: &[Grasp],
    wanted: usize,
    key: &[u64],
) -> Vec<Grasp> {
    let s = Sampler::new(object);
    let caps = inflated(hand, margin);
    let mut r = rng::stream("grasps-clear-of-hand", key);
    let mut grasps = known.to_vec();
    for depth in [params.depth, params.deep_depth] {
        if grasps.len() >= wanted {
            break;
        }
        s.sample(params, depth, wanted, &mut r, &mut grasps, |pose| !touches(&s.gripper, pose, &caps));
    }
    let mut extra = grasps.split_off(known.len());
    extra.sort_by(|a, b| b.score.total_cmp(&a.score));
    extra
}

impl Sampler<'_> {
    /// Draws up to `max_samples` antipodal grasps with the contacts `depth` along the hand's z,
    /// appending to `grasps` those that `keep` accepts and that differ from every grasp there,
    /// until it holds `target`. Returns the samples drawn.
    fn sample<R: Rng>(
        &self,
        params: &GraspParams,
        depth: (f64, f64),
        target: usize,
        r: &mut R,
        grasps: &mut Vec<Grasp>,
        keep: impl Fn(&Pose) -> bool,
    ) -> usize {
        let cone = params.mu.atan();
        let mut drawn = 0;
        while drawn < params.max_samples && grasps.len() < target {
            drawn += 1;
            let (p1, n1) = self.surface_point(r);
            let d = -n1;
            let Some((width, p2, n2)) = self.through(&p1, &d) else { continue };
            if !(0.003..=MAX_WIDTH).contains(&width) {
                continue;
            }
            // Both contact normals must lie inside the friction cone of the closing line.
            let align = n2.dot(&d).clamp(-1.0, 1.0);
            if align.acos() > cone {
                continue;
            }
            let y = d;
            let x0 = math::any_perpendicular(&y).into_inner();
            let roll = r.random_range(0.0..std::f64::consts::TAU);
            let z = UnitQuaternion::from_axis_angle(&Unit::new_unchecked(y), roll) * x0;
            let rot = math::rotation_from_zy(&z, &y);
            let centre = nalgebra::center(&p1, &p2);
            let depth = r.random_range(depth.0..=depth.1);
            let pose = Pose::from_parts(Translation3::from(centre.coords - z * depth), rot);
            // The open gripper must miss the object, with a margin in front of the palm: a palm
            // resting on the surface pushes the object as the fingers close.
            if self.collides(&pose) || self.collides(&(pose * Pose::translation(0.0, 0.0, PALM_CLEARANCE))) {
                continue;
            }
            if !keep(&pose) || grasps.iter().any(|g| same_grasp(&g.pose, &pose, params.distinct)) {
                continue;
            }
            let x = rot * Vector3::x();
            let area = self.contact_area(&p1, &d, width, &x, &z);
            let align_score = ((align - cone.cos()) / (1.0 - cone.cos())).clamp(0.0, 1.0);
            let com = (centre.coords - y * y.dot(&centre.coords)).norm();
            let com_score = (1.0 - com / 0.05).clamp(0.0, 1.0);
            let score = 0.5 * align_score + 0.3 * area + 0.2 * com_score;
            grasps.push(Grasp { pose, width, score, contacts: [p1, p2] });
        }
        drawn
    }
}

/// Two grasps are the same if their positions and orientations are close, counting the
/// gripper's half-turn symmetry about its approach axis.
fn same_grasp(a: &Pose, b: &Pose, (dp, dr): (f64, f64)) -> bool {
    if (a.translation.vector - b.translation.vector).norm() > dp {
        return false;
    }
    let flip = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), std::f64::consts::PI);
    a.rotation.angle_to(&b.rotation) < dr || a.rotation.angle_to(&(b.rotation * flip)) < dr
}

impl GraspSet {
    /// Indices of the grasps whose open gripper stays `margin` clear of the human hand's
    /// capsules (given in the object frame).
    pub fn clear_of_hand(&self, hand: &[HandCapsule], margin: f64) -> Vec<usize> {
        let gripper = robot::gripper_compound(FINGER_MAX);
        let caps = inflated(hand, margin);
        (0..self.grasps.len()).filter(|&i| !touches(&gripper, &self.grasps[i].pose, &caps)).collect()
    }
}

/// The hand's capsules as parry shapes, each `margin` fatter: a shape that misses them stays
/// `margin` off the hand.
pub fn inflated(hand: &[HandCapsule], margin: f64) -> Vec<Capsule> {
    hand.iter()
        .map(|c| Capsule::new(geometry::point(&c.a), geometry::point(&c.b), (c.radius + margin) as f32))
        .collect()
}

/// Whether `gripper` at `pose` touches any of `caps`, all in one frame (a failed query counts
/// as a touch).
pub fn touches(gripper: &Compound, pose: &Pose, caps: &[Capsule]) -> bool {
    let p = geometry::pose(pose);
    let id = parry3d::math::Pose::IDENTITY;
    caps.iter().any(|c| {
        parry3d::query::intersection_test(&p, gripper, &id, c).map(|x| x.intersecting).unwrap_or(true)
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::objects::procedural;
    use crate::robot::FINGER_JOINT_Z;

    #[test]
    fn grasps_touch_the_object_and_the_open_gripper_does_not() {
        for i in 0..16 {
            let o = procedural(i);
            let set = grasp_set(&o);
            assert!(set.grasps.len() >= 10, "{}: only {} grasps", o.name, set.grasps.len());
            let compound = geometry::compound(&o.parts).unwrap();
            let id = parry3d::math::Pose::IDENTITY;
            for g in &set.grasps {
                assert!(g.width > 0.0 && g.width <= 0.08);
                assert!((0.0..=1.0).contains(&g.score));
                // Open gripper body clear of the object.
                let open = robot::gripper_compound(FINGER_MAX);
                let hit = parry3d::query::intersection_test(&geometry::pose(&g.pose), &open, &id, &compound)
                    .unwrap();
                assert!(!hit.intersecting, "{}: open gripper collides", o.name);
                // Both contacts lie on the object's surface, between the finger pads.
                for c in &g.contacts {
                    let local = g.pose.inverse_transform_point(c);
                    assert!(local.x.abs() < 1e-6, "{local:?}");
                    assert!((local.y.abs() - g.width / 2.0).abs() < 1e-4, "{local:?} width {}", g.width);
                    assert!(local.z > FINGER_JOINT_Z && local.z < FINGER_JOINT_Z + 0.055, "{local:?}");
                    let d = parry3d::query::PointQuery::distance_to_local_point(
                        &geometry::trimesh(&o.mesh).unwrap(),
                        geometry::point(c),
                        false,
                    );
                    assert!((d as f64) < 1e-4, "contact {d} off the surface");
                }
            }
            // Fingers closed to the width touch the object (within 1 mm), not pass through.
            let g = &set.grasps[0];
            let closed = robot::gripper_compound((g.width / 2.0 - 0.0005).max(0.0));
            let hit =
                parry3d::query::intersection_test(&geometry::pose(&g.pose), &closed, &id, &compound).unwrap();
            assert!(hit.intersecting, "{}: closed fingers miss the object", o.name);
        }
    }

    #[test]
    fn most_objects_get_a_hundred_grasps() {
        let n = 24;
        let rich = (0..n).filter(|&i| grasp_set(&procedural(i)).grasps.len() >= 100).count();
        assert!(rich * 4 >= n as usize * 3, "{rich}/{n}");
    }

    #[test]
    fn an_object_as_wide_as_the_open_gripper_is_grasped_with_deeper_contacts() {
        // Object 459: an ellipsoid 6.9 x 9.3 x 8.5 cm, too fat everywhere for the palm to stay
        // clear with the contacts at the pads' middle.
        let o = procedural(459);
        let shallow = grasp_set_with(&o, &GraspParams { few: 0, ..Default::default() });
        assert!(shallow.grasps.is_empty(), "{} grasps", shallow.grasps.len());
        let set = grasp_set(&o);
        assert!(!set.grasps.is_empty());
        let (lo, hi) = GraspParams::default().deep_depth;
        for g in &set.grasps {
            let centre = nalgebra::center(&g.contacts[0], &g.contacts[1]);
            let z = g.pose.inverse_transform_point(&centre).z;
            assert!(z >= lo - 1e-9 && z <= hi + 1e-9, "contacts at depth {z}");
        }
        // An object with a full set never draws the second round.
        let rich = procedural(5);
        let plain = grasp_set_with(&rich, &GraspParams { few: 0, ..Default::default() });
        assert_eq!(serde_json::to_string(&plain).unwrap(), serde_json::to_string(&grasp_set(&rich)).unwrap());
    }

    #[test]
    fn sets_are_deterministic_and_sorted() {
        let o = procedural(5);
        let a = grasp_set(&o);
        let b = grasp_set(&o);
        assert_eq!(serde_json::to_string(&a).unwrap(), serde_json::to_string(&b).unwrap());
        assert!(a.grasps.windows(2).all(|w| w[0].score >= w[1].score));
    }

    #[test]
    fn hand_filter_drops_grasps_through_the_hand() {
        let o = procedural(3);
        let set = grasp_set(&o);
        // A capsule through the object's centre along x blocks every grasp that closes around it.
        let wall = HandCapsule {
            a: Point3::new(-0.2, 0.0, 0.0),
            b: Point3::new(0.2, 0.0, 0.0),
            radius: 0.01,
            part: crate::hand::Part::Palm,
        };
        let kept = set.clear_of_hand(&[wall], 0.0);
        assert!(kept.len() < set.grasps.len());
        let far = HandCapsule { a: Point3::new(1.0, 1.0, 1.0), b: Point3::new(1.1, 1.0, 1.0), ..wall };
        assert_eq!(set.clear_of_hand(&[far], 0.0).len(), set.grasps.len());
    }
}
