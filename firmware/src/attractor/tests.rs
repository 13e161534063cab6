//! Unit tests of the potential, the validation and the explorer's bounds. The statistical tests
//! (convergence, diffusion, Boltzmann density, switching rates) are in
//! `firmware/tests/attractor_stats.rs`.

extern crate std;
use super::*;
use rand_pcg::Pcg32;
use std::string::ToString;

fn rng(seed: u64) -> Pcg32 {
    Pcg32::new(seed, crate::cycle::RNG_STREAM)
}

const W1: Well = Well::new([300.0, 400.0, 40.0], 1.0, [80.0, 60.0, 10.0]);
const W2: Well = Well::new([700.0, 500.0, 60.0], 2.0, [50.0, 90.0, 8.0]);

#[test]
fn gradient_matches_finite_differences() {
    let p = Potential::<4>::new(&[W1, W2]).unwrap();
    for x in [
        [320.0f32, 380.0, 43.0],
        [500.0, 450.0, 50.0],
        [690.0, 560.0, 58.0],
        [10.0, 1000.0, 100.0],
    ] {
        let g = p.gradient(x);
        for k in 0..3 {
            let h = if k == 2 { 0.05 } else { 0.5 };
            let (mut a, mut b) = (x, x);
            a[k] += h;
            b[k] -= h;
            let fd = (p.potential(a) as f64 - p.potential(b) as f64) / (2.0 * h as f64);
            let tol = 2e-3 * (g[k].abs() as f64) + 2e-6;
            assert!(
                (fd - g[k] as f64).abs() <= tol,
                "axis {k} at {x:?}: analytic {} vs fd {fd}",
                g[k]
            );
        }
    }
    // Minimum of an isolated well: U = -a, zero gradient.
    let p1 = Potential::<1>::new(&[W1]).unwrap();
    assert_eq!(p1.potential(W1.center), -1.0);
    assert_eq!(p1.gradient(W1.center), [0.0; 3]);
}

#[test]
fn flat_and_default_potentials() {
    let flat = Potential::<3>::flat();
    assert!(flat.is_empty());
    assert_eq!(flat.potential([1.0, 2.0, 3.0]), 0.0);
    assert_eq!(flat.gradient([1.0, 2.0, 3.0]), [0.0; 3]);
    let d = Potential::<MAX_WELLS>::default();
    assert_eq!(d.wells(), &[Well::DEFAULT_VIEW]);
    assert!(Potential::<0>::default_view().is_empty());
    let cfg = ExplorerConfig::default();
    cfg.validate().unwrap();
    cfg.check_stability(&d).unwrap();
    let e = Explorer::new(cfg, Well::DEFAULT_VIEW.center).unwrap();
    assert_eq!(e.state(), Well::DEFAULT_VIEW.center);
}

#[test]
fn well_validation_names_field_value_and_range() {
    let e = Potential::<1>::new(&[W1, W2]).unwrap_err();
    assert_eq!(
        e,
        AttractorError::TooManyWells {
            given: 2,
            capacity: 1
        }
    );
    let bad = Well {
        width: [80.0, 0.05, 10.0],
        ..W1
    };
    let e = Potential::<4>::new(&[W1, bad]).unwrap_err();
    assert_eq!(
        e.to_string(),
        "well[1].width[1] = 0.05 is outside the allowed range [0.1, 100000]"
    );
    for (w, field) in [
        (Well { depth: 0.0, ..W1 }, "depth"),
        (
            Well {
                depth: f32::NAN,
                ..W1
            },
            "depth",
        ),
        (
            Well {
                center: [0.0, f32::INFINITY, 0.0],
                ..W1
            },
            "center[1]",
        ),
        (
            Well {
                center: [0.0, 0.0, -2.0e5],
                ..W1
            },
            "center[2]",
        ),
        (
            Well {
                width: [f32::NAN, 1.0, 1.0],
                ..W1
            },
            "width[0]",
        ),
    ] {
        match Potential::<2>::new(&[w]) {
            Err(AttractorError::WellOutOfRange {
                well: 0, field: f, ..
            }) => assert_eq!(f, field),
            other => panic!("{w:?}: {other:?}"),
        }
    }
}

