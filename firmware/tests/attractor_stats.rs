//! Statistical tests of the attractor explorer: seeded, deterministic and quick.
//!
//! * activity 1 with small noise: the state converges to the nearest attractor and stays;
//! * activity 0: free diffusion, the variance grows as `sigma^2 t`;
//! * the long-run histogram in known 1-D and 2-D potentials matches the Boltzmann density
//!   `exp(-2 activity U / sigma^2)` (chi-square against the numerically integrated density);
//! * a lower activity raises the switching rate between two wells as Kramers' law predicts.

use autoscope_firmware::attractor::{Bounds, Explorer, ExplorerConfig, Potential, Well};
use rand_pcg::Pcg64;

fn rng(seed: u64) -> Pcg64 {
    Pcg64::new(
        0xcafe_f00d_d15e_a5e5 ^ u128::from(seed),
        0x0a02_bdbf_7bb3_c0a7_ac28_fa16_a64a_bf96,
    )
}

/// `U(x)` of Gaussian wells in f64, independent of the firmware's f32 implementation.
fn u64_potential(wells: &[Well], x: [f64; 3], axes: usize) -> f64 {
    wells
        .iter()
        .map(|w| {
            let q: f64 = (0..axes)
                .map(|k| {
                    let z = (x[k] - f64::from(w.center[k])) / f64::from(w.width[k]);
                    z * z
                })
                .sum();
            -f64::from(w.depth) * (-0.5 * q).exp()
        })
        .sum()
}

/// Upper critical value of the chi-square distribution with `k` degrees of freedom at the
/// standard-normal quantile `z` (Wilson-Hilferty).
fn chi2_critical(k: usize, z: f64) -> f64 {
    let k = k as f64;
    let h = 2.0 / (9.0 * k);
    k * (1.0 - h + z * h.sqrt()).powi(3)
}

/// Chi-square statistic and degrees of freedom, pooling bins whose expected count is below 5
/// into one bin.
fn chi_square(observed: &[f64], expected: &[f64]) -> (f64, usize) {
    let (mut stat, mut bins) = (0.0, 0usize);
    let (mut pool_o, mut pool_e) = (0.0, 0.0);
    for (&o, &e) in observed.iter().zip(expected) {
        if e < 5.0 {
            pool_o += o;
            pool_e += e;
        } else {
            stat += (o - e).powi(2) / e;
            bins += 1;
        }
    }
    if pool_e > 0.0 {
        stat += (pool_o - pool_e).powi(2) / pool_e.max(1.0);
        bins += 1;
    }
    (stat, bins - 1)
}

const P001: f64 = 3.090; // standard-normal quantile of p = 0.001

#[test]
fn converges_to_the_nearest_attractor_and_stays() {
    let a = Well::new([300.0, 500.0, 40.0], 1.0, [80.0, 80.0, 10.0]);
    let b = Well {
        center: [700.0, 500.0, 70.0],
        ..a
    };
    let p = Potential::<2>::new(&[a, b]).unwrap();
    let cfg = ExplorerConfig {
        dt: 20.0,
        steps_per_frame: 8,
        sigma: [0.02, 0.02, 0.005],
        max_step: 10.0,
        bounds: Bounds::DEFAULT_EYE,
        margin: 0.0,
    };
    cfg.check_stability(&p).unwrap();
    // Start points up to about 1.8 widths from a well, nearer to it (in width units).
    let starts = [
        ([380.0, 560.0, 48.0], a),
        ([180.0, 400.0, 30.0], a),
        ([440.0, 620.0, 52.0], a),
        ([620.0, 450.0, 62.0], b),
        ([820.0, 640.0, 80.0], b),
        ([560.0, 380.0, 75.0], b),
    ];
    let mut r = rng(1);
    for (x0, target) in starts {
        let mut e = Explorer::new(cfg, x0).unwrap();
        for _ in 0..3000 {
            e.step(&p, 1.0, &mut r);
        }
        // Stays: the stationary spread is width * sigma / sqrt(2) = 1.1 px (x, y), 0.04 (d).
        let mut mean = [0.0f64; 3];
        for _ in 0..1500 {
            let x = e.step(&p, 1.0, &mut r);
            for k in 0..3 {
                let tol = if k == 2 { 0.5 } else { 6.0 };
                assert!(
                    (x[k] - target.center[k]).abs() < tol,
                    "from {x0:?}: {x:?} left {:?}",
                    target.center
                );
                mean[k] += f64::from(x[k]) / 1500.0;
            }
        }
        for k in 0..3 {
            let tol = if k == 2 { 0.1 } else { 1.0 };
            assert!(
                (mean[k] - f64::from(target.center[k])).abs() < tol,
                "from {x0:?}: mean {mean:?} vs {:?}",
                target.center
            );
        }
    }
}

