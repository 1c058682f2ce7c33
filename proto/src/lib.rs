//! h2r's gRPC protocol, package `h2r.v1` (tonic + prost, generated from `h2r/v1/*.proto`).

#[allow(clippy::all)]
pub mod v1 {
    tonic::include_proto!("h2r.v1");
}

/// The descriptor set of the protocol, for gRPC server reflection.
pub const FILE_DESCRIPTOR_SET: &[u8] =
    include_bytes!(concat!(env!("OUT_DIR"), "/coordinator_descriptor_set.bin"));

/// The type of shard-byte chunks (`CompleteChunk::data`).
pub use prost::bytes::Bytes;

/// Largest gRPC message either side accepts (shard bytes travel in chunks well below it).
pub const MAX_MESSAGE_BYTES: usize = 16 << 20;
/// Shard bytes per `CompleteChunk`.
pub const CHUNK_BYTES: usize = 1 << 20;
