//! The potential fitter's tests: wells found by BIC, merged, widened and weighed by visits.

use super::*;
use crate::fit_potential::Component;

#[test]
fn the_expected_depth_is_capped_where_the_firmware_would_refuse_it() {
    use autoscope_firmware::attractor::{ExplorerConfig, Potential};
    let well = |depth: f32, s_d: f32| Well {
        center: [50.0, 50.0, 10.0],
        depth,
        width: [20.0, 20.0, s_d],
    };
    let firmware_accepts = |wells: &[Well], scale: f32| {
        // dt 1, as derive writes it.
        ExplorerConfig {
            dt: 1.0,
            ..ExplorerConfig::DEFAULT_EYE
        }
        .check_stability_deepened(&Potential::<MAX_WELLS>::new(wells).unwrap(), scale)
        .is_ok()
    };
    // Soft wells keep what was asked.
    let soft = [well(40.0, 20.0)];
    assert_eq!(stable_expected_depth(&soft, 1.0, 2.0), 2.0);
    // Stiffness 0.8: capped at 1.25, which the firmware accepts, and no lower than needed.
    let stiff = [well(40.0, 20.0), well(80.0, 10.0)];
    let e = stable_expected_depth(&stiff, 1.0, 2.0);
    assert!((e - 1.25).abs() < 1e-5, "{e}");
    assert!(firmware_accepts(&stiff, e));
    assert!(!firmware_accepts(&stiff, 1.26));
    // A derived disparity width (sqrt(2 D)) sits on the bound whatever the rounding.
    for depth in [1.7f32, 33.3, 117.24911, 250.01] {
        let mut w = [well(depth, (2.0 * f64::from(depth)).sqrt() as f32)];
        w[0].width[..2].fill(40.0);
        let e = stable_expected_depth(&w, 1.0, 2.0);
        assert!(e > 1.999 && firmware_accepts(&w, e), "{depth}: {e}");
    }
    // Never below 1 (the unscaled check is derive's own).
    assert_eq!(stable_expected_depth(&[well(80.0, 5.0)], 1.0, 2.0), 1.0);
}