#[test]
fn config_validation_names_field_value_and_range() {
    let base = ExplorerConfig::DEFAULT_EYE;
    let cases: [(ExplorerConfig, &str); 8] = [
        (ExplorerConfig { dt: 0.0, ..base }, "dt"),
        (
            ExplorerConfig {
                dt: f32::NAN,
                ..base
            },
            "dt",
        ),
        (
            ExplorerConfig {
                steps_per_frame: 0,
                ..base
            },
            "steps_per_frame",
        ),
        (
            ExplorerConfig {
                steps_per_frame: MAX_STEPS_PER_FRAME + 1,
                ..base
            },
            "steps_per_frame",
        ),
        (
            ExplorerConfig {
                sigma: [0.1, -0.1, 0.1],
                ..base
            },
            "sigma[1]",
        ),
        (
            ExplorerConfig {
                max_step: 0.0,
                ..base
            },
            "max_step",
        ),
        (
            ExplorerConfig {
                bounds: Bounds {
                    width: 0.0,
                    ..Bounds::DEFAULT_EYE
                },
                ..base
            },
            "bounds.width",
        ),
        (
            ExplorerConfig {
                bounds: Bounds {
                    max_disp: f32::INFINITY,
                    ..Bounds::DEFAULT_EYE
                },
                ..base
            },
            "bounds.max_disp",
        ),
    ];
    for (cfg, field) in cases {
        match Explorer::new(cfg, [0.0; 3]) {
            Err(AttractorError::ConfigOutOfRange { field: f, .. }) => assert_eq!(f, field),
            other => panic!("{cfg:?}: {other:?}"),
        }
    }
    let e = ExplorerConfig { dt: 0.0, ..base }.validate().unwrap_err();
    assert_eq!(
        e.to_string(),
        "explorer config: dt = 0 is outside the allowed range [0.000001, 10000]"
    );
}

/// W1 and W2 together, the potential most tests explore.
fn two_wells() -> Potential<2> {
    Potential::<2>::new(&[W1, W2]).unwrap()
}

/// A step of 10 frames' time with noise on every axis: the trajectory tests' explorer.
const NOISY: ExplorerConfig = ExplorerConfig {
    dt: 10.0,
    sigma: [0.5, 0.5, 0.1],
    ..ExplorerConfig::DEFAULT_EYE
};

#[test]
fn stability_check() {
    let p = two_wells();
    let ok = ExplorerConfig {
        dt: 10.0,
        ..ExplorerConfig::DEFAULT_EYE
    };
    ok.check_stability(&p).unwrap();
    // W2 along d: dt * 2 / 64 > 1 for dt > 32.
    let stiff = ExplorerConfig { dt: 40.0, ..ok };
    assert!(matches!(
        stiff.check_stability(&p),
        Err(AttractorError::TooStiff {
            well: 1,
            axis: 2,
            ..
        })
    ));
}

#[test]
fn same_seed_same_trajectory_bit_for_bit() {
    let p = two_wells();
    let cfg = NOISY;
    let run = |seed: u64| {
        let mut e = Explorer::new(cfg, [500.0, 500.0, 50.0]).unwrap();
        let mut r = rng(seed);
        let mut out = [[0u32; 3]; 200];
        for (i, o) in out.iter_mut().enumerate() {
            let a = (i % 10) as f32 / 9.0;
            *o = e.step(&p, a, &mut r).map(f32::to_bits);
        }
        out
    };
    let a = run(7);
    assert_eq!(a, run(7));
    assert_ne!(a, run(8));
}

#[test]
fn golden_trajectory() {
    // Regression guard for the numerics (libm is software, so this holds on every platform):
    // the state after 100 frames from a fixed seed.
    let p = two_wells();
    let cfg = NOISY;
    let mut e = Explorer::new(cfg, [500.0, 500.0, 50.0]).unwrap();
    let mut r = rng(42);
    for _ in 0..100 {
        e.step(&p, 0.8, &mut r);
    }
    let bits = e.state().map(f32::to_bits);
    assert_eq!(bits, GOLDEN, "state {:?}", e.state());
}

const GOLDEN: [u32; 3] = [1136540838, 1138502131, 1109384248];

#[test]
fn consumes_four_words_per_substep_whatever_the_input() {
    // Constant work: the generator advances by the same amount for any activity and state.
    let p = two_wells();
    let cfg = ExplorerConfig {
        steps_per_frame: 5,
        sigma: [0.0, 0.3, 0.0],
        ..ExplorerConfig::DEFAULT_EYE
    };
    for activity in [0.0, 0.5, 1.0, f32::NAN, -3.0] {
        let mut e = Explorer::new(cfg, [0.0, 1080.0, 0.0]).unwrap();
        let mut r = rng(1);
        e.step(&p, activity, &mut r);
        let mut reference = rng(1);
        for _ in 0..5 * 4 {
            reference.next_u32();
        }
        assert_eq!(r.next_u32(), reference.next_u32(), "activity {activity}");
    }
}

