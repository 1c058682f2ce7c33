//! h2r datasets in the formats other tools load: [`lerobot`] writes LeRobot v3.0, the layout
//! `LeRobotDataset` and Hugging Face `datasets` read.

pub mod lerobot;
