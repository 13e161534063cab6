//! One `Controller::step` per frame on synthetic 960 x 1080 per-eye content, for
//! instruction counts under callgrind (the content-independence check of docs/BENCHMARKS.md)
//! and a quick wall-clock figure:
//!
//! ```sh
//! cargo build --release -p autoscope-firmware --features std --example cycle_cost
//! valgrind --tool=callgrind --callgrind-out-file=/tmp/cg.%p \
//!   --toggle-collect='autoscope_firmware::cycle::Controller*step*' \
//!   target/release/examples/cycle_cost blank 4
//! ```
//!
//! Content: `blank` (uniform grey, no texture, no instrument), `textured` (tissue-like value
//! noise with disparity 24 and one instrument), `many` (textured, plus a grid of 64 marker
//! blobs: many components for the labeller and the tip stage).

use std::time::Instant;

use autoscope_firmware::cycle::{Controller, ControllerConfig, Frame, FrameViews, Inputs};
use autoscope_firmware::heap::leak_memory;
use autoscope_firmware::image::Rgb8View;
use autoscope_firmware::track::PixelAspect;
use autoscope_protocol::console::ConsoleCommand;
use rand_pcg::Pcg32;

const W: usize = 960;
const H: usize = 1080;
const DISP: usize = 24;

// This example keeps its own texture rather than the test kit's: the figures of
// docs/BENCHMARKS.md (timings and callgrind counts) were measured on exactly these pixels.
fn hash(x: i64, y: i64) -> u32 {
    let mut h = (x as u32).wrapping_mul(0x9E37_79B1) ^ (y as u32).wrapping_mul(0x85EB_CA77);
    h ^= h >> 15;
    h = h.wrapping_mul(0x2C1B_3C6D);
    h ^ (h >> 12)
}

fn tissue(x: i64, y: i64) -> [u8; 3] {
    let t = (hash(x / 3, y / 3) & 0xFF) as f32;
    [
        (150.0 + t * 0.35) as u8,
        (60.0 + t * 0.25) as u8,
        (55.0 + t * 0.2) as u8,
    ]
}

fn marker(x: i64, y: i64, content: &str) -> bool {
    let one = (x - 500).abs() < 14 && (300..420).contains(&y);
    let grid = content == "many" && x % 110 < 16 && y % 120 < 50 && x > 40 && y > 40;
    one || grid
}

fn frames(content: &str) -> Option<(Vec<u8>, Vec<u8>)> {
    let mut l = vec![0u8; W * H * 3];
    let mut r = vec![0u8; W * H * 3];
    for y in 0..H {
        for x in 0..W {
            let (xi, yi) = (x as i64, y as i64);
            let (pl, pr) = match content {
                "blank" => ([128, 128, 128], [128, 128, 128]),
                "textured" | "many" => {
                    let green = [40, 190, 110];
                    let pl = if marker(xi, yi, content) {
                        green
                    } else {
                        tissue(xi, yi)
                    };
                    let xs = xi + DISP as i64;
                    let pr = if marker(xs, yi, content) {
                        green
                    } else {
                        tissue(xs, yi)
                    };
                    (pl, pr)
                }
                _ => return None,
            };
            l[3 * (y * W + x)..3 * (y * W + x) + 3].copy_from_slice(&pl);
            r[3 * (y * W + x)..3 * (y * W + x) + 3].copy_from_slice(&pr);
        }
    }
    Some((l, r))
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let content = args.get(1).map_or("textured", String::as_str);
    let n: u32 = args.get(2).and_then(|s| s.parse().ok()).unwrap_or(20);
    let Some((l, r)) = frames(content) else {
        eprintln!("usage: cycle_cost blank|textured|many [CYCLES]");
        std::process::exit(2);
    };
    let cfg = ControllerConfig::for_eye(W, H, PixelAspect::SQUARE, 96, 38.0);
    let mem = leak_memory(&cfg);
    let mut ctl = match Controller::new(cfg, mem, Pcg32::new(1, 1)) {
        Ok(c) => c,
        Err(e) => {
            eprintln!("configuration: {e}");
            std::process::exit(2);
        }
    };
    // Two left images that differ in their first column: the controller does not process a
    // frame that repeats the previous one (a frozen camera), so consecutive frames alternate.
    let mut l2 = l.clone();
    for y in 0..H {
        l2[3 * y * W] ^= 1;
    }
    let lefts = [
        Rgb8View::packed(&l, W, H).expect("left view"),
        Rgb8View::packed(&l2, W, H).expect("left view"),
    ];
    let right = Rgb8View::packed(&r, W, H).expect("right view");
    let mut times = Vec::new();
    for i in 0..n {
        let now = u64::from(i + 1) * 33_333;
        let console: &[ConsoleCommand] = if i == 0 { &[ConsoleCommand::Arm] } else { &[] };
        let t0 = Instant::now();
        let out = ctl.step(
            now,
            &Inputs {
                frame: Some(Frame {
                    id: i + 1,
                    timestamp_us: now,
                    views: FrameViews::Stereo {
                        left: lefts[i as usize % 2],
                        right,
                    },
                }),
                sensor: None,
                robot: &[],
                console,
                horizon_us: 0,
                ..Inputs::default()
            },
        );
        times.push(t0.elapsed().as_secs_f64() * 1e3);
        std::hint::black_box(&out);
    }
    times.sort_by(f64::total_cmp);
    println!(
        "{content}: {n} cycles, median {:.2} ms, max {:.2} ms",
        times[times.len() / 2],
        times[times.len() - 1]
    );
}
