//! The demonstrations a training run learns from: the episodes an index query names, read
//! through `storage`'s shard reader on several threads, reduced to what the samples need (the
//! approach steps' clouds, poses, flow motions, expert actions and future object motions).
//!
//! Everything is held in memory (about 14 KB per step, 1,024 labelled points), so that samples
//! can be drawn uniformly across all shards in any order; a 24 GiB machine holds about a
//! million steps.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::Mutex;
use std::sync::atomic::{AtomicUsize, Ordering};

use h2r_sim::camera::PointCloud;
use h2r_sim::episode::Phase;
use h2r_sim::math::Pose;
use h2r_sim::policy::delta_components;
use h2r_storage::index::IndexedEpisode;
use h2r_storage::record::Episode;
use h2r_storage::shard::{CloudSteps, ShardReader};
use sha2::{Digest, Sha256};

use crate::flow::{FlowTracker, PastMotions};
use crate::sample::ObservationView;

/// Future steps of object motion kept per sample (the paper's 3).
pub const FUTURE: usize = 3;

#[derive(Debug, thiserror::Error)]
pub enum DatasetError {
    #[error("{0}")]
    Shard(#[from] h2r_storage::shard::ShardError),
    #[error("the query matched no episodes with approach steps; nothing to learn from")]
    Empty,
    #[error("episode {seed} of campaign {campaign} is not in {path}: {what}")]
    Missing { seed: i64, campaign: String, path: PathBuf, what: String },
}

/// One episode's approach steps.
#[derive(Clone)]
pub struct EpisodeSteps {
    pub campaign: String,
    pub seed: u64,
    pub clouds: Vec<PointCloud>,
    pub ee: Vec<Pose>,
    pub motions: Vec<PastMotions>,
    /// The expert's 6-D egocentric action (translation, XYZ Euler).
    pub actions: Vec<[f32; 6]>,
    /// The object's motion over the next 1..=FUTURE steps, in the current end-effector frame.
    pub future: Vec<[[f32; 6]; FUTURE]>,
    /// Where the gripper closed, relative to the object, carried to the object's pose at each
    /// step and given in that step's end-effector frame (6-D like the actions); empty for an
    /// episode that never closed the gripper.
    pub grasps: Vec<[f32; 6]>,
}

impl EpisodeSteps {
    pub fn len(&self) -> usize {
        self.clouds.len()
    }

    pub fn is_empty(&self) -> bool {
        self.clouds.is_empty()
    }

    /// Whether every sample has a grasp label (the episode closed the gripper).
    pub fn has_grasps(&self) -> bool {
        self.grasps.len() == self.len()
    }

    /// The observation at approach step `i`, with its past.
    pub fn view(&self, i: usize) -> ObservationView<'_> {
        let past = |k: usize| i.saturating_sub(k);
        ObservationView {
            clouds: std::array::from_fn(|k| &self.clouds[past(k)]),
            ee: std::array::from_fn(|k| self.ee[past(k)]),
            motions: &self.motions[i],
        }
    }
}

fn six(p: &Pose) -> [f32; 6] {
    let (t, r) = delta_components(p);
    [t[0] as f32, t[1] as f32, t[2] as f32, r[0] as f32, r[1] as f32, r[2] as f32]
}

/// Whether a recorded step is a sample: the policy acts (and its flow tracker sees clouds)
/// only while approaching; the step that closes the gripper is recorded in the Close phase and
/// is not an action to imitate; an empty view has nothing to learn from.
pub fn is_sample(s: &h2r_storage::record::Step) -> bool {
    is_sample_view(s.phase, &s.cloud)
}

/// [`is_sample`] for a step of any source.
pub fn is_sample_view(phase: Phase, cloud: &PointCloud) -> bool {
    phase == Phase::Approach && !cloud.is_empty()
}

