//! `h2r episode` and `h2r bench expert` as outside tools see them.

mod common;

use common::{h2r, json};

#[test]
fn an_idle_robot_times_out_at_thirteen_seconds() {
    let v = json(&["episode", "--seed", "7", "--planner", "idle", "--format", "json"]);
    for k in ["seed", "benchmark", "status", "status_code", "time_s", "frames", "steps", "wall_ms"] {
        assert!(v.get(k).is_some(), "missing {k}");
    }
    // The reactive human never stops for a robot that stays home; the scene may still bring
    // the hand into the arm, which is then human contact.
    let status = v["status"].as_str().unwrap();
    assert!(status == "timeout" || status == "human_contact", "{status}");
    if status == "timeout" {
        assert_eq!(v["status_code"], 8);
        assert_eq!(v["frames"], 13_000);
        assert_eq!(v["steps"], 100);
    }
}

#[test]
fn the_expert_runs_an_episode_deterministically() {
    let a = json(&["episode", "--seed", "180", "--format", "json"]);
    let b = json(&["episode", "--seed", "180", "--format", "json"]);
    assert_eq!(a["planner"], "landmark");
    for k in ["status", "frame", "frames", "steps", "release_frame"] {
        assert_eq!(a[k], b[k], "{k}");
    }
    let code = a["status_code"].as_u64().unwrap();
    assert!([1, 2, 4, 8].contains(&code));
}

#[test]
fn bad_episode_input_is_named() {
    let out = h2r(&["episode", "--seed", "1", "--planner", "teleport"]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("--planner 'teleport'"));
    let out = h2r(&["episode", "--seed", "99999999"]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("outside preset"));
}

#[test]
fn bench_expert_reports_s_t_as() {
    let v = json(&[
        "bench",
        "expert",
        "--seeds",
        "0..2",
        "--split",
        "test",
        "--planner",
        "dense",
        "--threads",
        "2",
        "--format",
        "json",
    ]);
    assert_eq!(v["n"], 2);
    for k in [
        "success_rate",
        "mean_time_s",
        "average_success",
        "outcomes",
        "plan_ms",
        "episodes_per_second",
        "seconds",
    ] {
        assert!(v.get(k).is_some(), "missing {k}");
    }
    for k in ["success", "human_contact", "object_drop", "timeout"] {
        assert!(v["outcomes"].get(k).is_some(), "outcomes.{k}");
    }
    let total: u64 = ["success", "human_contact", "object_drop", "timeout"]
        .iter()
        .map(|k| v["outcomes"][k].as_u64().unwrap())
        .sum();
    assert_eq!(total, 2);
    // Every success was handed over first; contacts after the hand-over are among both.
    let (released, after) = (v["released"].as_u64().unwrap(), v["contact_after_release"].as_u64().unwrap());
    assert!(v["outcomes"]["success"].as_u64().unwrap() <= released && released <= 2, "{v}");
    assert!(after <= released && after <= v["outcomes"]["human_contact"].as_u64().unwrap(), "{v}");
    let out = h2r(&["bench", "expert", "--seeds", "5..5"]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("empty"));
}

#[test]
fn bench_expert_lists_its_episodes_deterministically_and_never_overwrites() {
    let dir = tempfile::tempdir().unwrap();
    let (a, b) = (dir.path().join("a.jsonl"), dir.path().join("b.jsonl"));
    let run = |path: &std::path::Path| {
        let args =
            ["bench", "expert", "--seeds", "3..6", "--split", "test", "--threads", "2", "--format", "json"];
        let mut args: Vec<&str> = args.to_vec();
        args.extend(["--episodes", path.to_str().unwrap()]);
        json(&args)
    };
    let report = run(&a);
    let text = std::fs::read_to_string(&a).unwrap();
    let lines: Vec<serde_json::Value> = text.lines().map(|l| serde_json::from_str(l).unwrap()).collect();
    // One line per episode in seed order, the split's scenes, agreeing with the report.
    assert_eq!(lines.iter().map(|l| l["seed"].as_u64().unwrap()).collect::<Vec<_>>(), [3, 4, 5]);
    let scenes = json(&["scene", "--seed", &lines[0]["scene"].to_string(), "--format", "json"]);
    assert_eq!(scenes["split"], "test", "{scenes}");
    for k in ["success", "human_contact", "object_drop", "timeout"] {
        let n = lines.iter().filter(|l| l["status"] == k).count() as u64;
        assert_eq!(n, report["outcomes"][k].as_u64().unwrap(), "{k}");
    }
    for l in &lines {
        assert!((l["frame"].as_f64().unwrap() / 1000.0 - l["time_s"].as_f64().unwrap()).abs() < 1e-9, "{l}");
        assert_eq!(l["release"].is_null(), l["release_frame"].is_null(), "{l}");
        assert_eq!(l["status"] == "human_contact", !l["contact_link"].is_null(), "{l}");
        // The expert closed wherever the human let go to the pads, and plans at least once.
        let e = &l["expert"];
        assert!(e["plans"].as_u64().unwrap() >= 1, "{l}");
        if l["release"] == "pads" {
            assert!(e["closing_clearance"].as_f64().is_some(), "{l}");
        }
    }
    // The same run gives the same bytes; an existing file is refused and left as it was.
    run(&b);
    assert_eq!(std::fs::read(&b).unwrap(), text.as_bytes());
    let out = h2r(&["bench", "expert", "--seeds", "0..1", "--episodes", a.to_str().unwrap()]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("already exists"));
    assert_eq!(std::fs::read_to_string(&a).unwrap(), text);
    let names: Vec<_> = std::fs::read_dir(dir.path()).unwrap().map(|e| e.unwrap().file_name()).collect();
    assert_eq!(names.len(), 2, "no partial file left: {names:?}");
}

#[test]
fn planner_parameters_reach_the_expert_and_bad_ones_are_named() {
    // The default expert on this scene gets the object from the human...
    let a = json(&["episode", "--seed", "180", "--format", "json"]);
    assert!(a["release_frame"].is_u64(), "{a}");
    // ...and one allowed no grasp to plan towards never does.
    let b =
        json(&["episode", "--seed", "180", "--planner-params", r#"{"max_grasps": 0}"#, "--format", "json"]);
    assert!(b["release_frame"].is_null(), "{b}");
    assert_ne!(b["status"], "success");
    for args in [
        &["episode", "--seed", "1", "--planner-params", r#"{"nope": 0}"#][..],
        &["bench", "expert", "--seeds", "0..1", "--planner-params", "[1]"][..],
        &["bench", "expert", "--seeds", "0..1", "--planner-params", "not json"][..],
    ] {
        let out = h2r(args);
        assert!(!out.status.success(), "{args:?}");
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(err.contains("--planner-params"), "{args:?}: {err}");
    }
    let err = String::from_utf8_lossy(
        &h2r(&["episode", "--seed", "1", "--planner-params", r#"{"nope": 0}"#]).stderr,
    )
    .into_owned();
    assert!(err.contains("unknown key 'nope'"), "{err}");
}