#[test]
fn activity_zero_diffuses_with_variance_sigma2_t() {
    // The wells are there, but activity 0 flattens the landscape.
    let p = Potential::<2>::new(&[
        Well::new([8192.0, 8192.0, 2048.0], 5.0, [40.0, 40.0, 5.0]),
        Well::new([8100.0, 8250.0, 2040.0], 5.0, [30.0, 30.0, 5.0]),
    ])
    .unwrap();
    let sigma = [2.0f32, 1.5, 0.5];
    let cfg = ExplorerConfig {
        dt: 1.0,
        steps_per_frame: 8,
        sigma,
        max_step: 10.0,
        bounds: Bounds::new(16384.0, 16384.0, 4096.0),
        margin: 0.0,
    };
    let x0 = [8192.0f32, 8192.0, 2048.0];
    let checkpoints = [5usize, 25, 100];
    let walkers = 2000;
    // sums[c][k] = sum of (x_k - x0_k) and of its square at checkpoint c.
    let mut sum = [[0.0f64; 3]; 3];
    let mut sum2 = [[0.0f64; 3]; 3];
    let mut r = rng(2);
    for _ in 0..walkers {
        let mut e = Explorer::new(cfg, x0).unwrap();
        let mut c = 0;
        for frame in 1..=100 {
            let x = e.step(&p, 0.0, &mut r);
            if frame == checkpoints[c] {
                for k in 0..3 {
                    let dx = f64::from(x[k]) - f64::from(x0[k]);
                    sum[c][k] += dx;
                    sum2[c][k] += dx * dx;
                }
                c = (c + 1).min(2);
            }
        }
    }
    let n = walkers as f64;
    for (c, &frames) in checkpoints.iter().enumerate() {
        let t = frames as f64 * 8.0 * f64::from(cfg.dt);
        for k in 0..3 {
            let expected = f64::from(sigma[k]).powi(2) * t;
            let var = sum2[c][k] / n;
            // The mean square of n Gaussian samples has relative sd sqrt(2 / n) = 3.2 %.
            assert!(
                (var / expected - 1.0).abs() < 0.12,
                "axis {k} at t = {t}: variance {var}, sigma^2 t = {expected}"
            );
            let mean = sum[c][k] / n;
            assert!(
                mean.abs() < 4.0 * (expected / n).sqrt(),
                "axis {k}: drift {mean}"
            );
        }
    }
}

/// Runs one long trajectory and returns `samples` states, one every `frames_per_sample` frames
/// (calls of `step`), after a burn-in of 20 samples.
fn long_run<const K: usize>(
    p: &Potential<K>,
    cfg: ExplorerConfig,
    x0: [f32; 3],
    activity: f32,
    (samples, frames_per_sample): (usize, usize),
    seed: u64,
) -> Vec<[f32; 3]> {
    let mut e = Explorer::new(cfg, x0).unwrap();
    let mut r = rng(seed);
    for _ in 0..20 * frames_per_sample {
        e.step(p, activity, &mut r);
    }
    (0..samples)
        .map(|_| {
            for _ in 1..frames_per_sample {
                e.step(p, activity, &mut r);
            }
            e.step(p, activity, &mut r)
        })
        .collect()
}

