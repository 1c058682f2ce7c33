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
    /// The worker's end of the veth pair.
    vw: String,
    /// 10.77.TAG: the coordinator is .1, the worker .2.
    subnet: String,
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

/// Two namespaces, 10.77.TAG.1 (coordinator) and 10.77.TAG.2 (worker), or `None` where that
/// cannot be done here. Each test of this binary has its own tag.
fn make_net(tag: u8) -> Option<Net> {
    let id = std::process::id() % 10_000;
    let (vc, vw) = (format!("vc{tag}x{id}"), format!("vw{tag}x{id}"));
    let net = Net {
        c: format!("h2rc{tag}x{id}"),
        w: format!("h2rw{tag}x{id}"),
        vw: vw.clone(),
        subnet: format!("10.77.{tag}"),
    };
    let (ac, aw) = (format!("{}.1/24", net.subnet), format!("{}.2/24", net.subnet));
    let ok = ip(&["netns", "add", &net.c])
        && ip(&["netns", "add", &net.w])
        && ip(&["link", "add", &vc, "type", "veth", "peer", "name", &vw])
        && ip(&["link", "set", &vc, "netns", &net.c])
        && ip(&["link", "set", &vw, "netns", &net.w])
        && ip(&["-n", &net.c, "addr", "add", &ac, "dev", &vc])
        && ip(&["-n", &net.w, "addr", "add", &aw, "dev", &vw])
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
    let Some(net) = make_net(0) else {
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
    let vw = net.vw.clone();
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

/// The S3 store across hosts: the bucket (moto_server) and the coordinator in one namespace, a
/// worker in the other uploading its shards to the bucket itself over the veth pair.
#[test]
fn a_worker_on_another_host_uploads_to_the_bucket_directly() {
    let Some(net) = make_net(1) else {
        eprintln!("SKIPPED: cannot make network namespaces here (needs root and `ip netns`)");
        return;
    };
    if !common::s3_server_available() {
        return;
    }
    let c_ip = format!("{}.1", net.subnet);
    let s3 = format!("http://{c_ip}:9000");
    let _moto = Proc(
        Command::new("ip")
            .args(["netns", "exec", &net.c, "moto_server", "-H", &c_ip, "-p", "9000"])
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .unwrap(),
    );
    let t = Instant::now();
    let bucket = format!("import urllib.request as u; u.urlopen(u.Request('{s3}/h2r-ns', method='PUT'))");
    while !Command::new("ip")
        .args(["netns", "exec", &net.c, "python3", "-c", &bucket])
        .stderr(Stdio::null())
        .status()
        .unwrap()
        .success()
    {
        assert!(t.elapsed() < Duration::from_secs(60), "the S3 server did not come up");
        std::thread::sleep(Duration::from_millis(200));
    }
    let aws = |c: &mut Command| {
        c.env("AWS_ENDPOINT", &s3)
            .env("AWS_ALLOW_HTTP", "true")
            .env("AWS_REGION", "us-east-1")
            .env("AWS_ACCESS_KEY_ID", "h2r-test")
            .env("AWS_SECRET_ACCESS_KEY", "h2r-test-secret");
    };
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("data");
    let addr = format!("{c_ip}:50051");
    let mut cmd = in_ns(
        &net.c,
        &["coordinator", "--listen", &addr, "--data", data.to_str().unwrap(), "--store", "s3://h2r-ns/p"],
    );
    aws(&mut cmd);
    let mut coord = Proc(cmd.stdout(Stdio::piped()).stderr(Stdio::null()).spawn().unwrap());
    let mut line = String::new();
    BufReader::new(coord.0.stdout.as_mut().unwrap()).read_line(&mut line).unwrap();
    assert!(line.starts_with("listening"), "{line}");
    json_in(
        &net.w,
        &[
            "campaign",
            "create",
            "--coordinator",
            &addr,
            "--name",
            "far",
            "--seeds",
            "0..6",
            "--planner",
            "scripted",
            "--unit-size",
            "2",
            "--format",
            "json",
        ],
    );
    let log = dir.path().join("worker.log");
    let scratch = dir.path().join("scratch");
    let mut cmd = in_ns(
        &net.w,
        &[
            "worker",
            "--coordinator",
            &addr,
            "--threads",
            "1",
            "--exit-when-drained",
            "--scratch",
            scratch.to_str().unwrap(),
        ],
    );
    aws(&mut cmd);
    let ok =
        cmd.stdout(Stdio::null()).stderr(std::fs::File::create(&log).unwrap()).status().unwrap().success();
    let said = std::fs::read_to_string(&log).unwrap();
    assert!(ok, "worker: {said}");
    assert!(!said.contains("streaming the shard instead"), "every upload went to the bucket: {said}");
    let d = data.to_str().unwrap();
    let mut q = in_ns(&net.c, &["index", "verify", "--data", d, "--format", "json"]);
    aws(&mut q);
    let out = q.output().unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!((v["shards"].as_u64(), v["episodes"].as_u64()), (Some(3), Some(6)), "{v}");
    let rows = common::json(&["index", "query", "--data", d, "--format", "json"]);
    let mut seeds: Vec<i64> = rows.as_array().unwrap().iter().map(|r| r["seed"].as_i64().unwrap()).collect();
    seeds.sort_unstable();
    assert_eq!(seeds, (0..6).collect::<Vec<_>>());
    assert!(
        rows.as_array()
            .unwrap()
            .iter()
            .all(|r| r["shard"].as_str().unwrap().starts_with("s3://h2r-ns/p/shards/far/"))
    );
}
