//! Autoscope hardware-in-the-loop emulator.
#![warn(missing_docs)]

pub mod camera;
pub mod rng;
pub mod robot;
pub mod faults;
pub mod link;
pub mod surgeon;
pub mod scenario;
pub mod controller;
pub mod oracle;
pub mod plot;
