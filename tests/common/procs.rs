//! Real `h2r coordinator` and `h2r worker` processes for the service tests, and the check
//! every such test ends with.

use std::io::{BufRead, BufReader};
use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use super::json;

pub struct Proc(pub Child);

impl Drop for Proc {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

pub fn spawn(args: &[&str]) -> Proc {
    Proc(
        Command::new(env!("CARGO_BIN_EXE_h2r"))
            .args(args)
            .stdout(Stdio::piped())
            .stderr(Stdio::null())
            .spawn()
            .expect("start h2r"),
    )
}

/// Starts a coordinator on `listen` with 2 s leases (expiries come fast) and returns it with
/// the address it printed.
pub fn coordinator(data: &Path, listen: &str, token: &Path) -> (Proc, String) {
    coordinator_with_lease(data, listen, token, 2)
}

/// `coordinator` with leases of `seconds`.
pub fn coordinator_with_lease(data: &Path, listen: &str, token: &Path, seconds: u32) -> (Proc, String) {
    coordinator_with(data, listen, token, seconds, &[])
}

/// `coordinator_with_lease` with more arguments.
pub fn coordinator_with(
    data: &Path,
    listen: &str,
    token: &Path,
    seconds: u32,
    more: &[&str],
) -> (Proc, String) {
    let seconds = seconds.to_string();
    let mut args = vec![
        "coordinator",
        "--listen",
        listen,
        "--data",
        data.to_str().unwrap(),
        "--lease-seconds",
        &seconds,
        "--token-file",
        token.to_str().unwrap(),
    ];
    args.extend_from_slice(more);
    let mut p = spawn(&args);
    let mut line = String::new();
    BufReader::new(p.0.stdout.as_mut().unwrap()).read_line(&mut line).unwrap();
    let addr = line
        .trim()
        .strip_prefix("listening ")
        .unwrap_or_else(|| panic!("coordinator said {line:?}"))
        .to_string();
    (p, addr)
}

/// The arguments of a one-thread worker that leaves once the coordinator runs dry.
pub fn worker_args<'a>(addr: &'a str, token: &'a Path, scratch: &'a Path) -> [&'a str; 10] {
    [
        "worker",
        "--coordinator",
        addr,
        "--threads",
        "1",
        "--exit-when-drained",
        "--token-file",
        token.to_str().unwrap(),
        "--scratch",
        scratch.to_str().unwrap(),
    ]
}

pub fn worker(addr: &str, token: &Path, scratch: &Path) -> Proc {
    spawn(&worker_args(addr, token, scratch))
}

pub fn status(addr: &str, token: &Path) -> serde_json::Value {
    json(&["status", "--coordinator", addr, "--token-file", token.to_str().unwrap(), "--format", "json"])
}

pub fn wait_for(what: &str, timeout: Duration, mut cond: impl FnMut() -> bool) {
    let t = Instant::now();
    while !cond() {
        assert!(t.elapsed() < timeout, "timed out waiting for {what}");
        std::thread::sleep(Duration::from_millis(100));
    }
}

