//! Compiles `h2r/v1/coordinator.proto` with protox (no `protoc` needed) into tonic/prost code,
//! and keeps the descriptor set for gRPC server reflection.

use std::path::PathBuf;

use prost::Message;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    println!("cargo:rerun-if-changed=h2r");
    let fds = protox::Compiler::new(["."])?
        .include_imports(true)
        .include_source_info(false)
        .open_files(["h2r/v1/coordinator.proto"])?
        .file_descriptor_set();
    let out = PathBuf::from(std::env::var("OUT_DIR")?);
    std::fs::write(out.join("coordinator_descriptor_set.bin"), fds.encode_to_vec())?;
    // Shard bytes as `Bytes`: a worker's chunks are slices of the file it read, and the
    // coordinator's are the received buffer, without a copy per chunk on either side.
    tonic_prost_build::configure().bytes(".h2r.v1.CompleteChunk.data").compile_fds(fds)?;
    Ok(())
}
