//! Escape times of a potential file at constant activities: for each well, Kramers' estimate of
//! the mean time to leave it, and the measured mean time until the desired view reaches another
//! well (within one width of its centre in x and y), at 30 frames per second.
//!
//! ```text
//! cargo run --release -p autoscope-hil --example escape_times -- POTENTIAL.toml [W H MAX_DISP]
//! ```
//!
//! (The eye defaults to the procedure scenario's 320 x 240 with disparities up to 48.)

use autoscope_firmware::attractor::toml_config::parse_potential_file;
use autoscope_firmware::attractor::{Bounds, Explorer, ExplorerConfig, MAX_WELLS, Potential};
use rand_pcg::Pcg32;

const FPS: f64 = 30.0;
/// Trials per well and activity.
const TRIALS: u64 = 24;
/// A trial that has not reached another well after this long counts at this time.
const CAP_S: f64 = 600.0;

fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let Some(path) = args.first() else {
        eprintln!("usage: escape_times POTENTIAL.toml [WIDTH HEIGHT MAX_DISP]");
        std::process::exit(2);
    };
    let num = |i: usize, d: f32| args.get(i).and_then(|s| s.parse().ok()).unwrap_or(d);
    let bounds = Bounds {
        width: num(1, 320.0),
        height: num(2, 240.0),
        max_disp: num(3, 48.0),
    };
    let text = match std::fs::read_to_string(path) {
        Ok(t) => t,
        Err(e) => {
            eprintln!("{path}: {e}");
            std::process::exit(2);
        }
    };
    let file = match parse_potential_file::<MAX_WELLS>(&text) {
        Ok(f) => f,
        Err(e) => {
            eprintln!("{path}: {e}");
            std::process::exit(2);
        }
    };
    let base = ExplorerConfig {
        bounds,
        ..ExplorerConfig::DEFAULT_EYE
    };
    let cfg = match file.explorer.map(|p| p.apply(&base)) {
        Some(Ok(c)) => c,
        Some(Err(e)) => {
            eprintln!("{path}: {e}");
            std::process::exit(2);
        }
        None => base,
    };
    let potential = Potential::<MAX_WELLS>::new(&file.wells).expect("validated wells");
    let wells = potential.wells().to_vec();
    let steps = f64::from(cfg.steps_per_frame);
    let sigma2 = f64::from(cfg.sigma[0]).powi(2);
    println!(
        "{} wells, {} sub-steps a frame, sigma {:?}; times in seconds at {FPS} frames/s, \
         {TRIALS} trials each, capped at {CAP_S} s",
        wells.len(),
        cfg.steps_per_frame,
        cfg.sigma
    );
    println!("| well (x, y) | activity | Kramers s | measured s (mean) | capped |");
    println!("| --- | --- | --- | --- | --- |");
    for (i, w) in wells.iter().enumerate() {
        let beta = 2.0 * f64::from(w.depth) / sigma2;
        let s2 = f64::from(w.width[0] * w.width[1]);
        let kappa = f64::from(cfg.dt) * f64::from(w.depth) / s2;
        for a in [0.3f32, 0.5, 0.7, 0.9] {
            let a64 = f64::from(a);
            let kramers_s = (a64 * beta).exp() / (a64 * kappa) / steps / FPS;
            let (mut sum, mut capped) = (0.0, 0);
            for trial in 0..TRIALS {
                let mut e = Explorer::new(cfg, w.center).expect("valid explorer");
                let mut rng = Pcg32::new(trial * 131 + i as u64, 0x5851_f42d_4c95_7f2d);
                let max_frames = (CAP_S * FPS) as u64;
                let mut frames = max_frames;
                for f in 0..max_frames {
                    let x = e.step(&potential, a, &mut rng);
                    let reached = wells.iter().enumerate().any(|(j, o)| {
                        j != i
                            && ((x[0] - o.center[0]) / o.width[0])
                                .hypot((x[1] - o.center[1]) / o.width[1])
                                < 1.0
                    });
                    if reached {
                        frames = f + 1;
                        break;
                    }
                }
                capped += usize::from(frames == max_frames);
                sum += frames as f64 / FPS;
            }
            println!(
                "| {i} ({:.0}, {:.0}) | {a} | {kramers_s:.3} | {:.2} | {capped}/{TRIALS} |",
                w.center[0],
                w.center[1],
                sum / TRIALS as f64
            );
        }
    }
}
