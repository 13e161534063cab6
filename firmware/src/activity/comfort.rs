//! The posture's comfort: RULA-like band tables per joint, read piecewise linearly, and the
//! comfort of one posture sample.

use super::*;

/// Per joint: the table and whether it is read on the absolute angle.
pub(crate) const TABLES: [(Table, bool); JOINTS] = [
    // Neck: 1 for 0..10 deg flexion, 2 for 10..20, 3 beyond 20, 4 in extension.
    (
        &[
            (-20.0, 4.0),
            (0.0, 1.0),
            (10.0, 1.0),
            (20.0, 2.0),
            (30.0, 3.0),
        ],
        false,
    ),
    // Neck twist: the RULA +1 adjustment, reached at 45 deg.
    (&[(0.0, 0.0), (10.0, 0.0), (45.0, 1.0)], true),
    // Trunk: 1 upright, 2 for 0..20 deg, 3 for 20..60, 4 beyond 60; extension 2.
    (
        &[
            (-15.0, 2.0),
            (0.0, 1.0),
            (5.0, 1.0),
            (20.0, 2.0),
            (60.0, 3.0),
            (90.0, 4.0),
        ],
        false,
    ),
    // Upper arm: 1 below 20 deg, 2 for 20..45, 3 for 45..90, 4 beyond 90.
    (
        &[
            (0.0, 1.0),
            (20.0, 1.0),
            (45.0, 2.0),
            (90.0, 3.0),
            (120.0, 4.0),
        ],
        true,
    ),
    // Lower arm: 1 for 60..100 deg flexion, 2 outside.
    (
        &[(30.0, 2.0), (60.0, 1.0), (100.0, 1.0), (130.0, 2.0)],
        false,
    ),
    // Wrist: 1 neutral, 2 up to 15 deg, 3 beyond.
    (&[(0.0, 1.0), (5.0, 1.0), (15.0, 2.0), (30.0, 3.0)], true),
];

/// The table's value at `a` (linear between breakpoints, clamped outside).
pub(crate) fn interpolate(table: Table, a: f32) -> f32 {
    let (Some(&(a0, s0)), Some(&(an, sn))) = (table.first(), table.last()) else {
        return 0.0;
    };
    if a <= a0 {
        return s0;
    }
    if a >= an {
        return sn;
    }
    for pair in table.windows(2) {
        if let [(xa, ya), (xb, yb)] = *pair
            && a <= xb
        {
            let t = if xb > xa { (a - xa) / (xb - xa) } else { 1.0 };
            return ya + t * (yb - ya);
        }
    }
    sn
}

/// The discomfort of joint `j` at `angle` degrees, normalised to `[0, 1]`.
pub fn joint_discomfort(j: usize, angle: f32) -> f32 {
    let Some(&(table, symmetric)) = TABLES.get(j) else {
        return 0.0;
    };
    let a = if symmetric { libm::fabsf(angle) } else { angle };
    let (lo, hi) = table
        .iter()
        .fold((f32::INFINITY, f32::NEG_INFINITY), |(lo, hi), &(_, s)| {
            (lo.min(s), hi.max(s))
        });
    if hi <= lo || !a.is_finite() {
        return 0.0;
    }
    ((interpolate(table, a) - lo) / (hi - lo)).clamp(0.0, 1.0)
}

/// Posture comfort of a sample: `(score, usable joints, any invalid reading)`; `None` score
/// when no joint is usable.
pub(crate) fn posture_comfort(sample: &PostureSample) -> (Option<f32>, usize, bool) {
    let mut sum = 0.0f32;
    let mut worst = 0.0f32;
    let mut n = 0usize;
    let mut invalid = false;
    for (j, &a) in sample.angles_deg.iter().enumerate() {
        if sample.valid & (1 << j) == 0 {
            continue;
        }
        if !(a.is_finite() && libm::fabsf(a) <= MAX_ANGLE_DEG) {
            invalid = true;
            continue;
        }
        let d = joint_discomfort(j, a);
        sum += d;
        worst = worst.max(d);
        n += 1;
    }
    if n == 0 {
        return (None, 0, invalid);
    }
    let discomfort = 0.5 * (sum / n as f32) + 0.5 * worst;
    (Some((1.0 - discomfort).clamp(0.0, 1.0)), n, invalid)
}
