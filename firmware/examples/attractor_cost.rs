//! Cost of one frame of the attractor explorer and of the activity estimator.
//!
//! `cargo run --release -p autoscope-firmware --example attractor_cost`
//!
//! Prints the median over 7 rounds of the time per call, in nanoseconds. The explorer's work
//! does not depend on the number of wells in use (the gradient runs over all `K` slots), only
//! on `K` and `steps_per_frame`. The wells' memory (`Habituation`: observe, the activity's
//! lead, the depth scales) is timed on its own, with the tip moving between the wells and the
//! activity swinging between good and poor so that every branch runs.

use std::hint::black_box;
use std::time::Instant;

use autoscope_firmware::activity::{
    ActivityConfig, ActivityEstimator, PostureSample, TipObservation, ViewGeometry,
};
use autoscope_firmware::attractor::{
    Explorer, ExplorerConfig, Habituation, HabituationConfig, MAX_WELLS, Potential, Well,
};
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

    // Each well's successor is the next one, as a recorded order would make it.
    let mut next = [[0.0; MAX_WELLS]; MAX_WELLS];
    for (i, row) in next.iter_mut().enumerate() {
        row[(i + 1) % MAX_WELLS] = 1.0;
    }
    let memory = HabituationConfig {
        fatigue_s: 1.5,
        recover_s: 8.0,
        good_activity: 0.6,
        max_fatigue: 0.9,
        unexpected_depth: 0.3,
        lead_s: 1.0,
        expected_depth: 2.0,
        next,
    };
    let mut rounds = Vec::new();
    for _ in 0..7 {
        let mut h = Habituation::<MAX_WELLS>::new(memory).expect("valid memory");
        let t = Instant::now();
        for i in 0..frames {
            let w = &wells[(i / 90) % MAX_WELLS];
            let activity = if (i / 45) % 2 == 0 { 0.85 } else { 0.3 };
            h.observe(&p8, Some(w.center), black_box(activity), 1.0 / 30.0);
            black_box(h.explorer_activity(activity, 1.0 / 30.0));
            black_box(h.scales());
        }
        rounds.push(t.elapsed().as_nanos() as f64 / frames as f64);
    }
    println!(
        "wells' memory (observe, lead, scales), K = 8: {:.0} ns per frame",
        median(rounds)
    );
}
