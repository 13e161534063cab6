//! The activity estimator's tests: posture scores (RULA bands), the depth band, the centring zone, stale and missing samples.

extern crate std;
use super::*;
use std::string::ToString;

const NEUTRAL: [f32; JOINTS] = [5.0, 0.0, 2.0, 10.0, 80.0, 0.0];
const AWKWARD: [f32; JOINTS] = [-25.0, 50.0, 95.0, 125.0, 140.0, 30.0];
const VIEW: ViewGeometry = ViewGeometry::DEFAULT_EYE;
const GOOD_TIP: TipObservation = TipObservation {
    x: 480.0,
    y: 540.0,
    d: 48.0,
    confidence: 1.0,
};

fn sample(t: u64, angles: [f32; JOINTS]) -> PostureSample {
    PostureSample {
        timestamp_us: t,
        angles_deg: angles,
        valid: PostureSample::ALL_VALID,
    }
}

fn unsmoothed() -> ActivityEstimator {
    ActivityEstimator::new(ActivityConfig {
        smoothing_tau_us: 0,
        ..ActivityConfig::DEFAULT
    })
    .unwrap()
}

#[test]
fn good_view_scores_one() {
    let mut e = unsmoothed();
    let r = e.update(1_000, Some(&sample(1_000, NEUTRAL)), Some(&GOOD_TIP), VIEW);
    assert_eq!(r.posture_score, 1.0);
    assert_eq!(r.depth_score, 1.0);
    assert_eq!(r.tracking_score, 1.0);
    assert_eq!(r.activity, 1.0);
    assert!(r.flags.is_clean(), "{:?}", r.flags);
}

#[test]
fn awkward_posture_lowers_activity() {
    let mut e = unsmoothed();
    let r = e.update(1_000, Some(&sample(1_000, AWKWARD)), Some(&GOOD_TIP), VIEW);
    assert_eq!(r.posture_score, 0.0, "every joint at its worst band");
    assert_eq!(r.activity, 0.0);
    // Each joint moved alone from neutral towards its bad side raises the discomfort.
    for j in 0..JOINTS {
        let mut prev = -1.0;
        for step in 0..=20 {
            let a = NEUTRAL[j] + (AWKWARD[j] - NEUTRAL[j]) * step as f32 / 20.0;
            let d = joint_discomfort(j, a);
            assert!(d >= prev, "joint {j} not monotone at {a}");
            prev = d;
        }
        assert!(prev > 0.9, "joint {j} at {} scores {prev}", AWKWARD[j]);
    }
}

#[test]
fn rula_bands() {
    // Neck 15 deg flexion is halfway between RULA 1 and 2: (1.5 - 1) / 3.
    assert!((joint_discomfort(NECK_FLEXION, 15.0) - 0.5 / 3.0).abs() < 1e-6);
    assert_eq!(joint_discomfort(NECK_FLEXION, -20.0), 1.0);
    assert_eq!(joint_discomfort(ELBOW_FLEXION, 80.0), 0.0);
    assert_eq!(joint_discomfort(ELBOW_FLEXION, 10.0), 1.0);
    assert_eq!(
        joint_discomfort(WRIST_FLEXION, -15.0),
        joint_discomfort(WRIST_FLEXION, 15.0)
    );
    assert_eq!(joint_discomfort(7, 15.0), 0.0);
    assert_eq!(joint_discomfort(WRIST_FLEXION, f32::NAN), 0.0);
}

#[test]
fn depth_band_and_falloff() {
    let e = unsmoothed();
    assert_eq!(e.depth_score(36.0), 1.0);
    assert_eq!(e.depth_score(60.0), 1.0);
    let one_sd = e.depth_score(72.0);
    assert!((one_sd - libm::expf(-0.5)).abs() < 1e-6);
    assert!((e.depth_score(24.0) - one_sd).abs() < 1e-6);
    assert!(e.depth_score(0.0) < 0.02);
    assert_eq!(e.depth_score(f32::NAN), 0.0);
    assert_eq!(e.depth_score(f32::INFINITY), 0.0);
}

#[test]
fn centring_zone() {
    let e = unsmoothed();
    assert_eq!(e.centring(480.0, 540.0, &VIEW), 1.0);
    assert_eq!(e.centring(480.0 + 240.0, 540.0, &VIEW), 1.0);
    assert!((e.centring(480.0 + 360.0, 540.0, &VIEW) - 0.5).abs() < 1e-6);
    assert_eq!(e.centring(960.0, 540.0, &VIEW), 0.0);
    assert_eq!(e.centring(-100.0, 540.0, &VIEW), 0.0);
    assert_eq!(e.centring(f32::NAN, 540.0, &VIEW), 0.0);
    let tiny = ViewGeometry {
        width: f32::MIN_POSITIVE,
        ..VIEW
    };
    assert_eq!(e.centring(1e30, 540.0, &tiny), 0.0);
}