#[test]
fn adversarial_inputs_stay_in_bounds() {
    let cfg = ExplorerConfig {
        dt: MAX_DT,
        steps_per_frame: 16,
        sigma: [MAX_SIGMA; 3],
        max_step: MAX_MAX_STEP,
        bounds: Bounds::DEFAULT_EYE,
        margin: 0.0,
    };
    // Huge gradients: the deepest, narrowest wells allowed, right inside the image.
    let spike = Well::new([480.3, 540.7, 64.1], MAX_DEPTH, [MIN_WIDTH; 3]);
    // Wells far outside the image and the disparity range.
    let outside = Well::new(
        [-MAX_CENTER_ABS, MAX_CENTER_ABS, -MAX_CENTER_ABS],
        MAX_DEPTH,
        [MAX_WIDTH; 3],
    );
    let p = Potential::<2>::new(&[spike, outside]).unwrap();
    let mut r = rng(3);
    let mut e = Explorer::new(cfg, [480.0, 540.0, 64.0]).unwrap();
    let mut capped = false;
    for i in 0..500 {
        let activity = [f32::NAN, f32::INFINITY, -1.0, 1.0, 0.5][i % 5];
        let x = e.step(&p, activity, &mut r);
        capped |= e.last_flags().contains(StepFlags::DRIFT_CAPPED);
        assert!(x.iter().all(|v| v.is_finite()), "{x:?}");
        assert!((0.0..=960.0).contains(&x[0]) && (0.0..=1080.0).contains(&x[1]));
        assert!((0.0..=128.0).contains(&x[2]));
        if !(0.0..=1.0).contains(&activity) {
            assert!(e.last_flags().contains(StepFlags::ACTIVITY_SANITISED));
        }
    }
    assert!(capped);
    // The drift towards the far well pins the state to the corner.
    let only_outside = Potential::<1>::new(&[outside]).unwrap();
    let calm = ExplorerConfig {
        sigma: [0.0; 3],
        max_step: 50.0,
        ..cfg
    };
    let mut e = Explorer::new(calm, [480.0, 540.0, 64.0]).unwrap();
    for _ in 0..10 {
        e.step(&only_outside, 1.0, &mut r);
    }
    assert_eq!(e.state(), [0.0, 1080.0, 0.0]);
    assert!(e.last_flags().contains(StepFlags::STATE_CLAMPED));
}

#[test]
fn drift_cap_limits_each_substep() {
    let spike = Well::new([480.0, 540.0, 64.0], MAX_DEPTH, [100.0, 100.0, 100.0]);
    let p = Potential::<1>::new(&[spike]).unwrap();
    let cfg = ExplorerConfig {
        dt: 1.0,
        steps_per_frame: 1,
        sigma: [0.0; 3],
        max_step: 2.0,
        bounds: Bounds::DEFAULT_EYE,
        margin: 0.0,
    };
    let mut e = Explorer::new(cfg, [400.0, 600.0, 64.0]).unwrap();
    let before = e.state();
    let after = e.step(&p, 1.0, &mut rng(0));
    let d: f32 = (0..3)
        .map(|k| (after[k] - before[k]).powi(2))
        .sum::<f32>()
        .sqrt();
    assert!((d - 2.0).abs() < 1e-3, "moved {d}");
    assert!(e.last_flags().contains(StepFlags::DRIFT_CAPPED));
    // Towards the centre: -x, +y... i.e. x grows, y shrinks.
    assert!(after[0] > before[0] && after[1] < before[1]);
}

#[test]
fn reset_sanitises() {
    let mut e = Explorer::new(ExplorerConfig::DEFAULT_EYE, [f32::NAN, 5000.0, -3.0]).unwrap();
    assert_eq!(e.state(), [480.0, 1080.0, 0.0]);
    assert!(
        e.last_flags()
            .contains(StepFlags::STATE_NONFINITE | StepFlags::STATE_CLAMPED)
    );
    e.reset([10.0, 20.0, 30.0]);
    assert_eq!(e.state(), [10.0, 20.0, 30.0]);
    assert!(e.last_flags().is_clean());
    e.reset([f32::INFINITY, f32::NEG_INFINITY, f32::NAN]);
    assert_eq!(e.state(), Bounds::DEFAULT_EYE.center());
}

