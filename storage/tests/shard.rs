//! Shards round-trip real episodes, seek by seed, and reject damage with clear errors.

mod common;

use std::fs;
use std::path::Path;

use h2r_sim::episode::Phase;
use h2r_storage::record::{CloudSource, Episode, Observations};
use h2r_storage::shard::{CloudSteps, ShardMeta, ShardOptions, ShardReader, ShardSet, ShardWriter, recover};

fn meta() -> ShardMeta {
    meta_with(Observations::Full)
}

fn meta_with(observations: Observations) -> ShardMeta {
    ShardMeta { campaign: "test".into(), writer: "tests".into(), spec: None, unit: None, observations }
}

fn write(path: &Path, eps: &[Episode]) -> h2r_storage::shard::ShardInfo {
    write_with(path, eps, Observations::Full)
}

fn write_with(path: &Path, eps: &[Episode], observations: Observations) -> h2r_storage::shard::ShardInfo {
    let mut w = ShardWriter::create(path, meta_with(observations), &ShardOptions::default()).unwrap();
    for e in eps {
        w.append(e).unwrap();
    }
    w.finish().unwrap()
}

fn assert_same(a: &Episode, b: &Episode) {
    assert_eq!(a.info.seed, b.info.seed);
    let mut ia = a.info.clone();
    let mut ib = b.info.clone();
    ia.timestamp = None;
    ib.timestamp = None;
    assert_eq!(ia, ib);
    let mut oa = a.outcome.clone();
    let mut ob = b.outcome.clone();
    oa.timestamp = None;
    ob.timestamp = None;
    assert_eq!(oa, ob);
    assert_eq!(a.steps.len(), b.steps.len());
    for (x, y) in a.steps.iter().zip(&b.steps) {
        assert_eq!(
            (x.step, x.frame, x.phase, x.joints, x.ee_delta, x.joint_targets),
            (y.step, y.frame, y.phase, y.joints, y.ee_delta, y.joint_targets)
        );
        assert_eq!(x.time_s, y.time_s);
        assert!((x.ee_pose.translation.vector - y.ee_pose.translation.vector).norm() < 1e-12);
        assert!(x.object_pose.rotation.angle_to(&y.object_pose.rotation) < 1e-9);
        assert_eq!(x.cloud.points, y.cloud.points);
        assert_eq!(x.cloud.labels, y.cloud.labels);
        assert_eq!((x.close_gripper, &x.motion), (y.close_gripper, &y.motion));
    }
    let (ga, gb) = (a.geometry.as_ref().unwrap(), b.geometry.as_ref().unwrap());
    assert_eq!(ga.object.vertices, gb.object.vertices);
    assert_eq!(ga.hand.triangles, gb.hand.triangles);
}

#[test]
fn episodes_round_trip_and_seek_by_seed() {
    let dir = tempfile::tempdir().unwrap();
    let eps: Vec<Episode> = [3, 11, 7].into_iter().map(common::episode).collect();
    assert!(eps.iter().all(|e| e.steps.len() > 5), "real episodes have steps");
    let path = dir.path().join("a.mcap");
    let info = write(&path, &eps);
    assert_eq!(info.episodes.len(), 3);
    assert_eq!(info.bytes, fs::metadata(&path).unwrap().len());
    assert!(!dir.path().join(".a.mcap.partial").exists(), "the temporary file is renamed");
    let r = ShardReader::open(&path).unwrap();
    assert_eq!(r.episodes().iter().map(|e| e.seed).collect::<Vec<_>>(), vec![3, 11, 7]);
    // Seek to the middle one, then read all in order.
    assert_same(&r.read_episode(11).unwrap(), &eps[1]);
    for (got, want) in r.iter().zip(&eps) {
        assert_same(&got.unwrap(), want);
    }
    let err = r.read_episode(99).unwrap_err().to_string();
    assert!(err.contains("a.mcap") && err.contains("99"), "{err}");
    // Every message decodes and the chunk CRCs hold.
    let n = r.validate().unwrap();
    let steps: usize = eps.iter().map(|e| e.steps.len()).sum();
    assert_eq!(n, 4 * steps + 3 * 3);
    let stats = r.stats();
    assert_eq!(stats.messages as usize, n);
    assert!(stats.topics.iter().any(|t| t.topic == "/camera/points" && t.schema == "foxglove.PointCloud"));
    // The recorded checksum is the file's.
    use sha2::Digest;
    assert_eq!(info.sha256, hex::encode(sha2::Sha256::digest(fs::read(&path).unwrap())));
    assert!(r.iter().all(|e| e.unwrap().clouds == CloudSource::Recorded));
    assert_eq!(r.observations(), Observations::Full);
}