/// Chi-square of a long 1-D run at `activity` against `exp(-factor * 2 activity U / sigma^2)`
/// for each of `factors` (`1` is the Boltzmann density).
fn boltzmann_1d<const F: usize>(activity: f32, seed: u64, factors: [f64; F]) -> [(f64, usize); F] {
    let wells = [
        Well::new([200.0, 50.0, 32.0], 1.0, [70.0, 50.0, 10.0]),
        Well::new([400.0, 50.0, 32.0], 1.5, [60.0, 50.0, 10.0]),
    ];
    let p = Potential::<2>::new(&wells).unwrap();
    let sigma = 0.8f32;
    // y and d carry no noise and sit at the wells' common y and d: exactly 1-D dynamics in x.
    let cfg = ExplorerConfig {
        dt: 48.0,
        steps_per_frame: 1024,
        sigma: [sigma, 0.0, 0.0],
        max_step: 50.0,
        bounds: Bounds::new(600.0, 100.0, 64.0),
        margin: 0.0,
    };
    // Decorrelated samples: 1024 sub-steps (about 20 relaxation times of the deeper well at
    // activity 1) between samples, more at lower activity where the drift is weaker.
    let n = 3000;
    let frames_per_sample = (1.0 / activity).round() as usize;
    let xs = long_run(
        &p,
        cfg,
        [300.0, 50.0, 32.0],
        activity,
        (n, frames_per_sample),
        seed,
    );
    assert!(xs.iter().all(|x| x[1] == 50.0 && x[2] == 32.0));
    let mut observed = vec![0.0f64; 24];
    for x in &xs {
        observed[((f64::from(x[0]) / 25.0) as usize).min(23)] += 1.0;
    }
    factors.map(|factor| {
        let beta = factor * 2.0 * f64::from(activity) / f64::from(sigma).powi(2);
        // Bins of 25 px over [0, 600]; the density integrated by the midpoint rule on 0.1 px.
        let mut expected = vec![0.0f64; 24];
        let h = 0.1;
        let mut total = 0.0;
        for i in 0..6000 {
            let x = (i as f64 + 0.5) * h;
            let w = (-beta * u64_potential(&wells, [x, 50.0, 32.0], 1)).exp() * h;
            expected[((x / 25.0) as usize).min(23)] += w;
            total += w;
        }
        expected.iter_mut().for_each(|e| *e *= n as f64 / total);
        chi_square(&observed, &expected)
    })
}

#[test]
fn long_run_matches_boltzmann_density_1d() {
    let seed = 3;
    for (activity, seed) in [(1.0, seed), (0.5, seed + 1)] {
        // Against the Boltzmann density, and against exp(-activity U / sigma^2) (a factor 2 off
        // in the exponent), which must fail clearly: the test has the power to see a wrong
        // temperature.
        let [(stat, dof), (wrong, _)] = boltzmann_1d(activity, seed, [1.0, 0.5]);
        let crit = chi2_critical(dof, P001);
        eprintln!(
            "1-D, activity {activity}: chi2 = {stat:.1} with {dof} dof (wrong exponent: {wrong:.1})"
        );
        assert!(
            stat < crit,
            "activity {activity}: chi2 = {stat:.1} with {dof} dof, critical {crit:.1}"
        );
        assert!(
            wrong > 3.0 * crit,
            "wrong exponent not rejected: chi2 = {wrong:.1}"
        );
    }
}

