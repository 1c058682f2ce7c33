//! Batches in a reproducible order, assembled ahead of the optimiser by background threads.
//!
//! The sample stream is a sequence of epochs, each a seeded permutation of all samples (so a
//! batch mixes episodes of every shard); batch `b` holds stream positions `b*B .. (b+1)*B`, and
//! its random choices (which points) come from a stream seeded by `(seed, b, slot)`. A batch is
//! therefore a pure function of the dataset, the seed and its number: the same for any number
//! of threads, and a run resumed at batch `b` continues exactly where it stopped.

use std::sync::Arc;
use std::sync::mpsc::{Receiver, SyncSender, sync_channel};
use std::thread::JoinHandle;

use rand::Rng;
use rand::seq::SliceRandom;

use crate::config::{ModelConfig, Target};
use crate::dataset::{Dataset, FUTURE};
use crate::sample::{self, Grouped};

/// A batch, flattened row-major, as the model takes it.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Batch {
    pub size: usize,
    pub sa1: Vec<f32>,
    /// Indices into the batch's first-level centres (already offset by the sample's place).
    pub sa2_index: Vec<u32>,
    pub sa2_offset: Vec<f32>,
    pub centres2: Vec<f32>,
    /// The end effector's past motions, `sample::PROPRIO` per sample (zeros, unread, when the
    /// configuration has no proprioception).
    pub proprio: Vec<f32>,
    /// The action head's labels, 6 per sample: the expert's actions or its grasps
    /// (`ModelConfig::target`).
    pub actions: Vec<f32>,
    /// Future object motions, FUTURE x 6 per sample.
    pub future: Vec<f32>,
}

impl Batch {
    /// An empty batch with room for `size` samples of a network configured as `cfg`.
    pub fn with_capacity(cfg: &ModelConfig, size: usize) -> Batch {
        let (s1, s2) = (&cfg.sa1, &cfg.sa2);
        Batch {
            size: 0,
            sa1: Vec::with_capacity(size * s1.centres * s1.samples * (3 + cfg.features.channels())),
            sa2_index: Vec::with_capacity(size * s2.centres * s2.samples),
            sa2_offset: Vec::with_capacity(size * s2.centres * s2.samples * 3),
            centres2: Vec::with_capacity(size * s2.centres * 3),
            proprio: Vec::with_capacity(size * sample::PROPRIO),
            actions: Vec::with_capacity(size * 6),
            future: Vec::with_capacity(size * FUTURE * 6),
        }
    }

    pub fn push(
        &mut self,
        cfg: &ModelConfig,
        g: Grouped,
        proprio: &[f32; sample::PROPRIO],
        action: &[f32; 6],
        future: &[[f32; 6]; FUTURE],
    ) {
        let base = (self.size * cfg.sa1.centres) as u32;
        self.proprio.extend_from_slice(proprio);
        self.sa1.extend_from_slice(&g.sa1);
        self.sa2_index.extend(g.sa2_index.iter().map(|i| i + base));
        self.sa2_offset.extend_from_slice(&g.sa2_offset);
        self.centres2.extend_from_slice(&g.centres2);
        self.actions.extend_from_slice(action);
        self.future.extend(future.iter().flatten());
        self.size += 1;
    }
}

/// The permutation of epoch `e`.
fn permutation(n: usize, seed: u64, epoch: u64) -> Vec<u32> {
    let mut p: Vec<u32> = (0..n as u32).collect();
    p.shuffle(&mut h2r_sim::rng::stream("trainer-epoch", &[seed, epoch]));
    p
}

/// Builds batch `b` (cheap to call from any thread; keeps the last epoch's permutation).
pub struct BatchMaker {
    dataset: Arc<Dataset>,
    cfg: ModelConfig,
    batch: usize,
    seed: u64,
    /// The share of samples whose past motions are hidden (zeroed), as at an episode's start.
    proprio_dropout: f32,
    perm: Option<(u64, Vec<u32>)>,
}

impl BatchMaker {
    pub fn new(dataset: Arc<Dataset>, cfg: ModelConfig, batch: usize, seed: u64) -> BatchMaker {
        BatchMaker { dataset, cfg, batch, seed, proprio_dropout: 0.0, perm: None }
    }

    /// Hides the past motions of a share `p` of the samples. A network that sees them leans on
    /// them (the expert's next step is mostly its last one) and, driving the arm itself, then
    /// repeats and amplifies its own first, poorly seen motions; samples without them make it
    /// learn the motion from the cloud as well.
    pub fn with_proprio_dropout(mut self, p: f32) -> BatchMaker {
        self.proprio_dropout = p;
        self
    }

    /// The sample at stream position `p`.
    fn at(&mut self, p: u64) -> usize {
        let n = self.dataset.len() as u64;
        let (epoch, offset) = (p / n, p % n);
        if self.perm.as_ref().is_none_or(|(e, _)| *e != epoch) {
            self.perm = Some((epoch, permutation(n as usize, self.seed, epoch)));
        }
        self.perm.as_ref().expect("just set").1[offset as usize] as usize
    }

    pub fn make(&mut self, b: u64) -> Batch {
        let mut out = Batch::with_capacity(&self.cfg, self.batch);
        for slot in 0..self.batch {
            let i = self.at(b * self.batch as u64 + slot as u64);
            let mut rng = h2r_sim::rng::stream("trainer-points", &[self.seed, b, slot as u64]);
            let (ep, step) = self.dataset.sample(i);
            let view = ep.view(step);
            let features = sample::point_features(&self.cfg, &view, &mut rng);
            let g = sample::group(&self.cfg, &features);
            let mut proprio = sample::proprio_input(&self.cfg, &view);
            if self.proprio_dropout > 0.0 && rng.random::<f32>() < self.proprio_dropout {
                proprio = [0.0; sample::PROPRIO];
            }
            let label = match self.cfg.target {
                Target::Step => &ep.actions[step],
                // `train` refuses episodes without a grasp for this target.
                Target::Grasp => &ep.grasps[step],
            };
            out.push(&self.cfg, g, &proprio, label, &ep.future[step]);
        }
        out
    }

