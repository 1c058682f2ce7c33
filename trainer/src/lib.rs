//! h2r-trainer: learning from the demonstrations. A dataset from an index query read through
//! the shard reader, ICP flow features, the forecast-aided PointNet++ policy (candle), its
//! training loop and checkpoints, and the policies scored in closed loop by the simulator.

pub mod adam;
pub mod config;
pub mod dagger;
pub mod dataset;
pub mod flow;
pub mod loader;
pub mod model;
pub mod plot;
pub mod policy;
pub mod sample;
pub mod train;
