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
    let fds = compile(&files)?;
    let out = PathBuf::from(std::env::var("OUT_DIR")?);
    // Each message's schema record carries only its file and that file's imports, as MCAP's
    // protobuf profile asks: the full set in all seven was 62 KB of every shard.
    let mut table = String::from("&[\n");
    for (i, root) in files.iter().enumerate() {
        let own = compile(&[root])?;
        let bin = format!("schema_{i}.bin");
        std::fs::write(out.join(&bin), own.encode_to_vec())?;
        let file = own.file.iter().find(|f| f.name() == *root).expect("the root file is in its set");
        for m in &file.message_type {
            table.push_str(&format!(
                "    (\"{}.{}\", include_bytes!(concat!(env!(\"OUT_DIR\"), \"/{bin}\"))),\n",
                file.package(),
                m.name()
            ));
        }
    }
    table.push(']');
    std::fs::write(out.join("schema_data.rs"), table)?;
    prost_build::Config::new().compile_fds(fds)?;
    git_revision();
    Ok(())
}

/// `files` and everything they import, without source info.
fn compile(
    files: &[&str],
) -> Result<protox::prost_reflect::prost_types::FileDescriptorSet, Box<dyn std::error::Error>> {
    let mut fds = protox::Compiler::new(["proto"])?
        .include_imports(true)
        .include_source_info(false)
        .open_files(files)?
        .file_descriptor_set();
    for f in &mut fds.file {
        f.source_code_info = None;
    }
    Ok(fds)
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
