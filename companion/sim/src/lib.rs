//! talus-sim: the simulator and the tools built on it. Synthetic scenes with exact truth and the
//! named presets, the simulated flight controller (ArduPilot or PX4 semantics), camera and lossy
//! links, the scripted operator, the closed-loop SITL scenarios, `talus demo`, the accuracy harness
//! with the seed paper's method as its baseline, and the HIL rig runner. It implements the flight
//! crate's seams (a `Port`, a `DepthSource`) from outside; the flight crate never links it.
#![allow(missing_docs)]

pub mod accuracy;
pub mod camera;
pub mod demo;
pub mod fc;
pub mod hil;
pub mod net;
pub mod operator;
pub mod render;
pub mod scenario;
pub mod scene;
pub mod seed;
pub mod sequence;
pub mod server;
pub mod survey;
pub mod synth;
