//! talus-data: the vocabulary and formats every other Talus crate shares. Nothing here measures or
//! flies; it reads, checks and writes what users bring and what the crates hand each other.
//!
//! - [`error`]: [`InputError`], bad input as one sentence (the command line's exit code 2).
//! - [`camera`]: a dataset's `camera.json` (Open3D intrinsics with the stereo-noise extension).
//! - [`dataset`]: dataset folders (16-bit PNG depth, masks, RGB, telemetry) read, checked, written.
//! - [`wire`]: MAVLink frame boundaries and tlog records, the one framing parser.
//! - [`tlog`]: what a hover's `telemetry.tlog` says (rangefinder, attitude, position, time, flight).
//! - [`track`]: the vehicle's poses in a tlog, interpolated to a frame's capture time.
//! - [`recording`]: what a flight recording says of its hovers (frame stamps, report times).
//! - [`geometry`]: the frames of reference (camera, body, heading, local NED).
//! - [`time`]: [`Micros`], a moment on the caller's clock.
//! - [`source`]: the [`DepthSource`] seam and the [`Clock`] it stamps frames with.
#![allow(missing_docs)]

pub mod camera;
pub mod dataset;
pub mod error;
pub mod geometry;
pub mod recording;
pub mod source;
pub mod time;
pub mod tlog;
pub mod track;
pub mod wire;

pub use camera::{CameraJson, StereoSpec};
pub use dataset::Dataset;
pub use error::InputError;
pub use source::{CapturedFrame, Clock, DepthSource, FrameRequest, SourceError, VehiclePose};
pub use time::Micros;