/// Every seed of the range exactly once in the index, and the index and shards agree.
pub fn assert_complete(data: &Path, seeds: std::ops::Range<i64>) {
    let d = data.to_str().unwrap();
    let rows = json(&["index", "query", "--data", d, "--format", "json"]);
    let mut got: Vec<i64> = rows.as_array().unwrap().iter().map(|r| r["seed"].as_i64().unwrap()).collect();
    got.sort_unstable();
    assert_eq!(got, seeds.collect::<Vec<_>>(), "each seed indexed exactly once");
    let v = json(&["index", "verify", "--data", d, "--format", "json"]);
    assert_eq!(v["problems"].as_array().unwrap().len(), 0, "{v}");
    // The shards alone give the same index.
    let copy = tempfile::tempdir().unwrap();
    let shards = copy.path().join("shards");
    let copied = Command::new("cp")
        .args(["-r", data.join("shards").to_str().unwrap(), shards.to_str().unwrap()])
        .status();
    assert!(copied.unwrap().success());
    let c = copy.path().to_str().unwrap();
    let r = json(&["index", "rebuild", "--data", c, "--format", "json"]);
    assert_eq!(r["episodes"].as_i64().unwrap(), got.len() as i64, "{r}");
    let rows2 = json(&["index", "query", "--data", c, "--format", "json"]);
    let mut got2: Vec<i64> = rows2.as_array().unwrap().iter().map(|r| r["seed"].as_i64().unwrap()).collect();
    got2.sort_unstable();
    assert_eq!(got, got2);
    // A coordinator on the rebuilt directory knows every unit is done: nothing to lease.
    let token = copy.path().join("token");
    std::fs::write(&token, "t\n").unwrap();
    let (_c, addr) = coordinator(copy.path(), "127.0.0.1:0", &token);
    let s = status(&addr, &token);
    for c in s["campaigns"].as_array().unwrap() {
        assert_eq!(c["seeds"]["done"], c["seeds"]["total"], "{c}");
    }
}

/// Starts `h2r` with its standard error going to `log` (to read what it reported).
pub fn spawn_logged(args: &[&str], log: &Path) -> Proc {
    let err = std::fs::File::create(log).expect("a log file");
    Proc(
        Command::new(env!("CARGO_BIN_EXE_h2r"))
            .args(args)
            .stdout(Stdio::null())
            .stderr(err)
            .spawn()
            .expect("start h2r"),
    )
}

/// Creates a campaign of the `scripted` planner (fast episodes) through the CLI.
pub fn create_campaign(addr: &str, token: &Path, name: &str, seeds: &str, unit: u64, planner: &str) {
    let r = json(&[
        "campaign",
        "create",
        "--coordinator",
        addr,
        "--token-file",
        token.to_str().unwrap(),
        "--name",
        name,
        "--seeds",
        seeds,
        "--planner",
        planner,
        "--unit-size",
        &unit.to_string(),
        "--format",
        "json",
    ]);
    assert_eq!(r["created"], true, "{r}");
}

/// A free loopback port (bound and released: a server started right after gets it).
pub fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port()
}

/// An HTTP GET of `path` on `addr`: status code, head and body.
pub fn http_get(addr: &str, path: &str) -> (u16, String, String) {
    http_request(addr, "GET", path, &[])
}

/// An HTTP/1.1 request (no body; the connection closed after it): status code, head, body.
pub fn http_request(addr: &str, method: &str, path: &str, headers: &[(&str, &str)]) -> (u16, String, String) {
    use std::io::{Read, Write};
    let mut s = std::net::TcpStream::connect(addr).unwrap_or_else(|e| panic!("connect {addr}: {e}"));
    let mut req =
        format!("{method} {path} HTTP/1.1\r\nHost: {addr}\r\nConnection: close\r\nContent-Length: 0\r\n");
    for (k, v) in headers {
        req.push_str(&format!("{k}: {v}\r\n"));
    }
    req.push_str("\r\n");
    s.write_all(req.as_bytes()).unwrap();
    let mut raw = String::new();
    s.read_to_string(&mut raw).unwrap();
    let (head, body) = raw.split_once("\r\n\r\n").unwrap_or_else(|| panic!("no HTTP reply: {raw:?}"));
    let code = head.split(' ').nth(1).and_then(|c| c.parse().ok()).unwrap_or(0);
    (code, head.to_string(), body.to_string())
}

/// Waits for a process to exit by itself and returns whether it succeeded.
pub fn wait_exit(p: &mut Proc, timeout: Duration) -> bool {
    let t = Instant::now();
    loop {
        if let Some(s) = p.0.try_wait().expect("wait") {
            return s.success();
        }
        assert!(t.elapsed() < timeout, "timed out waiting for a process to exit");
        std::thread::sleep(Duration::from_millis(100));
    }
}
