//! Autoscope controller core: tracking, stereo, attractor selection of the view, control and the
//! safety supervisor of a robot-held stereo laparoscope.
//!
//! `#![no_std]` without `alloc`: every buffer is provided by the caller or sized at compile time,
//! time and randomness are passed in, and no input can make it panic.
#![no_std]
#![deny(unsafe_code)]
#![warn(missing_docs)]

pub mod activity;
pub mod attractor;
#[cfg(feature = "std")]
pub mod calib;
pub mod control;
pub mod cycle;
#[cfg(feature = "std")]
pub mod heap;
pub mod image;
pub mod node;
pub mod rectify;
pub mod safety;
pub mod simd;
pub mod stereo;
pub mod track;

pub use autoscope_protocol as protocol;