#[test]
fn normal_deviates_are_standard() {
    let mut r = rng(11);
    let n = 200_000;
    let (mut s1, mut s2, mut s4, mut max) = (0.0f64, 0.0f64, 0.0f64, 0.0f32);
    for _ in 0..n / 2 {
        let (a, b) = normal_pair(&mut r);
        for z in [a, b] {
            let z64 = z as f64;
            s1 += z64;
            s2 += z64 * z64;
            s4 += z64.powi(4);
            max = max.max(z.abs());
        }
    }
    let nf = n as f64;
    assert!((s1 / nf).abs() < 0.01);
    assert!((s2 / nf - 1.0).abs() < 0.01);
    assert!((s4 / nf - 3.0).abs() < 0.06);
    assert!(max <= 5.78);
}

proptest::proptest! {
    #![proptest_config(proptest::prelude::ProptestConfig::with_cases(128))]
    #[test]
    fn always_finite_and_in_bounds(
        centers in proptest::array::uniform3(-MAX_CENTER_ABS..=MAX_CENTER_ABS),
        depth in MIN_DEPTH..=MAX_DEPTH,
        width in proptest::array::uniform3(MIN_WIDTH..=MAX_WIDTH),
        x0 in proptest::array::uniform3(proptest::num::f32::ANY),
        activity in proptest::num::f32::ANY,
        dt in MIN_DT..=MAX_DT,
        sigma in 0.0f32..=MAX_SIGMA,
        max_step in MIN_MAX_STEP..=MAX_MAX_STEP,
        seed in 0u64..1000,
    ) {
        let w = Well { center: centers, depth, width };
        let p = Potential::<2>::new(&[w, Well { width: [MIN_WIDTH; 3], ..w }]).unwrap();
        let cfg = ExplorerConfig {
            dt,
            steps_per_frame: 4,
            sigma: [sigma; 3],
            max_step,
            bounds: Bounds { width: 640.0, height: 480.0, max_disp: 64.0 },
            margin: 0.0,
        };
        let mut e = Explorer::new(cfg, x0).unwrap();
        let mut r = rng(seed);
        for _ in 0..8 {
            let x = e.step(&p, activity, &mut r);
            proptest::prop_assert!(x.iter().all(|v| v.is_finite()));
            proptest::prop_assert!((0.0..=640.0).contains(&x[0]));
            proptest::prop_assert!((0.0..=480.0).contains(&x[1]));
            proptest::prop_assert!((0.0..=64.0).contains(&x[2]));
        }
    }
}

const HABIT: HabituationConfig = HabituationConfig {
    fatigue_s: 1.5,
    recover_s: 8.0,
    good_activity: 0.6,
    max_fatigue: 0.9,
    unexpected_depth: 1.0,
    lead_s: 0.0,
    expected_depth: 1.0,
    next: [[0.0; MAX_WELLS]; MAX_WELLS],
};

#[test]
fn habituation_configs_out_of_range_are_refused_naming_the_field() {
    assert!(Habituation::<4>::new(HABIT).is_ok());
    for (bad, field) in [
        (
            HabituationConfig {
                fatigue_s: 0.0,
                ..HABIT
            },
            "habituation.fatigue_s",
        ),
        (
            HabituationConfig {
                recover_s: f32::NAN,
                ..HABIT
            },
            "habituation.recover_s",
        ),
        (
            HabituationConfig {
                good_activity: 0.0,
                ..HABIT
            },
            "habituation.good_activity",
        ),
        (
            HabituationConfig {
                max_fatigue: 1.0,
                ..HABIT
            },
            "habituation.max_fatigue",
        ),
        (
            HabituationConfig {
                lead_s: -0.1,
                ..HABIT
            },
            "habituation.lead_s",
        ),
        (
            HabituationConfig {
                lead_s: 11.0,
                ..HABIT
            },
            "habituation.lead_s",
        ),
        (
            HabituationConfig {
                expected_depth: 0.9,
                ..HABIT
            },
            "habituation.expected_depth",
        ),
        (
            HabituationConfig {
                expected_depth: 2.5,
                ..HABIT
            },
            "habituation.expected_depth",
        ),
    ] {
        match Habituation::<4>::new(bad) {
            Err(AttractorError::ConfigOutOfRange { field: f, .. }) => assert_eq!(f, field),
            other => panic!("{field}: {other:?}"),
        }
    }
}

