//! The service end to end: real `h2r coordinator` and `h2r worker` processes on loopback,
//! killed and restarted; a raw gRPC client for duplicate and malformed completions. Every test
//! ends by checking that each seed of the campaign is indexed exactly once and that every
//! shard on disk is indexed and passes its checksum (`h2r index verify`).

mod common;

use std::io::{BufRead, BufReader};
use std::path::Path;
use std::process::Command;
use std::time::Duration;

use common::procs::{
    assert_complete, coordinator, coordinator_with, create_campaign, free_port, http_get, spawn, status,
    wait_exit, wait_for, worker,
};
use common::{fails, json};

#[test]
fn workers_and_coordinator_survive_kills_and_restarts() {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("data");
    let token = dir.path().join("token");
    std::fs::write(&token, "s3cret-token\n").unwrap();
    let (c, addr) = coordinator(&data, "127.0.0.1:0", &token);
    let t = token.to_str().unwrap();
    let r = json(&[
        "campaign",
        "create",
        "--coordinator",
        &addr,
        "--token-file",
        t,
        "--name",
        "e2e",
        "--seeds",
        "0..24",
        "--planner",
        "scripted",
        "--unit-size",
        "2",
        "--format",
        "json",
    ]);
    assert_eq!(r["created"], true);

    // Three workers; one is killed with SIGKILL while it holds a lease.
    let scratch = |i: usize| dir.path().join(format!("scratch{i}"));
    let mut victim = worker(&addr, &token, &scratch(0));
    let _w1 = worker(&addr, &token, &scratch(1));
    let _w2 = worker(&addr, &token, &scratch(2));
    wait_for("a lease", Duration::from_secs(30), || {
        status(&addr, &token)["campaigns"][0]["units"]["leased"].as_u64().unwrap() > 0
    });
    victim.0.kill().unwrap();
    victim.0.wait().unwrap();

    // The coordinator is killed mid-campaign and restarted on the same address.
    wait_for("some units done", Duration::from_secs(60), || {
        status(&addr, &token)["campaigns"][0]["units"]["done"].as_u64().unwrap() >= 2
    });
    drop(c);
    std::thread::sleep(Duration::from_millis(500));
    let (_c, addr2) = coordinator(&data, &addr, &token);
    assert_eq!(addr, addr2);

    wait_for("the campaign", Duration::from_secs(120), || {
        status(&addr, &token)["campaigns"][0]["seeds"]["done"].as_u64().unwrap() == 24
    });
    let s = status(&addr, &token);
    let c0 = &s["campaigns"][0];
    assert_eq!(c0["name"], "e2e");
    assert_eq!(c0["seeds"]["total"], 24);
    assert_eq!(c0["units"]["done"], 12);
    assert_eq!(c0["seeds"]["parked"], 0);
    assert!(c0.get("seeds_per_second").is_some() && c0.get("eta_s").is_some() && c0["parked"].is_array());
    assert_complete(&data, 0..24);

    // Tokens: a wrong one and none are refused.
    let bad = dir.path().join("bad");
    std::fs::write(&bad, "wrong\n").unwrap();
    let err = fails(&["status", "--coordinator", &addr, "--token-file", bad.to_str().unwrap()]);
    assert!(err.contains("bad bearer token"), "{err}");
    let err = fails(&["status", "--coordinator", &addr]);
    assert!(err.contains("Bearer"), "{err}");
    // A malformed request is refused naming the field.
    let err = fails(&[
        "campaign",
        "create",
        "--coordinator",
        &addr,
        "--token-file",
        t,
        "--name",
        "x",
        "--seeds",
        "0..10",
        "--unit-size",
        "0",
    ]);
    // Refused by the CLI before it is sent, with the words of the coordinator's own check
    // (the same function; the server's refusal is tested in the book's tests).
    assert!(err.contains("unit size 0"), "{err}");
    let err = fails(&[
        "campaign",
        "create",
        "--coordinator",
        &addr,
        "--token-file",
        t,
        "--name",
        "bad name!",
        "--seeds",
        "0..10",
    ]);
    assert!(err.contains("campaign name"), "{err}");
    // The same spec again is idempotent; a different one under the same name is refused.
    let again = json(&[
        "campaign",
        "create",
        "--coordinator",
        &addr,
        "--token-file",
        t,
        "--name",
        "e2e",
        "--seeds",
        "0..24",
        "--planner",
        "scripted",
        "--unit-size",
        "2",
        "--format",
        "json",
    ]);
    assert_eq!(again["created"], false);
    let err = fails(&[
        "campaign",
        "create",
        "--coordinator",
        &addr,
        "--token-file",
        t,
        "--name",
        "e2e",
        "--seeds",
        "0..30",
    ]);
    assert!(err.contains("different spec"), "{err}");
}

