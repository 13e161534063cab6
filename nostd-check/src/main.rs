//! A `#![no_std]` `#![no_main]` binary that links both cores and calls into them.
//!
//! `cargo check --manifest-path nostd-check/Cargo.toml` fails with a duplicate `panic_impl`
//! lang item if `std` enters the dependency graph of either core, and with "no global memory
//! allocator" if anything uses `alloc`. A plain `cargo check -p autoscope-firmware` proves
//! nothing on a std host.
#![no_std]
#![no_main]

use autoscope_firmware::image::{Gray8View, Rgb8View};
use autoscope_protocol::robot::Command;
use autoscope_protocol::{FeedResult, FrameDecoder, MAX_WIRE_LEN, Message, encode};

#[panic_handler]
fn panic(_: &core::panic::PanicInfo<'_>) -> ! {
    loop {}
}

/// Entry point: exercises both cores so that the linker keeps them.
#[unsafe(no_mangle)]
pub extern "C" fn _start() -> ! {
    let mut wire = [0u8; MAX_WIRE_LEN];
    let n = encode(&Message::RobotCommand(Command::Stop), 1, &mut wire).unwrap_or(0);
    let mut decoder = FrameDecoder::<64>::new();
    let ok = matches!(decoder.feed(&wire[..n]), FeedResult::Frame { .. });
    let pixels = [0u8; 12];
    let rgb = Rgb8View::packed(&pixels, 2, 2).is_ok();
    let gray = Gray8View::packed(&pixels, 4, 3).is_ok();
    let code = i32::from(ok) + i32::from(rgb) + i32::from(gray);
    core::hint::black_box(code);
    loop {}
}