#[test]
fn the_explorers_activity_leads_a_changing_activity_and_equals_a_steady_one() {
    // Without a lead (or without habituation) the explorer gets the activity bit for bit.
    let mut off = Habituation::<4>::off();
    let mut none = Habituation::<4>::new(HABIT).unwrap();
    for a in [0.3, 0.9, f32::NAN, 1.5, -0.2] {
        assert_eq!(off.explorer_activity(a, 1.0 / 30.0).to_bits(), a.to_bits());
        assert_eq!(none.explorer_activity(a, 1.0 / 30.0).to_bits(), a.to_bits());
    }
    let mut h = Habituation::<4>::new(HabituationConfig {
        lead_s: 0.5,
        ..HABIT
    })
    .unwrap();
    let dt = 1.0 / 30.0;
    // A steady activity drives the explorer at that activity.
    for _ in 0..90 {
        assert!((h.explorer_activity(0.3, dt) - 0.3).abs() < 1e-6);
    }
    // Rising by 0.3 a second (a posture relaxing as the camera shows the view): the drive
    // runs ahead by about lead_s * 0.3 = 0.15 once the slow average has caught the slope.
    let mut a = 0.3;
    let mut drive = 0.0;
    for _ in 0..30 {
        a += 0.3 * dt;
        drive = h.explorer_activity(a, dt);
    }
    let ahead = drive - a;
    let expected = 0.15 * (1.0 - libm::expf(-1.0 / 0.5));
    assert!((ahead - expected).abs() < 0.01, "{ahead} vs {expected}");
    // A drop (the phase ended, the posture worsens) drives it below the activity, to 0 at
    // once for a drop larger than the activity itself.
    let d = h.explorer_activity(0.2, dt);
    assert_eq!(d, 0.0, "{d}");
    // ... and it settles back on the activity within a few lead times.
    for _ in 0..150 {
        drive = h.explorer_activity(0.2, dt);
    }
    assert!((drive - 0.2).abs() < 1e-3, "{drive}");
    // NaN passes through (the explorer counts it as 0) and does not poison the average.
    assert!(h.explorer_activity(f32::NAN, dt).is_nan());
    assert!((h.explorer_activity(0.2, dt) - 0.2).abs() < 1e-3);
    // A reset forgets the average: the next activity is taken as steady.
    h.reset();
    assert_eq!(h.explorer_activity(0.8, dt), 0.8);
}

#[test]
fn a_shown_poor_well_tires_a_good_or_unseen_one_does_not_and_fatigue_recovers() {
    let p = Potential::<4>::new(&[W1, W2]).unwrap();
    let mut h = Habituation::<4>::new(HABIT).unwrap();
    // A good view at W1's centre for 3 s: no fatigue anywhere.
    for _ in 0..90 {
        h.observe(&p, Some(W1.center), 0.8, 1.0 / 30.0);
    }
    assert_eq!(h.fatigue(), &[0.0; 4]);
    // A poor view (activity 0.15) at W1's centre: W1 tires as the closed form says, W2 (far
    // away: membership ~0) does not, nor do the unused slots.
    for _ in 0..30 {
        h.observe(&p, Some(W1.center), 0.15, 1.0 / 30.0);
    }
    let grow = (1.0 - 0.15 / 0.6) / 1.5;
    let rate = grow + 1.0 / 8.0;
    let expected = grow / rate * (1.0 - libm::expf(-rate));
    let f = *h.fatigue();
    assert!((f[0] - expected).abs() < 1e-3, "{f:?} vs {expected}");
    assert!(f[1] < 1e-6 && f[2] == 0.0 && f[3] == 0.0, "{f:?}");
    assert!((h.scales()[0] - (1.0 - f[0])).abs() < 1e-7);
    // Long poor exposure settles where growth and recovery balance, g / (g + r)...
    for _ in 0..3000 {
        h.observe(&p, Some(W1.center), 0.0, 1.0 / 30.0);
    }
    let balance = (1.0 / 1.5) / (1.0 / 1.5 + 1.0 / 8.0);
    let held = h.fatigue()[0];
    assert!((held - balance).abs() < 1e-4, "{held} vs {balance}");
    // ... and a faster fatigue is capped at max_fatigue.
    let mut fast = Habituation::<4>::new(HabituationConfig {
        fatigue_s: 0.1,
        ..HABIT
    })
    .unwrap();
    for _ in 0..300 {
        fast.observe(&p, Some(W1.center), 0.0, 1.0 / 30.0);
    }
    assert_eq!(fast.fatigue()[0], 0.9);
    // No tip: it only recovers, with recover_s.
    for _ in 0..240 {
        h.observe(&p, None, 0.0, 1.0 / 30.0);
    }
    let after = h.fatigue()[0];
    assert!((after - held * libm::expf(-1.0)).abs() < 1e-3, "{after}");
    // Garbage in: NaN time and activity, a non-finite view, a huge gap: bounded, finite.
    h.observe(&p, Some([f32::NAN, 0.0, 0.0]), f32::NAN, f32::NAN);
    h.observe(&p, Some(W1.center), -3.0, 1.0e9);
    assert!(h.fatigue().iter().all(|v| (0.0..=0.9).contains(v)));
    h.reset();
    assert_eq!(h.fatigue(), &[0.0; 4]);
}