#[test]
fn long_run_matches_boltzmann_density_2d() {
    let wells = [
        Well::new([200.0, 250.0, 32.0], 1.0, [70.0, 60.0, 10.0]),
        Well::new([400.0, 380.0, 32.0], 1.3, [60.0, 80.0, 10.0]),
    ];
    let p = Potential::<2>::new(&wells).unwrap();
    let (sigma, activity) = (0.8f32, 1.0f32);
    let cfg = ExplorerConfig {
        dt: 48.0,
        steps_per_frame: 1024,
        sigma: [sigma, sigma, 0.0],
        max_step: 50.0,
        bounds: Bounds::new(600.0, 600.0, 64.0),
        margin: 0.0,
    };
    let n = 4000;
    let seed = 5;
    let xs = long_run(&p, cfg, [300.0, 300.0, 32.0], activity, (n, 1), seed);
    assert!(xs.iter().all(|x| x[2] == 32.0));
    let beta = 2.0 * f64::from(activity) / f64::from(sigma).powi(2);
    // 12 x 12 bins of 50 px; density by the midpoint rule on 1 px cells.
    let side = 12;
    let bin = |v: f64| ((v / 50.0) as usize).min(side - 1);
    let mut expected = vec![0.0f64; side * side];
    let mut total = 0.0;
    for i in 0..600 {
        for j in 0..600 {
            let (x, y) = (i as f64 + 0.5, j as f64 + 0.5);
            let w = (-beta * u64_potential(&wells, [x, y, 32.0], 2)).exp();
            expected[bin(y) * side + bin(x)] += w;
            total += w;
        }
    }
    expected.iter_mut().for_each(|e| *e *= n as f64 / total);
    let mut observed = vec![0.0f64; side * side];
    for x in &xs {
        observed[bin(f64::from(x[1])) * side + bin(f64::from(x[0]))] += 1.0;
    }
    let (stat, dof) = chi_square(&observed, &expected);
    let crit = chi2_critical(dof, P001);
    eprintln!("2-D: chi2 = {stat:.1} with {dof} dof");
    assert!(
        stat < crit,
        "chi2 = {stat:.1} with {dof} dof, critical {crit:.1}"
    );
}

#[test]
fn lower_activity_switches_wells_more_often_as_kramers_predicts() {
    // Two equal wells; 1-D dynamics in x.
    let wells = [
        Well::new([200.0, 50.0, 32.0], 1.0, [60.0, 50.0, 10.0]),
        Well::new([400.0, 50.0, 32.0], 1.0, [60.0, 50.0, 10.0]),
    ];
    let p = Potential::<2>::new(&wells).unwrap();
    let sigma = 0.5f32;
    let cfg = ExplorerConfig {
        dt: 100.0,
        steps_per_frame: 4,
        sigma: [sigma, 0.0, 0.0],
        max_step: 50.0,
        bounds: Bounds::new(600.0, 100.0, 64.0),
        margin: 0.0,
    };
    // Barrier height and curvatures of U (f64, on a fine grid).
    let u = |x: f64| u64_potential(&wells, [x, 50.0, 32.0], 1);
    let (mut x_min, mut u_min) = (0.0, f64::INFINITY);
    for i in 0..30000 {
        let x = i as f64 * 0.01;
        if u(x) < u_min {
            (x_min, u_min) = (x, u(x));
        }
    }
    let h = 0.01;
    let curv = |x: f64| (u(x + h) - 2.0 * u(x) + u(x - h)) / (h * h);
    let du = u(300.0) - u_min;
    let prefactor = (curv(x_min) * curv(300.0).abs()).sqrt() / (2.0 * std::f64::consts::PI);
    let frames = 300_000;
    let activities = [1.0f32, 0.75, 0.5];
    let mut rates = [0.0f64; 3];
    for (i, &a) in activities.iter().enumerate() {
        let mut e = Explorer::new(cfg, [200.0, 50.0, 32.0]).unwrap();
        let mut r = rng(10 + i as u64);
        let mut side = -1i32;
        let mut switches = 0u32;
        for _ in 0..frames {
            let x = e.step(&p, a, &mut r)[0];
            if side < 0 && x > 350.0 {
                side = 1;
                switches += 1;
            } else if side > 0 && x < 250.0 {
                side = -1;
                switches += 1;
            }
        }
        let time = frames as f64 * 4.0 * f64::from(cfg.dt);
        rates[i] = f64::from(switches) / time;
        let beta = 2.0 * f64::from(a) / f64::from(sigma).powi(2);
        let kramers = f64::from(a) * prefactor * (-beta * du).exp();
        eprintln!(
            "activity {a}: {switches} switches, rate {:.3e}, Kramers {kramers:.3e}",
            rates[i]
        );
        assert!(
            switches >= 40,
            "too few switches at activity {a}: {switches}"
        );
    }
    // Strictly more switching at lower activity.
    assert!(rates[2] > rates[1] && rates[1] > rates[0], "{rates:?}");
    // log(rate(a1) / rate(a2)) = log(a1 / a2) - 2 (a1 - a2) dU / sigma^2 (Kramers).
    for (i, j) in [(0, 2), (0, 1), (1, 2)] {
        let (a1, a2) = (f64::from(activities[i]), f64::from(activities[j]));
        let predicted = (a1 / a2).ln() - 2.0 * (a1 - a2) * du / f64::from(sigma).powi(2);
        let measured = (rates[i] / rates[j]).ln();
        assert!(
            (measured - predicted).abs() < 0.25 * predicted.abs() + 0.1,
            "activities {a1} vs {a2}: log rate ratio {measured:.3}, Kramers {predicted:.3}"
        );
    }
}

