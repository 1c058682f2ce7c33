//! Shards in an S3-compatible bucket: a real S3 server (`moto_server`, from PyPI's
//! `moto[server]`, which `.ci/run` installs) on loopback, real coordinator and worker
//! processes. Skips with a message where the server is missing, unless H2R_REQUIRE_S3=1.

mod common;

use std::time::Duration;

use common::procs::{Proc, coordinator_with, create_campaign, free_port, http_request, status, wait_for};
use common::{json, unit_shard};
use h2r_storage::store::Store;

/// A moto server on a free loopback port, with the `AWS_*` variables pointing at it (for this
/// process, and the coordinators and workers it starts).
fn s3_server() -> Option<(Proc, String)> {
    if !common::s3_server_available() {
        return None;
    }
    let port = free_port();
    let p = Proc(
        std::process::Command::new("moto_server")
            .args(["-H", "127.0.0.1", "-p", &port.to_string()])
            .stdout(std::process::Stdio::null())
            .stderr(std::process::Stdio::null())
            .spawn()
            .unwrap(),
    );
    let addr = format!("127.0.0.1:{port}");
    wait_for("the S3 server", Duration::from_secs(60), || std::net::TcpStream::connect(&addr).is_ok());
    static ENV: std::sync::Once = std::sync::Once::new();
    ENV.call_once(|| {
        // SAFETY: set once, by the one test of this binary, before it starts any thread or
        // process; the values do not change after.
        unsafe {
            std::env::set_var("AWS_ACCESS_KEY_ID", "h2r-test");
            std::env::set_var("AWS_SECRET_ACCESS_KEY", "h2r-test-secret");
            std::env::set_var("AWS_REGION", "us-east-1");
            std::env::set_var("AWS_ALLOW_HTTP", "true");
            std::env::set_var("AWS_ENDPOINT", format!("http://{addr}"));
        }
    });
    Some((p, addr))
}

/// A new bucket on the server at `addr`.
fn bucket(addr: &str, name: &str) {
    let (code, head, _) = http_request(addr, "PUT", &format!("/{name}"), &[]);
    assert_eq!(code, 200, "creating bucket {name}: {head}");
}

fn store(url: &str) -> Store {
    Store::open(url).unwrap()
}

fn keys(s: &Store, dir: &str) -> Vec<String> {
    let rt = tokio::runtime::Builder::new_current_thread().enable_all().build().unwrap();
    rt.block_on(s.list(dir)).unwrap().into_iter().map(|(k, _)| k).collect()
}

fn spawn(args: &[&str]) -> Proc {
    common::procs::spawn(args)
}

fn seeds_of(rows: &serde_json::Value) -> Vec<i64> {
    let mut s: Vec<i64> = rows.as_array().unwrap().iter().map(|r| r["seed"].as_i64().unwrap()).collect();
    s.sort_unstable();
    s
}

/// One server for both scenarios (the `AWS_*` variables are the process's).
#[test]
fn shards_in_an_s3_bucket() {
    let Some((_server, s3)) = s3_server() else { return };
    workers_upload_to_the_bucket_and_nothing_is_lost_or_left_behind(&s3);
    completions_naming_objects_are_checked_against_the_store(&s3);
}