/// What a sample needs of a recorded step, whether from a shard or straight from the simulator.
pub struct StepView<'a> {
    pub phase: Phase,
    pub cloud: &'a PointCloud,
    pub ee_pose: Pose,
    pub object_pose: Pose,
    /// The action to imitate (6-D egocentric).
    pub action: [f64; 6],
}

/// The samples of one recorded episode: its approach steps with a non-empty view.
pub fn episode_steps(campaign: &str, ep: &Episode) -> EpisodeSteps {
    let views = ep.steps.iter().map(|s| StepView {
        phase: s.phase,
        cloud: &s.cloud,
        ee_pose: s.ee_pose,
        object_pose: s.object_pose,
        action: s.ee_delta,
    });
    samples_of(campaign, ep.info.seed, &views.collect::<Vec<_>>())
}

/// The samples of an episode's steps (all of them, in order): the approach steps with a view.
pub fn samples_of(campaign: &str, seed: u64, steps: &[StepView]) -> EpisodeSteps {
    let mut out = EpisodeSteps {
        campaign: campaign.to_string(),
        seed,
        clouds: Vec::new(),
        ee: Vec::new(),
        motions: Vec::new(),
        actions: Vec::new(),
        future: Vec::new(),
        grasps: Vec::new(),
    };
    // The step that closes the gripper records the hand where it closed.
    let grasp = steps.iter().find(|s| s.phase == Phase::Close).map(|s| s.object_pose.inverse() * s.ee_pose);
    let mut tracker = FlowTracker::default();
    let last = steps.len().saturating_sub(1);
    for (i, s) in steps.iter().enumerate() {
        if !is_sample_view(s.phase, s.cloud) {
            continue;
        }
        let motions = tracker.push(s.cloud, &s.ee_pose);
        let ee_inv = s.ee_pose.inverse();
        let now = ee_inv * s.object_pose;
        let future = std::array::from_fn(|k| {
            let later = &steps[(i + k + 1).min(last)];
            six(&((ee_inv * later.object_pose) * now.inverse()))
        });
        out.clouds.push(s.cloud.clone());
        out.ee.push(s.ee_pose);
        out.motions.push(motions);
        out.actions.push(s.action.map(|v| v as f32));
        out.future.push(future);
        if let Some(g) = &grasp {
            out.grasps.push(six(&(now * g)));
        }
    }
    out
}

/// All the samples of a query's episodes.
pub struct Dataset {
    pub episodes: Vec<EpisodeSteps>,
    /// For each sample, its episode and step.
    index: Vec<(u32, u32)>,
    /// A digest of the episodes (campaign, seed, steps) in order: a resumed run checks it.
    pub fingerprint: String,
}

impl Dataset {
    /// Reads `rows` (an index query's answer) from the shards under `data`, on `threads` threads.
    /// The order is the rows' sorted by (campaign, seed), whatever the threads do.
    pub fn load(data: &Path, rows: &[IndexedEpisode], threads: usize) -> Result<Dataset, DatasetError> {
        let mut by_shard: BTreeMap<&str, Vec<&IndexedEpisode>> = BTreeMap::new();
        for r in rows {
            by_shard.entry(r.shard.as_str()).or_default().push(r);
        }
        let shards: Vec<(&str, Vec<&IndexedEpisode>)> = by_shard.into_iter().collect();
        let next = AtomicUsize::new(0);
        let results = Mutex::new(Vec::new());
        let failure = Mutex::new(None);
        std::thread::scope(|s| {
            for _ in 0..threads.max(1) {
                s.spawn(|| {
                    loop {
                        let i = next.fetch_add(1, Ordering::Relaxed);
                        let Some((shard, eps)) = shards.get(i) else { break };
                        match load_shard(&data.join(shard), eps) {
                            Ok(mut v) => results.lock().expect("results").append(&mut v),
                            Err(e) => {
                                failure.lock().expect("failure").get_or_insert(e);
                                break;
                            }
                        }
                    }
                });
            }
        });
        if let Some(e) = failure.into_inner().expect("failure") {
            return Err(e);
        }
        let mut episodes = results.into_inner().expect("results");
        episodes.retain(|e: &EpisodeSteps| !e.is_empty());
        episodes.sort_by(|a, b| (&a.campaign, a.seed).cmp(&(&b.campaign, b.seed)));
        Dataset::from_episodes(episodes)
    }