#[test]
fn default_config_holds_the_default_view() {
    // docs/attractor.md states the defaults' stationary spread at activity 1:
    // width * sigma / sqrt(2 depth) = 11.9 px (x), 13.4 px (y), 1.53 disparities (d).
    let p = Potential::<1>::default_view();
    let cfg = ExplorerConfig::DEFAULT_EYE;
    let center = Well::DEFAULT_VIEW.center;
    let mut e = Explorer::new(cfg, center).unwrap();
    let mut r = rng(20);
    let samples = 300;
    let mut sum2 = [0.0f64; 3];
    for _ in 0..samples {
        // 100 frames (about one relaxation time in x and y) between samples.
        let mut x = [0.0; 3];
        for _ in 0..100 {
            x = e.step(&p, 1.0, &mut r);
        }
        for k in 0..3 {
            sum2[k] += (f64::from(x[k]) - f64::from(center[k])).powi(2);
        }
    }
    let w = Well::DEFAULT_VIEW.width;
    for k in 0..3 {
        let expected = f64::from(w[k]) * f64::from(cfg.sigma[k]) / 2f64.sqrt();
        let sd = (sum2[k] / f64::from(samples)).sqrt();
        eprintln!("axis {k}: spread {sd:.2}, predicted {expected:.2}");
        assert!(
            (sd / expected - 1.0).abs() < 0.3,
            "axis {k}: {sd} vs {expected}"
        );
    }
}

#[test]
fn poor_ergonomics_lets_the_view_wander_good_ergonomics_holds_it() {
    use autoscope_firmware::activity::{
        ActivityConfig, ActivityEstimator, PostureSample, TipObservation, ViewGeometry,
    };
    let p = Potential::<1>::default_view();
    let cfg = ExplorerConfig::DEFAULT_EYE;
    let center = Well::DEFAULT_VIEW.center;
    let tip = TipObservation {
        x: 480.0,
        y: 540.0,
        d: 48.0,
        confidence: 1.0,
    };
    let rms_distance = |angles: [f32; 6], seed: u64| {
        let mut sum2 = 0.0f64;
        let mut count = 0.0f64;
        let mut r = rng(seed);
        let mut last_activity = 0.0;
        for _ in 0..10 {
            let mut act = ActivityEstimator::new(ActivityConfig::DEFAULT).unwrap();
            let mut e = Explorer::new(cfg, center).unwrap();
            for frame in 0..2000u64 {
                let now = frame * 33_333;
                let s = PostureSample {
                    timestamp_us: now,
                    angles_deg: angles,
                    valid: PostureSample::ALL_VALID,
                };
                let report = act.update(now, Some(&s), Some(&tip), ViewGeometry::DEFAULT_EYE);
                last_activity = report.activity;
                let x = e.step(&p, report.activity, &mut r);
                sum2 += (0..2)
                    .map(|k| (f64::from(x[k]) - f64::from(center[k])).powi(2))
                    .sum::<f64>();
                count += 1.0;
            }
        }
        ((sum2 / count).sqrt(), last_activity)
    };
    let (good, a_good) = rms_distance([5.0, 0.0, 2.0, 10.0, 80.0, 0.0], 30);
    let (poor, a_poor) = rms_distance([-25.0, 50.0, 95.0, 125.0, 140.0, 30.0], 31);
    eprintln!("activity {a_good}: rms {good:.1} px; activity {a_poor}: rms {poor:.1} px");
    assert_eq!((a_good, a_poor), (1.0, 0.0));
    // Activity 1: spread sqrt(11.9^2 + 13.4^2) = 18 px; activity 0: a random walk of
    // 1.6 px / frame per axis, rms over 2000 frames about sqrt(2 * 2.5 * 1000) = 71 px.
    assert!(good < 25.0, "{good}");
    assert!(poor > 2.5 * good, "{poor} vs {good}");
}

