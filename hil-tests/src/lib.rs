//! Autoscope hardware-in-the-loop emulator.
#![warn(missing_docs)]

pub mod bench;
pub mod camera;
pub mod conformance;
pub mod controller;
pub mod error;
pub use error::HilError;
pub mod faults;
pub mod lens;
pub mod link;
pub mod plot;
pub mod profile;
pub mod recording;
pub mod rng;
pub mod robot;
pub mod scenario;
pub mod serve;
pub mod still_video;
pub mod study;
pub mod surgeon;
