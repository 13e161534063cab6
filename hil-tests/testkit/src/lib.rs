//! Autoscope's test kit, a dev-dependency of every crate's tests and examples: one seeded
//! generator ([`rng`]), frames for the wire ([`wire`](mod@wire)), the runtime over in-memory ports with
//! a robot that acknowledges every command ([`rig`]), and the test scenes: a synthetic stereo
//! pair with a marker and laparoscope frames with instruments and their truth ([`scene`]).
//! Byte faults on any port are the runtime's own injector, re-exported here ([`FaultyPort`],
//! [`ByteFaults`]), so that the HIL and the tests damage bytes with one piece of code. Before, each of these was written again in the test files that needed
//! it.

pub mod rig;
pub mod rng;
pub mod scene;
pub mod wire;

pub use autoscope_rt::faults::{ByteFaults, FaultyPort};
pub use rig::{AckRobot, MemRig, STILL};
pub use rng::{Draw, Pcg32, RngCore, seeded};
pub use wire::wire;