/// 64 small steps a frame with noise: the habituation tests' explorer, near-continuous.
const FINE_STEPS: ExplorerConfig = ExplorerConfig {
    sigma: [3.0, 3.0, 0.5],
    dt: 1.0,
    steps_per_frame: 64,
    max_step: 20.0,
    ..ExplorerConfig::DEFAULT_EYE
};

#[test]
fn without_habituation_the_scaled_step_is_the_plain_step_bit_for_bit() {
    let p = Potential::<4>::new(&[W1, W2]).unwrap();
    let cfg = FINE_STEPS;
    let mut off = Habituation::<4>::off();
    let mut good = Habituation::<4>::new(HABIT).unwrap();
    let mut plain = Explorer::new(cfg, W1.center).unwrap();
    let mut scaled = plain.clone();
    let mut scaled_good = plain.clone();
    let (mut r1, mut r2, mut r3) = (rng(5), rng(5), rng(5));
    for i in 0..300 {
        let a = 0.6 + 0.4 * (i % 7) as f32 / 7.0;
        let x = plain.state();
        off.observe(&p, Some(x), 0.0, 1.0 / 30.0);
        // A good view never tires: the habituated explorer is the plain one too.
        good.observe(&p, Some(x), a, 1.0 / 30.0);
        let s1 = plain.step(&p, a, &mut r1);
        let s2 = scaled.step_scaled(&p, &off.scales(), a, &mut r2);
        let s3 = scaled_good.step_scaled(&p, &good.scales(), a, &mut r3);
        assert_eq!(s1.map(f32::to_bits), s2.map(f32::to_bits), "frame {i}");
        assert_eq!(s1.map(f32::to_bits), s3.map(f32::to_bits), "frame {i}");
    }
}

#[test]
fn a_scale_above_one_deepens_the_well_up_to_the_largest_expected_depth() {
    let deeper = Well {
        depth: 2.0 * W1.depth,
        ..W1
    };
    let cfg = FINE_STEPS;
    let p = Potential::<4>::new(&[W1]).unwrap();
    let p_deeper = Potential::<4>::new(&[deeper]).unwrap();
    let start = [W1.center[0] + 20.0, W1.center[1], W1.center[2]];
    let mut doubled = Explorer::new(cfg, start).unwrap();
    let mut by_scale = doubled.clone();
    let mut beyond = doubled.clone();
    let (mut r1, mut r2, mut r3) = (rng(9), rng(9), rng(9));
    for i in 0..60 {
        let a = doubled.step(&p_deeper, 0.4, &mut r1);
        let b = by_scale.step_scaled(&p, &[2.0; 4], 0.4, &mut r2);
        // Beyond MAX_EXPECTED_DEPTH a scale is clamped to it.
        let c = beyond.step_scaled(&p, &[7.0; 4], 0.4, &mut r3);
        for k in 0..3 {
            assert!((a[k] - b[k]).abs() < 1e-3, "frame {i}: {a:?} vs {b:?}");
        }
        assert_eq!(b.map(f32::to_bits), c.map(f32::to_bits), "frame {i}");
    }
}

/// Frames until the view, started in well A of two learned-like wells and shown by the camera
/// wherever it is (the holder follows at once) at a poor activity, first lies within one
/// width of B; at most `limit`.
fn frames_to_other_well(habituate: bool, seed: u64, limit: u32) -> u32 {
    let a = Well::new([100.0, 120.0, 20.0], 125.0, [25.0, 25.0, 16.0]);
    let b = Well {
        center: [220.0, 120.0, 20.0],
        ..a
    };
    let p = Potential::<2>::new(&[a, b]).unwrap();
    let cfg = qvga_scene();
    let mut e = Explorer::new(cfg, a.center).unwrap();
    let mut h = if habituate {
        Habituation::<2>::new(HabituationConfig {
            fatigue_s: 0.5,
            ..HABIT
        })
        .unwrap()
    } else {
        Habituation::<2>::off()
    };
    let mut r = rng(seed);
    for frame in 0..limit {
        let x = e.state();
        if (x[0] - b.center[0]).hypot(x[1] - b.center[1]) < b.width[0] {
            return frame;
        }
        h.observe(&p, Some(x), 0.3, 1.0 / 30.0);
        e.step_scaled(&p, &h.scales(), 0.3, &mut r);
    }
    limit
}

