//! `--plot FILE.svg`: the accumulated success curves of `index stats` and `bench expert`, as
//! SVG that an XML parser reads, with the S / T / AS legend.

mod common;

use std::fs;
use std::path::Path;
use std::process::Command;

use common::{fails, h2r, json};

/// The SVG parses as XML (Python's own parser) and holds `n` curves.
fn check_svg(path: &Path, curves: usize) -> String {
    let svg = fs::read_to_string(path).unwrap();
    let out = Command::new("python3")
        .args(["-c", "import sys, xml.etree.ElementTree as E; E.parse(sys.argv[1])", path.to_str().unwrap()])
        .output()
        .unwrap();
    assert!(out.status.success(), "not XML: {}", String::from_utf8_lossy(&out.stderr));
    assert_eq!(svg.matches("<polyline").count(), curves, "{svg}");
    svg
}

#[test]
fn stats_and_the_expert_bench_draw_their_success_curves() {
    let tmp = tempfile::tempdir().unwrap();
    let data = tmp.path().join("data");
    fs::create_dir_all(data.join("shards")).unwrap();
    fs::copy("tests/data/legacy-full-seed5.mcap", data.join("shards/legacy.mcap")).unwrap();
    let d = data.to_str().unwrap();
    json(&["index", "rebuild", "--data", d, "--format", "json"]);

    let plot = tmp.path().join("stats.svg");
    let out = h2r(&["index", "stats", "--data", d, "--plot", plot.to_str().unwrap()]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let svg = check_svg(&plot, 1);
    // One successful episode: S 100 %, its time as T, AS = S (1 + 1/F - T/13).
    assert!(svg.contains("t0 / landmark: S 100.0 %, T "), "{svg}");
    assert!(svg.contains("accumulated success rate") && svg.contains("time to success (s)"));

    let e = fails(&["index", "stats", "--data", d, "--plot", "stats.png"]);
    assert!(e.contains("--plot stats.png") && e.contains(".svg"), "{e}");
    let e = fails(&["index", "stats", "--data", d, "--plot", "/no/such/dir/p.svg"]);
    assert!(e.contains("no directory /no/such/dir"), "{e}");

    let bench = tmp.path().join("bench.svg");
    let r = json(&[
        "bench",
        "expert",
        "--seeds",
        "0..2",
        "--split",
        "train",
        "--threads",
        "1",
        "--plot",
        bench.to_str().unwrap(),
        "--format",
        "json",
    ]);
    let svg = check_svg(&bench, 1);
    let s = format!("S {:.1} %", 100.0 * r["success_rate"].as_f64().unwrap());
    assert!(svg.contains(&format!("t0 / landmark: {s}")), "{s} in {svg}");
}
