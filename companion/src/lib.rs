//! talus-companion: the companion-computer side of Talus (datasets, synthetic scenes, measurement).
#![allow(missing_docs)]

pub mod demo;
pub mod pipeline;
pub mod scene;
