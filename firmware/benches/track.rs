//! Benchmark of the tracking core: `cargo bench -p autoscope-firmware --bench track`.
//!
//! Frames: the PNGs in `$TRACK_FRAMES` (the frames `track_anchor.py` writes, so that OpenCV and
//! this core run on the same pixels; without it, frames rendered by the test kit's
//! `scene::laparoscope`), then the adversarial images of the same module at 1920x1080. For each, the median and the minimum
//! wall-clock ms per frame of `Tracker::process` on this thread over `$TRACK_REPS` runs
//! (default 60), the median CPU time of the thread (`CLOCK_THREAD_CPUTIME_ID`,
//! not counting the time other processes held the core), and the wall-clock medians of its stages. Rounds (`$TRACK_ROUNDS`, default 3) repeat
//! the whole set so that slow phases of a shared machine show up as round-to-round spread.

use autoscope_testkit::scene::laparoscope as common;

use std::time::Instant;

use autoscope_firmware::image::Rgb8View;
use autoscope_firmware::track::{
    BitMask, PixelAspect, TrackConfig, TrackScratch, Tracker, binarize, morph,
};

/// An 8-bit PNG of the colour type `color`: its samples, width and height.
fn load_png8(path: &str, color: png::ColorType) -> Option<(Vec<u8>, usize, usize)> {
    let dec = png::Decoder::new(std::io::BufReader::new(std::fs::File::open(path).ok()?));
    let mut r = dec.read_info().ok()?;
    let mut buf = vec![0; r.output_buffer_size()?];
    let info = r.next_frame(&mut buf).ok()?;
    if info.color_type != color || info.bit_depth != png::BitDepth::Eight {
        return None;
    }
    buf.truncate(info.buffer_size());
    Some((buf, info.width as usize, info.height as usize))
}

fn load_png(path: &str) -> Option<(Vec<u8>, usize, usize)> {
    load_png8(path, png::ColorType::Rgb)
}

fn median(v: &mut [f64]) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

struct Case {
    name: String,
    rgb: Vec<u8>,
    w: usize,
    h: usize,
    aspect: u8,
}

use autoscope_rt::clock::thread_cpu_ms as cpu_ms;

fn ms(t: Instant) -> f64 {
    t.elapsed().as_secs_f64() * 1e3
}

fn conditions(c: &autoscope_firmware::track::TrackConditions) -> String {
    let names: Vec<&str> = c.names().collect();
    if names.is_empty() {
        "-".into()
    } else {
        names.join(", ")
    }
}

fn run(case: &Case, reps: usize, scratch: &mut TrackScratch, tmp: &mut BitMask) -> String {
    let view = Rgb8View::packed(&case.rgb, case.w, case.h).expect("view");
    let cfg = TrackConfig::default();
    let mut tracker = Tracker::new(cfg).expect("config");
    let aspect = PixelAspect::new(case.aspect).expect("aspect");
    let mut out = tracker.process(&view, aspect, scratch).expect("process");
    let mut total = Vec::with_capacity(reps);
    let mut cpu = Vec::with_capacity(reps);
    for _ in 0..reps {
        let c0 = cpu_ms();
        let t = Instant::now();
        out = tracker.process(&view, aspect, scratch).expect("process");
        total.push(ms(t));
        cpu.push(cpu_ms() - c0);
    }
    let (mut tb, mut tm, mut tl) = (vec![], vec![], vec![]);
    for _ in 0..reps {
        let t0 = Instant::now();
        binarize(&view, &cfg.classes[0], &mut scratch.mask);
        tb.push(ms(t0));
        let t1 = Instant::now();
        morph::close(&mut scratch.mask, tmp, cfg.dilations, cfg.erosions);
        tm.push(ms(t1));
        let t2 = Instant::now();
        scratch.labeler.label(&scratch.mask);
        tl.push(ms(t2));
    }
    let min = total.iter().copied().fold(f64::INFINITY, f64::min);
    format!(
        "| {} | {}x{} | {} | **{:.3}** | {:.3} | {:.3} | {:.3} | {:.3} | {:.3} | {} | {} | {} | {} |",
        case.name,
        case.w,
        case.h,
        case.aspect,
        median(&mut total),
        min,
        median(&mut cpu),
        median(&mut tb),
        median(&mut tm),
        median(&mut tl),
        out.n_runs,
        out.n_components,
        out.n_instruments,
        conditions(&out.conditions)
    )
}

