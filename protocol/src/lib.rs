//! Autoscope wire protocol (no_std, no alloc). Work in progress: see docs/protocol.md.
#![no_std]
#![forbid(unsafe_code)]
#![warn(missing_docs)]

/// Protocol version carried in every frame.
pub const VERSION: u8 = 1;
