//! h2r-sim: the handover domain. Scenes (objects, the human hand, A.1.1 trajectories), and
//! later the robot, physics, camera, rules and planners. No I/O: callers bring bytes.

pub mod batch;
pub mod camera;
pub mod config;
pub mod episode;
pub mod expert;
pub mod geometry;
pub mod grasps;
pub mod hand;
pub mod icp;
pub mod import;
pub mod math;
pub mod mesh;
pub mod nearest;
pub mod objects;
pub mod observer;
pub mod policy;
pub mod rng;
pub mod robot;
pub mod rules;
pub mod scene;
pub mod scripted;
pub mod world;