#[test]
fn a_habituated_poor_well_lets_the_view_go_to_another_sooner() {
    let (mut plain, mut habit) = (0u32, 0u32);
    for seed in 0..24 {
        plain += frames_to_other_well(false, seed, 3000);
        habit += frames_to_other_well(true, seed, 3000);
    }
    std::println!("mean frames to the other well: plain {plain} / 24, habituated {habit} / 24");
    assert!(habit * 3 < plain * 2, "plain {plain}, habituated {habit}");
}

/// W1, W2 and a third well `w3` like W1 elsewhere, and their potential.
fn three_wells() -> (Potential<4>, Well) {
    let w3 = Well {
        center: [500.0, 800.0, 50.0],
        ..W1
    };
    (Potential::<4>::new(&[W1, W2, w3]).unwrap(), w3)
}

/// [`HABIT`] with the successor table `next` and unexpected wells a quarter as deep.
fn expecting(next: [[f32; MAX_WELLS]; MAX_WELLS]) -> HabituationConfig {
    HabituationConfig {
        unexpected_depth: 0.25,
        next,
        ..HABIT
    }
}

#[test]
fn after_a_good_view_the_expected_next_well_keeps_its_depth_and_the_others_are_shallow() {
    let (p, w3) = three_wells();
    let mut next = [[0.0; MAX_WELLS]; MAX_WELLS];
    next[0][1] = 0.8;
    next[0][2] = 0.2;
    let cfg = expecting(next);
    let mut h = Habituation::<4>::new(cfg).unwrap();
    // Nothing good seen yet: no expectation.
    h.observe(&p, Some(W1.center), 0.3, 1.0 / 30.0);
    assert_eq!(h.last_good(), None);
    let s = h.scales();
    assert_eq!((s[1], s[2]), (1.0, 1.0));
    // A good view in W1: W2 (usual successor) keeps its depth, w3 gets u + (1 - u) 0.2 / 0.8.
    h.observe(&p, Some(W1.center), 0.9, 1.0 / 30.0);
    assert_eq!(h.last_good(), Some(0));
    let s = h.scales();
    assert!(
        (s[1] - 1.0).abs() < 1e-6 && (s[2] - (0.25 + 0.75 * 0.25)).abs() < 1e-6,
        "{s:?}"
    );
    assert!((s[0] - (1.0 - h.fatigue()[0])).abs() < 1e-7);
    // A good view far from every well changes nothing; one in w3 makes it the last good.
    h.observe(&p, Some([5000.0, 5000.0, 0.0]), 0.9, 1.0 / 30.0);
    assert_eq!(h.last_good(), Some(0));
    h.observe(&p, Some(w3.center), 0.9, 1.0 / 30.0);
    assert_eq!(h.last_good(), Some(2));
    // Its row is empty: no expectation.
    let s = h.scales();
    assert_eq!((s[0] > 0.98, s[1]), (true, 1.0));
    // With expected_depth 1.5 the usual successor is deepened to 1.5 and the scales between
    // u and it keep their proportion: w3 gets u + (1.5 - u) 0.2 / 0.8.
    let mut deep = Habituation::<4>::new(HabituationConfig {
        expected_depth: 1.5,
        ..cfg
    })
    .unwrap();
    deep.observe(&p, Some(W1.center), 0.9, 1.0 / 30.0);
    let s = deep.scales();
    assert!(
        (s[1] - 1.5).abs() < 1e-6 && (s[2] - (0.25 + 1.25 * 0.25)).abs() < 1e-6,
        "{s:?}"
    );
}