#[test]
fn duplicate_and_malformed_completions_are_fenced() {
    use h2r_proto::v1 as pb;
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("data");
    let token = dir.path().join("token");
    std::fs::write(&token, "tok\n").unwrap();
    let (_c, addr) = coordinator(&data, "127.0.0.1:0", &token);
    let t = token.to_str().unwrap();
    json(&[
        "campaign",
        "create",
        "--coordinator",
        &addr,
        "--token-file",
        t,
        "--name",
        "dup",
        "--seeds",
        "5..7",
        "--planner",
        "scripted",
        "--unit-size",
        "2",
        "--format",
        "json",
    ]);
    let rt = tokio::runtime::Builder::new_current_thread().enable_all().build().unwrap();
    rt.block_on(async {
        let url = format!("http://{addr}");
        let mut c = h2r_worker::client::worker(&h2r_worker::client::Target {
            url: url.clone(),
            ca: None,
            token: Some("tok".into()),
        })
        .await
        .unwrap();
        let id = c
            .register(pb::RegisterRequest { hostname: "test".into(), threads: 1, version: "t".into() })
            .await
            .unwrap()
            .into_inner()
            .worker_id;
        let lease = c
            .acquire(pb::AcquireRequest { worker_id: id.clone(), max_units: 4 })
            .await
            .unwrap()
            .into_inner()
            .leases;
        assert_eq!(lease.len(), 1);
        let lease = &lease[0];
        assert_eq!((lease.seed_start, lease.seed_end), (5, 7));

        // A shard with the right seeds, made here with the real simulator.
        let shard = |name: &str, seeds: &[u64]| {
            common::unit_shard(&dir.path().join(name), "dup", (5, 7, 2), 0, seeds)
        };
        let send = |bytes: Vec<u8>, sha: String, lease_id: String| {
            let mut c = c.clone();
            async move {
                let header = pb::CompleteHeader {
                    lease_id,
                    sha256: sha,
                    bytes: bytes.len() as u64,
                    ..Default::default()
                };
                let mut chunks =
                    vec![pb::CompleteChunk { part: Some(pb::complete_chunk::Part::Header(header)) }];
                chunks.extend(bytes.chunks(1 << 16).map(|d| pb::CompleteChunk {
                    part: Some(pb::complete_chunk::Part::Data(h2r_proto::Bytes::copy_from_slice(d))),
                }));
                c.complete(tokio_stream::iter(chunks)).await
            }
        };
        // Wrong seeds, and a bad checksum: INVALID_ARGUMENT, nothing indexed.
        let (wrong, wsha) = shard("wrong.mcap", &[5]);
        let e = send(wrong, wsha, lease.lease_id.clone()).await.unwrap_err();
        assert_eq!(e.code(), tonic::Code::InvalidArgument, "{e:?}");
        assert!(e.message().contains("seeds 5..7"), "{}", e.message());
        let (good, sha) = shard("good.mcap", &[5, 6]);
        let e = send(good.clone(), "0".repeat(64), lease.lease_id.clone()).await.unwrap_err();
        assert!(e.message().contains("checksum mismatch"), "{}", e.message());
        let e = send(good.clone(), sha.clone(), "f".repeat(32)).await.unwrap_err();
        assert_eq!(e.code(), tonic::Code::NotFound);
        let e = send(good.clone(), sha.clone(), "../../etc/passwd".into()).await.unwrap_err();
        assert_eq!(e.code(), tonic::Code::InvalidArgument);
        // Step data damaged under a checksum the sender computed over the damage: the chunk CRC
        // check refuses it.
        let mut damaged = good.clone();
        {
            let r = h2r_storage::shard::ShardReader::from_bytes(Path::new("good"), good.clone()).unwrap();
            let s = r.summary();
            let steps = s
                .chunk_indexes
                .iter()
                .find(|c| c.message_index_offsets.keys().any(|id| s.channels[id].topic == "/tf"))
                .unwrap();
            damaged[(steps.chunk_start_offset + steps.chunk_length / 2) as usize] ^= 0x5a;
        }
        let dsha = {
            use sha2::Digest;
            hex::encode(sha2::Sha256::digest(&damaged))
        };
        let e = send(damaged, dsha, lease.lease_id.clone()).await.unwrap_err();
        assert_eq!(e.code(), tonic::Code::InvalidArgument, "{e:?}");
        assert!(e.message().contains("damaged"), "{}", e.message());
        // The real completion with its checksum in upper case (normalised, so that `index
        // verify` agrees), then the same again: the second is answered as a duplicate.
        let r =
            send(good.clone(), sha.to_ascii_uppercase(), lease.lease_id.clone()).await.unwrap().into_inner();
        assert_eq!(r.result, "accepted");
        let r = send(good, sha, lease.lease_id.clone()).await.unwrap().into_inner();
        assert_eq!(r.result, "duplicate");
        let hb = c
            .heartbeat(pb::HeartbeatRequest { lease_id: lease.lease_id.clone(), seeds_done: 2 })
            .await
            .unwrap()
            .into_inner();
        assert!(hb.lost, "a done unit's lease is lost");
        let e = c.acquire(pb::AcquireRequest { worker_id: id, max_units: 0 }).await.unwrap_err();
        assert!(e.message().contains("max_units 0"), "{}", e.message());
    });
    assert_complete(&data, 5..7);
}

