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
}
