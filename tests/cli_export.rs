//! `h2r export lerobot`: a LeRobot v3.0 dataset read back by the reference readers (pyarrow,
//! Hugging Face `datasets`, the official MCAP reader for the values, `LeRobotDataset` where
//! `lerobot` is installed), byte-identical from
//! compact and full shards and from one run to the next, and bad input refused without
//! touching anything.

mod common;

use std::collections::BTreeMap;
use std::fs;
use std::path::{Path, PathBuf};
use std::process::Command;

use common::{crosscheck_available, fails, json};

/// Every file under `dir` with its bytes, by path relative to `dir`.
fn tree(dir: &Path) -> BTreeMap<PathBuf, Vec<u8>> {
    let mut out = BTreeMap::new();
    let mut todo = vec![dir.to_path_buf()];
    while let Some(d) = todo.pop() {
        for e in fs::read_dir(&d).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                todo.push(p);
            } else {
                out.insert(p.strip_prefix(dir).unwrap().to_path_buf(), fs::read(&p).unwrap());
            }
        }
    }
    out
}

fn generate(dir: &Path, observations: &str) {
    json(&[
        "generate",
        "--out",
        dir.to_str().unwrap(),
        "--seeds",
        "0..12",
        "--unit-size",
        "4",
        "--observations",
        observations,
        "--format",
        "json",
    ]);
}

fn export(data: &Path, out: &Path, extra: &[&str]) -> serde_json::Value {
    let mut args =
        vec!["export", "lerobot", "--data", data.to_str().unwrap(), "--out", out.to_str().unwrap()];
    args.extend_from_slice(extra);
    args.extend_from_slice(&["--format", "json"]);
    json(&args)
}

/// The reference readers' checks (tests/python/check_lerobot.py), where they are installed.
fn reference_check(out: &Path, data: &Path, query: &str) -> Option<serde_json::Value> {
    let available = ["pyarrow", "datasets", "mcap_protobuf"]
        .iter()
        .all(|m| crosscheck_available(m, "pip install pyarrow datasets mcap mcap-protobuf-support"));
    if !available {
        return None;
    }
    let rows = out.with_extension("rows.json");
    let mut args: Vec<String> =
        ["index", "query", "--data", data.to_str().unwrap(), "--format", "json"].map(String::from).into();
    for kv in query.split(',') {
        let (k, v) = kv.split_once('=').unwrap();
        args.extend([format!("--{k}"), v.to_string()]);
    }
    let args: Vec<&str> = args.iter().map(String::as_str).collect();
    fs::write(&rows, serde_json::to_vec(&json(&args)).unwrap()).unwrap();
    let o = Command::new("python3")
        .args(["tests/python/check_lerobot.py", out.to_str().unwrap(), rows.to_str().unwrap()])
        .args([env!("CARGO_BIN_EXE_h2r"), data.to_str().unwrap()])
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    eprintln!("reference readers: {v}");
    Some(v)
}

/// `LeRobotDataset` itself (tests/python/check_lerobot_dataset.py), with the Python that
/// `H2R_LEROBOT_PYTHON` names (which must have `lerobot`: CI sets it where the install
/// worked) or else `python3` where that has `lerobot`.
fn lerobot_check(out: &Path) -> Option<serde_json::Value> {
    let named = std::env::var("H2R_LEROBOT_PYTHON").ok();
    let python = named.clone().unwrap_or_else(|| "python3".into());
    let has = Command::new(&python).args(["-c", "import lerobot"]).output().is_ok_and(|o| o.status.success());
    if !has {
        assert!(named.is_none(), "H2R_LEROBOT_PYTHON={python} cannot import lerobot");
        eprintln!(
            "SKIPPED: LeRobotDataset check: lerobot not installed (pip install lerobot; it needs PyTorch)"
        );
        return None;
    }
    let o = Command::new(&python)
        .args(["tests/python/check_lerobot_dataset.py", out.to_str().unwrap()])
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    eprintln!("LeRobotDataset: {v}");
    Some(v)
}

