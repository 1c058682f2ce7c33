//! Real episodes for storage tests: simulated scenes run by the scripted grasp.

use std::sync::Arc;

use h2r_sim::config::SimConfig;
use h2r_sim::episode::{EpisodeOptions, run_episode};
use h2r_sim::objects::ObjectSource;
use h2r_sim::scene::{Preset, synthesize};
use h2r_sim::scripted::ScriptedGrasp;
use h2r_storage::record::{Episode, Provenance, from_sim};

pub fn episode(seed: u64) -> Episode {
    let preset = Preset::by_name("t0").unwrap();
    let scene = Arc::new(synthesize(&preset, seed, &ObjectSource::Procedural).unwrap());
    let config = SimConfig::default();
    let r = run_episode(
        scene.clone(),
        &mut ScriptedGrasp::default(),
        &EpisodeOptions { config: config.clone(), record: true },
    );
    let prov = Provenance { campaign: "test".into(), planner_params_json: "{}".into(), wall_time_s: 0.0 };
    from_sim(&scene, &r, &config, &prov)
}