    /// Epoch and position in it of batch `b`'s first sample.
    pub fn position(&self, b: u64) -> (u64, u64) {
        let p = b * self.batch as u64;
        let n = self.dataset.len() as u64;
        (p / n, p % n)
    }
}

/// Batches `start, start + 1, ...` from `threads` background threads, handed out in order.
pub struct Loader {
    receivers: Vec<Receiver<Batch>>,
    handles: Vec<JoinHandle<()>>,
    next: u64,
    start: u64,
}

impl Loader {
    pub fn new(maker: &BatchMaker, start: u64, threads: usize) -> Loader {
        let threads = threads.max(1);
        let mut receivers = Vec::new();
        let mut handles = Vec::new();
        for w in 0..threads as u64 {
            let (tx, rx): (SyncSender<Batch>, Receiver<Batch>) = sync_channel(2);
            let mut m = BatchMaker::new(maker.dataset.clone(), maker.cfg.clone(), maker.batch, maker.seed)
                .with_proprio_dropout(maker.proprio_dropout);
            let step = threads as u64;
            handles.push(std::thread::spawn(move || {
                let mut b = start + w;
                // Ends when the receiver is dropped.
                while tx.send(m.make(b)).is_ok() {
                    b += step;
                }
            }));
            receivers.push(rx);
        }
        Loader { receivers, handles, next: start, start }
    }

    /// The next batch and its number.
    pub fn next_batch(&mut self) -> (u64, Batch) {
        let w = ((self.next - self.start) % self.receivers.len() as u64) as usize;
        let b = self.receivers[w].recv().expect("loader threads run until the loader is dropped");
        self.next += 1;
        (self.next - 1, b)
    }
}

impl Drop for Loader {
    fn drop(&mut self) {
        self.receivers.clear();
        for h in self.handles.drain(..) {
            let _ = h.join();
        }
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use crate::dataset::EpisodeSteps;
    use crate::flow::identity_motions;
    use h2r_sim::camera::PointCloud;
    use h2r_sim::math::Pose;
    use rand::Rng;

    pub(crate) fn synthetic_dataset(episodes: u64, steps: usize) -> Dataset {
        let eps = (0..episodes)
            .map(|seed| {
                let mut r = h2r_sim::rng::stream("test-dataset", &[seed]);
                let cloud = |r: &mut rand_chacha::ChaCha8Rng| PointCloud {
                    points: (0..1024).map(|_| std::array::from_fn(|_| r.random_range(-0.1..0.1))).collect(),
                    labels: (0..1024).map(|i| (i % 3 == 0) as u8).collect(),
                };
                EpisodeSteps {
                    campaign: "test".into(),
                    seed,
                    clouds: (0..steps).map(|_| cloud(&mut r)).collect(),
                    ee: vec![Pose::identity(); steps],
                    motions: vec![identity_motions(); steps],
                    actions: (0..steps)
                        .map(|s| [s as f32 * 1e-3, 0.0, 0.0, 0.0, 0.0, seed as f32 * 1e-2])
                        .collect(),
                    future: vec![[[0.0; 6]; FUTURE]; steps],
                    grasps: (0..steps).map(|s| [0.3, 0.0, s as f32 * 1e-2, 0.0, 0.0, 0.0]).collect(),
                }
            })
            .collect();
        Dataset::from_episodes(eps).unwrap()
    }

    #[test]
    fn batches_are_the_same_for_any_number_of_threads_and_from_any_start() {
        let ds = Arc::new(synthetic_dataset(5, 7));
        let cfg = ModelConfig::small();
        let mut maker = BatchMaker::new(ds.clone(), cfg.clone(), 8, 42);
        let direct: Vec<Batch> = (0..12).map(|b| maker.make(b)).collect();
        for threads in [1, 3] {
            let mut l = Loader::new(&maker, 0, threads);
            for (b, want) in direct.iter().enumerate() {
                let (n, got) = l.next_batch();
                assert_eq!(n, b as u64);
                assert!(&got == want, "batch {b} differs with {threads} threads");
            }
        }
        // Resuming at batch 7 continues the same stream.
        let mut l = Loader::new(&maker, 7, 2);
        assert!(l.next_batch().1 == direct[7]);
        // Another seed gives another order.
        assert!(BatchMaker::new(ds, cfg, 8, 43).make(0) != direct[0]);
    }

    #[test]
    fn every_epoch_visits_every_sample_once() {
        let ds = Arc::new(synthetic_dataset(3, 4)); // 12 samples, batches of 4: 3 per epoch
        let mut maker = BatchMaker::new(ds, ModelConfig::small(), 4, 1);
        for epoch in 0..2u64 {
            let mut seen: Vec<(u32, u32)> = (0..3)
                .flat_map(|b| {
                    let batch = maker.make(epoch * 3 + b);
                    // The action encodes (step, episode).
                    batch
                        .actions
                        .chunks(6)
                        .map(|a| ((a[0] * 1e3).round() as u32, (a[5] * 1e2).round() as u32))
                        .collect::<Vec<_>>()
                })
                .collect();
            seen.sort();
            let all: Vec<(u32, u32)> = (0..4).flat_map(|s| (0..3).map(move |e| (s, e))).collect();
            let mut all = all;
            all.sort();
            assert_eq!(seen, all, "epoch {epoch}");
            assert_eq!(maker.position(epoch * 3), (epoch, 0));
        }
    }
}