/// Problem II's mechanism without the closed loop's lags: three wells (three phases' views,
/// with the derived noise of `autoscope fit-potential`), an activity that is high only near the
/// view the current phase wants, and a phase change every 20 s. The view must find each
/// phase's well and hold it; with an activity blind to the view (the same mean everywhere) it
/// stays wherever it is, so the feedback, not the noise, does the selection.
#[test]
fn activity_feedback_selects_the_phase_well_and_a_blind_activity_does_not() {
    let centres = [
        [100.0f32, 150.0, 18.0],
        [210.0, 90.0, 22.0],
        [210.0, 165.0, 20.0],
    ];
    // Barrier 16 and stiffness 0.2 at a width of 12 px: D = 0.2 * 144, sigma^2 = 2 D / 16.
    let depth = 0.2 * 144.0;
    let wells: Vec<Well> = centres
        .iter()
        .map(|&center| Well {
            center,
            depth,
            width: [12.0, 12.0, (2.0f32 * depth).sqrt()],
        })
        .collect();
    let potential = Potential::<8>::new(&wells).unwrap();
    let sigma = (2.0 * depth / 16.0).sqrt();
    let cfg = ExplorerConfig {
        dt: 1.0,
        steps_per_frame: 64,
        sigma: [sigma, sigma, 0.05],
        max_step: 12.0,
        bounds: Bounds::new(320.0, 240.0, 48.0),
        margin: 0.1,
    };
    cfg.check_stability(&potential).unwrap();
    const PHASE_FRAMES: usize = 600;
    let dist = |x: [f32; 3], c: [f32; 3]| (x[0] - c[0]).hypot(x[1] - c[1]);
    let run = |blind: bool, seed: u64| {
        let mut e = Explorer::new(cfg, centres[0]).unwrap();
        let mut r = rng(seed);
        let (mut held, mut reach) = (Vec::new(), Vec::new());
        for phase in 0..9 {
            let want = centres[phase % 3];
            let (mut near, mut first) = (0usize, None);
            for f in 0..PHASE_FRAMES {
                let d = dist(e.state(), want);
                let a = if blind {
                    0.45
                } else {
                    0.3 + 0.6 * (-(d * d) / (2.0 * 15.0 * 15.0)).exp()
                };
                let x = e.step(&potential, a, &mut r);
                if dist(x, want) < 20.0 {
                    near += 1;
                    first.get_or_insert(f);
                }
            }
            held.push(near as f32 / PHASE_FRAMES as f32);
            reach.push(first.unwrap_or(PHASE_FRAMES));
        }
        (held, reach)
    };
    let (mut with, mut blind, mut reaches) = (0.0f32, 0.0f32, Vec::new());
    for seed in 1..=4 {
        let (held, reach) = run(false, seed);
        println!("seed {seed}: held {held:?}, frames to reach {reach:?}");
        let (held_blind, _) = run(true, seed);
        println!("seed {seed}: blind activity held {held_blind:?}");
        with += held.iter().sum::<f32>() / held.len() as f32 / 4.0;
        blind += held_blind.iter().sum::<f32>() / held_blind.len() as f32 / 4.0;
        reaches.extend(reach);
    }
    reaches.sort_unstable();
    let median_reach = reaches[reaches.len() / 2];
    println!(
        "held with feedback {with:.3}, blind {blind:.3}, median frames to reach {median_reach}"
    );
    assert!(with > 0.55, "the phase's view held {with}");
    assert!(with > blind + 0.2, "feedback {with} vs blind {blind}");
    // Half the phases find their well within 10 s (300 frames at 30 per second).
    assert!(median_reach <= 300, "{reaches:?}");
}