fn workers_upload_to_the_bucket_and_nothing_is_lost_or_left_behind(s3: &str) {
    bucket(s3, "h2r-e2e");
    let url = "s3://h2r-e2e/run";
    let bucket_store = store(url);
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("data");
    let token = dir.path().join("token");
    std::fs::write(&token, "tok\n").unwrap();
    let t = token.to_str().unwrap();
    let (c, addr) = coordinator_with(&data, "127.0.0.1:0", &token, 3, &["--store", url]);
    create_campaign(&addr, &token, "s3", "0..16", 2, "scripted");
    // A worker killed mid-lease, and an upload no lease will complete (a worker killed after
    // its PUT): the unit is leased again, the stray object swept.
    let scratch = dir.path().join("scratch");
    let w = |extra: &[&str]| {
        let mut args = vec![
            "worker",
            "--coordinator",
            &addr,
            "--threads",
            "1",
            "--exit-when-drained",
            "--token-file",
            t,
            "--scratch",
            scratch.to_str().unwrap(),
        ];
        args.extend_from_slice(extra);
        spawn(&args)
    };
    let mut doomed = w(&[]);
    wait_for("a lease", Duration::from_secs(60), || {
        status(&addr, &token)["campaigns"][0]["units"]["leased"].as_u64().unwrap() >= 1
    });
    let _ = doomed.0.kill();
    let rt = tokio::runtime::Builder::new_current_thread().enable_all().build().unwrap();
    let stray = format!("incoming/{}.mcap", "ab".repeat(16));
    rt.block_on(bucket_store.put(&stray, b"half a shard".to_vec())).unwrap();
    // One worker uploads directly, one streams through the coordinator (which puts its shards
    // in the bucket too); the coordinator is killed and restarted under them.
    let _direct = w(&[]);
    let _streamed = w(&["--stream-uploads"]);
    wait_for("some units", Duration::from_secs(120), || {
        status(&addr, &token)["campaigns"][0]["seeds"]["done"].as_u64().unwrap() >= 4
    });
    drop(c);
    let listen = addr.clone();
    let (_c2, addr2) = coordinator_with(&data, &listen, &token, 3, &["--store", url]);
    assert_eq!(addr2, addr);
    wait_for("the campaign", Duration::from_secs(240), || {
        status(&addr, &token)["campaigns"][0]["seeds"]["done"].as_u64().unwrap() == 16
    });
    wait_for("the stray upload swept", Duration::from_secs(30), || {
        !keys(&bucket_store, "incoming").contains(&stray)
    });
    assert!(
        keys(&bucket_store, "incoming").is_empty(),
        "uploads left: {:?}",
        keys(&bucket_store, "incoming")
    );
    let d = data.to_str().unwrap();
    let rows = json(&["index", "query", "--data", d, "--format", "json"]);
    assert_eq!(seeds_of(&rows), (0..16).collect::<Vec<_>>(), "each seed indexed exactly once");
    for r in rows.as_array().unwrap() {
        let shard = r["shard"].as_str().unwrap();
        assert!(shard.starts_with("s3://h2r-e2e/run/shards/s3/unit-"), "{shard}");
    }
    let shards = keys(&bucket_store, "shards");
    assert_eq!(shards.len(), 8, "{shards:?}");
    assert!(!data.join("shards").join("s3").exists(), "nothing on the coordinator's disk");
    let v = json(&["index", "verify", "--data", d, "--format", "json"]);
    assert_eq!(v["problems"].as_array().unwrap().len(), 0, "{v}");
    assert_eq!((v["shards"].as_u64(), v["episodes"].as_u64()), (Some(8), Some(16)), "{v}");
    // A reader anywhere: a shard by its URL, the dataset through the local cache.
    let first = format!("{url}/{}", shards[0]);
    let i = json(&["shard", "inspect", &first, "--format", "json"]);
    assert_eq!(i["episodes"].as_array().map(Vec::len), Some(2), "{i}");
    assert_eq!(i["path"], first.as_str());
    let out = dir.path().join("lerobot");
    json(&[
        "export",
        "lerobot",
        "--data",
        d,
        "--out",
        out.to_str().unwrap(),
        "--query",
        "status=success",
        "--observations",
        "none",
        "--format",
        "json",
    ]);
    assert!(data.join("cache").join("h2r-e2e").exists(), "shards cached under DIR/cache");
    // `verify` sees what goes wrong in the bucket: other bytes under an indexed key, and an
    // object no row names.
    let (second, other) = (shards[1].clone(), "shards/s3/unit-99999999.mcap".to_string());
    rt.block_on(bucket_store.put(&second, b"not the shard".to_vec())).unwrap();
    rt.block_on(bucket_store.put(&other, b"x".to_vec())).unwrap();
    let out = common::h2r(&["index", "verify", "--data", d, "--format", "json"]);
    assert!(!out.status.success(), "verify fails on problems");
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let problems = v["problems"].as_array().unwrap();
    assert_eq!(problems.len(), 2, "{v}");
    assert!(
        problems
            .iter()
            .any(|p| p["shard"] == format!("{url}/{second}") && p["what"].as_str().unwrap().contains("size")),
        "{v}"
    );
    assert!(
        problems
            .iter()
            .any(|p| p["shard"] == format!("{url}/{other}") && p["what"] == "in the store but not indexed"),
        "{v}"
    );
    // Deleting the campaign with --purge deletes its objects (the stray one is not its).
    json(&[
        "campaign",
        "delete",
        "s3",
        "--purge",
        "--coordinator",
        &addr,
        "--token-file",
        t,
        "--format",
        "json",
    ]);
    assert_eq!(keys(&bucket_store, "shards"), vec![other.clone()]);
}