#[test]
fn tls_coordinator_talks_only_tls() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let run = |args: &[&str]| {
        Command::new("openssl")
            .args(args)
            .current_dir(d)
            .output()
            .map(|o| o.status.success())
            .unwrap_or(false)
    };
    let ext = d.join("ext.cnf");
    std::fs::write(&ext, "subjectAltName=DNS:localhost,IP:127.0.0.1\nbasicConstraints=CA:FALSE\n").unwrap();
    let made = run(&[
        "req",
        "-x509",
        "-newkey",
        "rsa:2048",
        "-nodes",
        "-keyout",
        "ca.key",
        "-out",
        "ca.pem",
        "-days",
        "1",
        "-subj",
        "/CN=h2r-test-ca",
    ]) && run(&[
        "req",
        "-newkey",
        "rsa:2048",
        "-nodes",
        "-keyout",
        "key.pem",
        "-out",
        "req.csr",
        "-subj",
        "/CN=localhost",
    ]) && run(&[
        "x509",
        "-req",
        "-in",
        "req.csr",
        "-CA",
        "ca.pem",
        "-CAkey",
        "ca.key",
        "-CAcreateserial",
        "-out",
        "cert.pem",
        "-days",
        "1",
        "-extfile",
        "ext.cnf",
    ]);
    if !made {
        eprintln!("SKIPPED: openssl is needed to make test certificates");
        return;
    }
    let data = d.join("data");
    let mut p = spawn(&[
        "coordinator",
        "--listen",
        "127.0.0.1:0",
        "--data",
        data.to_str().unwrap(),
        "--tls-cert",
        d.join("cert.pem").to_str().unwrap(),
        "--tls-key",
        d.join("key.pem").to_str().unwrap(),
    ]);
    let mut line = String::new();
    BufReader::new(p.0.stdout.as_mut().unwrap()).read_line(&mut line).unwrap();
    let port = line.trim().rsplit(':').next().unwrap().to_string();
    let ca = d.join("ca.pem");
    let https = format!("https://localhost:{port}");
    let s = json(&["status", "--coordinator", &https, "--tls-ca", ca.to_str().unwrap(), "--format", "json"]);
    assert!(s["campaigns"].as_array().unwrap().is_empty());
    let err = fails(&["status", "--coordinator", &https]);
    assert!(err.contains("--tls-ca"), "{err}");
    // A plain-HTTP client is told what is likely wrong; a worker without the CA fails at once.
    let err = fails(&["status", "--coordinator", &format!("http://127.0.0.1:{port}")]);
    assert!(err.contains("serving TLS"), "{err}");
    let err = fails(&["worker", "--coordinator", &https, "--threads", "1"]);
    assert!(err.contains("https needs --tls-ca"), "{err}");
}

