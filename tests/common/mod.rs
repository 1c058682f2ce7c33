//! Helpers shared by the end-to-end tests: run the real `h2r` binary.

#![allow(dead_code)]

pub mod procs;

use std::process::{Command, Output};

pub fn h2r(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_h2r")).args(args).output().expect("run h2r")
}

/// Runs `h2r` expecting success and one JSON document on stdout.
pub fn json(args: &[&str]) -> serde_json::Value {
    let out = h2r(args);
    assert!(out.status.success(), "h2r {args:?} failed: {}", String::from_utf8_lossy(&out.stderr));
    serde_json::from_slice(&out.stdout).expect("one JSON document")
}

/// Runs `h2r` expecting failure; returns stderr.
pub fn fails(args: &[&str]) -> String {
    let out = h2r(args);
    assert!(!out.status.success(), "h2r {args:?} should have failed");
    String::from_utf8_lossy(&out.stderr).into_owned()
}

pub fn python_has(module: &str) -> bool {
    std::process::Command::new("python3")
        .args(["-c", &format!("import {module}")])
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .status()
        .map(|s| s.success())
        .unwrap_or(false)
}

/// Whether a Python cross-check can run; panics where CI demands it (H2R_REQUIRE_CROSSCHECKS=1).
pub fn crosscheck_available(module: &str, install: &str) -> bool {
    if python_has(module) {
        return true;
    }
    assert!(std::env::var("H2R_REQUIRE_CROSSCHECKS").is_err(), "{module} is required ({install})");
    eprintln!("SKIPPED: {module} not installed ({install})");
    false
}

/// Whether the S3 test server (`moto_server`) can run; panics where CI demands it
/// (H2R_REQUIRE_S3=1).
pub fn s3_server_available() -> bool {
    let found = Command::new("moto_server")
        .arg("--help")
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .status()
        .is_ok_and(|s| s.success());
    if !found {
        assert!(
            std::env::var("H2R_REQUIRE_S3").is_err(),
            "moto_server is required (pip install 'moto[server]')"
        );
        eprintln!("SKIPPED: moto_server not installed (pip install 'moto[server]')");
    }
    found
}

/// A shard of unit `unit` of campaign `campaign` (seeds `start..end`, `unit_size` a unit,
/// scripted on t0) holding the episodes of `seeds`, made here with the real simulator: its
/// bytes and hex SHA-256.
pub fn unit_shard(
    path: &std::path::Path,
    campaign: &str,
    range: (u64, u64, u64),
    unit: u64,
    seeds: &[u64],
) -> (Vec<u8>, String) {
    let (start, end, unit_size) = range;
    let spec = h2r_storage::campaign::CampaignSpec {
        name: campaign.into(),
        preset: "t0".into(),
        planner: "scripted".into(),
        planner_params: "{}".into(),
        seed_start: start,
        seed_end: end,
        unit_size,
        observations: Default::default(),
    };
    let unit_seeds = spec.unit_seeds(unit);
    let meta = h2r_storage::shard::ShardMeta {
        campaign: campaign.into(),
        writer: "test".into(),
        spec: Some(spec),
        unit: Some(h2r_storage::shard::UnitRange {
            index: unit,
            seed_start: unit_seeds.start,
            seed_end: unit_seeds.end,
        }),
        observations: Default::default(),
    };
    let mut w = h2r_storage::shard::ShardWriter::create(path, meta, &Default::default()).unwrap();
    let preset = h2r_sim::scene::Preset::by_name("t0").unwrap();
    for &s in seeds {
        let scene = std::sync::Arc::new(
            h2r_sim::scene::synthesize(&preset, s, &h2r_sim::objects::ObjectSource::Procedural).unwrap(),
        );
        let opts = h2r_sim::episode::EpisodeOptions::default();
        let r = h2r_sim::episode::run_episode(
            scene.clone(),
            &mut h2r_sim::scripted::ScriptedGrasp::default(),
            &opts,
        );
        let ep = h2r_storage::record::from_sim(&scene, &r, &opts.config, &Default::default());
        w.append(&ep).unwrap();
    }
    let info = w.finish().unwrap();
    (std::fs::read(path).unwrap(), info.sha256)
}
