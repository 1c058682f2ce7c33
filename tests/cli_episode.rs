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
