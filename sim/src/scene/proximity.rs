//! How near a point is to the object's surface, as the reactive human (A.1.2) judges it.
//! One definition, so that the playback's stop rule and the expert's keep-away agree.

use nalgebra::Point3;

use crate::math::Pose;
use crate::objects::Object;

/// How many of the object's surface points the rule checks.
const SURFACE_POINTS: usize = 512;

/// Surface points of one object (object frame) and its bounding radius.
#[derive(Clone, Debug, Default)]
pub struct SurfaceProximity {
    points: Vec<Point3<f64>>,
    bounding_radius: f64,
}

impl SurfaceProximity {
    pub fn new(object: &Object) -> SurfaceProximity {
        SurfaceProximity {
            points: object.surface_points(SURFACE_POINTS),
            bounding_radius: object.bounding_radius(),
        }
    }

    /// Whether `point` (world) lies within `distance` of a surface point of the object at
    /// `object_pose`. The bounding sphere rules out far points without visiting the surface.
    pub fn within(&self, object_pose: &Pose, point: &Point3<f64>, distance: f64) -> bool {
        let local = object_pose.inverse_transform_point(point);
        if local.coords.norm() - self.bounding_radius > distance {
            return false;
        }
        let d2 = distance * distance;
        self.points.iter().any(|p| (p - local).norm_squared() <= d2)
    }

    /// The surface point of the object at `object_pose` nearest to `point` (both world), and
    /// its distance; `None` for an object without surface points.
    pub fn nearest(&self, object_pose: &Pose, point: &Point3<f64>) -> Option<(Point3<f64>, f64)> {
        let local = object_pose.inverse_transform_point(point);
        let (p, d2) =
            self.points.iter().map(|p| (p, (p - local).norm_squared())).min_by(|a, b| a.1.total_cmp(&b.1))?;
        Some((object_pose * p, d2.sqrt()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::objects::ObjectSource;

    #[test]
    fn a_point_is_near_the_surface_within_the_distance_and_not_beyond() {
        let object = ObjectSource::Procedural.object(0);
        let near = SurfaceProximity::new(&object);
        let pose = Pose::translation(0.3, -0.2, 1.1);
        // A surface point (object frame) pushed outward from the centre by 5 cm.
        let s = object.surface_points(SURFACE_POINTS)[7];
        let out = s + s.coords.normalize() * 0.05;
        let world = pose.transform_point(&out);
        assert!(near.within(&pose, &world, 0.051));
        assert!(!near.within(&pose, &world, 0.02));
        // Far beyond the bounding sphere: never near.
        assert!(!near.within(&pose, &Point3::new(3.0, 0.0, 0.0), 0.1));
    }

    #[test]
    fn the_nearest_surface_point_is_where_within_turns_true() {
        let object = ObjectSource::Procedural.object(0);
        let near = SurfaceProximity::new(&object);
        let pose = Pose::translation(0.3, -0.2, 1.1);
        let world = Point3::new(0.55, -0.1, 1.2);
        let (p, d) = near.nearest(&pose, &world).expect("surface points");
        assert!((d - (p - world).norm()).abs() < 1e-12);
        assert!(near.within(&pose, &world, d + 1e-9));
        assert!(!near.within(&pose, &world, d - 1e-6));
        // The point it names lies on the object (a surface point moved into the world).
        let local = pose.inverse_transform_point(&p);
        assert!(object.surface_points(SURFACE_POINTS).iter().any(|s| (s - local).norm() < 1e-9));
    }
}
