//! talus-measure: depth frames to volumes. Drives talus-core over one or many frames, finds heaps and
//! pits where a dataset has no masks, and writes what a user reads: tables, JSON, report pictures and
//! the site log with each object's history.
//!
//! - [`pipeline`]: frames -> validated observations -> per-object fusion through talus-core.
//! - [`segment`]: the weight-free geometric segmenter.
//! - [`detect`]: the `Detector` seam, the geometric detector and (feature `onnx`) ONNX models.
//! - [`measure`]: command-line options -> `MeasureConfig`, a dataset measured, the report.
//! - [`noise`]: the depth noise's correlation, measured on a frame's ground.
//! - [`report`]: the report picture.
//! - [`font`]: the embedded typeface of every picture.
//! - [`site`]: site logs, identity across flights, histories, plots.
#![allow(missing_docs)]

pub mod cli;
pub mod detect;
pub mod font;
pub mod measure;
pub mod mosaic;
pub mod noise;
pub mod pipeline;
pub mod report;
pub mod segment;
pub mod site;
