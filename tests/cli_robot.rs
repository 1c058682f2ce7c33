//! `h2r robot fk|ik` and `h2r grasps` as outside tools see them.

mod common;

use common::{h2r, json};

fn vec3(v: &serde_json::Value) -> [f64; 3] {
    let a = v.as_array().unwrap();
    [a[0].as_f64().unwrap(), a[1].as_f64().unwrap(), a[2].as_f64().unwrap()]
}

const READY: &str = "0,-1.285,0,-2.356,0,1.571,0.785";

#[test]
fn fk_reports_every_link() {
    let v = json(&["robot", "fk", "--q", READY, "--format", "json"]);
    for l in [
        "panda_link1",
        "panda_link2",
        "panda_link3",
        "panda_link4",
        "panda_link5",
        "panda_link6",
        "panda_link7",
        "panda_link8",
        "panda_hand",
        "panda_leftfinger",
        "panda_rightfinger",
        "tcp",
        "tip",
    ] {
        let link = &v["links"][l];
        assert_eq!(link["position"].as_array().unwrap().len(), 3, "{l}");
        assert_eq!(link["quaternion_xyzw"].as_array().unwrap().len(), 4, "{l}");
    }
    let tcp = vec3(&v["links"]["tcp"]["position"]);
    assert!(
        (tcp[0] - 0.19567).abs() < 1e-5 && tcp[1].abs() < 1e-9 && (tcp[2] - 0.61523).abs() < 1e-5,
        "{tcp:?}"
    );
    // Finger travel: --finger 0.01 puts the fingers 0.02 apart.
    let v = json(&["robot", "fk", "--q", READY, "--finger", "0.01", "--format", "json"]);
    let l = vec3(&v["links"]["panda_leftfinger"]["position"]);
    let r = vec3(&v["links"]["panda_rightfinger"]["position"]);
    let d = ((l[0] - r[0]).powi(2) + (l[1] - r[1]).powi(2) + (l[2] - r[2]).powi(2)).sqrt();
    assert!((d - 0.02).abs() < 1e-9);
}

#[test]
fn world_frame_is_the_base_mounted_in_handoversim() {
    let v = json(&["robot", "fk", "--q", READY, "--frame", "world", "--format", "json"]);
    let l1 = vec3(&v["links"]["panda_link1"]["position"]);
    assert!((l1[0] - 0.61).abs() < 1e-12 && (l1[1] + 0.5).abs() < 1e-12 && (l1[2] - 1.208).abs() < 1e-12);
    // +90 deg yaw: the base's +x (where the ready TCP sits) is the world's +y.
    let tcp = vec3(&v["links"]["tcp"]["position"]);
    assert!((tcp[0] - 0.61).abs() < 1e-6 && (tcp[1] - (-0.5 + 0.19567)).abs() < 1e-5);
}

#[test]
fn ik_round_trips_an_fk_pose() {
    let q = "0.3,-0.4,0.2,-2.1,0.1,1.9,0.5";
    let v = json(&["robot", "fk", "--q", q, "--format", "json"]);
    let p = vec3(&v["links"]["tcp"]["position"]);
    let o: Vec<f64> = v["links"]["tcp"]["quaternion_xyzw"]
        .as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_f64().unwrap())
        .collect();
    let target = format!("{},{},{},{},{},{},{}", p[0], p[1], p[2], o[0], o[1], o[2], o[3]);
    let s = json(&["robot", "ik", "--target", &target, "--link", "tcp", "--format", "json"]);
    assert!(s["position_error"].as_f64().unwrap() < 1e-6);
    assert!(s["rotation_error"].as_f64().unwrap() < 1e-6);
    assert_eq!(s["q"].as_array().unwrap().len(), 7);
    assert!(s["iterations"].as_u64().unwrap() > 0);
}

#[test]
fn unreachable_ik_exits_non_zero_with_its_residual() {
    let out = h2r(&["robot", "ik", "--target", "3,0,0,0,0,0,1", "--format", "json"]);
    assert!(!out.status.success());
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert!(v["position_error"].as_f64().unwrap() > 1.0);
    assert!(String::from_utf8_lossy(&out.stderr).contains("unreachable"));
}

#[test]
fn bad_configurations_are_named() {
    let cases = [
        (vec!["robot", "fk", "--q", "0,0,0"], "expected 7 joint values, got 3"),
        (vec!["robot", "fk", "--q", "0,0,0,-1,0,NaN,0"], "q6"),
        (vec!["robot", "fk", "--q", "0,0,0,0.5,0,1,0"], "q4 = 0.5 is outside its limits"),
        (vec!["robot", "fk", "--q", "0,0,x,-1,0,1,0"], "value 3 ('x') is not a number"),
        (vec!["robot", "fk", "--q", READY, "--finger", "0.05"], "finger"),
        (vec!["robot", "ik", "--target", "0.3,0,0.5,0,0,0,1", "--link", "panda_foot"], "unknown link"),
        (vec!["robot", "ik", "--target", "0.3,0,0.5,0,0,0,2"], "quaternion"),
        (vec!["robot", "ik", "--target", "0.3,0,0.5,1,0,0,0", "--q0", "9,0,0,-1,0,1,0"], "q1 = 9"),
    ];
    for (args, needle) in cases {
        let out = h2r(&args);
        assert!(!out.status.success(), "{args:?} should fail");
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(err.contains(needle), "{args:?}: {err}");
    }
}

#[test]
fn grasps_json_lists_poses_widths_scores() {
    let v = json(&["grasps", "--object", "3", "--format", "json"]);
    let g = v["grasps"].as_array().unwrap();
    assert!(g.len() >= 100, "{}", g.len());
    assert_eq!(g[0]["pose"].as_array().unwrap().len(), 7);
    assert!(g.iter().all(|x| x["width"].as_f64().unwrap() <= 0.08));
    let scores: Vec<f64> = g.iter().map(|x| x["score"].as_f64().unwrap()).collect();
    assert!(scores.windows(2).all(|w| w[0] >= w[1]));
    let out = h2r(&["grasps", "--object", "100000"]);
    assert!(!out.status.success());
}
