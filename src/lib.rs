//! csbdem: a discrete element simulator for crushable porous materials, built around the
//! compression-softening bond (CSB) model of Dong et al., Polymers 2023, 15, 1493.
//!
//! Balls, walls and contacts are bevy_ecs entities; the step is a chain of system sets
//! ([`simulation::StepSystems`]) filled by plugins ([`systems`]). Scenario files
//! ([`scenario`]) script experiments as a sequence of stages. See `ARCHITECTURE.md`.

pub mod components;
pub mod parallel;
pub mod resources;
pub mod rng;
pub mod sample;
pub mod simulation;
pub mod table;

#[path = "../systems/mod.rs"]
pub mod systems;

pub use simulation::{BallSpec, Plugin, Simulation, StepSystems, WallSpec};
pub mod analysis;
pub mod bench;
pub mod calibrate;
pub mod checkpoint;
pub mod cli;
pub mod memory_stream;
pub mod runner;
pub mod scenario;
pub mod speed_error;
pub mod split_run;
pub mod sweep;
