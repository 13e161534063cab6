//! Tip fast path: the disparity of one point, sub-pixel, with a confidence, at full resolution.
//!
//! Block matching of census descriptors over a `(2r+1) x (2r+1)` window (same descriptor and
//! border rule as the dense engine), parabolic sub-pixel refinement in 1/65536 px, a uniqueness
//! based confidence and a left-right check: the right pixel's own best match must land within
//! 1 px of the point. Work: about `2 (2r+1) (2r + max_disp)` census descriptors and
//! `2 (2r+1)^2 max_disp` Hamming distances (for r = 3, max_disp = 224: about 0.1 ms).

use fixed::types::{I16F16, U1F15};

use super::census::census_at;
use super::{MAX_DISP, StereoError};
use crate::image::Gray8View;

/// Largest window radius of the tip path.
pub const TIP_MAX_RADIUS: u8 = 7;

/// Parameters of [`tip_disparity`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct TipConfig {
    /// Disparities searched: `0..max_disp` (1..=512, any value).
    pub max_disp: u16,
    /// Window radius `r` (1..=7): the window is `(2r+1)` pixels square.
    pub radius: u8,
}

impl Default for TipConfig {
    fn default() -> Self {
        Self {
            max_disp: 64,
            radius: 3,
        }
    }
}

impl TipConfig {
    /// Checks the fields.
    pub fn validate(&self) -> Result<(), StereoError> {
        if self.max_disp == 0 || self.max_disp > MAX_DISP {
            return Err(StereoError::InvalidConfig {
                field: "max_disp",
                value: self.max_disp.into(),
                min: 1,
                max: MAX_DISP.into(),
            });
        }
        if self.radius == 0 || self.radius > TIP_MAX_RADIUS {
            return Err(StereoError::InvalidConfig {
                field: "radius",
                value: self.radius.into(),
                min: 1,
                max: TIP_MAX_RADIUS.into(),
            });
        }
        Ok(())
    }
}

/// Result of [`tip_disparity`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct TipDisparity {
    /// Disparity in pixels (left `x` matches right `x - d`), sub-pixel.
    pub disparity: I16F16,
    /// 0..=1: `(c2 - c1) / c2` with `c1` the best window cost and `c2` the best one more than
    /// 1 px away; 0 when the left-right check fails.
    pub confidence: U1F15,
    /// Best window cost (sum of Hamming distances).
    pub cost: u32,
    /// Whether the right pixel's best match came back within 1 px.
    pub consistent: bool,
}

const MAX_SPAN: usize = MAX_DISP as usize + 2 * TIP_MAX_RADIUS as usize;

/// Window costs for disparities `0..nd` of a window centred at `(x, y)` of `refi` matched
/// against `other` at `x + sign * d`. Out-of-image partners count as descriptor 0.
#[allow(clippy::too_many_arguments)]
fn window_costs(
    refi: &Gray8View<'_>,
    other: &Gray8View<'_>,
    x: usize,
    y: usize,
    r: usize,
    nd: usize,
    toward_left: bool,
    costs: &mut [u32; MAX_DISP as usize],
) {
    let w = refi.width() as isize;
    let h = refi.height() as isize;
    costs.fill(0);
    let mut span = [0u64; MAX_SPAN];
    for dy in -(r as isize)..=(r as isize) {
        let yy = (y as isize + dy).clamp(0, h - 1) as usize;
        // Partner columns: toward_left: x - r - (nd - 1) ..= x + r, else x - r ..= x + r + nd - 1.
        let lo = if toward_left {
            x as isize - r as isize - (nd as isize - 1)
        } else {
            x as isize - r as isize
        };
        let n_span = 2 * r + nd;
        for (i, s) in span.iter_mut().take(n_span).enumerate() {
            let c = lo + i as isize;
            *s = if (0..w).contains(&c) {
                census_at(other, c as usize, yy)
            } else {
                0
            };
        }
        for dx in -(r as isize)..=(r as isize) {
            let xx = (x as isize + dx).clamp(0, w - 1);
            let cref = census_at(refi, xx as usize, yy);
            for (d, cost) in costs.iter_mut().take(nd).enumerate() {
                // Partner column xx -/+ d, as an index into span.
                let c = if toward_left {
                    xx - d as isize
                } else {
                    xx + d as isize
                };
                let idx = c - lo;
                let partner = if (0..w).contains(&c) {
                    span.get(idx as usize).copied().unwrap_or(0)
                } else {
                    0
                };
                *cost += (cref ^ partner).count_ones();
            }
        }
    }
}

fn best_of(costs: &[u32]) -> (u32, usize) {
    super::kernels::first_min(costs, u32::MAX)
}

/// Disparity of the left pixel `(x, y)` with a confidence. Bounded work (see the module docs),
/// no scratch memory beyond about 12 KiB of stack.
pub fn tip_disparity(
    left: &Gray8View<'_>,
    right: &Gray8View<'_>,
    x: u32,
    y: u32,
    cfg: &TipConfig,
) -> Result<TipDisparity, StereoError> {
    cfg.validate()?;
    let (w, h) = super::same_size(left, right)?;
    let (xu, yu) = (x as usize, y as usize);
    if xu >= w || yu >= h {
        return Err(StereoError::PointOutOfBounds {
            x,
            y,
            width: w,
            height: h,
        });
    }
    let nd = usize::from(cfg.max_disp);
    let r = usize::from(cfg.radius);
    let mut costs = [0u32; MAX_DISP as usize];
    window_costs(left, right, xu, yu, r, nd, true, &mut costs);
    let c = &costs[..nd];
    let (best, d) = best_of(c);
    let second = c
        .iter()
        .enumerate()
        .filter(|(i, _)| i.abs_diff(d) > 1)
        .map(|(_, &v)| v)
        .min()
        .unwrap_or(best);
    // Sub-pixel offset in 1/65536 px, clamped to +-1/2.
    let mut frac: i64 = 0;
    if d > 0 && d + 1 < nd {
        let (cm, c0, cp) = (i64::from(c[d - 1]), i64::from(c[d]), i64::from(c[d + 1]));
        let denom = (cm + cp - 2 * c0).max(1);
        frac = (((cm - cp) << 16) / (2 * denom)).clamp(-32768, 32768);
    }
    let disparity = I16F16::from_bits(((d as i64) << 16).saturating_add(frac) as i32);
    // Left-right check from the right pixel.
    let xr = xu.checked_sub(d);
    let consistent = match xr {
        Some(xr) => {
            window_costs(right, left, xr, yu, r, nd, false, &mut costs);
            let (_, dr) = best_of(&costs[..nd]);
            dr.abs_diff(d) <= 1
        }
        None => false,
    };
    let conf_bits = if consistent && second > 0 {
        ((u64::from(second - best) << 15) / u64::from(second)).min(1 << 15) as u16
    } else {
        0
    };
    Ok(TipDisparity {
        disparity,
        confidence: U1F15::from_bits(conf_bits),
        cost: best,
        consistent,
    })
}
