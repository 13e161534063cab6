//! A counting allocator shows that the `autoscope-rt` loop makes zero heap allocations per
//! cycle, frames, robot replies and console telemetry included.

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::sync::atomic::{AtomicUsize, Ordering};

use autoscope_firmware::cycle::ControllerConfig;
use autoscope_firmware::track::PixelAspect;
use autoscope_protocol::Message;
use autoscope_protocol::robot::Status;
use autoscope_protocol::stream::{FrameHeader, Layout as FrameLayout, PixelFormat};
use autoscope_rt::Port;
use autoscope_testkit::scene::{MarkerBox, marker_side_by_side};
use autoscope_testkit::{AckRobot, MemRig, STILL, wire};

struct Counting;

static ALLOCATIONS: AtomicUsize = AtomicUsize::new(0);
thread_local! {
    static COUNTING: Cell<bool> = const { Cell::new(false) };
}

// SAFETY: every call forwards to the system allocator unchanged; the counter and the
// thread-local flag (const-initialised, so reading it never allocates) only observe.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        if COUNTING.with(Cell::get) {
            ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
        }
        // SAFETY: same contract as the caller's.
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: same contract as the caller's.
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new: usize) -> *mut u8 {
        if COUNTING.with(Cell::get) {
            ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
        }
        // SAFETY: same contract as the caller's.
        unsafe { System.realloc(ptr, layout, new) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

const W: usize = 160;
const H: usize = 120;

/// A textured side-by-side frame with a green marker off the centre (so that the controller
/// moves toward it).
fn frame() -> Vec<u8> {
    let marker = MarkerBox {
        x0: 70,
        x1: 78,
        y0: 40,
        y1: 75,
    };
    marker_side_by_side(W, H, 6, marker)
}

#[test]
fn the_rt_loop_allocates_nothing_per_cycle() {
    let mut cfg = ControllerConfig::for_eye(W, H, PixelAspect::SQUARE, 32, 12.0);
    cfg.safety.resume_frames = 2;
    let MemRig {
        runtime: mut rt,
        mut robot,
        mut console,
        slot,
    } = MemRig::new(&cfg, rand_pcg::Pcg32::new(3, 3), 33_333);
    let mut pixels = frame();
    let header = FrameHeader {
        frame_id: 0,
        width: (2 * W) as u16,
        height: H as u16,
        layout: FrameLayout::SideBySide,
        pixel_format: PixelFormat::Rgb8,
        timestamp_us: 0,
    };
    let arm = wire(
        &Message::Console(autoscope_protocol::console::ConsoleCommand::Arm),
        0,
    );
    let mut rx = vec![0u8; 1 << 16];
    let mut peer = AckRobot::new();
    let mut per_cycle = Vec::new();
    let mut moved = false;
    for i in 0..40u64 {
        // The peers act between cycles (not counted): a frame, robot replies, ARM once. The
        // camera's frames differ (sensor noise) and carry increasing capture times: the
        // controller does not use a repeated image.
        for y in 0..H {
            pixels[3 * y * 2 * W] = i as u8;
        }
        slot.publish(
            FrameHeader {
                frame_id: i as u32,
                timestamp_us: i * 33_333,
                ..header
            },
            &pixels,
        );
        if i == 2 {
            console.write_bytes(&arm).unwrap();
        }
        let answered = peer.answer(&mut robot, |c| Status {
            moving: c.is_motion(),
            ..STILL
        });
        moved |= answered.iter().any(|(_, c)| c.is_motion());
        let _ = console.read_available(&mut rx).unwrap();

        ALLOCATIONS.store(0, Ordering::Relaxed);
        COUNTING.with(|c| c.set(true));
        let now = rt.now_us();
        let report = rt.cycle(now);
        COUNTING.with(|c| c.set(false));
        assert!(report.unwrap().new_frame);
        per_cycle.push(ALLOCATIONS.load(Ordering::Relaxed));
    }
    assert!(
        moved,
        "the loop never reached a motion command: the test would prove little"
    );
    assert!(
        per_cycle.iter().all(|&n| n == 0),
        "allocations per cycle: {per_cycle:?}"
    );
}