fn gauss_cloud(centres: &[([f64; 3], [f64; 3], usize)]) -> Vec<[f64; 3]> {
    // Box-Muller on the test kit's seeded generator.
    use autoscope_testkit::Draw;
    let mut rng = autoscope_testkit::seeded(0x9E37_79B9, 1);
    let mut normal = || {
        let (u1, u2) = (1.0 - rng.unit(), rng.unit());
        (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
    };
    let mut out = Vec::new();
    for &(c, s, n) in centres {
        for _ in 0..n {
            out.push([
                c[0] + s[0] * normal(),
                c[1] + s[1] * normal(),
                c[2] + s[2] * normal(),
            ]);
        }
    }
    out
}

#[test]
fn bic_finds_three_separated_clusters() {
    let data = gauss_cloud(&[
        ([100.0, 150.0, 16.0], [8.0, 8.0, 0.8], 343),
        ([210.0, 80.0, 23.0], [8.0, 8.0, 0.8], 343),
        ([210.0, 160.0, 19.0], [8.0, 8.0, 0.8], 343),
    ]);
    let (m, rows) = select_mixture(&data, 6, 1);
    assert_eq!(m.components.len(), 3, "{rows:?}");
    let (wells, params) = derive(&m, &Derivation::default()).unwrap();
    assert_eq!(wells.len(), 3);
    let mut xs: Vec<f32> = wells.iter().map(|w| w.center[0]).collect();
    xs.sort_by(f32::total_cmp);
    assert!(
        (xs[0] - 100.0).abs() < 2.0 && (xs[2] - 210.0).abs() < 2.0,
        "{xs:?}"
    );
    // Equal clusters: equal depths, the heaviest at the designed stiffness and barrier.
    let d0 = f64::from(wells[0].depth);
    let s = f64::from(wells[0].width[0]);
    assert!((d0 / (s * s) - 0.2).abs() < 0.04, "{d0} {s}");
    let sigma = f64::from(params.sigma[0]);
    let deepest = wells.iter().map(|w| f64::from(w.depth)).fold(0.0, f64::max);
    assert!((2.0 * deepest / (sigma * sigma) - 16.0).abs() < 0.1);
    assert_eq!(params.steps_per_frame, 64);
    for w in &wells {
        assert!((f64::from(w.depth) - d0).abs() < 0.25 * d0, "{wells:?}");
    }
}

/// A component of weight `weight` at `x` on one row, 8 px wide.
fn on_x(weight: f64, x: f64) -> Component {
    Component {
        weight,
        mean: [x, 100.0, 20.0],
        var: [64.0, 64.0, 1.0],
    }
}

/// A converged mixture of `components`.
fn fitted(components: Vec<Component>) -> Mixture {
    Mixture {
        components,
        log_likelihood: 0.0,
        iterations: 1,
        converged: true,
    }
}

#[test]
fn components_of_one_mode_become_one_well() {
    let m = fitted(vec![on_x(0.3, 50.0), on_x(0.2, 62.0), on_x(0.5, 150.0)]);
    let recorded = Derivation {
        basin: 0.0,
        ..Derivation::default()
    };
    let (wells, _) = derive(&m, &recorded).unwrap();
    assert_eq!(wells.len(), 2, "{wells:?}");
    let left = wells.iter().find(|w| w.center[0] < 100.0).unwrap();
    assert!((left.center[0] - 54.8).abs() < 1e-3, "{left:?}");
    // 0.6 * (64 + 50^2) + 0.4 * (64 + 62^2) - 54.8^2 = 98.56: the spread of both.
    assert!((f64::from(left.width[0]) - 98.56f64.sqrt()).abs() < 1e-3);
}

#[test]
fn narrow_wells_are_widened_until_their_basins_meet() {
    // Three phases' views, each spread 6 px, 80 to 120 px apart.
    let comp = |x: f64, y: f64| Component {
        weight: 1.0 / 3.0,
        mean: [x, y, 20.0],
        var: [36.0, 36.0, 1.0],
    };
    let m = fitted(vec![
        comp(100.0, 100.0),
        comp(180.0, 100.0),
        comp(180.0, 220.0),
    ]);
    let (wells, params) = derive(&m, &Derivation::default()).unwrap();
    let (narrow, narrow_params) = derive(
        &m,
        &Derivation {
            basin: 0.0,
            ..Derivation::default()
        },
    )
    .unwrap();
    // A quarter of the distance to the nearest neighbour (80, 80 and 120 px), x and y.
    for ((w, n), want) in wells.iter().zip(&narrow).zip([20.0, 20.0, 30.0]) {
        assert!((f64::from(w.width[0]) - want).abs() < 1e-3, "{w:?}");
        assert!((f64::from(w.width[1]) - want).abs() < 1e-3, "{w:?}");
        assert!((f64::from(n.width[0]) - 6.0).abs() < 1e-3, "{n:?}");
        assert_eq!(w.center, n.center);
    }
    // The same barrier and stiffness: the noise scales with the width.
    let ratio = params.sigma[0] / narrow_params.sigma[0];
    assert!((ratio - 20.0 / 6.0).abs() < 1e-3, "{ratio}");
    assert!((params.sigma[2] - narrow_params.sigma[2]).abs() < 1e-6);
}

#[test]
fn a_rarer_view_is_a_shallower_well_and_a_stray_one_none() {
    let m = fitted(vec![on_x(0.7, 50.0), on_x(0.29, 150.0), on_x(0.01, 250.0)]);
    let (wells, _) = derive(&m, &Derivation::default()).unwrap();
    assert_eq!(wells.len(), 2, "the 1 % component is dropped");
    assert!(wells[1].depth < wells[0].depth);
    // Barrier ratio follows the density ratio: ln(0.29 / 0.7) less in units of sigma^2/2.
    let beta1 = 16.0 * f64::from(wells[1].depth) / f64::from(wells[0].depth);
    assert!(
        (beta1 - (16.0 + (0.29f64 / 0.7).ln())).abs() < 1e-3,
        "{beta1}"
    );
    let none = fitted(vec![on_x(0.01, 50.0)]);
    assert!(derive(&none, &Derivation::default()).is_err());
}

#[test]
fn the_wells_order_is_counted_from_visits_of_good_views() {
    let well = |x: f32| Well {
        center: [x, 100.0, 20.0],
        depth: 100.0,
        width: [20.0, 20.0, 10.0],
    };
    let wells = [well(50.0), well(150.0), well(250.0)];
    let at = |w: usize, n: usize, a: f64| vec![([50.0 + 100.0 * w as f64, 100.0, 20.0], a); n];
    // Session one: 0 -> 1 -> 2 -> 0, with poor views and a pass-through of well 2 that is
    // too short to be a visit (between 0 and 1) and poor views inside the visit of 1.
    let mut one = Vec::new();
    one.extend(at(0, 40, 0.8));
    one.extend(at(2, 10, 0.8));
    one.extend(at(1, 20, 0.8));
    one.extend(at(1, 15, 0.2));
    one.extend(at(1, 20, 0.8));
    one.extend(at(2, 60, 0.3));
    one.extend(at(2, 35, 0.9));
    one.extend(at(0, 31, 0.7));
    // Session two, 1 -> 2: its start is not linked to session one's end.
    let mut two = at(1, 30, 0.8);
    two.extend(at(2, 30, 0.8));
    let next = transitions(&[one, two], &wells, 0.6);
    // Counts: 0->1 once, 1->2 twice, 2->0 once; each row smoothed by 1/2 per other well.
    let close = |a: f32, b: f64| (f64::from(a) - b).abs() < 1e-6;
    assert!(
        close(next[0][1], 1.5 / 2.0) && close(next[0][2], 0.5 / 2.0),
        "{next:?}"
    );
    assert!(
        close(next[1][2], 2.5 / 3.0) && close(next[1][0], 0.5 / 3.0),
        "{next:?}"
    );
    assert!(
        close(next[2][0], 1.5 / 2.0) && close(next[2][1], 0.5 / 2.0),
        "{next:?}"
    );
    assert!((0..3).all(|i| next[i][i] == 0.0));
    assert!(next.iter().skip(3).all(|r| r.iter().all(|&p| p == 0.0)));
    // No activity above the threshold: nothing learned, no expectation.
    let none = transitions(&[at(0, 100, 0.5)], &wells, 0.6);
    assert!(none.iter().all(|r| r.iter().all(|&p| p == 0.0)));
}