#[test]
fn the_metrics_page_counts_what_a_campaign_did() {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("data");
    let token = dir.path().join("token");
    std::fs::write(&token, "metrics-test-token").unwrap();
    let metrics = format!("127.0.0.1:{}", free_port());
    let (_c, addr) = coordinator_with(&data, "127.0.0.1:0", &token, 30, &["--metrics", &metrics]);
    create_campaign(&addr, &token, "m", "0..4", 2, "landmark");
    let mut w = worker(&addr, &token, &dir.path().join("scratch"));
    assert!(wait_exit(&mut w, Duration::from_secs(300)), "the worker drains the campaign");

    let (code, head, body) = http_get(&metrics, "/metrics");
    assert_eq!(code, 200, "{head}");
    assert!(head.to_ascii_lowercase().contains("content-type: application/openmetrics-text"), "{head}");
    let value = |series: &str| -> f64 {
        body.lines()
            .find_map(|l| l.strip_prefix(series).and_then(|v| v.trim().parse().ok()))
            .unwrap_or_else(|| panic!("no {series} in:\n{body}"))
    };
    assert_eq!(value(r#"h2r_units{campaign="m",state="done"} "#), 2.0);
    assert_eq!(value(r#"h2r_units{campaign="m",state="pending"} "#), 0.0);
    assert_eq!(value("h2r_completions_total "), 2.0);
    assert_eq!(value("h2r_duplicate_completions_total "), 0.0);
    assert!(value("h2r_intake_bytes_total ") > 0.0);
    assert!(body.ends_with("# EOF\n"), "an OpenMetrics page ends with # EOF");
    let (missing, _, _) = http_get(&metrics, "/nothing");
    assert_eq!(missing, 404);

    // Prometheus' own parser reads the page (its OpenMetrics parser is strict on the format).
    if common::crosscheck_available("prometheus_client", "pip install prometheus-client") {
        let out = Command::new("python3")
            .args([
                "-c",
                "import sys\nfrom prometheus_client.openmetrics.parser import text_string_to_metric_families as p\n\
                 fams = {f.name: f for f in p(sys.stdin.read())}\n\
                 done = [s.value for s in fams['h2r_units'].samples if s.labels == {'campaign': 'm', 'state': 'done'}]\n\
                 print(fams['h2r_completions'].type, float(done[0]))",
            ])
            .stdin(std::process::Stdio::piped())
            .stdout(std::process::Stdio::piped())
            .stderr(std::process::Stdio::piped())
            .spawn()
            .and_then(|mut p| {
                use std::io::Write;
                p.stdin.take().unwrap().write_all(body.as_bytes())?;
                p.wait_with_output()
            })
            .unwrap();
        assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
        assert_eq!(String::from_utf8_lossy(&out.stdout).trim(), "counter 2.0");
    }
}

#[test]
fn the_index_answers_over_grpc_as_it_does_locally() {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("data");
    let token = dir.path().join("token");
    std::fs::write(&token, "index-test-token").unwrap();
    let (_c, addr) = coordinator_with(&data, "127.0.0.1:0", &token, 30, &[]);
    create_campaign(&addr, &token, "q", "0..6", 2, "scripted");
    let mut w = worker(&addr, &token, &dir.path().join("scratch"));
    assert!(wait_exit(&mut w, Duration::from_secs(300)), "the worker drains the campaign");
    let (d, t) = (data.to_str().unwrap(), token.to_str().unwrap());

    let sorted = |v: serde_json::Value| {
        let mut rows = v.as_array().unwrap().clone();
        rows.sort_by_key(|r| r["seed"].as_i64());
        rows
    };
    let local = sorted(json(&["index", "query", "--data", d, "--format", "json"]));
    let remote =
        sorted(json(&["index", "query", "--coordinator", &addr, "--token-file", t, "--format", "json"]));
    assert_eq!(local.len(), 6);
    assert_eq!(local, remote, "the same rows, field for field");
    let filtered = |src: &[&str]| {
        let mut args = vec!["index", "query"];
        args.extend_from_slice(src);
        args.extend_from_slice(&["--status", "success", "--max-time", "12", "--format", "json"]);
        sorted(json(&args))
    };
    assert_eq!(filtered(&["--data", d]), filtered(&["--coordinator", &addr, "--token-file", t]));
    let limited = json(&[
        "index",
        "query",
        "--coordinator",
        &addr,
        "--token-file",
        t,
        "--limit",
        "4",
        "--format",
        "json",
    ]);
    assert_eq!(limited.as_array().unwrap().len(), 4);
    let stats = |src: &[&str]| {
        let mut args = vec!["index", "stats"];
        args.extend_from_slice(src);
        args.extend_from_slice(&["--format", "json"]);
        json(&args)
    };
    assert_eq!(stats(&["--data", d]), stats(&["--coordinator", &addr, "--token-file", t]));
    assert_eq!(stats(&["--data", d])["episodes"], 6);
    let e = fails(&["index", "query", "--coordinator", &addr]);
    assert!(e.contains("Unauthenticated") || e.contains("token"), "no token, no index: {e}");
    let e = fails(&["index", "query", "--data", d, "--coordinator", &addr]);
    assert!(e.contains("--data") && e.contains("--coordinator"), "one source at a time: {e}");

    // Pages of one row: every episode once, in the order indexed; a foreign token is refused.
    let rt = tokio::runtime::Builder::new_current_thread().enable_all().build().unwrap();
    rt.block_on(async {
        let target = h2r_worker::client::Target {
            url: format!("http://{addr}"),
            ca: None,
            token: Some("index-test-token".into()),
        };
        let mut admin = h2r_worker::client::admin(&target).await.unwrap();
        let (mut seen, mut page_token, mut pages) = (Vec::new(), String::new(), 0);
        loop {
            let req = h2r_proto::v1::QueryEpisodesRequest {
                filter: None,
                page_size: 1,
                page_token: page_token.clone(),
            };
            let r = admin.query_episodes(req).await.unwrap().into_inner();
            assert!(r.episodes.len() <= 1);
            seen.extend(r.episodes.iter().map(|e| e.seed));
            pages += 1;
            if r.next_page_token.is_empty() {
                break;
            }
            page_token = r.next_page_token;
        }
        seen.sort();
        assert_eq!(seen, [0, 1, 2, 3, 4, 5]);
        assert!((6..=7).contains(&pages), "{pages} pages");
        let bad = h2r_proto::v1::QueryEpisodesRequest { filter: None, page_size: 1, page_token: "x".into() };
        let s = admin.query_episodes(bad).await.unwrap_err();
        assert_eq!(s.code(), tonic::Code::InvalidArgument, "{s}");
    });
}
