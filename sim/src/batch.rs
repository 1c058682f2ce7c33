//! Many episodes on many threads: each thread takes the next scene id, builds the scene and a
//! fresh policy, runs the episode to its outcome. Results come back in the ids' order, whatever
//! the threads did, so reports over them are deterministic.

use std::sync::Arc;
use std::time::Instant;

use rayon::prelude::*;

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

/// `f` over `items` on a pool of `threads` threads, the results in the items' order. After
/// an error no further item is started, and one of the errors is returned.
pub fn par_try_map<I: Sync, T: Send, E: Send>(
    items: &[I],
    threads: usize,
    f: &(dyn Fn(&I) -> Result<T, E> + Sync),
) -> Result<Vec<T>, E> {
    // A pool of its own: the caller's thread count holds whatever else uses rayon's global
    // pool. Failing to start threads is a broken machine, not bad input.
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads.max(1))
        .build()
        .expect("the episode threads start");
    // One item per task: an episode takes from 50 ms to several seconds.
    pool.install(|| items.par_iter().with_max_len(1).map(f).collect())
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
    let scenes = scene::SceneCache::new(ObjectSource::Procedural);
    par_try_map(ids, threads, &|&id| {
        let scene = Arc::new(scenes.scene(preset, id)?);
        let mut policy = make();
        let t = Instant::now();
        let result = run_episode(scene, &mut policy, opts);
        let wall_s = t.elapsed().as_secs_f64();
        let extra = finish(&policy, &result);
        tick();
        Ok(Finished { scene_id: id, result, extra, wall_s })
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::atomic::{AtomicU32, Ordering};

    #[test]
    fn results_come_back_in_order_and_an_error_stops_new_work() {
        let items: Vec<u32> = (0..100).collect();
        let r: Result<Vec<u32>, String> = par_try_map(&items, 3, &|&i| Ok(i * 2));
        assert_eq!(r.unwrap(), items.iter().map(|i| i * 2).collect::<Vec<_>>());
        // One thread: nothing after the failing item starts.
        let started = AtomicU32::new(0);
        let r: Result<Vec<u32>, String> = par_try_map(&items, 1, &|&i| {
            started.fetch_add(1, Ordering::Relaxed);
            if i == 10 { Err(format!("item {i}")) } else { Ok(i) }
        });
        assert_eq!(r.unwrap_err(), "item 10");
        assert_eq!(started.load(Ordering::Relaxed), 11);
        // Two threads: the other thread stops soon after. Its items take 5 ms each so that the
        // failing thread's store of the stop flag (a few instructions after the error) comes long
        // before the other could finish the rest (450 ms); the bound leaves room for a loaded CI
        // machine descheduling the failing thread for a while.
        let started = AtomicU32::new(0);
        let r: Result<Vec<u32>, String> = par_try_map(&items, 2, &|&i| {
            started.fetch_add(1, Ordering::Relaxed);
            if i == 10 {
                Err(format!("item {i}"))
            } else {
                std::thread::sleep(std::time::Duration::from_millis(5));
                Ok(i)
            }
        });
        assert_eq!(r.unwrap_err(), "item 10");
        assert!(started.load(Ordering::Relaxed) < 60, "work went on after the error");
    }
}
