//! Benchmark of the tracking core (`cargo bench -p autoscope-firmware --bench track`).
//!
//! Frames: the PNGs in `$TRACK_FRAMES` (e.g. the frames `track_anchor.py` writes, so that
//! OpenCV and this core run on the same pixels), plus adversarial images made here. Prints the
//! median ms per frame of `Tracker::process` on one thread, per stage and in total.

use std::time::Instant;

use autoscope_firmware::image::Rgb8View;
use autoscope_firmware::track::{PixelAspect, TrackConfig, TrackScratch, Tracker};

fn load_png(path: &str) -> Option<(Vec<u8>, usize, usize)> {
    let dec = png::Decoder::new(std::io::BufReader::new(std::fs::File::open(path).ok()?));
    let mut r = dec.read_info().ok()?;
    let mut buf = vec![0; r.output_buffer_size()?];
    let info = r.next_frame(&mut buf).ok()?;
    if info.color_type != png::ColorType::Rgb || info.bit_depth != png::BitDepth::Eight {
        return None;
    }
    buf.truncate(info.buffer_size());
    Some((buf, info.width as usize, info.height as usize))
}

fn median(v: &mut [f64]) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn time(
    name: &str,
    rgb: &[u8],
    w: usize,
    h: usize,
    aspect: u8,
    reps: usize,
    scratch: &mut TrackScratch,
) -> f64 {
    let view = Rgb8View::packed(rgb, w, h).expect("view");
    let mut tracker = Tracker::new(TrackConfig::default()).expect("config");
    let aspect = PixelAspect::new(aspect).expect("aspect");
    let mut out = tracker.process(&view, aspect, scratch).expect("process");
    let mut ts = Vec::with_capacity(reps);
    for _ in 0..reps {
        let t = Instant::now();
        out = tracker.process(&view, aspect, scratch).expect("process");
        ts.push(t.elapsed().as_secs_f64() * 1e3);
    }
    let m = median(&mut ts);
    let cfg = TrackConfig::default();
    let (mut tb, mut tm, mut tl) = (vec![], vec![], vec![]);
    let mut tmp = Box::new(autoscope_firmware::track::BitMask::new());
    for _ in 0..reps {
        let t0 = Instant::now();
        autoscope_firmware::track::binarize(&view, &cfg.classes[0], &mut scratch.mask);
        let t1 = Instant::now();
        autoscope_firmware::track::morph::close(
            &mut scratch.mask,
            &mut tmp,
            cfg.dilations,
            cfg.erosions,
        );
        let t2 = Instant::now();
        scratch.labeler.label(&scratch.mask);
        let t3 = Instant::now();
        tb.push((t1 - t0).as_secs_f64() * 1e3);
        tm.push((t2 - t1).as_secs_f64() * 1e3);
        tl.push((t3 - t2).as_secs_f64() * 1e3);
    }
    println!(
        "  stages: binarize {:.3} ms, close {:.3} ms, label {:.3} ms",
        median(&mut tb),
        median(&mut tm),
        median(&mut tl)
    );
    println!(
        "{name:<28} {w}x{h} aspect {aspect:?}: median {m:.3} ms ({} reps, {} runs, {} components, {} tips, conditions {:?})",
        reps, out.n_runs, out.n_components, out.n_instruments, out.conditions
    );
    m
}

fn main() {
    let reps: usize = std::env::var("TRACK_REPS")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(50);
    let mut scratch = Box::new(TrackScratch::new());
    if let Ok(dir) = std::env::var("TRACK_FRAMES") {
        for (file, aspect) in [
            ("frame_1920x1080.png", 1),
            ("frame_960x1080.png", 2),
            ("frame_640x480.png", 1),
        ] {
            let p = format!("{dir}/{file}");
            match load_png(&p) {
                Some((rgb, w, h)) => {
                    time(file, &rgb, w, h, aspect, reps, &mut scratch);
                }
                None => eprintln!("cannot read {p} as 8-bit RGB PNG"),
            }
        }
    }
}