    pub fn from_episodes(episodes: Vec<EpisodeSteps>) -> Result<Dataset, DatasetError> {
        let mut index = Vec::new();
        let mut fp = Sha256::new();
        for (e, ep) in episodes.iter().enumerate() {
            fp.update(ep.campaign.as_bytes());
            fp.update([0]);
            fp.update(ep.seed.to_le_bytes());
            fp.update((ep.len() as u64).to_le_bytes());
            index.extend((0..ep.len()).map(|s| (e as u32, s as u32)));
        }
        if index.is_empty() {
            return Err(DatasetError::Empty);
        }
        Ok(Dataset { episodes, index, fingerprint: hex::encode(fp.finalize()) })
    }

    pub fn len(&self) -> usize {
        self.index.len()
    }

    pub fn is_empty(&self) -> bool {
        self.index.is_empty()
    }

    /// Sample `i`: its episode and approach step.
    pub fn sample(&self, i: usize) -> (&EpisodeSteps, usize) {
        let (e, s) = self.index[i];
        (&self.episodes[e as usize], s as usize)
    }
}

fn load_shard(path: &Path, rows: &[&IndexedEpisode]) -> Result<Vec<EpisodeSteps>, DatasetError> {
    let reader = ShardReader::open(path)?;
    let mut out = Vec::with_capacity(rows.len());
    for r in rows {
        let ep = reader.read_episode_with(r.seed as u64, CloudSteps::ThroughApproach).map_err(|e| {
            DatasetError::Missing {
                seed: r.seed,
                campaign: r.campaign.clone(),
                path: path.to_path_buf(),
                what: e.to_string(),
            }
        })?;
        out.push(episode_steps(&r.campaign, &ep));
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use h2r_sim::config::SimConfig;
    use h2r_sim::episode::{EpisodeOptions, run_episode};
    use h2r_sim::objects::ObjectSource;
    use h2r_sim::scene::{self, Preset};
    use h2r_storage::record::{Provenance, from_sim};
    use nalgebra::Point3;

    /// A recorded episode: the scripted grasp on a t0 scene, through storage's record type.
    fn recorded(scene_id: u64) -> Episode {
        let preset = Preset::by_name("t0").unwrap();
        let scene =
            std::sync::Arc::new(scene::synthesize(&preset, scene_id, &ObjectSource::Procedural).unwrap());
        let config = SimConfig::default();
        let mut policy = h2r_sim::scripted::ScriptedGrasp::default();
        let r =
            run_episode(scene.clone(), &mut policy, &EpisodeOptions { config: config.clone(), record: true });
        let prov = Provenance { campaign: "test".into(), planner_params_json: "{}".into(), wall_time_s: 0.0 };
        from_sim(&scene, &r, &config, &prov)
    }

    #[test]
    fn flow_on_a_simulated_episode_follows_the_true_object_motion() {
        let ep = recorded(3);
        let steps = episode_steps("test", &ep);
        let kept: Vec<&h2r_storage::record::Step> = ep.steps.iter().filter(|s| is_sample(s)).collect();
        assert_eq!(kept.len(), steps.len());
        assert!(steps.len() > 10, "{} approach steps", steps.len());
        let (mut err, mut moved, mut n) = (0.0, 0.0, 0usize);
        for i in 3..steps.len() {
            let (ee, obj) = (kept[i].ee_pose, kept[i].object_pose);
            for (p, &l) in steps.clouds[i].points.iter().zip(&steps.clouds[i].labels) {
                if l != 0 {
                    continue;
                }
                let p = Point3::new(p[0] as f64, p[1] as f64, p[2] as f64);
                for k in 1..=3 {
                    // Where this object point was k steps ago, in the current end-effector frame.
                    let truth = ee.inverse() * (kept[i - k].object_pose * (obj.inverse() * (ee * p)));
                    let est = steps.motions[i][0][k - 1] * p;
                    err += (est - truth).norm();
                    moved += (truth - p).norm();
                    n += 1;
                }
            }
        }
        assert!(n > 1000, "{n} object points compared");
        let (err, moved) = (err / n as f64, moved / n as f64);
        // The object moves centimetres over three steps; the flow must get most of it right.
        // (Partial views bias point-to-point ICP: with 256 source points and 30 iterations the
        // error is 18 % of the motion on this episode, with the loader's 64 and 8 it is 26 %.)
        assert!(moved > 0.005, "the object hardly moved ({moved} m): no test");
        assert!(err < 0.3 * moved, "flow error {err} m against motion {moved} m");
    }

    #[test]
    fn samples_carry_the_expert_action_and_the_future_object_motion() {
        let ep = recorded(3);
        let steps = episode_steps("test", &ep);
        let kept: Vec<&h2r_storage::record::Step> = ep.steps.iter().filter(|s| is_sample(s)).collect();
        let i = steps.len() / 2;
        assert_eq!(steps.actions[i], kept[i].ee_delta.map(|v| v as f32));
        // The past motions the network may see are the recorded end-effector poses' changes.
        let seen = crate::sample::proprioception(&steps.view(i));
        let last = six(&(kept[i - 1].ee_pose.inverse() * kept[i].ee_pose));
        for j in 0..6 {
            assert!((seen[j] * crate::model::ACTION_SCALE[j] - last[j]).abs() < 1e-6, "{seen:?} vs {last:?}");
        }
        assert!(last[..3].iter().any(|v| v.abs() > 1e-3), "the hand did not move: no test");
        // future[0] carries the object from now to the next step, in the end-effector frame.
        let next = ep.steps.iter().position(|s| s.step == kept[i].step).unwrap() + 1;
        let f = steps.future[i][0].map(f64::from);
        let d = h2r_sim::policy::delta_pose(&[f[0], f[1], f[2]], &[f[3], f[4], f[5]]);
        let ee_inv = kept[i].ee_pose.inverse();
        let want = (ee_inv * ep.steps[next].object_pose) * (ee_inv * kept[i].object_pose).inverse();
        assert!((d.translation.vector - want.translation.vector).norm() < 1e-5);
        assert!(d.rotation.angle_to(&want.rotation) < 1e-4);
        // The grasp label: where the gripper closed, held in the object's frame, carried to
        // where the object is at each step, seen from that step's hand.
        let close = ep.steps.iter().find(|s| s.phase == Phase::Close).expect("the scripted grasp closes");
        let held = close.object_pose.inverse() * close.ee_pose;
        assert_eq!(steps.grasps.len(), steps.len());
        for i in [0, i, steps.len() - 1] {
            let g = steps.grasps[i].map(f64::from);
            let g = h2r_sim::policy::pose_from_components(&[g[0], g[1], g[2]], &[g[3], g[4], g[5]]);
            let want = kept[i].ee_pose.inverse() * kept[i].object_pose * held;
            assert!((g.translation.vector - want.translation.vector).norm() < 1e-5, "step {i}");
            assert!(g.rotation.angle_to(&want.rotation) < 1e-4, "step {i}");
        }
        // From the first step the grasp is far; on the last approach step, one step away at most.
        assert!(g_norm(&steps.grasps[0]) > 0.2, "{:?}", steps.grasps[0]);
        assert!(g_norm(&steps.grasps[steps.len() - 1]) < 0.06, "{:?}", steps.grasps[steps.len() - 1]);
    }

    fn g_norm(g: &[f32; 6]) -> f32 {
        (g[0] * g[0] + g[1] * g[1] + g[2] * g[2]).sqrt()
    }
}
