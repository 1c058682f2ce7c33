//! `h2r train` and `h2r eval` end to end: a dataset made by `h2r generate`, a model trained
//! on it, resumed, evaluated in closed loop; the evaluator checked against `h2r episode`.

mod common;

use common::{fails, json};

fn generate(dir: &std::path::Path, seeds: &str) {
    let out = json(&[
        "generate",
        "--out",
        dir.to_str().unwrap(),
        "--seeds",
        seeds,
        "--workers",
        "2",
        "--format",
        "json",
    ]);
    assert!(out["episodes_indexed"].as_u64().unwrap() > 0, "{out}");
}

#[test]
fn train_resume_and_evaluate_a_policy_from_generated_shards() {
    let tmp = tempfile::tempdir().unwrap();
    let data = tmp.path().join("data");
    generate(&data, "0..4");
    let d = data.to_str().unwrap();
    let model = tmp.path().join("model");
    let m = model.to_str().unwrap();
    // Every episode's approach steps (whatever the outcome), so that there are samples.
    let train = |iterations: &str, extra: &[&str]| {
        let mut args =
            vec!["train", "--data", d, "--out", m, "--query", "split=train", "--iterations", iterations];
        args.extend_from_slice(&["--batch", "4", "--checkpoint-every", "2", "--format", "json"]);
        args.extend_from_slice(extra);
        json(&args)
    };
    let first = train("2", &[]);
    assert_eq!(first["iterations"], 2);
    assert_eq!(first["episodes"], 4);
    assert!(first["samples"].as_u64().unwrap() > 4);
    assert!(first["loss"].as_f64().unwrap() > 0.0);
    // Without --resume an existing model is never overwritten.
    let e = fails(&["train", "--data", d, "--out", m, "--query", "split=train", "--iterations", "4"]);
    assert!(e.contains("already holds a model"), "{e}");
    let resumed = train("4", &["--resume"]);
    assert_eq!(resumed["iterations"], 4);
    let cfg: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(model.join("config.json")).unwrap()).unwrap();
    assert_eq!(cfg["iteration"], 4);
    assert_eq!(cfg["model"]["features"], "flow");
    assert!(model.join(cfg["weights"].as_str().unwrap()).exists());
    // A row per 10 iterations and at the end of each run: iterations 2 and 4.
    let csv = std::fs::read_to_string(model.join("losses.csv")).unwrap();
    let its: Vec<&str> = csv.lines().skip(1).map(|l| l.split(',').next().unwrap()).collect();
    assert_eq!(its, ["2", "4"], "{csv}");

    let r = json(&[
        "eval",
        "--model",
        m,
        "--seeds",
        "0..2",
        "--split",
        "test",
        "--threads",
        "2",
        "--format",
        "json",
    ]);
    assert_eq!(r["n"], 2);
    assert_eq!(r["planner"], "learned");
    let o = &r["outcomes"];
    let total: u64 =
        ["success", "human_contact", "object_drop", "timeout"].iter().map(|k| o[k].as_u64().unwrap()).sum();
    assert_eq!(total, 2);
    for k in ["success_rate", "mean_time_s", "average_success", "episodes_per_second"] {
        assert!(r[k].is_number(), "{k} in {r}");
    }

    // Another model beside the first: its summary, its saved configuration and its directory.
    let side = |name: &str, flags: &[&str]| {
        let dir = tmp.path().join(name);
        let out = dir.to_str().unwrap().to_string();
        let mut args = vec!["train", "--data", d, "--out", &out, "--query", "split=train"];
        args.extend_from_slice(flags);
        args.extend_from_slice(&["--format", "json"]);
        let summary = json(&args);
        let cfg: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(dir.join("config.json")).unwrap()).unwrap();
        (summary, cfg, out)
    };
    let eval_one = |model: &str| json(&["eval", "--model", model, "--seeds", "0..1", "--format", "json"]);

    // The ablation switches reach the saved configuration.
    let (_, cfg, a) =
        side("ablation", &["--iterations", "1", "--batch", "2", "--no-prediction", "--frame-stack"]);
    assert_eq!(cfg["model"]["features"], "frame_stack");
    assert_eq!(cfg["model"]["prediction_steps"], 0);
    eval_one(&a);

    // The grasp target learns from the episodes that closed the gripper, and drives in eval.
    let (s, cfg, gp) = side("grasp", &["--iterations", "1", "--batch", "2", "--target", "grasp"]);
    assert!((1..=4).contains(&s["episodes"].as_u64().unwrap()), "{s}");
    assert_eq!(cfg["model"]["target"], "grasp");
    assert_eq!(eval_one(&gp)["n"], 1);

    // DAgger: two rounds of one train-split scene each, the policy driving and the expert
    // labelling; the data grows by their episodes and training goes on after each.
    let (s, cfg, g) = side(
        "dagger",
        &[
            "--iterations",
            "2",
            "--batch",
            "2",
            "--proprioception",
            "--proprio-dropout",
            "0.5",
            "--dagger-rounds",
            "2",
            "--dagger-seeds",
            "0..2",
            "--dagger-iterations",
            "1",
        ],
    );
    assert_eq!(s["iterations"], 4, "{s}");
    let rounds = s["dagger"].as_array().unwrap();
    assert_eq!(rounds.len(), 2, "{s}");
    let mut added = 0;
    for (i, r) in rounds.iter().enumerate() {
        assert_eq!(r["round"], i + 1);
        assert_eq!(r["scenes"], 1);
        assert!(r["samples"].as_u64().unwrap() > 0, "{s}");
        added += usize::from(r["samples"].as_u64().unwrap() > 0);
    }
    assert_eq!(s["episodes"].as_u64().unwrap(), 4 + added as u64, "{s}");
    assert_eq!(cfg["model"]["proprioception"], true);
    assert_eq!(cfg["train"]["proprio_dropout"], 0.5);
    assert_eq!(cfg["train"]["lr_schedule"], "cosine");
    assert_eq!(cfg["dataset"]["episodes"], s["episodes"]);
    eval_one(&g);
}

