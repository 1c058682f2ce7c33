//! Fault tests of the service, tried as an operator would: real `h2r` processes on loopback, a
//! second owner of a data directory, damaged and deleted shards, a worker stopped past its
//! lease, a data disk that fills up. Each ends with every seed of the campaign in the index
//! exactly once, every shard on disk indexed and `h2r index verify` clean.

mod common;

use std::path::Path;
use std::process::Command;
use std::time::Duration;

use common::procs::{
    assert_complete, coordinator, coordinator_with_lease, create_campaign, spawn_logged, status, wait_exit,
    wait_for, worker, worker_args,
};
use common::{fails, h2r, json};

fn token(dir: &Path) -> std::path::PathBuf {
    let t = dir.join("token");
    std::fs::write(&t, "fault-token\n").unwrap();
    t
}

fn done(addr: &str, token: &Path) -> u64 {
    status(addr, token)["campaigns"][0]["seeds"]["done"].as_u64().unwrap()
}

#[test]
fn a_data_directory_has_one_owner_by_any_path() {
    let dir = tempfile::tempdir().unwrap();
    let (data, token) = (dir.path().join("data"), token(dir.path()));
    let (_c, addr) = coordinator(&data, "127.0.0.1:0", &token);
    let link = dir.path().join("link");
    std::os::unix::fs::symlink(&data, &link).unwrap();
    for d in [&data, &link] {
        let err = fails(&["coordinator", "--listen", "127.0.0.1:0", "--data", d.to_str().unwrap()]);
        assert!(err.contains("in use by coordinator (pid"), "{err}");
    }
    let err = fails(&["index", "rebuild", "--data", link.to_str().unwrap()]);
    assert!(err.contains("in use by coordinator"), "{err}");
    // The owner was not disturbed: a campaign runs to its end through it.
    create_campaign(&addr, &token, "one", "0..6", 2, "scripted");
    // The worker's scratch directory holds a file of the user's: it stays, and the worker
    // leaves nothing of its own behind.
    let scratch = dir.path().join("scratch");
    std::fs::create_dir_all(&scratch).unwrap();
    std::fs::write(scratch.join("mine.txt"), "keep me").unwrap();
    let mut w = worker(&addr, &token, &scratch);
    assert!(wait_exit(&mut w, Duration::from_secs(120)));
    let left: Vec<String> = std::fs::read_dir(&scratch)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    assert_eq!(left, ["mine.txt"]);
    // A scratch directory the worker made is gone with it.
    let made = dir.path().join("made/here");
    let mut w = worker(&addr, &token, &made);
    assert!(wait_exit(&mut w, Duration::from_secs(60)));
    assert!(!made.exists() && dir.path().join("made").exists());
    assert_eq!(done(&addr, &token), 6);
    assert_eq!(status(&addr, &token)["campaigns"][0]["state"], "done");
    assert_complete(&data, 0..6);
}

#[test]
fn a_rebuilt_generate_directory_keeps_its_campaign_whole() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("gen");
    let o = out.to_str().unwrap();
    let gen_args = [
        "generate",
        "--out",
        o,
        "--seeds",
        "0..6",
        "--planner",
        "scripted",
        "--unit-size",
        "2",
        "--workers",
        "1",
    ];
    let mut args = gen_args.to_vec();
    args.extend(["--format", "json"]);
    assert_eq!(json(&args)["done"], 6);
    let r = json(&["index", "rebuild", "--data", o, "--format", "json"]);
    assert_eq!((r["shards"].as_u64(), r["episodes"].as_u64()), (Some(3), Some(6)), "{r}");
    // The same command is the same campaign again (before, each shard's spec was its unit's
    // and the rebuilt campaign was its first unit, 0..2, which refused 0..6).
    let again = json(&args);
    assert_eq!((again["done"].as_u64(), again["episodes_indexed"].as_u64()), (Some(6), Some(6)), "{again}");
    let v = json(&["index", "verify", "--data", o, "--format", "json"]);
    assert!(v["problems"].as_array().unwrap().is_empty(), "{v}");
}

/// Flips one byte in the middle of the chunk chosen by `pick` (given each chunk's topics).
fn flip_in_chunk(shard: &Path, pick: impl Fn(&[String]) -> bool) {
    let r = h2r_storage::shard::ShardReader::open(shard).unwrap();
    let s = r.summary();
    let chunk = s
        .chunk_indexes
        .iter()
        .rev()
        .find(|c| {
            let topics: Vec<String> =
                c.message_index_offsets.keys().map(|id| s.channels[id].topic.clone()).collect();
            pick(&topics)
        })
        .expect("a chunk of that kind");
    let at = (chunk.chunk_start_offset + chunk.chunk_length / 2) as usize;
    drop(r);
    let mut bytes = std::fs::read(shard).unwrap();
    bytes[at] ^= 0x5a;
    std::fs::write(shard, bytes).unwrap();
}

