//! Compact shards give back every cloud the policy saw, bit for bit: episodes of every preset,
//! run by the landmark expert, recorded both ways and compared step by step.

use std::sync::Arc;

use h2r_sim::batch::par_try_map;
use h2r_sim::config::SimConfig;
use h2r_sim::episode::{EpisodeOptions, run_episode};
use h2r_sim::expert::{Expert, ExpertParams};
use h2r_sim::objects::ObjectSource;
use h2r_sim::scene::{Preset, synthesize};
use h2r_storage::record::{CloudSource, Episode, Observations, Provenance, from_sim};
use h2r_storage::shard::{ShardMeta, ShardOptions, ShardReader, ShardWriter};

/// Scenes per preset.
const SCENES: u64 = 20;

fn episode(preset: &Preset, id: u64) -> Episode {
    let scene = Arc::new(synthesize(preset, id, &ObjectSource::Procedural).unwrap());
    let config = SimConfig::default();
    let opts = EpisodeOptions { config: config.clone(), record: true };
    let r = run_episode(scene.clone(), &mut Expert::new(ExpertParams::default()), &opts);
    let prov = Provenance { campaign: "render".into(), planner_params_json: "{}".into(), wall_time_s: 0.0 };
    from_sim(&scene, &r, &config, &prov)
}

fn write(path: &std::path::Path, eps: &[Episode], observations: Observations) {
    let meta =
        ShardMeta { campaign: "render".into(), writer: "tests".into(), spec: None, unit: None, observations };
    let mut w = ShardWriter::create(path, meta, &ShardOptions::default()).unwrap();
    for e in eps {
        w.append(e).unwrap();
    }
    w.finish().unwrap();
}

#[test]
fn every_re_rendered_cloud_is_the_recorded_one_in_every_preset() {
    let dir = tempfile::tempdir().unwrap();
    let threads = std::thread::available_parallelism().map(|n| n.get()).unwrap_or(1);
    for name in ["t0", "simultaneous", "sequential"] {
        let preset = Preset::by_name(name).unwrap();
        // Spread over the preset's scenes (objects, hands and motions all differ).
        let ids: Vec<u64> = (0..SCENES).map(|i| i * 997).collect();
        let eps = par_try_map(&ids, threads, &|&id| Ok::<_, ()>(episode(&preset, id))).unwrap();
        let (full, compact) =
            (dir.path().join(format!("{name}-full.mcap")), dir.path().join(format!("{name}.mcap")));
        write(&full, &eps, Observations::Full);
        write(&compact, &eps, Observations::Compact);
        let (full, compact) = (ShardReader::open(&full).unwrap(), ShardReader::open(&compact).unwrap());
        let mut steps = 0;
        let mut empty_views = 0;
        for ((want, a), b) in eps.iter().zip(full.iter()).zip(compact.iter()) {
            let (a, b) = (a.unwrap(), b.unwrap());
            assert_eq!((a.clouds, b.clouds), (CloudSource::Recorded, CloudSource::Rendered));
            assert_eq!(want.steps.len(), b.steps.len());
            for ((w, x), y) in want.steps.iter().zip(&a.steps).zip(&b.steps) {
                let bits = |c: &h2r_sim::camera::PointCloud| {
                    c.points.iter().flat_map(|p| p.map(f32::to_bits)).collect::<Vec<u32>>()
                };
                assert_eq!(
                    bits(&w.cloud),
                    bits(&x.cloud),
                    "{name} seed {} step {}: recorded",
                    want.seed(),
                    w.step
                );
                assert_eq!(
                    bits(&w.cloud),
                    bits(&y.cloud),
                    "{name} seed {} step {}: re-rendered",
                    want.seed(),
                    w.step
                );
                assert_eq!(w.cloud.labels, y.cloud.labels);
                steps += 1;
                empty_views += usize::from(w.cloud.is_empty());
            }
        }
        assert!(steps > 20 * SCENES as usize, "{name}: {steps} steps");
        eprintln!("{name}: {steps} steps of {SCENES} scenes equal ({empty_views} with nothing ever seen)");
    }
}

/// The camera is part of the shard format: compact shards already written must re-render to
/// what their policy saw. `tests/data/full-seed3.mcap` is a full shard written by an earlier
/// version; re-rendering its episode must give every recorded cloud back, bit for bit.
#[test]
fn the_camera_still_renders_what_an_earlier_version_recorded() {
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../tests/data/full-seed3.mcap");
    let ep = ShardReader::open(&path).unwrap().read_episode(3).unwrap();
    assert_eq!(ep.clouds, CloudSource::Recorded);
    let mut steps = ep.steps.clone();
    for s in &mut steps {
        s.cloud = Default::default();
    }
    h2r_storage::render::render_clouds(&ep.info, ep.geometry.as_ref(), &mut steps).unwrap();
    assert!(ep.steps.iter().filter(|s| !s.cloud.is_empty()).count() > 20);
    for (a, b) in ep.steps.iter().zip(&steps) {
        assert_eq!(a.cloud, b.cloud, "step {}", a.step);
    }
}