#[test]
fn compact_shards_store_no_clouds_and_give_them_back_re_rendered() {
    let dir = tempfile::tempdir().unwrap();
    let eps: Vec<Episode> = [3, 11, 7].into_iter().map(common::episode).collect();
    let full = write_with(&dir.path().join("full.mcap"), &eps, Observations::Full);
    let path = dir.path().join("compact.mcap");
    let compact = write_with(&path, &eps, Observations::Compact);
    let r = ShardReader::open(&path).unwrap();
    assert_eq!(r.observations(), Observations::Compact);
    assert_eq!(r.meta().observations, Observations::Compact);
    // Every step's cloud, re-rendered, is the one recorded (assert_same compares bits).
    for (got, want) in r.iter().zip(&eps) {
        let got = got.unwrap();
        assert_eq!(got.clouds, CloudSource::Rendered);
        assert_same(&got, want);
    }
    // Three messages per step (no cloud), and the robot's meshes only in the first episode.
    let steps: usize = eps.iter().map(|e| e.steps.len()).sum();
    assert_eq!(r.validate().unwrap(), 3 * steps + 3 * 3);
    assert!(!r.stats().topics.iter().any(|t| t.topic == "/camera/points" && t.messages > 0));
    assert!(
        compact.bytes * 4 < full.bytes,
        "compact {} bytes against full {}: the clouds are most of a shard",
        compact.bytes,
        full.bytes
    );
}

#[test]
fn a_read_through_the_approach_re_renders_only_the_steps_up_to_its_end() {
    let dir = tempfile::tempdir().unwrap();
    let eps: Vec<Episode> = [3, 11, 7].into_iter().map(common::episode).collect();
    let path = dir.path().join("compact.mcap");
    write_with(&path, &eps, Observations::Compact);
    let r = ShardReader::open(&path).unwrap();
    let mut skipped = 0;
    for want in &eps {
        let got = r.read_episode_with(want.seed(), CloudSteps::ThroughApproach).unwrap();
        assert_eq!(got.clouds, CloudSource::Rendered);
        let end = want.steps.iter().rposition(|s| s.phase == Phase::Approach).unwrap() + 1;
        skipped += want.steps.len() - end;
        for (i, (x, y)) in got.steps.iter().zip(&want.steps).enumerate() {
            if i < end {
                assert_eq!(
                    (&x.cloud.points, &x.cloud.labels),
                    (&y.cloud.points, &y.cloud.labels),
                    "step {i}"
                );
            } else {
                assert!(x.cloud.is_empty() && !y.cloud.is_empty(), "step {i} is not rendered");
            }
        }
    }
    assert!(skipped > 0, "some episode closes after approaching");
    // A full shard gives every recorded cloud whichever steps are asked for.
    let path = dir.path().join("full.mcap");
    write(&path, &eps);
    let r = ShardReader::open(&path).unwrap();
    assert_same(&r.read_episode_with(3, CloudSteps::ThroughApproach).unwrap(), &eps[0]);
}

#[test]
fn same_episodes_give_the_same_bytes() {
    let dir = tempfile::tempdir().unwrap();
    let eps = vec![common::episode(5)];
    let a = write(&dir.path().join("a.mcap"), &eps);
    let b = write(&dir.path().join("b.mcap"), &[common::episode(5)]);
    assert_eq!(a.sha256, b.sha256);
}