#[test]
fn rebuild_sets_aside_damaged_shards_and_the_campaign_finishes_again() {
    let dir = tempfile::tempdir().unwrap();
    let (data, token) = (dir.path().join("data"), token(dir.path()));
    let d = data.to_str().unwrap();
    {
        let (_c, addr) = coordinator(&data, "127.0.0.1:0", &token);
        create_campaign(&addr, &token, "dmg", "0..8", 2, "scripted");
        let mut w = worker(&addr, &token, &dir.path().join("scratch"));
        assert!(wait_exit(&mut w, Duration::from_secs(120)));
    }
    let shard = |u: u32| data.join("shards/dmg").join(format!("unit-{u:08}.mcap"));
    // A step chunk of unit 0, an episode-info chunk of unit 1, and unit 2 deleted.
    flip_in_chunk(&shard(0), |t| t.iter().any(|t| t == "/tf"));
    flip_in_chunk(&shard(1), |t| t == ["/episode/info"]);
    std::fs::remove_file(shard(2)).unwrap();
    let err = fails(&["index", "verify", "--data", d]);
    assert!(err.contains("3 problems"), "{err}");

    let out = h2r(&["index", "rebuild", "--data", d, "--format", "json"]);
    assert!(!out.status.success(), "rebuild must fail on damage");
    let r: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let damaged: Vec<&str> =
        r["damaged"].as_array().unwrap().iter().map(|p| p["shard"].as_str().unwrap()).collect();
    assert_eq!(damaged, ["shards/dmg/unit-00000000.mcap", "shards/dmg/unit-00000001.mcap"], "{r}");
    assert!(String::from_utf8_lossy(&out.stderr).contains("damaged shards set aside"));
    assert!(data.join("damaged/dmg/unit-00000000.mcap").exists() && !shard(0).exists());
    assert_eq!(r["episodes"], 2, "only the healthy unit is indexed: {r}");
    // Not blessed: verify is clean about what is indexed, and names what was set aside.
    let v = json(&["index", "verify", "--data", d, "--format", "json"]);
    assert!(v["problems"].as_array().unwrap().is_empty(), "{v}");
    assert_eq!(v["damaged"].as_array().unwrap().len(), 2, "{v}");

    // The campaign is whole again (8 seeds, 2 done); a worker does the three missing units.
    let (_c, addr) = coordinator(&data, "127.0.0.1:0", &token);
    let s = status(&addr, &token);
    assert_eq!(
        (s["campaigns"][0]["seeds"]["total"].as_u64(), s["campaigns"][0]["seeds"]["done"].as_u64()),
        (Some(8), Some(2))
    );
    let mut w = worker(&addr, &token, &dir.path().join("scratch"));
    assert!(wait_exit(&mut w, Duration::from_secs(120)));
    assert_eq!(done(&addr, &token), 8);
    assert_complete(&data, 0..8);
}

#[test]
fn a_worker_stopped_past_its_lease_gets_its_late_upload_answered_duplicate() {
    let dir = tempfile::tempdir().unwrap();
    let (data, token) = (dir.path().join("data"), token(dir.path()));
    let (_c, addr) = coordinator(&data, "127.0.0.1:0", &token);
    // One unit of 8 expert episodes: a few seconds on one thread, time to stop its worker.
    create_campaign(&addr, &token, "late", "0..8", 8, "landmark");
    let s1 = dir.path().join("s1");
    let log = dir.path().join("w1.log");
    let mut w1 = spawn_logged(&worker_args(&addr, &token, &s1), &log);
    wait_for("a lease", Duration::from_secs(30), || {
        status(&addr, &token)["campaigns"][0]["units"]["leased"].as_u64().unwrap() > 0
    });
    let pid = w1.0.id().to_string();
    assert!(Command::new("kill").args(["-STOP", &pid]).status().unwrap().success());
    // Its 2 s lease expires; another worker does the unit.
    let mut w2 = worker(&addr, &token, &dir.path().join("s2"));
    assert!(wait_exit(&mut w2, Duration::from_secs(120)));
    assert_eq!(done(&addr, &token), 8);
    assert!(status(&addr, &token)["campaigns"][0]["lease_expiries"].as_u64().unwrap() >= 1);
    assert!(Command::new("kill").args(["-CONT", &pid]).status().unwrap().success());
    assert!(wait_exit(&mut w1, Duration::from_secs(120)));
    let said = std::fs::read_to_string(&log).unwrap();
    assert!(said.contains("1 units, 0 seeds, 1 duplicates"), "{said}");
    assert_complete(&data, 0..8);
}