fn completions_naming_objects_are_checked_against_the_store(s3: &str) {
    use h2r_proto::v1 as pb;
    bucket(s3, "h2r-fence");
    let url = "s3://h2r-fence/p";
    let bucket_store = store(url);
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("data");
    let token = dir.path().join("token");
    std::fs::write(&token, "tok\n").unwrap();
    let (_c, addr) = coordinator_with(&data, "127.0.0.1:0", &token, 60, &["--store", url]);
    create_campaign(&addr, &token, "fence", "5..7", 2, "scripted");
    let (good, sha) = unit_shard(&dir.path().join("good.mcap"), "fence", (5, 7, 2), 0, &[5, 6]);
    let (wrong, _) = unit_shard(&dir.path().join("wrong.mcap"), "fence", (5, 7, 2), 0, &[5]);
    let md5 = |b: &[u8]| {
        use md5::Digest;
        hex::encode(md5::Md5::digest(b))
    };
    let rt = tokio::runtime::Builder::new_current_thread().enable_all().build().unwrap();
    rt.block_on(async {
        let mut c = h2r_worker::client::worker(&h2r_worker::client::Target {
            url: format!("http://{addr}"),
            ca: None,
            token: Some("tok".into()),
        })
        .await
        .unwrap();
        let id = c
            .register(pb::RegisterRequest { hostname: "t".into(), threads: 1, version: "t".into() })
            .await
            .unwrap()
            .into_inner()
            .worker_id;
        let lease =
            c.acquire(pb::AcquireRequest { worker_id: id, max_units: 1 }).await.unwrap().into_inner().leases;
        let lease = &lease[0];
        assert_eq!(lease.store_url, url);
        assert_eq!(lease.upload_key, format!("incoming/{}.mcap", lease.lease_id));
        let key = lease.upload_key.clone();
        let complete = |sha: String, bytes: usize, md5: String, key: String| {
            let mut c = c.clone();
            let lease_id = lease.lease_id.clone();
            async move {
                let header = pb::CompleteHeader {
                    lease_id,
                    sha256: sha,
                    bytes: bytes as u64,
                    object_key: key,
                    md5,
                    ..Default::default()
                };
                c.complete(tokio_stream::iter(vec![pb::CompleteChunk {
                    part: Some(pb::complete_chunk::Part::Header(header)),
                }]))
                .await
            }
        };
        // Nothing uploaded yet.
        let e = complete(sha.clone(), good.len(), md5(&good), key.clone()).await.unwrap_err();
        assert_eq!(e.code(), tonic::Code::InvalidArgument);
        assert!(e.message().contains("no object at s3://h2r-fence/p/incoming/"), "{}", e.message());
        // A key of someone else's choosing.
        let e =
            complete(sha.clone(), good.len(), md5(&good), "shards/fence/x.mcap".into()).await.unwrap_err();
        assert_eq!(e.code(), tonic::Code::InvalidArgument, "{e:?}");
        // Other bytes than the completion describes: the store's MD5 says so; the upload goes.
        bucket_store.put(&key, wrong.clone()).await.unwrap();
        let e = complete(sha.clone(), wrong.len(), md5(&good), key.clone()).await.unwrap_err();
        assert!(e.message().contains("not the bytes the worker announced"), "{}", e.message());
        assert!(bucket_store.list("incoming").await.unwrap().is_empty());
        // The right MD5 of a shard with the wrong seeds: the tables say so.
        bucket_store.put(&key, wrong.clone()).await.unwrap();
        let e = complete(sha.clone(), wrong.len(), md5(&wrong), key.clone()).await.unwrap_err();
        assert!(e.message().contains("seeds 5..7"), "{}", e.message());
        // The size announced wrong.
        bucket_store.put(&key, good.clone()).await.unwrap();
        let e = complete(sha.clone(), good.len() + 1, md5(&good), key.clone()).await.unwrap_err();
        assert!(e.message().contains("bytes"), "{}", e.message());
        // Right: accepted, copied to its place, the upload gone; again: a duplicate, dropped.
        bucket_store.put(&key, good.clone()).await.unwrap();
        let r = complete(sha.clone(), good.len(), md5(&good), key.clone()).await.unwrap().into_inner();
        assert_eq!(
            (r.result.as_str(), r.shard.as_str()),
            ("accepted", "s3://h2r-fence/p/shards/fence/unit-00000000.mcap")
        );
        // Deleted behind the commit, in batches.
        let t = std::time::Instant::now();
        while !bucket_store.list("incoming").await.unwrap().is_empty() {
            assert!(t.elapsed() < Duration::from_secs(10), "the placed upload was not removed");
            tokio::time::sleep(Duration::from_millis(50)).await;
        }
        bucket_store.put(&key, good.clone()).await.unwrap();
        let r = complete(sha.clone(), good.len(), md5(&good), key.clone()).await.unwrap().into_inner();
        assert_eq!(r.result, "duplicate");
        assert!(bucket_store.list("incoming").await.unwrap().is_empty());
        let placed = bucket_store.sha256("shards/fence/unit-00000000.mcap").await.unwrap();
        assert_eq!(placed, (good.len() as u64, sha.clone()));
    });
    let rows = json(&["index", "query", "--data", data.to_str().unwrap(), "--format", "json"]);
    assert_eq!(seeds_of(&rows), vec![5, 6]);
    let v = json(&["index", "verify", "--data", data.to_str().unwrap(), "--format", "json"]);
    assert_eq!((v["shards"].as_u64(), v["problems"].as_array().map(Vec::len)), (Some(1), Some(0)), "{v}");
}

