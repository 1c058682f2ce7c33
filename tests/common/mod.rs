//! Helpers shared by the end-to-end tests: run the real `h2r` binary.

#![allow(dead_code)]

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
