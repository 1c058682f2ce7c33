//! Many episodes on many threads: each thread takes the next scene id, builds the scene and a
//! fresh policy, runs the episode to its outcome. Results come back in the ids' order, whatever
//! the threads did, so reports over them are deterministic.

use std::sync::Arc;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::Instant;

use crate::episode::{EpisodeOptions, EpisodeResult, run_episode};
use crate::objects::ObjectSource;
use crate::policy::Policy;
use crate::scene::{self, Preset, SceneError};

/// One finished episode: its result, what `finish` took from the policy, and its wall time.
pub struct Finished<T> {
    pub scene_id: u64,
    pub result: EpisodeResult,
    pub extra: T,
    pub wall_s: f64,
}

/// Runs `make()`'s policy on each of `ids` (procedural objects) on `threads` threads; `tick`
/// is called after each episode (for a progress bar).
pub fn run_scenes<P: Policy, T: Send>(
    preset: &Preset,
    ids: &[u64],
    threads: usize,
    opts: &EpisodeOptions,
    make: &(dyn Fn() -> P + Sync),
    finish: &(dyn Fn(&P, &EpisodeResult) -> T + Sync),
    tick: &(dyn Fn() + Sync),
) -> Result<Vec<Finished<T>>, SceneError> {
    let next = AtomicUsize::new(0);
    let failed = std::sync::Mutex::new(None);
    let mut all: Vec<(usize, Finished<T>)> = std::thread::scope(|s| {
        let handles: Vec<_> = (0..threads.max(1))
            .map(|_| {
                s.spawn(|| {
                    let mut out = Vec::new();
                    loop {
                        let i = next.fetch_add(1, Ordering::Relaxed);
                        let Some(&id) = ids.get(i) else { break };
                        let scene = match scene::synthesize(preset, id, &ObjectSource::Procedural) {
                            Ok(s) => Arc::new(s),
                            Err(e) => {
                                failed.lock().expect("failure slot").get_or_insert(e);
                                break;
                            }
                        };
                        let mut policy = make();
                        let t = Instant::now();
                        let result = run_episode(scene, &mut policy, opts);
                        let wall_s = t.elapsed().as_secs_f64();
                        let extra = finish(&policy, &result);
                        out.push((i, Finished { scene_id: id, result, extra, wall_s }));
                        tick();
                    }
                    out
                })
            })
            .collect();
        handles.into_iter().flat_map(|h| h.join().expect("episode thread")).collect()
    });
    if let Some(e) = failed.into_inner().expect("failure slot") {
        return Err(e);
    }
    all.sort_by_key(|r| r.0);
    Ok(all.into_iter().map(|r| r.1).collect())
}