#[test]
fn an_expected_well_shown_and_found_poor_passes_the_expectation_to_its_own_successor() {
    let (p, _) = three_wells();
    // The recorded order: W1 -> W2 -> w3 -> W1.
    let mut next = [[0.0; MAX_WELLS]; MAX_WELLS];
    next[0][1] = 0.9;
    next[0][2] = 0.1;
    next[1][2] = 0.9;
    next[1][0] = 0.1;
    next[2][0] = 1.0;
    let cfg = expecting(next);
    let mut h = Habituation::<4>::new(cfg).unwrap();
    let dt = 1.0 / 30.0;
    h.observe(&p, Some(W1.center), 0.9, dt);
    let expected_w2 = h.scales();
    assert!(
        expected_w2[1] > 0.99 && expected_w2[2] < 0.35,
        "{expected_w2:?}"
    );
    // The view is poor while the camera still shows W1 (the phase ended there): the
    // expectation stays on W2.
    for _ in 0..60 {
        h.observe(&p, Some(W1.center), 0.2, dt);
    }
    let s = h.scales();
    assert!((s[1] - (1.0 - h.fatigue()[1])).abs() < 1e-6, "{s:?}");
    assert!((s[2] - expected_w2[2]).abs() < 1e-6, "{s:?}");
    // The camera shows W2 and the posture finds it poor for 3 s: W2 was not the phase, so
    // the expectation goes on to W2's successor w3, never back to W1 (whose own fatigue
    // frees it).
    for _ in 0..90 {
        h.observe(&p, Some(W2.center), 0.2, dt);
    }
    let s = h.scales();
    let e2 = s[1] / (1.0 - h.fatigue()[1]);
    let e3 = s[2] / (1.0 - h.fatigue()[2]);
    // W2's weight leaves at its fatigue's rate, (1 - 0.2 / 0.6) / 1.5 per second.
    let left = 0.9 * libm::expf(-3.0 * (1.0 - 0.2 / 0.6) / 1.5);
    let want = 0.25 + 0.75 * left / (0.1 + 0.9 - left);
    assert!(
        e3 > 0.99 && (e2 - want).abs() < 2e-3 && e2 < 0.5,
        "expectation W2 {e2} (want {want}), w3 {e3}"
    );
    assert!((s[0] - (1.0 - h.fatigue()[0])).abs() < 1e-6, "{s:?}");
    // A good view anywhere starts from that well's row again.
    h.observe(&p, Some(W2.center), 0.9, dt);
    assert_eq!(h.last_good(), Some(1));
    let s = h.scales();
    let e1 = s[0] / (1.0 - h.fatigue()[0]);
    let e3 = s[2] / (1.0 - h.fatigue()[2]);
    assert!(
        e3 > 0.99 && (e1 - (0.25 + 0.75 * 0.1 / 0.9)).abs() < 1e-4,
        "{e1} {e3}"
    );
}

/// Frames that 24 views freed at a poor activity from well A (last good there), between B and
/// C at the same distance, spend in B and in C over their first 10 s. The camera follows the
/// view at once.
fn frames_in_b_and_c(expect_b: bool) -> (u32, u32) {
    let a = Well::new([160.0, 60.0, 20.0], 125.0, [25.0, 25.0, 16.0]);
    let b = Well {
        center: [100.0, 160.0, 20.0],
        ..a
    };
    let c = Well {
        center: [220.0, 160.0, 20.0],
        ..a
    };
    let p = Potential::<3>::new(&[a, b, c]).unwrap();
    let cfg = qvga_scene();
    let mut next = [[0.0; MAX_WELLS]; MAX_WELLS];
    next[0][1] = 0.9;
    next[0][2] = 0.1;
    let hc = HabituationConfig {
        unexpected_depth: if expect_b { 0.3 } else { 1.0 },
        next,
        ..HABIT
    };
    let (mut in_b, mut in_c) = (0, 0);
    for seed in 0..24 {
        let mut e = Explorer::new(cfg, a.center).unwrap();
        let mut h = Habituation::<3>::new(hc).unwrap();
        h.observe(&p, Some(a.center), 0.9, 1.0 / 30.0);
        let mut r = rng(seed);
        for _ in 0..300 {
            let x = e.state();
            match p.strongest_well(x) {
                Some((1, m)) if m >= 0.5 => in_b += 1,
                Some((2, m)) if m >= 0.5 => in_c += 1,
                _ => {}
            }
            h.observe(&p, Some(x), 0.3, 1.0 / 30.0);
            e.step_scaled(&p, &h.scales(), 0.3, &mut r);
        }
    }
    (in_b, in_c)
}

#[test]
fn a_freed_view_stays_longer_in_the_expected_next_well() {
    let (pb, pc) = frames_in_b_and_c(false);
    let (eb, ec) = frames_in_b_and_c(true);
    std::println!("frames in B / C: no expectation {pb} / {pc}, expecting B {eb} / {ec}");
    // Symmetric wells without expectation: within a third of each other.
    assert!(pb * 3 < pc * 4 && pc * 3 < pb * 4, "{pb} / {pc}");
    assert!(eb > 2 * ec, "{eb} / {ec}");
}

/// The explorer of the habituation and transition tests: a 320 x 240 image, noise strong
/// enough to leave a 125-deep well within a few hundred frames at low activity.
fn qvga_scene() -> ExplorerConfig {
    ExplorerConfig {
        dt: 1.0,
        steps_per_frame: 64,
        sigma: [3.95, 3.95, 0.1],
        max_step: 25.0,
        bounds: Bounds::new(320.0, 240.0, 40.0),
        margin: 0.1,
    }
}
