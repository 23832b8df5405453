//! Integration tests: one binary, modules by area (shared helpers in `support`).
//!
//! - `accuracy`: analytic shapes rendered by the scene renderer and measured end to end
//! - `properties`: invariants (volume >= 0, monotone in the mask, holes, determinism)
//! - `cli`: the `talus` binary: golden datasets, JSON schema, every bad input (exit 2), synth round trip
//! - `stereo`: the ZED calibration file; with feature `opencv`, SGBM depth on rendered textured pairs,
//!   side-by-side video through `talus measure --source` and `talus record`
//! - `flight`: guidance safety rules under a mock clock, MAVLink framing and signing, parameters,
//!   commands, rate requests and FC reboots, transports (UDP, TCP, a serial pty pair)
//! - `sitl`: every closed-loop scenario for ArduPilot and PX4, the whole demo survey with pymavlink as
//!   the ground station, the recording replayed byte for byte
//! - `hil`: the bench-rig files, and (feature `interop`) `talus hil` against the simulated FC over a pty
//! - `office`: `talus serve` over HTTP and in headless Chromium (screenshots in target/test-artefacts)
//! - `survey`: a pile wider than the view, flown in a pattern, measured as one registered mosaic
//! - `store`: the PostgreSQL site store against a real server (`TALUS_TEST_POSTGRES`)
//! - `onnx` (feature `onnx`): both model layouts through ONNX Runtime, and `talus measure --detector onnx:`

mod accuracy;
mod cli;
mod flight;
mod hil;
mod office;
#[cfg(feature = "onnx")]
mod onnx;
mod properties;
mod site;
mod sitl;
mod stereo;
mod store;
mod support;
mod survey;
