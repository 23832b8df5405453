//! talus-core: heap and stockpile volume from one or more depth frames, without std, heap memory or panics.
//!
//! Data flows one way (see ARCHITECTURE.md):
//! [`DepthFrame`] + [`Mask`] + [`Intrinsics`] are validated into an [`Observation`];
//! [`ground::fit_for_heap`] finds the base plane in the same frame;
//! a [`HeapGrid`] (cells in a caller-provided slice) accumulates signed heights above that plane in
//! fixed point, from one frame or many; [`HeapGrid::finish`] fills unseen cells bounded by the angle of
//! repose and returns a [`HeapMeasurement`] with its 1-sigma.
//!
//! Everything after validation is infallible: a frame that passed [`Observation::new`] cannot make the
//! integrator fail or panic. Time, buffers and poses are parameters; the crate reads no clock and does no I/O.
#![cfg_attr(not(any(test, feature = "std")), no_std)]
#![forbid(unsafe_code)]
#![deny(missing_docs)]
#![cfg_attr(
    not(test),
    deny(
        clippy::unwrap_used,
        clippy::expect_used,
        clippy::panic,
        clippy::indexing_slicing,
        clippy::unreachable,
        clippy::todo,
        clippy::unimplemented
    )
)]
// `!(x > 0.0)` is how this crate rejects NaN along with non-positive values, on purpose.
#![allow(clippy::neg_cmp_op_on_partial_ord)]

#[macro_use]
mod fmt;

pub mod base;
pub mod camera;
pub mod frame;
pub mod grid;
pub mod ground;
pub mod infill;
pub mod material;
pub mod math;
pub mod measure;
pub mod noise;
pub mod selftest;

pub use base::{BaseFit, BaseSurface};
pub use camera::{CameraError, Intrinsics};
pub use frame::{DepthFrame, FrameError, Mask, Observation, PixelRect};
pub use grid::{Aggregate, Cell, GridConfig, GridPlan, HeapGrid, ObjectKind};
pub use ground::{GroundError, GroundFit, GroundMode, GroundSpec, Plane};
pub use infill::Repose;
pub use material::Material;
pub use measure::{HeapMeasurement, MeasureConfig, MeasureError, measure_heap};
pub use noise::StereoNoise;
