//! The wrist camera's view of an episode, step by step: what the policy sees while the
//! episode runs, and the same clouds rebuilt afterwards from a record of the episode.
//!
//! A step's cloud is a pure function of the object's mesh, the hand's capsules, the camera's
//! configuration, the scene id and step number (the pixel order's random stream), and the
//! step's end-effector, object and hand poses; an empty view repeats the last cloud seen. So
//! a shard need not store clouds: [`Observer`] fed the recorded poses in step order gives
//! every cloud back bit for bit.

use nalgebra::Point3;

use crate::camera::{Camera, PointCloud, View};
use crate::config::CameraConfig;
use crate::geometry;
use crate::hand::{self, HandCapsule};
use crate::math::Pose;
use crate::mesh::Mesh;
use crate::rng;

/// Why an observer cannot be built for a scene.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum ObserverError {
    #[error("the object mesh has no triangles")]
    EmptyMesh,
}

/// The wrist camera over one episode, keeping the last non-empty cloud for empty views.
pub struct Observer {
    camera: Camera,
    mesh: parry3d::shape::TriMesh,
    bounds: (Point3<f64>, Point3<f64>),
    /// The hand's capsules in the hand frame.
    capsules: Vec<HandCapsule>,
    /// The last non-empty cloud and the end-effector pose (world) of its frame; moved into the
    /// world only when a view is empty, which few are.
    last: Option<(PointCloud, Pose)>,
    scene_id: u64,
}

impl Observer {
    /// An observer of the object `mesh` held by a hand of `capsules` (hand frame) in scene
    /// `scene_id`.
    pub fn new(
        mesh: &Mesh,
        capsules: Vec<HandCapsule>,
        camera: CameraConfig,
        scene_id: u64,
    ) -> Result<Observer, ObserverError> {
        Ok(Observer {
            camera: Camera::new(camera),
            mesh: geometry::trimesh(mesh).ok_or(ObserverError::EmptyMesh)?,
            bounds: mesh.bounds(),
            capsules,
            last: None,
            scene_id,
        })
    }

    /// The resampled cloud in the end-effector frame at action step `step`, with `panda_hand`
    /// at `ee`, the object at `object` and the hand at `hand_pose` (all world). Steps must
    /// come in order: an empty view repeats the last cloud seen, moved into the current
    /// end-effector frame.
    pub fn observe(&mut self, step: u32, ee: &Pose, object: &Pose, hand_pose: &Pose) -> PointCloud {
        let caps = hand::transform(&self.capsules, hand_pose);
        let view =
            View { object_mesh: &self.mesh, object_bounds: self.bounds, object_pose: *object, hand: &caps };
        let mut r = rng::stream("camera", &[self.scene_id, u64::from(step)]);
        let cloud = self.camera.capture_sample(ee, &view, self.camera.config.points, &mut r);
        if cloud.is_empty() {
            let last = self.last.as_ref();
            return last.map(|(c, at)| c.transformed(at).transformed(&ee.inverse())).unwrap_or_default();
        }
        self.last = Some((cloud.clone(), *ee));
        cloud
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::objects::ObjectSource;
    use crate::robot::{self, Link};
    use crate::scene::{Preset, synthesize};

    /// A t0 scene and, for a hand in the ready pose, where the object lies `depth` metres along
    /// the camera's axis (negative: behind it) with the hand that holds it: (scene, ee,
    /// object, hand).
    fn in_front(seed: u64, depth: f64) -> (crate::scene::Scene, Pose, Pose, Pose) {
        let scene = synthesize(&Preset::by_name("t0").unwrap(), seed, &ObjectSource::Procedural).unwrap();
        let ee = robot::base_pose() * robot::fk_link(&robot::READY, Link::Hand, 0.04);
        let at = ee * crate::camera::mount() * Point3::new(0.0, 0.0, depth);
        let object = Pose::translation(at.x, at.y, at.z);
        let hand_pose = object * scene.hand.object_to_hand;
        (scene, ee, object, hand_pose)
    }

    /// The pixel order is drawn from the `camera` stream of (scene id, step) and from nothing
    /// else: a reader that knows only those re-renders the cloud.
    #[test]
    fn the_pixel_order_is_the_camera_stream_of_scene_and_step() {
        let config = CameraConfig::default();
        // The object 0.3 m in front of the camera, the hand where the scene holds it.
        let (scene, ee, object, hand_pose) = in_front(42, 0.3);
        let mut observer =
            Observer::new(&scene.object.mesh, scene.hand.capsules(), config.clone(), scene.index.scene_id)
                .unwrap();
        let camera = Camera::new(config.clone());
        let mesh = geometry::trimesh(&scene.object.mesh).unwrap();
        let caps = hand::transform(&scene.hand.capsules(), &hand_pose);
        let view = View {
            object_mesh: &mesh,
            object_bounds: scene.object.mesh.bounds(),
            object_pose: object,
            hand: &caps,
        };
        let drawn = |parts: &[u64]| {
            camera.capture_sample(&ee, &view, config.points, &mut rng::stream("camera", parts))
        };
        for step in [0u32, 7] {
            let cloud = observer.observe(step, &ee, &object, &hand_pose);
            assert_eq!(cloud.len(), config.points, "the object is in view");
            assert_eq!(cloud, drawn(&[scene.index.scene_id, u64::from(step)]));
            assert_ne!(cloud, drawn(&[scene.index.scene_id, u64::from(step) + 1]), "another step's order");
            assert_ne!(cloud, drawn(&[scene.index.scene_id + 1, u64::from(step)]), "another scene's order");
        }
    }

    /// A view with nothing in it repeats the last cloud seen, where it was in the world, in
    /// the current end-effector frame; before any cloud, it is empty.
    #[test]
    fn an_empty_view_repeats_the_last_cloud_moved_into_the_current_frame() {
        let config = CameraConfig::default();
        let (scene, ee, object, hand_pose) = in_front(7, 0.3);
        // Far behind the camera: nothing in view.
        let (_, _, away, away_hand) = in_front(7, -5.0);
        let mut observer =
            Observer::new(&scene.object.mesh, scene.hand.capsules(), config, scene.index.scene_id).unwrap();
        assert!(observer.observe(0, &ee, &away, &away_hand).is_empty(), "nothing seen yet");
        let seen = observer.observe(1, &ee, &object, &hand_pose);
        assert!(!seen.is_empty());
        let moved = Pose::translation(0.02, -0.01, 0.03) * ee;
        let want = seen.transformed(&ee).transformed(&moved.inverse());
        for step in 2..4 {
            let repeat = observer.observe(step, &moved, &away, &away_hand);
            assert_eq!(repeat, want, "step {step}");
            assert_ne!(repeat, seen, "moved into the new frame");
        }
    }
}
