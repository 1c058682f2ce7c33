//! Shards and the index through the `h2r` binary: `episode --record`, `shard inspect`, the
//! official MCAP reader, `index rebuild|query|stats|verify`, and their errors.

mod common;

use std::fs;
use std::process::Command;

use common::{crosscheck_available, fails, h2r, json};

#[test]
fn recorded_episodes_are_read_by_official_mcap_tools_and_indexed() {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path();
    fs::create_dir_all(data.join("shards")).unwrap();
    let mut recorded = Vec::new();
    for seed in ["4", "13"] {
        let path = data.join(format!("shards/e{seed}.mcap"));
        let p = path.to_str().unwrap();
        let rep = json(
            &["episode", "--seed", seed, "--planner", "scripted", "--record", p, "--observations", "full"]
                .into_iter()
                .chain(["--format", "json"])
                .collect::<Vec<_>>(),
        );
        assert_eq!(rep["record"]["bytes"].as_u64().unwrap(), fs::metadata(&path).unwrap().len());
        recorded.push((path, rep));
    }
    let (first, rep) = &recorded[0];
    let first = first.to_str().unwrap();
    let steps = rep["steps"].as_u64().unwrap();

    // The shard's own account of itself.
    let ins = json(&["shard", "inspect", first, "--validate", "--format", "json"]);
    assert_eq!(ins["validated_messages"].as_u64().unwrap(), 4 * steps + 3);
    assert_eq!(ins["episodes"][0]["seed"], 4);
    let topics: Vec<&str> =
        ins["topics"].as_array().unwrap().iter().map(|t| t["topic"].as_str().unwrap()).collect();
    for t in [
        "/tf",
        "/camera/points",
        "/scene",
        "/robot/state",
        "/expert/action",
        "/episode/info",
        "/episode/outcome",
    ] {
        assert!(topics.contains(&t), "{t} missing from {topics:?}");
    }

    // The official reader decodes every message.
    if crosscheck_available("mcap_protobuf", "pip install mcap mcap-protobuf-support") {
        let out = Command::new("python3").args(["tests/python/read_shard.py", first]).output().unwrap();
        assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
        let py: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
        assert_eq!(py["messages"].as_u64().unwrap(), 4 * steps + 3);
        assert_eq!(py["statistics_messages"], py["messages"]);
        assert_eq!(py["seeds"], serde_json::json!([4]));
        assert_eq!(py["outcomes"][0], rep["status"]);
        assert_eq!(py["points"].as_u64().unwrap(), 1024 * steps);
        assert_eq!(py["counts"]["/tf"].as_u64().unwrap(), steps);
    }

    // The index from the shards alone, then queried in every format.
    let d = data.to_str().unwrap();
    let r = json(&["index", "rebuild", "--data", d, "--format", "json"]);
    assert_eq!((r["shards"].as_u64(), r["episodes"].as_u64()), (Some(2), Some(2)));
    let rows = json(&["index", "query", "--data", d, "--format", "json"]);
    let rows = rows.as_array().unwrap();
    assert_eq!(rows.len(), 2);
    for k in ["seed", "campaign", "split", "planner", "status", "time_s", "shard"] {
        assert!(rows[0].get(k).is_some(), "query JSON lacks {k}: {}", rows[0]);
    }
    assert_eq!(rows[0]["planner"], "scripted");
    let row4 = rows.iter().find(|r| r["seed"] == 4).expect("seed 4 indexed");
    assert_eq!(row4["shard"], "shards/e4.mcap");
    assert_eq!(row4["status"], rep["status"]);
    let status = rows[0]["status"].as_str().unwrap();
    let only = json(&["index", "query", "--data", d, "--status", status, "--limit", "1", "--format", "json"]);
    assert_eq!(only.as_array().unwrap().len(), 1);
    let csv = h2r(&["index", "query", "--data", d, "--format", "csv"]);
    let csv = String::from_utf8(csv.stdout).unwrap();
    assert_eq!(csv.lines().count(), 3);
    assert!(csv.starts_with("seed,campaign,split,planner,status,time_s,shard"));
    let st = json(&["index", "stats", "--data", d, "--format", "json"]);
    assert_eq!(st["episodes"], 2);
    let v = json(&["index", "verify", "--data", d, "--format", "json"]);
    assert_eq!(v["problems"].as_array().unwrap().len(), 0);

    // A flipped byte and a deleted shard are caught; verify fails.
    let mut bytes = fs::read(&recorded[1].0).unwrap();
    let n = bytes.len();
    bytes[n / 3] ^= 0x40;
    fs::write(&recorded[1].0, &bytes).unwrap();
    fs::remove_file(&recorded[0].0).unwrap();
    let err = fails(&["index", "verify", "--data", d]);
    assert!(err.contains("2 problems"), "{err}");
    let out = h2r(&["index", "verify", "--data", d]);
    let text = String::from_utf8(out.stdout).unwrap();
    assert!(
        text.contains("shards/e4.mcap: indexed but missing") && text.contains("checksum mismatch"),
        "{text}"
    );
}

#[test]
fn bad_input_is_named() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path().to_str().unwrap();
    let err = fails(&["index", "query", "--data", d]);
    assert!(err.contains("index.sqlite") && err.contains(d), "{err}");
    let err = fails(&["index", "query", "--data", d, "--split", "banana"]);
    assert!(err.contains("--split 'banana'"), "{err}");
    let garbage = dir.path().join("g.mcap");
    fs::write(&garbage, b"not a shard").unwrap();
    let err = fails(&["shard", "inspect", garbage.to_str().unwrap()]);
    assert!(err.contains("g.mcap") && err.contains("magic"), "{err}");
    // The cause once, not once per error that wraps it.
    let err = fails(&["shard", "inspect", dir.path().join("missing.mcap").to_str().unwrap()]);
    assert!(err.contains("missing.mcap") && err.matches("No such file").count() == 1, "{err}");
    let err = fails(&["episode", "--seed", "1", "--record", dir.path().join("x.txt").to_str().unwrap()]);
    assert!(err.contains("must end in .mcap"), "{err}");
    let err = fails(&["episode", "--seed", "1", "--record", "/nonexistent/dir/x.mcap"]);
    assert!(err.contains("does not exist"), "{err}");
}
