//! Compiles the shard schemas with protox (pure Rust, no `protoc` needed) and generates prost
//! code from the same descriptor set that is embedded in every shard.

use std::path::PathBuf;

use prost::Message;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let files = [
        "h2r/v1/episode.proto",
        "foxglove/FrameTransforms.proto",
        "foxglove/PointCloud.proto",
        "foxglove/SceneUpdate.proto",
    ];
    println!("cargo:rerun-if-changed=proto");
    let mut fds = protox::Compiler::new(["proto"])?
        .include_imports(true)
        .include_source_info(false)
        .open_files(files)?
        .file_descriptor_set();
    for f in &mut fds.file {
        f.source_code_info = None;
    }
    let out = PathBuf::from(std::env::var("OUT_DIR")?);
    std::fs::write(out.join("shard_descriptor_set.bin"), fds.encode_to_vec())?;
    prost_build::Config::new().compile_fds(fds)?;
    git_revision();
    Ok(())
}

/// `H2R_GIT_REVISION` for records: the environment's value, else `git rev-parse`, else
/// `unknown` (a source tarball).
fn git_revision() {
    println!("cargo:rerun-if-env-changed=H2R_GIT_REVISION");
    println!("cargo:rerun-if-changed=../.git/HEAD");
    if let Ok(head) = std::fs::read_to_string("../.git/HEAD")
        && let Some(r) = head.strip_prefix("ref: ")
    {
        println!("cargo:rerun-if-changed=../.git/{}", r.trim());
    }
    let rev = std::env::var("H2R_GIT_REVISION").ok().or_else(|| {
        let out =
            std::process::Command::new("git").args(["rev-parse", "--short=12", "HEAD"]).output().ok()?;
        out.status.success().then(|| String::from_utf8_lossy(&out.stdout).trim().to_string())
    });
    println!("cargo:rustc-env=H2R_GIT_REVISION={}", rev.unwrap_or_else(|| "unknown".into()));
}