/// A tmpfs of `mib` MiB mounted at `dir`, unmounted when dropped; `None` where this process
/// may not mount.
struct SmallFs(std::path::PathBuf);

impl SmallFs {
    fn mount(dir: &Path, mib: u32) -> Option<SmallFs> {
        std::fs::create_dir_all(dir).ok()?;
        let ok = Command::new("mount")
            .args(["-t", "tmpfs", "-o", &format!("size={mib}m"), "tmpfs", dir.to_str()?])
            .stderr(std::process::Stdio::null())
            .status()
            .is_ok_and(|s| s.success());
        ok.then(|| SmallFs(dir.to_path_buf()))
    }
}

impl Drop for SmallFs {
    fn drop(&mut self) {
        let _ = Command::new("umount").args(["-l", self.0.to_str().unwrap()]).status();
    }
}

/// Fills the file system of `dir` with one file, to the last byte it takes.
fn fill(dir: &Path) -> std::path::PathBuf {
    use std::io::Write;
    let p = dir.join("filler");
    let mut f = std::fs::File::create(&p).unwrap();
    let block = vec![0u8; 64 << 10];
    while f.write_all(&block).is_ok() {}
    let small = [0u8; 512];
    while f.write_all(&small).is_ok() {}
    let _ = f.sync_all();
    p
}

#[test]
fn a_full_data_disk_parks_no_unit_and_the_campaign_finishes_once_space_is_freed() {
    let dir = tempfile::tempdir().unwrap();
    let Some(fs) = SmallFs::mount(&dir.path().join("small"), 24) else {
        assert!(std::env::var("H2R_REQUIRE_FAULTS").is_err(), "mounting a tmpfs is required here");
        eprintln!("SKIPPED: cannot mount a small file system here (needs root)");
        return;
    };
    let (data, token) = (fs.0.join("data"), token(dir.path()));
    // 8 s leases, heartbeaten every 2 s: a lease expires only where heartbeats stopped, not
    // because a loaded machine delayed one.
    let (_c, addr) = coordinator_with_lease(&data, "127.0.0.1:0", &token, 8);
    create_campaign(&addr, &token, "full", "0..8", 2, "scripted");
    let filler = fill(&fs.0);
    // Three workers for four units: two end up holding a shard in upload and the next one
    // waiting behind it, and the third keeps asking for work (and so for expired leases).
    let mut ws: Vec<_> =
        (0..3).map(|i| worker(&addr, &token, &dir.path().join(format!("scratch{i}")))).collect();
    // The coordinator says why nothing lands; the units wait, leased, their attempts unspent.
    wait_for("the full disk in status", Duration::from_secs(60), || {
        let s = status(&addr, &token);
        s["warnings"].as_array().unwrap().iter().any(|w| {
            let w = w.as_str().unwrap();
            w.contains("ENOSPC") && w.contains("receiving the shard")
        })
    });
    // Longer than a lease: an unheartbeaten unit would have expired by now.
    std::thread::sleep(Duration::from_secs(12));
    let s = status(&addr, &token);
    let c0 = &s["campaigns"][0];
    assert_eq!(c0["seeds"]["parked"], 0, "{s}");
    assert_eq!(c0["seeds"]["done"], 0, "{s}");
    assert_eq!(c0["lease_expiries"], 0, "heartbeats keep the waiting unit's lease: {s}");
    // Space is freed: the kept shards go in, and the campaign finishes with nothing parked.
    std::fs::remove_file(filler).unwrap();
    for w in &mut ws {
        assert!(wait_exit(w, Duration::from_secs(120)));
    }
    let s = status(&addr, &token);
    assert_eq!(s["campaigns"][0]["seeds"]["done"], 8, "{s}");
    assert_eq!(s["campaigns"][0]["seeds"]["parked"], 0, "{s}");
    assert!(s["warnings"].as_array().unwrap().is_empty(), "{s}");
    // `campaign retry` answers even with nothing parked.
    let r = json(&[
        "campaign",
        "retry",
        "full",
        "--coordinator",
        &addr,
        "--token-file",
        token.to_str().unwrap(),
        "--format",
        "json",
    ]);
    assert_eq!(r["units_requeued"], 0);
    assert_complete(&data, 0..8);
}
