//! The joints' axes: the range of each joint a limit message allows, and the axis and sign
//! of a motion direction.

use super::*;

pub(crate) fn range_of(l: &Limits) -> [(f64, f64); 3] {
    [
        (f64::from(l.pan_mdeg.0) / 1e3, f64::from(l.pan_mdeg.1) / 1e3),
        (
            f64::from(l.tilt_mdeg.0) / 1e3,
            f64::from(l.tilt_mdeg.1) / 1e3,
        ),
        (
            f64::from(l.insertion_um.0) / 1e3,
            f64::from(l.insertion_um.1) / 1e3,
        ),
    ]
}

pub(crate) fn intersect(a: (i32, i32), b: (i32, i32)) -> (i32, i32) {
    let lo = a.0.max(b.0);
    let hi = a.1.min(b.1);
    if lo <= hi { (lo, hi) } else { (lo, lo) }
}

/// Axis and sign of a direction.
pub fn axis_of(d: Direction) -> (usize, f64) {
    match d {
        Direction::Left => (PAN, -1.0),
        Direction::Right => (PAN, 1.0),
        Direction::Up => (TILT, 1.0),
        Direction::Down => (TILT, -1.0),
        Direction::Forward => (INSERTION, 1.0),
        Direction::Back => (INSERTION, -1.0),
    }
}
