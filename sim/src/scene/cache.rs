//! Scenes that share their object share its build: scene ids are `object * trajectories +
//! trajectory`, so a campaign's consecutive seeds use each object for 20 scenes in a row, and
//! making an object with its grasp set is most of a scene's cost (about 40 of 47 ms).

use std::collections::VecDeque;
use std::sync::{Arc, Mutex, OnceLock};

use super::{Preset, Scene, SceneError, SceneIndex, synthesize_with_object};
use crate::grasps::{GraspSet, grasp_set};
use crate::objects::{Object, ObjectSource};

/// Objects kept: enough for the few in flight across a worker's threads.
const KEPT: usize = 8;

type Built = Arc<OnceLock<(Arc<Object>, Arc<GraspSet>)>>;

/// Synthesizes scenes like [`super::synthesize`], keeping the last few objects it built (and
/// their grasp sets) for the threads that share it. The scenes are the same either way.
pub struct SceneCache {
    source: ObjectSource,
    recent: Mutex<VecDeque<(u64, Built)>>,
}

impl SceneCache {
    pub fn new(source: ObjectSource) -> SceneCache {
        SceneCache { source, recent: Mutex::new(VecDeque::new()) }
    }

    pub fn scene(&self, preset: &Preset, scene_id: u64) -> Result<Scene, SceneError> {
        let index = SceneIndex::of(preset, scene_id)?;
        let slot = {
            let mut recent = self.recent.lock().unwrap_or_else(|p| p.into_inner());
            match recent.iter().find(|(i, _)| *i == index.object_index) {
                Some((_, b)) => b.clone(),
                None => {
                    let b = Built::default();
                    recent.push_back((index.object_index, b.clone()));
                    if recent.len() > KEPT {
                        recent.pop_front();
                    }
                    b
                }
            }
        };
        // Built outside the lock; a thread asking for the same object meanwhile waits for it.
        let (object, grasps) = slot
            .get_or_init(|| {
                let object = Arc::new(self.source.object(index.object_index));
                let grasps = Arc::new(grasp_set(&object));
                (object, grasps)
            })
            .clone();
        Ok(synthesize_with_object(preset, index, object, grasps))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::scene::synthesize;

    #[test]
    fn cached_scenes_are_the_scenes_and_share_their_object() {
        let preset = Preset::by_name("t0").unwrap();
        let cache = SceneCache::new(ObjectSource::Procedural);
        // Two trajectories of object 2, one of object 3, then object 2 again.
        let ids = [40, 41, 60, 42];
        let cached: Vec<Scene> = ids.iter().map(|&i| cache.scene(&preset, i).unwrap()).collect();
        for (c, &id) in cached.iter().zip(&ids) {
            let fresh = synthesize(&preset, id, &ObjectSource::Procedural).unwrap();
            assert_eq!(format!("{c:?}"), format!("{fresh:?}"), "scene {id}");
        }
        assert!(Arc::ptr_eq(&cached[0].object, &cached[1].object));
        assert!(Arc::ptr_eq(&cached[0].grasps, &cached[3].grasps));
        assert!(!Arc::ptr_eq(&cached[0].object, &cached[2].object));
        assert!(cache.scene(&preset, preset.num_scenes()).is_err(), "out of range stays an error");
    }
}
