//! talus-companion: the companion-computer side of Talus: datasets, synthetic scenes with exact truth,
//! the geometric segmenter, measuring, report pictures.
#![allow(missing_docs)]

pub mod dataset;
pub mod detect;
pub mod fly;
pub mod hil;
pub mod measure;
pub mod pipeline;
pub mod report;
pub mod scene;
pub mod seed;
pub mod segment;
pub mod sequence;
pub mod sim;
pub mod site;
pub mod stereo;
pub mod synth;
pub mod telemetry;
