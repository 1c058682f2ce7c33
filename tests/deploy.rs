//! What can be checked of `deploy/` offline: the YAML parses, the Slurm script is valid bash,
//! and every `--flag` the files pass to `h2r` is one the binary accepts.

mod common;

use std::collections::BTreeSet;
use std::process::Command;

const FILES: [&str; 11] = [
    "deploy/Dockerfile",
    "deploy/compose.yaml",
    "deploy/compose.s3.yaml",
    "deploy/k8s/s3/store.yaml",
    "deploy/k8s/s3/coordinator.yaml",
    "deploy/k8s/s3/worker.yaml",
    "deploy/k8s/coordinator.yaml",
    "deploy/k8s/worker.yaml",
    "deploy/systemd/h2r-coordinator.service",
    "deploy/systemd/h2r-worker@.service",
    "deploy/slurm/workers.sbatch",
];

#[test]
fn deploy_files_use_real_flags_and_parse() {
    let mut help = String::new();
    for sub in [&["coordinator"][..], &["worker"], &["campaign", "create"]] {
        let mut args = sub.to_vec();
        args.push("--help");
        help += &String::from_utf8(common::h2r(&args).stdout).unwrap();
    }
    let mut flags = BTreeSet::new();
    for f in FILES {
        let text = std::fs::read_to_string(f).unwrap_or_else(|e| panic!("{f}: {e}"));
        // Comments show other tools' commands; `#SBATCH` lines are Slurm's flags.
        let code: String =
            text.lines().filter(|l| !l.trim_start().starts_with('#')).collect::<Vec<_>>().join("\n");
        for tok in code.split(|c: char| c.is_whitespace() || "\"',[]".contains(c)) {
            if let Some(flag) = tok.strip_prefix("--")
                && flag.chars().all(|c| c.is_ascii_lowercase() || c == '-')
                && flag.starts_with(|c: char| c.is_ascii_lowercase())
                // Cargo's, useradd's, and MinIO's (the S3 variant's bucket).
                && !["release", "locked", "bin", "system", "uid", "home", "console-address", "ignore-existing"]
                    .contains(&flag)
            {
                flags.insert(flag.to_string());
            }
        }
    }
    assert!(flags.len() >= 6, "{flags:?}");
    for f in &flags {
        assert!(help.contains(&format!("--{f}")), "deploy/ passes --{f}, which h2r does not accept");
    }
    let ok = Command::new("bash").args(["-n", "deploy/slurm/workers.sbatch"]).status().unwrap().success();
    assert!(ok, "the Slurm script is not valid bash");
    if common::crosscheck_available("yaml", "pip install pyyaml") {
        for f in FILES.iter().filter(|f| f.ends_with(".yaml")) {
            let out = Command::new("python3")
                .args(["-c", "import sys, yaml; list(yaml.safe_load_all(open(sys.argv[1])))", f])
                .output()
                .unwrap();
            assert!(out.status.success(), "{f}: {}", String::from_utf8_lossy(&out.stderr));
        }
    }
}