#[test]
fn missing_and_stale_posture_fall_back() {
    let mut e = unsmoothed();
    let r = e.update(0, None, Some(&GOOD_TIP), VIEW);
    assert!(
        r.flags
            .contains(ActivityFlags::SENSOR_MISSING | ActivityFlags::POSTURE_FALLBACK)
    );
    assert_eq!(r.posture_score, 0.5);
    // Geometric mean of 0.5, 1, 1.
    assert!((r.activity - libm::powf(0.5, 1.0 / 3.0)).abs() < 1e-6);
    // A sample is held across frames without a new one...
    e.update(
        10_000,
        Some(&sample(10_000, NEUTRAL)),
        Some(&GOOD_TIP),
        VIEW,
    );
    let r = e.update(200_000, None, Some(&GOOD_TIP), VIEW);
    assert!(r.flags.is_clean());
    assert_eq!(r.posture_score, 1.0);
    // ...until it is older than the timeout.
    let r = e.update(210_001, None, Some(&GOOD_TIP), VIEW);
    assert!(
        r.flags
            .contains(ActivityFlags::SENSOR_STALE | ActivityFlags::POSTURE_FALLBACK)
    );
    assert!(!r.flags.contains(ActivityFlags::SENSOR_MISSING));
    assert_eq!(r.posture_score, 0.5);
    // An older sample arriving late does not replace the newer one.
    let r = e.update(
        210_002,
        Some(&sample(5_000, AWKWARD)),
        Some(&GOOD_TIP),
        VIEW,
    );
    assert!(r.flags.contains(ActivityFlags::SENSOR_STALE));
}

#[test]
fn invalid_joints_are_ignored_and_flagged() {
    let mut e = unsmoothed();
    let mut angles = NEUTRAL;
    angles[NECK_FLEXION] = f32::NAN;
    angles[TRUNK_FLEXION] = 500.0;
    let r = e.update(0, Some(&sample(0, angles)), Some(&GOOD_TIP), VIEW);
    assert!(
        r.flags
            .contains(ActivityFlags::SENSOR_INVALID | ActivityFlags::POSTURE_PARTIAL)
    );
    assert!(!r.flags.contains(ActivityFlags::POSTURE_FALLBACK));
    assert_eq!(r.posture_score, 1.0);
    // A joint the sensor marks as unmeasured is skipped without SENSOR_INVALID.
    let s = PostureSample {
        valid: 0b11_1110,
        ..sample(1, AWKWARD)
    };
    let r = e.update(1, Some(&s), Some(&GOOD_TIP), VIEW);
    assert!(r.flags.contains(ActivityFlags::POSTURE_PARTIAL));
    assert!(!r.flags.contains(ActivityFlags::SENSOR_INVALID));
    // No usable joint at all: fallback.
    let s = PostureSample {
        angles_deg: [f32::INFINITY; JOINTS],
        ..sample(2, NEUTRAL)
    };
    let r = e.update(2, Some(&s), Some(&GOOD_TIP), VIEW);
    assert!(
        r.flags
            .contains(ActivityFlags::SENSOR_INVALID | ActivityFlags::POSTURE_FALLBACK)
    );
    assert_eq!(r.posture_score, 0.5);
}

#[test]
fn lost_or_invalid_tip_uses_fallback_activity() {
    let mut e = ActivityEstimator::new(ActivityConfig {
        smoothing_tau_us: 0,
        fallback_activity: 0.25,
        ..ActivityConfig::DEFAULT
    })
    .unwrap();
    let p = sample(0, NEUTRAL);
    let r = e.update(0, Some(&p), None, VIEW);
    assert!(r.flags.contains(ActivityFlags::TIP_LOST));
    assert_eq!(
        (r.activity, r.depth_score, r.tracking_score),
        (0.25, 0.0, 0.0)
    );
    for bad in [
        TipObservation {
            x: f32::NAN,
            ..GOOD_TIP
        },
        TipObservation {
            d: f32::INFINITY,
            ..GOOD_TIP
        },
        TipObservation {
            d: -1.0,
            ..GOOD_TIP
        },
        TipObservation {
            d: 129.0,
            ..GOOD_TIP
        },
        TipObservation {
            confidence: f32::NAN,
            ..GOOD_TIP
        },
    ] {
        let r = e.update(1, Some(&p), Some(&bad), VIEW);
        assert!(
            r.flags
                .contains(ActivityFlags::TIP_INVALID | ActivityFlags::TIP_LOST)
        );
        assert_eq!(r.activity, 0.25);
    }
    let bad_view = ViewGeometry {
        width: f32::NAN,
        ..VIEW
    };
    let r = e.update(2, Some(&p), Some(&GOOD_TIP), bad_view);
    assert!(r.flags.contains(ActivityFlags::VIEW_INVALID));
    assert_eq!(r.activity, 0.25);
    // Confidence outside [0, 1] is clamped, not rejected.
    let r = e.update(
        3,
        Some(&p),
        Some(&TipObservation {
            confidence: 7.0,
            ..GOOD_TIP
        }),
        VIEW,
    );
    assert_eq!(r.tracking_score, 1.0);
}

