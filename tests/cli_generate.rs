//! `h2r generate`, the README's main job: a campaign into a directory, resumed after a kill,
//! each seed indexed once, and a different campaign in the same directory refused.

mod common;

use std::process::Command;
use std::time::{Duration, Instant};

use common::{fails, json};

fn seeds(dir: &str) -> Vec<i64> {
    let rows = json(&["index", "query", "--data", dir, "--format", "json"]);
    let mut s: Vec<i64> = rows.as_array().unwrap().iter().map(|r| r["seed"].as_i64().unwrap()).collect();
    s.sort_unstable();
    s
}

#[test]
fn generate_completes_resumes_after_a_kill_and_refuses_another_campaign() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("data");
    let o = out.to_str().unwrap();
    let args = [
        "generate",
        "--out",
        o,
        "--seeds",
        "0..12",
        "--planner",
        "scripted",
        "--workers",
        "2",
        "--unit-size",
        "1",
    ];
    // Killed with SIGKILL part-way (after the first shards are in), then run again.
    let mut child = Command::new(env!("CARGO_BIN_EXE_h2r")).args(args).spawn().unwrap();
    let t = Instant::now();
    while std::fs::read_dir(out.join("shards/generate")).map(|d| d.count()).unwrap_or(0) < 2 {
        assert!(t.elapsed() < Duration::from_secs(60), "no shards appeared");
        std::thread::sleep(Duration::from_millis(20));
    }
    child.kill().unwrap();
    child.wait().unwrap();
    let mut full = args.to_vec();
    full.extend(["--format", "json"]);
    let rep = json(&full);
    assert_eq!(
        (rep["seeds"].as_u64(), rep["done"].as_u64(), rep["parked"].as_u64()),
        (Some(12), Some(12), Some(0)),
        "{rep}"
    );
    assert_eq!(rep["episodes_indexed"], 12);
    assert_eq!(seeds(o), (0..12).collect::<Vec<_>>());
    let v = json(&["index", "verify", "--data", o, "--format", "json"]);
    assert_eq!(v["problems"].as_array().unwrap().len(), 0, "{v}");
    // Again: nothing left to do, nothing added.
    let again = json(&full);
    assert_eq!(again["episodes_indexed"], 12);
    // Another campaign in the same directory is refused, naming it.
    let err = fails(&["generate", "--out", o, "--seeds", "0..20", "--planner", "scripted"]);
    assert!(err.contains("--out") && err.contains("different spec"), "{err}");
}
