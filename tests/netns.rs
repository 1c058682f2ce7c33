//! Across hosts: the coordinator and a worker in separate network namespaces joined by a veth
//! pair; the worker's link is cut while it holds a lease. The lease expires, a worker on the
//! coordinator's side finishes the campaign, the cut worker's late upload is answered as a
//! duplicate once the link is back, and every seed is indexed once. Needs root and `ip netns`
//! (CI runs as root); skips with a message elsewhere.

mod common;

use std::io::{BufRead, BufReader};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

struct Net {
    c: String,
    w: String,
}

impl Drop for Net {
    fn drop(&mut self) {
        for ns in [&self.c, &self.w] {
            let _ = Command::new("ip").args(["netns", "del", ns]).status();
        }
    }
}

fn ip(args: &[&str]) -> bool {
    Command::new("ip")
        .args(args)
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .status()
        .map(|s| s.success())
        .unwrap_or(false)
}

/// Two namespaces, 10.77.0.1 (coordinator) and 10.77.0.2 (worker), or `None` where that
/// cannot be done here.
fn make_net() -> Option<Net> {
    let id = std::process::id() % 100_000;
    let net = Net { c: format!("h2rc{id}"), w: format!("h2rw{id}") };
    let (vc, vw) = (format!("vc{id}"), format!("vw{id}"));
    let ok = ip(&["netns", "add", &net.c])
        && ip(&["netns", "add", &net.w])
        && ip(&["link", "add", &vc, "type", "veth", "peer", "name", &vw])
        && ip(&["link", "set", &vc, "netns", &net.c])
        && ip(&["link", "set", &vw, "netns", &net.w])
        && ip(&["-n", &net.c, "addr", "add", "10.77.0.1/24", "dev", &vc])
        && ip(&["-n", &net.w, "addr", "add", "10.77.0.2/24", "dev", &vw])
        && ip(&["-n", &net.c, "link", "set", &vc, "up"])
        && ip(&["-n", &net.w, "link", "set", &vw, "up"])
        && ip(&["-n", &net.c, "link", "set", "lo", "up"])
        && ip(&["-n", &net.w, "link", "set", "lo", "up"]);
    ok.then_some(net)
}

fn in_ns(ns: &str, args: &[&str]) -> Command {
    let mut c = Command::new("ip");
    c.args(["netns", "exec", ns, env!("CARGO_BIN_EXE_h2r")]).args(args);
    c
}

fn json_in(ns: &str, args: &[&str]) -> serde_json::Value {
    let out = in_ns(ns, args).output().unwrap();
    assert!(out.status.success(), "h2r {args:?} in {ns}: {}", String::from_utf8_lossy(&out.stderr));
    serde_json::from_slice(&out.stdout).unwrap()
}

struct Proc(Child);
impl Drop for Proc {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

#[test]
fn a_worker_cut_off_mid_lease_loses_nothing_and_duplicates_nothing() {
    let Some(net) = make_net() else {
        eprintln!("SKIPPED: cannot make network namespaces here (needs root and `ip netns`)");
        return;
    };
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("data");
    let mut coord = Proc(
        in_ns(
            &net.c,
            &[
                "coordinator",
                "--listen",
                "10.77.0.1:50051",
                "--data",
                data.to_str().unwrap(),
                "--lease-seconds",
                "2",
            ],
        )
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .unwrap(),
    );
    let mut line = String::new();
    BufReader::new(coord.0.stdout.as_mut().unwrap()).read_line(&mut line).unwrap();
    assert!(line.starts_with("listening 10.77.0.1:50051"), "{line}");
    let addr = "10.77.0.1:50051";
    json_in(
        &net.w,
        &[
            "campaign",
            "create",
            "--coordinator",
            addr,
            "--name",
            "netns",
            "--seeds",
            "0..10",
            "--planner",
            "scripted",
            "--unit-size",
            "1",
            "--format",
            "json",
        ],
    );
    let worker = |ns: &str, scratch: &str| {
        let s = dir.path().join(scratch);
        Proc(
            in_ns(
                ns,
                &[
                    "worker",
                    "--coordinator",
                    addr,
                    "--threads",
                    "1",
                    "--exit-when-drained",
                    "--scratch",
                    s.to_str().unwrap(),
                ],
            )
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .unwrap(),
        )
    };
    let status = |ns: &str| {
        json_in(ns, &["status", "--coordinator", addr, "--format", "json"])["campaigns"][0].clone()
    };
    let wait = |what: &str, secs: u64, f: &dyn Fn() -> bool| {
        let t = Instant::now();
        while !f() {
            assert!(t.elapsed() < Duration::from_secs(secs), "timed out waiting for {what}");
            std::thread::sleep(Duration::from_millis(50));
        }
    };
    // The remote worker alone, until it holds a lease; then its link goes down.
    let mut remote = worker(&net.w, "remote");
    wait("a lease held by the remote worker", 60, &|| {
        status(&net.c)["units"]["leased"].as_u64().unwrap() >= 1
    });
    let vw = format!("vw{}", std::process::id() % 100_000);
    assert!(ip(&["-n", &net.w, "link", "set", &vw, "down"]));
    // The coordinator's side finishes the campaign, the cut lease included once it expires.
    let _local = worker(&net.c, "local");
    wait("the campaign", 120, &|| status(&net.c)["seeds"]["done"].as_u64().unwrap() == 10);
    let s = status(&net.c);
    assert!(s["lease_expiries"].as_u64().unwrap() >= 1, "the cut lease expired: {s}");
    // The link back: the remote worker's late upload is fenced, and it leaves.
    assert!(ip(&["-n", &net.w, "link", "set", &vw, "up"]));
    let t = Instant::now();
    while remote.0.try_wait().unwrap().is_none() && t.elapsed() < Duration::from_secs(60) {
        std::thread::sleep(Duration::from_millis(100));
    }
    let d = data.to_str().unwrap();
    let rows = common::json(&["index", "query", "--data", d, "--format", "json"]);
    let mut seeds: Vec<i64> = rows.as_array().unwrap().iter().map(|r| r["seed"].as_i64().unwrap()).collect();
    seeds.sort_unstable();
    assert_eq!(seeds, (0..10).collect::<Vec<_>>(), "each seed indexed exactly once");
    let v = common::json(&["index", "verify", "--data", d, "--format", "json"]);
    assert_eq!(v["problems"].as_array().unwrap().len(), 0, "{v}");
}
