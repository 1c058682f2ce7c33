//! Helpers shared by the end-to-end tests: run the real `h2r` binary.

#![allow(dead_code)]

pub mod procs;

use std::process::{Command, Output};

pub fn h2r(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_h2r")).args(args).output().expect("run h2r")
}

/// Runs `h2r` expecting success and one JSON document on stdout.
pub fn json(args: &[&str]) -> serde_json::Value {
    let out = h2r(args);
    assert!(out.status.success(), "h2r {args:?} failed: {}", String::from_utf8_lossy(&out.stderr));
    serde_json::from_slice(&out.stdout).expect("one JSON document")
}

/// Runs `h2r` expecting failure; returns stderr.
pub fn fails(args: &[&str]) -> String {
    let out = h2r(args);
    assert!(!out.status.success(), "h2r {args:?} should have failed");
    String::from_utf8_lossy(&out.stderr).into_owned()
}

pub fn python_has(module: &str) -> bool {
    std::process::Command::new("python3")
        .args(["-c", &format!("import {module}")])
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .status()
        .map(|s| s.success())
        .unwrap_or(false)
}

/// Whether a Python cross-check can run; panics where CI demands it (H2R_REQUIRE_CROSSCHECKS=1).
pub fn crosscheck_available(module: &str, install: &str) -> bool {
    if python_has(module) {
        return true;
    }
    assert!(std::env::var("H2R_REQUIRE_CROSSCHECKS").is_err(), "{module} is required ({install})");
    eprintln!("SKIPPED: {module} not installed ({install})");
    false
}