/// Reads a grey PNG (0 / 255) as booleans.
fn load_mask(path: &str) -> Option<(Vec<bool>, usize, usize)> {
    let (grey, w, h) = load_png8(path, png::ColorType::Grayscale)?;
    Some((grey.iter().map(|&v| v != 0).collect(), w, h))
}

/// Compares our threshold and closed masks with the anchor's `reference/<W>x<H>_mask_*.png`.
fn compare_reference_masks(frames_dir: &str, cases: &[Case], scratch: &mut TrackScratch) {
    let ref_dir = format!("{frames_dir}/../reference");
    let cfg = TrackConfig::default();
    for case in cases.iter().filter(|c| !c.name.starts_with("adversarial")) {
        let view = Rgb8View::packed(&case.rgb, case.w, case.h).expect("view");
        for (stage, d, e) in [("threshold", 0, 0), ("closed", cfg.dilations, cfg.erosions)] {
            let p = format!("{ref_dir}/{}x{}_mask_{stage}.png", case.w, case.h);
            let Some((want, w, h)) = load_mask(&p) else {
                eprintln!("no reference mask {p}");
                continue;
            };
            let mask = scratch
                .closed_mask(&view, &cfg.classes[0], d, e)
                .expect("mask");
            let differ = if (w, h) == (case.w, case.h) {
                (0..w * h)
                    .filter(|&i| mask.get(i % w, i / w) != want[i])
                    .count()
            } else {
                usize::MAX
            };
            println!(
                "mask after {stage:<9} {}x{}: {} of {} pixels differ from OpenCV's ({} set)",
                case.w,
                case.h,
                differ,
                w * h,
                want.iter().filter(|&&v| v).count()
            );
        }
    }
}

fn main() {
    let env = |k: &str, d: usize| {
        std::env::var(k)
            .ok()
            .and_then(|s| s.parse().ok())
            .unwrap_or(d)
    };
    let reps = env("TRACK_REPS", 60).max(1);
    let rounds = env("TRACK_ROUNDS", 3).max(1);
    let mut cases = Vec::new();
    let sizes = [
        ("frame_1920x1080.png", common::FrameSpec::FHD),
        ("frame_960x1080.png", common::FrameSpec::SBS_EYE),
        ("frame_640x480.png", common::FrameSpec::VGA),
    ];
    match std::env::var("TRACK_FRAMES") {
        Ok(dir) => {
            for (file, spec) in sizes {
                let p = format!("{dir}/{file}");
                match load_png(&p) {
                    Some((rgb, w, h)) => cases.push(Case {
                        name: file.into(),
                        rgb,
                        w,
                        h,
                        aspect: spec.aspect(),
                    }),
                    None => eprintln!("cannot read {p} as 8-bit RGB PNG"),
                }
            }
        }
        Err(_) => {
            let scene = common::Scene::new(7, &common::INSTRUMENTS[..3]);
            for (file, spec) in sizes {
                cases.push(Case {
                    name: format!("rendered {file}"),
                    rgb: scene.render(&spec),
                    w: spec.w,
                    h: spec.h,
                    aspect: spec.aspect(),
                });
            }
        }
    }
    for (name, rgb) in common::adversarial(1920, 1080) {
        cases.push(Case {
            name: format!("adversarial: {name}"),
            rgb,
            w: 1920,
            h: 1080,
            aspect: 1,
        });
    }
    let mut scratch = Box::new(TrackScratch::new());
    let mut tmp = Box::new(BitMask::new());
    if let Ok(dir) = std::env::var("TRACK_FRAMES") {
        compare_reference_masks(&dir, &cases, &mut scratch);
    }
    println!(
        "avx2 binarization: {}",
        autoscope_firmware::simd::avx2_available()
    );
    for round in 1..=rounds {
        println!(
            "\nround {round}/{rounds}, {reps} runs per case, ms per frame (wall clock, one thread)\n"
        );
        println!(
            "| frame | size | aspect | median | min | CPU median | binarize | close | label | runs | components | tips | conditions |"
        );
        println!("|---|---|---|---|---|---|---|---|---|---|---|---|---|");
        for case in &cases {
            println!("{}", run(case, reps, &mut scratch, &mut tmp));
        }
    }
}
