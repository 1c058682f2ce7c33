//! The coordinator's dashboard: its JSON API over real HTTP with the token rule, and the page
//! rendered by a real browser (headless Chromium) after a worker finished a campaign.

mod common;

use std::process::Command;
use std::time::Duration;

use common::procs::{
    coordinator_with, create_campaign, free_port, http_get, http_request, wait_exit, worker,
};

/// Whether headless Chromium can run; panics where CI demands it (H2R_REQUIRE_BROWSER=1).
fn chromium() -> Option<&'static str> {
    let found = ["chromium", "chromium-browser", "google-chrome"]
        .into_iter()
        .find(|b| Command::new(b).arg("--version").output().is_ok_and(|o| o.status.success()));
    if found.is_none() {
        assert!(
            std::env::var("H2R_REQUIRE_BROWSER").is_err(),
            "chromium is required (apt-get install chromium)"
        );
        eprintln!("SKIPPED: no chromium (apt-get install chromium)");
    }
    found
}

fn json_of(body: &str) -> serde_json::Value {
    serde_json::from_str(body).unwrap_or_else(|e| panic!("not JSON ({e}): {body}"))
}

#[test]
fn the_dashboard_shows_a_finished_campaign_and_its_worker() {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("data");
    let token = dir.path().join("token");
    std::fs::write(&token, "dash-token").unwrap();
    let http = format!("127.0.0.1:{}", free_port());
    let (_c, addr) = coordinator_with(&data, "127.0.0.1:0", &token, 30, &["--http", &http]);
    create_campaign(&addr, &token, "web", "0..4", 2, "scripted");
    let mut w = worker(&addr, &token, &dir.path().join("scratch"));
    assert!(wait_exit(&mut w, Duration::from_secs(300)), "the worker drains the campaign");

    // The API asks for the token; the metrics and the page (which holds no data) do not.
    let bearer = [("Authorization", "Bearer dash-token")];
    for path in ["/api/v1/campaigns", "/api/v1/workers", "/api/v1/stats", "/api/v1/throughput"] {
        let (code, _, body) = http_get(&http, path);
        assert_eq!(code, 401, "{path} without the token: {body}");
        let (code, _, _) = http_request(&http, "GET", path, &[("Authorization", "Bearer wrong")]);
        assert_eq!(code, 401, "{path} with another token");
    }
    let (code, head, page) = http_get(&http, "/");
    assert_eq!(code, 200);
    assert!(head.to_ascii_lowercase().contains("text/html") && page.contains("h2r coordinator"));
    assert_eq!(http_get(&http, "/metrics").0, 200);

    let (code, _, body) = http_request(&http, "GET", "/api/v1/campaigns", &bearer);
    assert_eq!(code, 200, "{body}");
    let c = json_of(&body);
    let web = &c["campaigns"][0];
    assert_eq!((web["name"].as_str(), web["state"].as_str()), (Some("web"), Some("done")), "{c}");
    assert_eq!((web["seeds"]["done"].as_u64(), web["seeds"]["total"].as_u64()), (Some(4), Some(4)));
    assert_eq!(web["units"]["parked"], 0);
    let (_, _, body) = http_request(&http, "GET", "/api/v1/workers", &bearer);
    let workers = json_of(&body);
    let list = workers["workers"].as_array().unwrap();
    assert_eq!(list.len(), 1, "{workers}");
    assert_eq!((list[0]["units_done"].as_u64(), list[0]["state"].as_str()), (Some(2), Some("idle")));
    let worker_id = list[0]["id"].as_str().unwrap().to_string();
    let (_, _, body) = http_request(&http, "GET", "/api/v1/throughput", &bearer);
    let per_minute: Vec<u64> = serde_json::from_value(json_of(&body)["seeds_per_minute"].clone()).unwrap();
    assert_eq!(
        (per_minute.len(), per_minute.iter().sum::<u64>()),
        (60, 4),
        "the four seeds, this hour: {body}"
    );
    let (_, _, body) = http_request(&http, "GET", "/api/v1/stats?campaign=web", &bearer);
    let stats = json_of(&body);
    assert_eq!(stats["episodes"], 4, "{stats}");
    let (code, _, body) = http_request(&http, "POST", "/api/v1/campaigns/web/retry", &bearer);
    assert_eq!((code, json_of(&body)["requeued"].as_u64()), (200, Some(0)), "{body}");
    let (code, _, _) = http_request(&http, "POST", "/api/v1/campaigns/nothing/retry", &bearer);
    assert_eq!(code, 404);

    // The page in a real browser: it finds the token in the address, polls the API and draws.
    let Some(browser) = chromium() else { return };
    let url = format!("http://{http}/#token=dash-token");
    let run = |extra: &[&str]| {
        let profile = dir.path().join("chromium");
        let mut args = vec!["--headless", "--no-sandbox", "--disable-gpu", "--virtual-time-budget=8000"];
        let user = format!("--user-data-dir={}", profile.display());
        args.push(&user);
        args.extend_from_slice(extra);
        args.push(&url);
        let out = Command::new(browser).args(&args).output().unwrap();
        assert!(out.status.success(), "chromium: {}", String::from_utf8_lossy(&out.stderr));
        String::from_utf8_lossy(&out.stdout).into_owned()
    };
    let dom = run(&["--dump-dom"]);
    assert!(dom.contains(r#"data-loaded="yes""#), "the page never loaded its data:\n{dom}");
    assert!(dom.contains(r#"data-campaign="web""#) && dom.contains("4 / 4"), "campaign row:\n{dom}");
    assert!(dom.contains(&format!(r#"data-worker="{worker_id}""#)), "worker row:\n{dom}");
    assert!(dom.contains("4 episodes, success"), "outcomes:\n{dom}");
    let shot = std::path::Path::new(env!("CARGO_TARGET_TMPDIR")).join("dashboard.png");
    let _ = std::fs::remove_file(&shot);
    run(&["--window-size=1200,1000", &format!("--screenshot={}", shot.display())]);
    assert!(std::fs::metadata(&shot).is_ok_and(|m| m.len() > 10_000), "screenshot {}", shot.display());
    eprintln!("screenshot: {}", shot.display());
}
