//! Integration tests: one binary, modules by area.
//!
//! - `accuracy`: analytic shapes rendered by the scene renderer and measured end to end
//! - `properties`: invariants (volume >= 0, monotone in the mask, infill never lowers, determinism)

mod accuracy;
mod properties;
