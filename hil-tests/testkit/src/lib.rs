//! Autoscope's test kit, a dev-dependency of every crate's tests and examples: one seeded
//! generator ([`rng`]), frames for the wire ([`wire`]), the runtime over in-memory ports with
//! a robot that acknowledges every command ([`rig`]), and the test scenes: a synthetic stereo
//! pair with a marker and laparoscope frames with instruments and their truth ([`scene`]). Before, each of these was written again in the test files that needed
//! it.

pub mod rig;
pub mod rng;
pub mod scene;
pub mod wire;

pub use rig::{AckRobot, MemRig, STILL};
pub use rng::{Draw, Pcg32, RngCore, seeded};
pub use wire::wire;
