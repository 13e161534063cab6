//! Heap-backed controller memory for std hosts (the runtime, the HIL emulator, host tools).

extern crate std;

use std::boxed::Box;
use std::vec;

use crate::cycle::{ControllerConfig, ControllerMemory, MemorySizes};
use crate::track::TrackScratch;

/// Allocates the memory `config` needs and leaks it, for a controller that lives as long as
/// the process (the real-time box) or a test. Each call leaks about
/// `2.5 * width * height + 0.8 MB` bytes.
pub fn leak_memory(config: &ControllerConfig) -> ControllerMemory<'static> {
    let s = MemorySizes::for_config(config);
    ControllerMemory {
        track: Box::leak(Box::new(TrackScratch::new())),
        gray_left: vec![0u8; s.gray].leak(),
        gray_right: vec![0u8; s.gray].leak(),
        half_left: vec![0u8; s.half].leak(),
        half_right: vec![0u8; s.half].leak(),
        disparity: vec![0i16; s.disparity].leak(),
        stereo_scratch: vec![0u8; s.stereo_scratch].leak(),
        rectify: None,
    }
}

/// Leaks a rectifier for `config`'s eye from the two eyes' remap tables (as
/// `calib::StereoCalibration::remap_tables` makes them), for [`ControllerMemory::rectify`].
pub fn leak_rectifier(
    config: &ControllerConfig,
    tables: [std::vec::Vec<crate::rectify::MapEntry>; 2],
) -> crate::rectify::StereoRectifier<'static> {
    let n = config.eye_width * config.eye_height * 3;
    let [left, right] = tables;
    crate::rectify::StereoRectifier {
        left_table: left.leak(),
        right_table: right.leak(),
        left_out: vec![0u8; n].leak(),
        right_out: vec![0u8; n].leak(),
    }
}
