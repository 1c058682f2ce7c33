//! DAgger (Ross, Gordon and Bagnell, 2011): the learnt policy drives, the privileged expert
//! labels every state it drives into, and those states join the training set. A policy trained
//! on the expert's own trajectories only has never seen the states its own errors lead to, and
//! one that sees its past motions learns to repeat them; the expert's labels on the learner's
//! states teach it to correct.
//!
//! The labelled episodes stay in memory (they are training data of one run, not a dataset to
//! index); a run that is stopped collects them again when restarted.

use std::collections::BTreeMap;
use std::sync::Arc;

use candle_core::Device;
use h2r_sim::batch::run_scenes;
use h2r_sim::episode::{EpisodeOptions, StepRecord};
use h2r_sim::expert::{Expert, ExpertParams};
use h2r_sim::policy::{Action, Motion, Observation, Policy, delta_components};
use h2r_sim::robot::{Link, fk_link};
use h2r_sim::scene::{Preset, Scene, SceneError};

use crate::config::ModelConfig;
use crate::dataset::{EpisodeSteps, StepView, samples_of};
use crate::model::Params;
use crate::policy::{GraspTrigger, LearnedPolicy};

/// The learner driving, with the expert beside it planning afresh from every state.
pub struct Shadowed {
    learner: LearnedPolicy,
    expert: Expert,
    /// The expert's action (6-D egocentric) for each step the learner moved in.
    labels: BTreeMap<u32, [f64; 6]>,
    scene_id: u64,
}

impl Shadowed {
    pub fn new(learner: LearnedPolicy, expert: Expert) -> Shadowed {
        Shadowed { learner, expert, labels: BTreeMap::new(), scene_id: 0 }
    }

    pub fn labels(&self) -> &BTreeMap<u32, [f64; 6]> {
        &self.labels
    }
}

fn six(p: &h2r_sim::math::Pose) -> [f64; 6] {
    let (t, r) = delta_components(p);
    [t[0], t[1], t[2], r[0], r[1], r[2]]
}

impl Policy for Shadowed {
    fn name(&self) -> String {
        "learned".into()
    }

    /// The expert needs the scene's truth; the learner ignores it (it reads only the cloud and
    /// the end-effector pose).
    fn privileged(&self) -> bool {
        true
    }

    fn reset(&mut self, scene: &Scene) {
        self.learner.reset(scene);
        self.expert.reset(scene);
        self.labels.clear();
        self.scene_id = scene.index.scene_id;
    }

    fn act(&mut self, obs: &Observation) -> Action {
        let action = self.learner.act(obs);
        if action.close_gripper || obs.cloud.is_empty() {
            return action;
        }
        let Some(base) = obs.privileged.as_ref().map(|p| p.base) else { return action };
        self.expert.replan_next();
        // The expert's next waypoint as the hand's motion from here, as a recorded episode
        // gives it (`sim::episode`: the hand at the joint targets, in the hand's frame); a hold
        // or a close (the expert is on its grasp) is no motion.
        let label = match self.expert.act(obs).motion {
            Motion::Joints(q) => six(&(obs.ee_pose.inverse() * base * fk_link(&q, Link::Hand, 0.0))),
            Motion::Delta { translation: t, rotation: r } => [t[0], t[1], t[2], r[0], r[1], r[2]],
            Motion::Hold => [0.0; 6],
        };
        self.labels.insert(obs.step, label);
        action
    }
}

/// The samples of a learner-driven episode, labelled with the expert's actions.
pub fn labelled_samples(
    campaign: &str,
    scene_id: u64,
    records: &[StepRecord],
    labels: &BTreeMap<u32, [f64; 6]>,
) -> EpisodeSteps {
    let views: Vec<StepView> = records
        .iter()
        .map(|r| StepView {
            phase: r.phase,
            cloud: &r.cloud,
            ee_pose: r.ee_pose,
            object_pose: r.object_pose,
            // Every approach step with a view has a label (the learner moved in it).
            action: labels.get(&r.step).copied().unwrap_or([0.0; 6]),
        })
        .collect();
    samples_of(campaign, scene_id, &views)
}

/// What one round of collection needs.
pub struct Collect<'a> {
    pub preset: &'a Preset,
    pub scene_ids: &'a [u64],
    pub threads: usize,
    pub model: &'a ModelConfig,
    pub params: Arc<Params>,
    pub device: Device,
    pub trigger: GraspTrigger,
    pub expert: ExpertParams,
    /// The name the episodes go by in the dataset (their "campaign").
    pub name: String,
}

