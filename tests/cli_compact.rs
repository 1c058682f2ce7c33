//! Compact shards (no clouds stored) against full ones, through the CLI: the same clouds,
//! re-rendered; the official MCAP reader decodes both; `shard render` writes the full layout
//! back for viewers; training on either layout gives the same model; a shard of the format
//! before compact ones still reads, verifies and trains; the coordinator's intake bench
//! streams both.

mod common;

use std::fs;
use std::path::Path;
use std::process::Command;

use common::{crosscheck_available, fails, json};

/// `h2r train` for two iterations of `batch` samples on the episodes of `query` in `data`,
/// into `out`: its JSON report.
fn train(data: &str, out: &Path, query: &str, batch: &str) -> serde_json::Value {
    let out = out.to_str().unwrap();
    json(&[
        "train",
        "--data",
        data,
        "--out",
        out,
        "--query",
        query,
        "--iterations",
        "2",
        "--batch",
        batch,
        "--format",
        "json",
    ])
}

/// What the official reader (tests/python/read_shard.py) finds in a shard, if it is installed.
fn official(path: &Path) -> Option<serde_json::Value> {
    if !crosscheck_available("mcap_protobuf", "pip install mcap mcap-protobuf-support") {
        return None;
    }
    let out = Command::new("python3")
        .args(["tests/python/read_shard.py", path.to_str().unwrap()])
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    Some(serde_json::from_slice(&out.stdout).unwrap())
}

fn cloud(path: &Path, seed: u64, step: u64) -> serde_json::Value {
    let (p, seed, step) = (path.to_str().unwrap(), seed.to_string(), step.to_string());
    json(&["shard", "cloud", p, "--seed", &seed, "--step", &step, "--format", "json"])
}

