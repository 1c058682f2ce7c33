//! `h2r scene` as outside tools see it: a real process, its JSON, its errors.

mod common;

use common::{h2r, json};

#[test]
fn scene_json_has_the_contract_keys() {
    let v = json(&["scene", "--seed", "4242", "--format", "json"]);
    for k in ["seed", "benchmark", "split", "object", "hand", "segments", "samples"] {
        assert!(v.get(k).is_some(), "missing {k}");
    }
    assert_eq!(v["seed"], 4242);
    assert_eq!(v["benchmark"], "t0");
    for k in ["index", "family", "dimensions", "mesh_vertices", "mesh_triangles"] {
        assert!(v["object"].get(k).is_some(), "object.{k}");
    }
    assert_eq!(v["hand"]["object_to_hand"].as_array().unwrap().len(), 7);
    let seg = &v["segments"][0];
    for k in [
        "start_time",
        "end_time",
        "start_point",
        "key_point",
        "end_point",
        "speed",
        "rotation_axis",
        "angular_speed",
    ] {
        assert!(seg.get(k).is_some(), "segments[0].{k}");
    }
    let s = &v["samples"];
    let n = s["times"].as_array().unwrap().len();
    assert!(n > 100);
    assert_eq!(s["object_poses"].as_array().unwrap().len(), n);
    assert_eq!(s["hand_poses"][0].as_array().unwrap().len(), 7);
    // Default sampling period 0.01 s.
    let t1 = s["times"][1].as_f64().unwrap();
    assert!((t1 - 0.01).abs() < 1e-12);
}

#[test]
fn same_seed_same_bytes_other_seed_other_bytes() {
    let a = h2r(&["scene", "--seed", "17", "--format", "json"]).stdout;
    let b = h2r(&["scene", "--seed", "17", "--format", "json"]).stdout;
    let c = h2r(&["scene", "--seed", "18", "--format", "json"]).stdout;
    assert_eq!(a, b);
    assert_ne!(a, c);
}

#[test]
fn split_follows_the_object_index() {
    // 20 trajectories per object in t0: seed 20 * 9 is object 9, a test object.
    assert_eq!(json(&["scene", "--seed", "180", "--format", "json"])["split"], "test");
    assert_eq!(json(&["scene", "--seed", "160", "--format", "json"])["split"], "val");
    assert_eq!(json(&["scene", "--seed", "0", "--format", "json"])["split"], "train");
}

#[test]
fn bad_input_is_a_clear_error() {
    let out = h2r(&["scene", "--seed", "1", "--benchmark", "t9", "--format", "json"]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("unknown benchmark preset 't9'"));
    assert!(out.stdout.is_empty());
    let out = h2r(&["scene", "--seed", "2000000", "--format", "json"]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("outside preset 't0'"));
    let out = h2r(&["scene", "--seed", "-3"]);
    assert!(!out.status.success());
    let out = h2r(&["scene", "--seed", "1", "--sample-dt", "0"]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("--sample-dt"));
}

#[test]
fn user_meshes_become_objects_and_broken_ones_are_named() {
    let dir = std::env::temp_dir().join(format!("h2r-meshes-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let cube = "v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nv 0 0 1\nv 1 0 1\nv 1 1 1\nv 0 1 1\n\
        f 1 4 3 2\nf 5 6 7 8\nf 1 2 6 5\nf 2 3 7 6\nf 3 4 8 7\nf 4 1 5 8\n";
    std::fs::write(dir.join("cube.obj"), cube).unwrap();
    let v = json(&[
        "scene",
        "--seed",
        "3",
        "--objects",
        dir.to_str().unwrap(),
        "--object-size",
        "0.1,0.1",
        "--format",
        "json",
    ]);
    assert_eq!(v["object"]["family"], "imported");
    let d = v["object"]["dimensions"].as_array().unwrap();
    assert!(d.iter().all(|x| (x.as_f64().unwrap() - 0.1).abs() < 1e-9), "{d:?}");
    std::fs::write(dir.join("zz_broken.obj"), "v 0 0 0\nf 1 2 3\n").unwrap();
    let out = h2r(&["scene", "--seed", "3", "--objects", dir.to_str().unwrap()]);
    assert!(!out.status.success());
    assert!(
        String::from_utf8_lossy(&out.stderr).contains("zz_broken.obj"),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn a_reader_that_stops_early_ends_it_quietly() {
    use std::process::{Command, Stdio};
    // The reading end is closed before the scene is printed: the write fails with EPIPE.
    let mut child = Command::new(env!("CARGO_BIN_EXE_h2r"))
        .args(["scene", "--seed", "7", "--format", "json"])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    drop(child.stdout.take());
    let out = child.wait_with_output().unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!stderr.contains("panicked"), "{stderr}");
    assert_eq!(out.status.code(), Some(141), "{stderr}");
}