/// How a round's episodes ended, for the log.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct RoundOutcomes {
    pub episodes: usize,
    pub successes: usize,
    pub samples: usize,
}

/// Runs the learner on the scenes with the expert labelling, and returns the labelled samples.
pub fn collect(
    c: &Collect,
    tick: &(dyn Fn() + Sync),
) -> Result<(Vec<EpisodeSteps>, RoundOutcomes), SceneError> {
    let opts = EpisodeOptions { record: true, ..Default::default() };
    let make = || {
        let learner = LearnedPolicy::new(c.model.clone(), c.params.clone(), c.device.clone(), c.trigger);
        Shadowed::new(learner, Expert::new(c.expert.clone()))
    };
    let finish = |p: &Shadowed, r: &h2r_sim::episode::EpisodeResult| {
        (labelled_samples(&c.name, p.scene_id, &r.records, p.labels()), r.outcome.status)
    };
    let done = run_scenes(c.preset, c.scene_ids, c.threads, &opts, &make, &finish, tick)?;
    let mut out = RoundOutcomes { episodes: done.len(), ..Default::default() };
    let mut episodes = Vec::with_capacity(done.len());
    for f in done {
        let (steps, status) = f.extra;
        out.successes += usize::from(status == h2r_sim::rules::Status::Success);
        out.samples += steps.len();
        if !steps.is_empty() {
            episodes.push(steps);
        }
    }
    Ok((episodes, out))
}

#[cfg(test)]
mod tests {
    use super::*;
    use h2r_sim::episode::run_episode;
    use h2r_sim::objects::ObjectSource;

    fn learner(cfg: &ModelConfig) -> LearnedPolicy {
        let params = crate::model::init(cfg, 1, &Device::Cpu).unwrap();
        LearnedPolicy::new(cfg.clone(), Arc::new(params), Device::Cpu, GraspTrigger::default())
    }

    #[test]
    fn the_label_of_the_first_state_is_the_experts_own_first_action_and_every_sample_has_one() {
        let preset = Preset::by_name("t0").unwrap();
        let scene = Arc::new(h2r_sim::scene::synthesize(&preset, 5, &ObjectSource::Procedural).unwrap());
        let opts = EpisodeOptions { record: true, ..Default::default() };
        // The expert alone: its first recorded step's motion.
        let alone = run_episode(scene.clone(), &mut Expert::new(ExpertParams::default()), &opts);
        let first = &alone.records[0];
        assert_eq!(first.step, 0);
        assert!(!first.cloud.is_empty(), "nothing seen at the start: no test");
        let want = six(&first.ee_delta);
        // An untrained learner driving, the expert labelling: the first state is the same.
        let cfg = ModelConfig::small();
        let mut shadowed = Shadowed::new(learner(&cfg), Expert::new(ExpertParams::default()));
        let r = run_episode(scene, &mut shadowed, &opts);
        assert_eq!(shadowed.scene_id, 5, "the samples are named after their scene");
        let got = shadowed.labels()[&0];
        // (A step the expert gives as a delta, such as a lunge, is recorded through the episode's
        // IK: the two agree to its precision, not to the bit.)
        for i in 0..6 {
            assert!((got[i] - want[i]).abs() < 1e-7, "label {got:?}, expert's own step {want:?}");
        }
        assert!(want[..3].iter().any(|v| v.abs() > 1e-3), "the expert did not move: no test");
        // The learner's own path differs from the expert's, and every sample carries the
        // expert's label for its state.
        let steps = labelled_samples("t", 5, &r.records, shadowed.labels());
        let approach: Vec<&StepRecord> =
            r.records.iter().filter(|s| crate::dataset::is_sample_view(s.phase, &s.cloud)).collect();
        assert_eq!(steps.len(), approach.len());
        assert!(steps.len() > 5);
        for (i, s) in approach.iter().enumerate() {
            let label = shadowed.labels()[&s.step];
            assert_eq!(steps.actions[i], label.map(|v| v as f32));
        }
        let executed: Vec<[f64; 6]> = approach.iter().map(|s| six(&s.ee_delta)).collect();
        let differ = approach.iter().zip(&executed).filter(|(s, e)| {
            let l = shadowed.labels()[&s.step];
            (0..3).any(|k| (l[k] - e[k]).abs() > 1e-3)
        });
        assert!(differ.count() > steps.len() / 2, "the labels are the learner's own motions");
    }
}
