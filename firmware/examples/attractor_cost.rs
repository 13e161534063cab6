//! Cost of one frame of the attractor explorer and of the activity estimator.
//!
//! `cargo run --release -p autoscope-firmware --example attractor_cost`
//!
//! Prints the median over 7 rounds of the time per call, in nanoseconds. The explorer's work
//! does not depend on the number of wells in use (the gradient runs over all `K` slots), only
//! on `K` and `steps_per_frame`.

use std::hint::black_box;
use std::time::Instant;

use autoscope_firmware::activity::{
    ActivityConfig, ActivityEstimator, PostureSample, TipObservation, ViewGeometry,
};
use autoscope_firmware::attractor::{Explorer, ExplorerConfig, MAX_WELLS, Potential, Well};
use rand_pcg::Pcg32;

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn main() {
    let wells: Vec<Well> = (0..MAX_WELLS)
        .map(|i| Well {
            center: [100.0 + 100.0 * i as f32, 540.0, 48.0],
            ..Well::DEFAULT_VIEW
        })
        .collect();
    let p8 = Potential::<MAX_WELLS>::new(&wells).expect("valid wells");
    let p1 = Potential::<1>::default_view();
    let cfg = ExplorerConfig::DEFAULT_EYE;
    let frames = 20_000;
    let mut rng = Pcg32::new(1, 2);

    let mut explorer_ns = |label: &str, f: &mut dyn FnMut(&mut Explorer, &mut Pcg32)| {
        let mut rounds = Vec::new();
        for _ in 0..7 {
            let mut e = Explorer::new(cfg, Well::DEFAULT_VIEW.center).expect("valid config");
            let t = Instant::now();
            for _ in 0..frames {
                f(&mut e, &mut rng);
            }
            rounds.push(t.elapsed().as_nanos() as f64 / frames as f64);
        }
        println!(
            "{label}: {:.0} ns per frame ({} sub-steps)",
            median(rounds),
            cfg.steps_per_frame
        );
    };
    explorer_ns("explorer step, K = 8", &mut |e, r| {
        black_box(e.step(&p8, black_box(0.7), r));
    });
    explorer_ns("explorer step, K = 1", &mut |e, r| {
        black_box(e.step(&p1, black_box(0.7), r));
    });

    let mut rounds = Vec::new();
    let view = ViewGeometry::DEFAULT_EYE;
    for _ in 0..7 {
        let mut a = ActivityEstimator::new(ActivityConfig::DEFAULT).expect("valid config");
        let t = Instant::now();
        for i in 0..frames as u64 {
            let now = i * 16_667;
            let s = PostureSample {
                timestamp_us: now,
                angles_deg: [12.0, 5.0, 8.0, 25.0, 85.0, (i % 20) as f32],
                valid: PostureSample::ALL_VALID,
            };
            let tip = TipObservation {
                x: 400.0 + (i % 100) as f32,
                y: 500.0,
                d: 50.0,
                confidence: 0.9,
            };
            black_box(a.update(now, Some(&s), Some(&tip), view));
        }
        rounds.push(t.elapsed().as_nanos() as f64 / frames as f64);
    }
    println!("activity update: {:.0} ns per frame", median(rounds));
}