#[test]
fn a_store_url_that_cannot_be_used_is_refused_by_name() {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("data");
    let d = data.to_str().unwrap();
    let elsewhere = format!("file://{}", dir.path().join("elsewhere").display());
    for (url, says) in [
        ("gs://bucket/p", "only s3://BUCKET[/PREFIX]"),
        ("s3://", "no bucket"),
        ("s3://b/a//c", "empty, '.' or '..'"),
        (elsewhere.as_str(), "must be the data directory's own"),
    ] {
        let out = common::h2r(&["coordinator", "--listen", "127.0.0.1:0", "--data", d, "--store", url]);
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(!out.status.success(), "--store {url} was accepted");
        assert!(err.contains(url) && err.contains(says), "--store {url}: {err}");
    }
    // The data directory's own store is the default, named as a URL.
    let own = format!("file://{}", data.join("shards").display());
    let mut c =
        common::procs::spawn(&["coordinator", "--listen", "127.0.0.1:0", "--data", d, "--store", &own]);
    let mut line = String::new();
    std::io::BufRead::read_line(&mut std::io::BufReader::new(c.0.stdout.as_mut().unwrap()), &mut line)
        .unwrap();
    assert!(line.starts_with("listening "), "{line}");
    std::thread::sleep(Duration::from_millis(300));
    assert!(c.0.try_wait().unwrap().is_none(), "the coordinator with its own file:// store runs");
}
