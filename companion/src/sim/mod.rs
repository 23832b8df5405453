//! SITL: a simulated flight controller (ArduPilot or PX4 semantics), a simulated depth camera, lossy
//! links, and the closed-loop scenarios that fly the real companion against them in simulated time.

pub mod camera;
pub mod demo;
pub mod fc;
pub mod net;
pub mod scenario;
pub mod server;
