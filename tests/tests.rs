//! Integration tests: one binary, modules by area.
//!
//! - `accuracy`: analytic shapes rendered by the scene renderer and measured end to end
//! - `properties`: invariants (volume >= 0, monotone in the mask, holes, determinism)
//! - `cli`: the `talus` binary: golden datasets, JSON schema, every bad input (exit 2), synth round trip

mod accuracy;
mod cli;
mod properties;
