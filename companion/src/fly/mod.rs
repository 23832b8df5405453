//! The flight side: a MAVLink companion that finds heaps in the camera, centres the vehicle over each
//! through the flight controller, holds the height above ground, measures over several frames and
//! reports the volumes to the ground station. Everything here is sans-IO with time passed in
//! (`Companion`); `link` moves its bytes over serial, UDP or TCP, and `run` is `talus fly`.

pub mod codec;
pub mod companion;
pub mod geometry;
pub mod guidance;
pub mod link;
pub mod params;
pub mod perception;
pub mod record;
pub mod run;
pub mod vehicle;