#[test]
fn smoothing_is_first_order() {
    let mut e = ActivityEstimator::new(ActivityConfig::DEFAULT).unwrap();
    let p = sample(0, NEUTRAL);
    let r = e.update(0, Some(&p), None, VIEW);
    assert_eq!(r.activity, 0.0);
    // Step to activity 1; after one time constant (in 10 steps) 1 - 1/e of the way.
    let mut r = r;
    for i in 1..=10u64 {
        let t = i * 50_000;
        r = e.update(t, Some(&sample(t, NEUTRAL)), Some(&GOOD_TIP), VIEW);
        assert_eq!(r.raw_activity, 1.0);
    }
    assert!(
        (r.activity - (1.0 - libm::expf(-1.0))).abs() < 1e-5,
        "{}",
        r.activity
    );
    // Clock going backwards: the value holds.
    let back = e.update(100_000, None, Some(&GOOD_TIP), VIEW);
    assert!(back.flags.contains(ActivityFlags::CLOCK_BACKWARDS));
    assert_eq!(back.activity, r.activity);
    // A long gap converges fully.
    let far = e.update(
        100_000_000,
        Some(&sample(100_000_000, NEUTRAL)),
        Some(&GOOD_TIP),
        VIEW,
    );
    assert_eq!(far.activity, 1.0);
}

#[test]
fn config_validation_names_the_field() {
    let bad = ActivityConfig {
        depth_band: [60.0, 36.0],
        ..ActivityConfig::DEFAULT
    };
    let e = ActivityEstimator::new(bad).unwrap_err();
    assert_eq!(
        e.to_string(),
        "activity config: depth_band[1] = 36 is outside the allowed range [60, 4096]"
    );
    let bad = ActivityConfig {
        weights: [0.0; 3],
        ..ActivityConfig::DEFAULT
    };
    assert!(matches!(
        bad.validate(),
        Err(ActivityError::OutOfRange {
            field: "weights (sum)",
            ..
        })
    ));
    let bad = ActivityConfig {
        depth_falloff: f32::NAN,
        ..ActivityConfig::DEFAULT
    };
    assert!(bad.validate().is_err());
    let bad = ActivityConfig {
        stale_after_us: 0,
        ..ActivityConfig::DEFAULT
    };
    assert!(bad.validate().is_err());
}

#[test]
fn centidegrees() {
    let s = PostureSample::from_centidegrees(7, [1050, -200, 0, 9000, 8000, -1500], 0x3f);
    assert_eq!(s.angles_deg[0], 10.5);
    assert_eq!(s.angles_deg[5], -15.0);
}

proptest::proptest! {
    #![proptest_config(proptest::prelude::ProptestConfig::with_cases(256))]
    #[test]
    fn never_nan(
        angles in proptest::array::uniform6(proptest::num::f32::ANY),
        valid in 0u8..=255,
        ts in 0u64..1_000_000,
        now in 0u64..1_000_000,
        tip in proptest::array::uniform4(proptest::num::f32::ANY),
        has_tip in proptest::bool::ANY,
        view in proptest::array::uniform3(proptest::num::f32::ANY),
    ) {
        let mut e = ActivityEstimator::new(ActivityConfig::DEFAULT).unwrap();
        let s = PostureSample { timestamp_us: ts, angles_deg: angles, valid };
        let t = TipObservation { x: tip[0], y: tip[1], d: tip[2], confidence: tip[3] };
        let v = ViewGeometry { width: view[0], height: view[1], max_disp: view[2] };
        for k in 0..3u64 {
            let r = e.update(now + k * 1000, Some(&s), has_tip.then_some(&t), v);
            for x in [r.activity, r.raw_activity, r.posture_score, r.depth_score, r.tracking_score] {
                proptest::prop_assert!((0.0..=1.0).contains(&x), "{:?}", r);
            }
        }
    }
}
