//! The core's rectification remap on one calibrated eye, timed: the median of `reps` calls of
//! `RemapTable::apply` on a textured raw view, printed as JSON. docs/BENCHMARKS.md runs it
//! next to OpenCV's `cv2.remap` on the same maps (host/tests/anchors/remap_bench.py):
//!
//! ```sh
//! cargo build --release -p autoscope-firmware --features std --example remap_cost
//! target/release/examples/remap_cost hil-tests/calib/fhd-sbs-distorted.yml 2 200
//! ```
//!
//! Arguments: the calibration, the pixel aspect, the repetitions.

use std::time::Instant;

use autoscope_firmware::calib::StereoCalibration;
use autoscope_firmware::image::Rgb8View;
use autoscope_firmware::rectify::RemapTable;

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let (Some(path), aspect, reps) = (
        args.get(1),
        args.get(2)
            .and_then(|a| a.parse::<f64>().ok())
            .unwrap_or(1.0),
        args.get(3)
            .and_then(|a| a.parse::<usize>().ok())
            .unwrap_or(100),
    ) else {
        eprintln!("usage: remap_cost CALIB [PIXEL_ASPECT] [REPS]");
        std::process::exit(2);
    };
    let cal = match StereoCalibration::load(std::path::Path::new(path), None) {
        Ok(c) => c,
        Err(e) => {
            eprintln!("{path}: {e}");
            std::process::exit(2);
        }
    };
    let (w, h) = cal.size;
    let [left, _] = cal.remap_tables(&cal.rectify_with_aspect(-1.0, aspect));
    let table = RemapTable::new(&left, w, h).expect("a table of the eye's size");
    // Texture: a hash per pixel, so no cache line is predictable.
    let raw: Vec<u8> = (0..w * h * 3)
        .map(|i| (i as u32).wrapping_mul(2_654_435_761).rotate_left(7) as u8)
        .collect();
    let view = Rgb8View::packed(&raw, w, h).expect("packed view");
    let mut out = vec![0u8; w * h * 3];
    let mut times = Vec::with_capacity(reps);
    for _ in 0..reps.max(1) {
        let t = Instant::now();
        table.apply(&view, &mut out).expect("sizes checked");
        times.push(t.elapsed().as_secs_f64() * 1e3);
    }
    times.sort_by(f64::total_cmp);
    let checksum: u64 = out.iter().map(|&v| u64::from(v)).sum();
    println!(
        "{{\"width\": {w}, \"height\": {h}, \"reps\": {}, \"ms_median\": {:.4}, \"checksum\": {checksum}}}",
        times.len(),
        times[times.len() / 2]
    );
}