#[test]
fn the_evaluator_scores_a_scripted_policy_as_h2r_episode_does() {
    let seeds = [0u64, 1, 2, 3];
    let (mut success, mut time_sum) = (0u64, 0.0);
    let mut counts = std::collections::BTreeMap::new();
    for s in seeds {
        let e = json(&["episode", "--seed", &s.to_string(), "--planner", "scripted", "--format", "json"]);
        let status = e["status"].as_str().unwrap().to_string();
        if status == "success" {
            success += 1;
            time_sum += e["time_s"].as_f64().unwrap();
        }
        *counts.entry(status).or_insert(0u64) += 1;
    }
    let dir = tempfile::tempdir().unwrap();
    let list = dir.path().join("episodes.jsonl");
    let r = json(&[
        "eval",
        "--policy",
        "scripted",
        "--seeds",
        "0..4",
        "--threads",
        "2",
        "--episodes",
        list.to_str().unwrap(),
        "--format",
        "json",
    ]);
    assert_eq!(r["planner"], "scripted");
    // Its per-episode lines say what `h2r episode` says of each scene.
    let lines: Vec<serde_json::Value> =
        std::fs::read_to_string(&list).unwrap().lines().map(|l| serde_json::from_str(l).unwrap()).collect();
    assert_eq!(lines.len(), seeds.len());
    for (l, s) in lines.iter().zip(seeds) {
        let e = json(&["episode", "--seed", &s.to_string(), "--planner", "scripted", "--format", "json"]);
        assert_eq!((&l["scene"], &l["status"], &l["frame"]), (&e["seed"], &e["status"], &e["frame"]), "{l}");
        assert!(l.get("expert").is_none(), "no expert fields for another policy: {l}");
    }
    assert_eq!(r["outcomes"]["success"].as_u64().unwrap(), success);
    for (status, n) in &counts {
        assert_eq!(r["outcomes"][status.as_str()].as_u64().unwrap(), *n, "{status} in {r}");
    }
    let s = r["success_rate"].as_f64().unwrap();
    assert!((s - success as f64 / seeds.len() as f64).abs() < 1e-12);
    if success > 0 {
        assert!((r["mean_time_s"].as_f64().unwrap() - time_sum / success as f64).abs() < 1e-9);
    }
}

#[test]
fn bad_trainer_input_is_named() {
    let tmp = tempfile::tempdir().unwrap();
    let missing = tmp.path().join("nothing");
    let e = fails(&["eval", "--model", missing.to_str().unwrap(), "--seeds", "0..2"]);
    assert!(e.contains("nothing") && e.contains("config.json"), "{e}");
    let e = fails(&[
        "train",
        "--data",
        missing.to_str().unwrap(),
        "--out",
        tmp.path().join("m").to_str().unwrap(),
    ]);
    assert!(e.contains("nothing"), "{e}");
    let e = fails(&["train", "--data", ".", "--out", "m", "--query", "colour=red"]);
    assert!(e.contains("unknown key 'colour'"), "{e}");
    let e = fails(&["train", "--data", ".", "--out", "m", "--config", "huge"]);
    assert!(e.contains("--config 'huge'"), "{e}");
    let e = fails(&[
        "train",
        "--data",
        ".",
        "--out",
        "m",
        "--target",
        "grasp",
        "--dagger-rounds",
        "1",
        "--dagger-seeds",
        "0..2",
    ]);
    assert!(e.contains("--dagger-rounds") && e.contains("--target step"), "{e}");
    let e = fails(&["eval", "--seeds", "0..2"]);
    assert!(e.contains("--model"), "{e}");
    let e = fails(&["eval", "--policy", "straight", "--seeds", "2..1"]);
    assert!(e.contains("--seeds"), "{e}");
    let e = fails(&["eval", "--policy", "straight", "--seeds", "0..2", "--cage-far", "0.05"]);
    assert!(e.contains("--cage-far 0.05"), "{e}");
    let e = fails(&["train", "--data", ".", "--out", "m", "--proprioception", "--proprio-dropout", "2"]);
    assert!(e.contains("--proprio-dropout 2"), "{e}");
    let e = fails(&["train", "--data", ".", "--out", "m", "--dagger-rounds", "3", "--dagger-seeds", "0..2"]);
    assert!(e.contains("--dagger-seeds 0..2") && e.contains("3 rounds"), "{e}");
    // The options that only mean something together are refused apart.
    fails(&["train", "--data", ".", "--out", "m", "--proprio-dropout", "0.5"]);
    fails(&["train", "--data", ".", "--out", "m", "--dagger-rounds", "2"]);
    assert!(!tmp.path().join("m").exists());
}
