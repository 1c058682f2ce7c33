//! h2r demonstrations on disk: the episode record, MCAP shards, and the SQLite index.

pub mod campaign;
pub mod index;
pub mod pb;
pub mod record;
pub mod render;
pub mod shard;
pub mod store;