#[test]
fn damaged_shards_are_rejected_by_name_and_truncated_ones_recovered() {
    let dir = tempfile::tempdir().unwrap();
    let eps: Vec<Episode> = [1, 2, 4].into_iter().map(common::episode).collect();
    let path = dir.path().join("good.mcap");
    // Small chunks, so a truncation leaves whole chunks before it.
    let mut w =
        ShardWriter::create(&path, meta(), &ShardOptions { chunk_size: 64 << 10, ..Default::default() })
            .unwrap();
    for e in &eps {
        w.append(e).unwrap();
    }
    w.finish().unwrap();
    let bytes = fs::read(&path).unwrap();

    let truncated = dir.path().join("truncated.mcap");
    fs::write(&truncated, &bytes[..bytes.len() * 3 / 4]).unwrap();
    let err = ShardReader::open(&truncated).err().unwrap().to_string();
    assert!(err.contains("truncated.mcap") && err.contains("truncated"), "{err}");
    let saved = recover(&truncated).unwrap();
    assert!(!saved.is_empty() && saved.len() < 3, "recovered {} of 3 episodes", saved.len());
    for (s, e) in saved.iter().zip(&eps) {
        assert_same(s, e);
    }

    let garbage = dir.path().join("garbage.mcap");
    fs::write(&garbage, b"this is not an mcap file at all").unwrap();
    let err = ShardReader::open(&garbage).err().unwrap().to_string();
    assert!(err.contains("garbage.mcap") && err.contains("magic"), "{err}");

    // A flipped byte inside a compressed chunk: the deep check names the file.
    let flipped = dir.path().join("flipped.mcap");
    let mut b = bytes.clone();
    let mid = b.len() / 2;
    b[mid] ^= 0xff;
    fs::write(&flipped, &b).unwrap();
    let result = ShardReader::open(&flipped).and_then(|r| r.validate());
    let err = result.expect_err("a flipped byte is detected").to_string();
    assert!(err.contains("flipped.mcap"), "{err}");

    // A flipped byte anywhere: every read either works or names the file, none panics or asks
    // for an absurd allocation (the deep check once asked for 225 GB and aborted).
    for k in 0..128 {
        let at = 8 + k * (bytes.len() - 16) / 128;
        let mut b = bytes.clone();
        b[at] ^= 0xff;
        fs::write(&flipped, &b).unwrap();
        let checks = ShardReader::open(&flipped).and_then(|r| {
            let n = r.validate();
            let read: Vec<_> = r.episodes().iter().map(|e| r.read_episode(e.seed).map(|_| ())).collect();
            n.map(|_| read)
        });
        let named = |e: &dyn std::fmt::Display| e.to_string().contains("flipped.mcap");
        match checks {
            Ok(reads) => {
                for e in reads.iter().filter_map(|r| r.as_ref().err()) {
                    assert!(named(e), "byte {at}: {e}");
                }
            }
            Err(e) => assert!(named(&e), "byte {at}: {e}"),
        }
    }
}

#[test]
fn unfinished_writers_leave_nothing_and_sets_rotate() {
    let dir = tempfile::tempdir().unwrap();
    let e = common::episode(9);
    {
        let mut w =
            ShardWriter::create(&dir.path().join("x.mcap"), meta(), &ShardOptions::default()).unwrap();
        w.append(&e).unwrap();
    }
    assert_eq!(fs::read_dir(dir.path()).unwrap().count(), 0, "a dropped writer leaves no file");
    let mut set =
        ShardSet::new(dir.path(), "part", meta(), ShardOptions { max_episodes: 2, ..Default::default() });
    for _ in 0..5 {
        set.append(&e).unwrap();
    }
    let shards = set.finish().unwrap();
    assert_eq!(shards.iter().map(|s| s.episodes.len()).collect::<Vec<_>>(), vec![2, 2, 1]);
    assert!(shards[2].path.ends_with("part-000002.mcap"));
    let err =
        ShardWriter::create(&shards[0].path, meta(), &ShardOptions::default()).err().unwrap().to_string();
    assert!(err.contains("already exists"), "{err}");
}

#[test]
fn infos_and_outcomes_sit_in_chunks_of_their_own() {
    let dir = tempfile::tempdir().unwrap();
    let eps: Vec<Episode> = [3, 11].into_iter().map(common::episode).collect();
    let path = dir.path().join("c.mcap");
    write(&path, &eps);
    let r = ShardReader::open(&path).unwrap();
    let summary = r.summary();
    let topic = |id: &u16| summary.channels[id].topic.clone();
    let topics: Vec<Vec<String>> =
        summary.chunk_indexes.iter().map(|c| c.message_index_offsets.keys().map(topic).collect()).collect();
    // Info (with the schema records, in the first), the scene and steps, the outcome; twice.
    assert_eq!(topics.len(), 6, "{topics:?}");
    for (i, t) in topics.iter().enumerate() {
        match i % 3 {
            0 => assert_eq!(t, &["/episode/info"]),
            1 => assert!(t.len() == 5 && !t.iter().any(|t| t.starts_with("/episode/")), "{t:?}"),
            _ => assert_eq!(t, &["/episode/outcome"]),
        }
    }
    // So reading the summaries decompresses a few KB, not the steps.
    let small: u64 = summary
        .chunk_indexes
        .iter()
        .enumerate()
        .filter(|(i, _)| i % 3 != 1)
        .map(|(_, c)| c.uncompressed_size)
        .sum();
    assert!(small < 64 << 10, "{small} bytes in the info and outcome chunks");
    assert_eq!(r.summaries().unwrap().len(), 2);
}