#[test]
fn compact_shards_give_the_recorded_clouds_back_and_render_for_viewers() {
    let dir = tempfile::tempdir().unwrap();
    let (full, compact) = (dir.path().join("full.mcap"), dir.path().join("compact.mcap"));
    let record = |path: &Path, extra: &[&str]| {
        let mut args =
            vec!["episode", "--seed", "4", "--planner", "scripted", "--record", path.to_str().unwrap()];
        args.extend_from_slice(extra);
        args.extend_from_slice(&["--format", "json"]);
        json(&args)
    };
    let rep = record(&full, &["--observations", "full"]);
    record(&compact, &[]);
    let steps = rep["steps"].as_u64().unwrap();
    let (full_bytes, compact_bytes) =
        (fs::metadata(&full).unwrap().len(), fs::metadata(&compact).unwrap().len());
    // (One short episode: the robot's meshes, written once per shard, are much of it.)
    assert!(compact_bytes * 2 < full_bytes, "compact {compact_bytes} bytes, full {full_bytes}");

    for step in [0, steps / 2, steps - 1] {
        let (a, b) = (cloud(&full, 4, step), cloud(&compact, 4, step));
        assert_eq!((a["source"].as_str(), b["source"].as_str()), (Some("recorded"), Some("re-rendered")));
        assert_eq!(a["points"].as_array().unwrap().len(), 1024);
        assert_eq!((&a["points"], &a["labels"]), (&b["points"], &b["labels"]), "step {step}");
    }
    let e = fails(&["shard", "cloud", compact.to_str().unwrap(), "--seed", "4", "--step", "9999"]);
    assert!(e.contains("compact.mcap") && e.contains("9999"), "{e}");
    let e = fails(&["shard", "cloud", compact.to_str().unwrap(), "--seed", "5", "--step", "0"]);
    assert!(e.contains("no episode with seed 5"), "{e}");

    // The full layout back from the compact shard: what a viewer wants.
    let rendered = dir.path().join("rendered.mcap");
    let r = rendered.to_str().unwrap();
    let out = common::h2r(&["shard", "render", compact.to_str().unwrap(), "--out", r]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    assert_eq!(cloud(&rendered, 4, 3)["source"], "recorded");
    assert_eq!(cloud(&rendered, 4, 3)["points"], cloud(&full, 4, 3)["points"]);
    let e = fails(&["shard", "render", compact.to_str().unwrap(), "--out", r]);
    assert!(e.contains("--out") && e.contains("rendered.mcap"), "an existing file is refused: {e}");
    let ins = json(&["shard", "inspect", compact.to_str().unwrap(), "--validate", "--format", "json"]);
    assert_eq!(ins["validated_messages"].as_u64().unwrap(), 3 * steps + 3);

    // The official reader decodes every message of each.
    if let Some(py) = official(&compact) {
        assert_eq!(py["messages"].as_u64().unwrap(), 3 * steps + 3);
        assert_eq!(py["statistics_messages"], py["messages"]);
        assert_eq!(py["points"], 0);
        let py = official(&rendered).unwrap();
        assert_eq!(py["messages"].as_u64().unwrap(), 4 * steps + 3);
        assert_eq!(py["points"].as_u64().unwrap(), 1024 * steps);
    }
}

#[test]
fn a_shard_of_the_previous_format_still_reads_verifies_and_trains() {
    // Written by the version before compact shards (`h2r episode --seed 5 --record`): every
    // cloud recorded, no observation mode in its metadata, no hand capsules in its info.
    let legacy = Path::new("tests/data/legacy-full-seed5.mcap");
    let tmp = tempfile::tempdir().unwrap();
    let data = tmp.path().join("data");
    fs::create_dir_all(data.join("shards")).unwrap();
    let shard = data.join("shards/legacy.mcap");
    fs::copy(legacy, &shard).unwrap();
    let ins = json(&["shard", "inspect", shard.to_str().unwrap(), "--validate", "--format", "json"]);
    let steps = ins["episodes"][0]["steps"].as_u64().unwrap();
    assert_eq!(ins["validated_messages"].as_u64().unwrap(), 4 * steps + 3);
    assert_eq!(cloud(&shard, 5, 3)["source"], "recorded");

    let d = data.to_str().unwrap();
    let r = json(&["index", "rebuild", "--data", d, "--format", "json"]);
    assert_eq!((r["shards"].as_u64(), r["episodes"].as_u64()), (Some(1), Some(1)));
    let v = json(&["index", "verify", "--data", d, "--format", "json"]);
    assert_eq!(v["problems"].as_array().unwrap().len(), 0, "{v}");
    let model = tmp.path().join("model");
    let t = train(d, &model, "split=train", "4");
    assert_eq!(t["episodes"], 1);
    assert!(t["samples"].as_u64().unwrap() > 4, "{t}");
}

#[test]
fn the_intake_bench_streams_both_layouts_through_real_coordinators() {
    let v = json(&[
        "bench",
        "lease",
        "--intake",
        "--units",
        "3",
        "--seeds-per-unit",
        "2",
        "--workers",
        "2",
        "--format",
        "json",
    ]);
    let (c, f) = (&v["compact"], &v["full"]);
    assert_eq!(
        (c["observations"].as_str(), f["observations"].as_str()),
        (Some("compact"), Some("full")),
        "{v}"
    );
    // The same episodes: the full layout's clouds make it several times larger.
    let bytes = |i: &serde_json::Value| i["shard_bytes"].as_u64().unwrap();
    assert!(bytes(c) > 0 && 4 * bytes(c) < bytes(f), "{v}");
    // Rates from real runs; the coordinator's CPU time comes in /proc's clock ticks (10 ms),
    // so three tiny units may measure none.
    for i in [c, f] {
        for k in ["units_per_second", "mb_per_second"] {
            assert!(i[k].as_f64().is_some_and(|x| x > 0.0 && x.is_finite()), "{k}: {v}");
        }
        let cpu = i["coordinator_cpu_ms_per_unit"].as_f64().unwrap();
        assert!(cpu >= 0.0 && cpu.is_finite(), "{v}");
        let per_cpu = i["mb_per_cpu_second"].as_f64();
        assert_eq!(per_cpu.is_some(), cpu > 0.0, "{v}");
        assert!(per_cpu.is_none_or(|x| x > 0.0 && x.is_finite()), "{v}");
    }
    let err = fails(&["bench", "lease", "--intake", "--store", "s3://b/p"]);
    assert!(err.contains("--store") && err.contains("--intake"), "{err}");
}

#[test]
fn training_on_compact_shards_gives_the_model_full_shards_give() {
    let tmp = tempfile::tempdir().unwrap();
    let train = |observations: &str| {
        let (data, out) = (tmp.path().join(observations), tmp.path().join(format!("{observations}-model")));
        let d = data.to_str().unwrap();
        json(&[
            "generate",
            "--out",
            d,
            "--seeds",
            "0..4",
            "--observations",
            observations,
            "--format",
            "json",
        ]);
        let t = train(d, &out, "status=success", "8");
        assert!(t["samples"].as_u64().unwrap() > 8, "{t}");
        // Re-rendered clouds, and the flow features and batches made from them, as recorded.
        ["model-00000002.safetensors", "optimizer-00000002.safetensors"]
            .map(|f| fs::read(out.join(f)).unwrap())
    };
    assert!(train("compact") == train("full"), "the model and optimizer files differ");
}
