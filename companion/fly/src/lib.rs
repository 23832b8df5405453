//! talus-fly: the flight side. A MAVLink companion that finds heaps in the camera, centres the vehicle
//! over each through the flight controller, holds the height above ground, measures over several
//! frames and reports the volumes to the ground station.
//!
//! The companion ([`companion::Companion`]) is sans-IO with time passed in; [`runner`] is the one tick
//! loop that drives it, over a [`link::Link`] (serial, UDP, TCP) or anything else that implements its
//! `Port`, with frames from any `talus_data::DepthSource`. This crate knows nothing of the simulator:
//! the simulator implements these seams from outside.
#![allow(missing_docs)]

pub mod clock;
pub mod codec;
pub mod companion;
pub mod config;
pub mod fc_link;
pub mod guidance;
pub mod link;
pub mod params;
pub mod perception;
pub mod pile_map;
pub mod record;
pub mod replay;
pub mod run;
pub mod runner;
pub mod vehicle;