#[test]
fn an_export_reads_back_in_the_reference_readers_and_is_the_same_from_either_layout() {
    let dir = tempfile::tempdir().unwrap();
    let (compact, full) = (dir.path().join("compact"), dir.path().join("full"));
    generate(&compact, "compact");
    generate(&full, "full");
    // 1 MiB files: about 80 frames with clouds each, so the data rolls over many files.
    let a = export(&compact, &dir.path().join("a"), &["--file-size-mb", "1"]);
    let stats = json(&["index", "stats", "--data", compact.to_str().unwrap(), "--format", "json"]);
    assert_eq!(a["episodes"], stats["outcomes"]["success"], "every success: {a} {stats}");
    assert!(a["data_files"].as_u64().unwrap() > 3, "{a}");
    let info: serde_json::Value =
        serde_json::from_slice(&fs::read(dir.path().join("a/meta/info.json")).unwrap()).unwrap();
    assert_eq!(info["total_frames"], a["frames"]);
    assert_eq!(info["features"]["observation.points"]["shape"], serde_json::json!([1024, 3]));
    // Re-rendered clouds are the recorded ones, so the layouts export to the same bytes; a
    // second run (on one thread) gives them again.
    export(&full, &dir.path().join("b"), &["--file-size-mb", "1"]);
    export(&compact, &dir.path().join("c"), &["--file-size-mb", "1", "--threads", "1"]);
    let first = tree(&dir.path().join("a"));
    assert_eq!(first, tree(&dir.path().join("b")), "compact and full shards export differently");
    assert_eq!(first, tree(&dir.path().join("c")), "a second export differs");
    if let Some(v) = reference_check(&dir.path().join("a"), &compact, "status=success") {
        assert!(
            v["checked_frames"].as_u64().unwrap() > 60 && v["checked_clouds"].as_u64().unwrap() >= 6,
            "{v}"
        );
    }
    if let Some(v) = lerobot_check(&dir.path().join("a")) {
        assert_eq!(v["frames"], a["frames"], "{v}");
    }
    // Without clouds, and for another query: the train split's failures.
    let none = export(
        &compact,
        &dir.path().join("none"),
        &["--observations", "none", "--query", "status=human_contact"],
    );
    let info: serde_json::Value =
        serde_json::from_slice(&fs::read(dir.path().join("none/meta/info.json")).unwrap()).unwrap();
    assert!(info["features"].get("observation.points").is_none(), "{info}");
    assert_eq!(info["total_episodes"], none["episodes"]);
    reference_check(&dir.path().join("none"), &compact, "status=human_contact");
    lerobot_check(&dir.path().join("none"));
}

#[test]
fn bad_input_is_refused_and_nothing_is_touched() {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("data");
    json(&["generate", "--out", data.to_str().unwrap(), "--seeds", "0..2", "--format", "json"]);
    // An existing --out is left as it is.
    let out = dir.path().join("mine");
    fs::create_dir(&out).unwrap();
    fs::write(out.join("notes.txt"), "keep me").unwrap();
    let args = |out: &Path, query: &str| {
        vec![
            "export".to_string(),
            "lerobot".into(),
            "--data".into(),
            data.to_str().unwrap().into(),
            "--out".into(),
            out.to_str().unwrap().into(),
            "--query".into(),
            query.into(),
        ]
    };
    let run = |a: Vec<String>| fails(&a.iter().map(String::as_str).collect::<Vec<_>>());
    let e = run(args(&out, "status=success"));
    assert!(e.contains("already exists") && e.contains("mine"), "{e}");
    assert_eq!(fs::read_to_string(out.join("notes.txt")).unwrap(), "keep me");
    // A query that names nothing, and one that does not parse: no output appears.
    let fresh = dir.path().join("fresh");
    let e = run(args(&fresh, "campaign=nosuch"));
    assert!(e.contains("names no episodes"), "{e}");
    let e = run(args(&fresh, "colour=blue"));
    assert!(e.contains("colour"), "{e}");
    let e = run(vec![
        "export".into(),
        "lerobot".into(),
        "--data".into(),
        data.to_str().unwrap().into(),
        "--out".into(),
        fresh.to_str().unwrap().into(),
        "--observations".into(),
        "rgb".into(),
    ]);
    assert!(e.contains("points or none"), "{e}");
    assert!(!fresh.exists());
    let leftovers: Vec<_> = fs::read_dir(dir.path()).unwrap().map(|e| e.unwrap().file_name()).collect();
    assert!(leftovers.iter().all(|n| !n.to_string_lossy().contains("partial")), "{leftovers:?}");
    // A damaged shard: a clear error naming it, and no dataset.
    let shard = fs::read_dir(data.join("shards/generate")).unwrap().next().unwrap().unwrap().path();
    let bytes = fs::read(&shard).unwrap();
    fs::write(&shard, &bytes[..bytes.len() / 2]).unwrap();
    let e = run(args(&fresh, "split=train"));
    assert!(e.contains(shard.file_name().unwrap().to_str().unwrap()), "{e}");
    assert!(!fresh.exists());
}
