//! A counting allocator shows that the `autoscope-rt` loop makes zero heap allocations per
//! cycle, frames, robot replies and console telemetry included.

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::sync::atomic::{AtomicUsize, Ordering};

use autoscope_firmware::cycle::{Controller, ControllerConfig};
use autoscope_firmware::heap::leak_memory;
use autoscope_firmware::node::Node;
use autoscope_firmware::track::PixelAspect;
use autoscope_protocol::robot::{LimitFlags, Reply, RobotFaults, Status};
use autoscope_protocol::stream::{FrameHeader, Layout as FrameLayout, PixelFormat};
use autoscope_protocol::{FeedResult, FrameDecoder, MAX_WIRE_LEN, Message, encode};
use autoscope_rt::{FrameSlot, MemPort, Port, Runtime};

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

/// A textured side-by-side frame with a green marker.
fn frame() -> Vec<u8> {
    let mut f = vec![0u8; 2 * W * H * 3];
    for y in 0..H {
        for x in 0..2 * W {
            let i = 3 * (y * 2 * W + x);
            let ex = x % W;
            let marker = (70..78).contains(&ex) && (40..75).contains(&y);
            let t = ((x * 7919 + y * 104_729) % 61) as u8;
            f[i..i + 3].copy_from_slice(&if marker {
                [40, 190, 110]
            } else {
                [150 + t, 70 + t / 2, 60]
            });
        }
    }
    f
}

#[test]
fn the_rt_loop_allocates_nothing_per_cycle() {
    let mut cfg = ControllerConfig::for_eye(W, H, PixelAspect::SQUARE, 32, 12.0);
    cfg.safety.resume_frames = 2;
    let mem = leak_memory(&cfg);
    let ctl = Controller::new(cfg, mem, rand_pcg::Pcg32::new(3, 3)).unwrap();
    let (robot_ctl, mut robot) = MemPort::pair(1 << 20);
    let (console_ctl, mut console) = MemPort::pair(1 << 20);
    let slot = FrameSlot::new(2 * W * H * 3);
    let mut rt = Runtime::new(
        Node::new(ctl),
        Box::new(robot_ctl),
        Box::new(console_ctl),
        None,
        slot.clone(),
        33_333,
    );
    let mut pixels = frame();
    let header = FrameHeader {
        frame_id: 0,
        width: (2 * W) as u16,
        height: H as u16,
        layout: FrameLayout::SideBySide,
        pixel_format: PixelFormat::Rgb8,
        timestamp_us: 0,
    };
    let arm = {
        let mut b = vec![0u8; 64];
        let n = encode(
            &Message::Console(autoscope_protocol::console::ConsoleCommand::Arm),
            0,
            &mut b,
        )
        .unwrap();
        b.truncate(n);
        b
    };
    let mut rx = vec![0u8; 1 << 16];
    let mut dec = FrameDecoder::<128>::new();
    let mut reply = vec![0u8; MAX_WIRE_LEN];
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
        let n = robot.read_available(&mut rx).unwrap();
        let mut rest = &rx[..n];
        while let FeedResult::Frame { frame, remaining } = dec.feed(rest) {
            rest = remaining;
            if let Ok(Message::RobotCommand(c)) = Message::parse(&frame) {
                moved |= c.is_motion();
                for r in [
                    Reply::Ack {
                        seq: frame.seq,
                        acked: c.msg_type(),
                    },
                    Reply::Status(Status {
                        pan_mdeg: 0,
                        tilt_mdeg: 0,
                        insertion_um: 80_000,
                        moving: c.is_motion(),
                        limits_reached: LimitFlags::empty(),
                        faults: RobotFaults::empty(),
                    }),
                ] {
                    let k = encode(&Message::RobotReply(r), 0, &mut reply).unwrap();
                    robot.write_bytes(&reply[..k]).unwrap();
                }
            }
        }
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
