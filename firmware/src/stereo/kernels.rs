//! The inner loops of the engine, in a portable scalar version, and the dispatch to the SIMD
//! versions in `crate::simd::stereo`. Every kernel has exactly the same integer semantics on every
//! backend (tested bit for bit), so the choice of backend changes speed only.
//!
//! Memory layout shared by all kernels:
//! - a *cost vector* is `D` consecutive `u16` (one per disparity 0..D);
//! - a *path slot* is `D + 2` consecutive `u8`: element 0 and element `D + 1` are [`PAD8`]
//!   (they stand for disparities -1 and `D`), elements `1..=D` hold the path costs;
//! - a *total row* has [`LEAD`] leading `PAD`s, then per pixel a slot of `S = D + 16` `u16`:
//!   `D` totals followed by 16 `PAD`s.

use super::{LK_RX, LK_RY};
use crate::simd::stereo as simd;

/// Filler for costs outside the disparity range. Larger than any real cost (all real costs are
/// kept below it by the validation of the penalties) and still positive as `i16`.
pub(crate) const PAD: u16 = 0x7FFF;
/// Filler of the `u8` path slots (their costs never exceed 255).
pub(crate) const PAD8: u8 = 0xFF;
/// Leading padding of path and total arrays, in `u16`.
pub(crate) const LEAD: usize = 16;
/// Padding of each pixel slot after its `D` entries, in `u16`.
pub(crate) const SLOT_PAD: usize = 16;

/// What one step of the path recurrences shares across its paths: `n` disparities of the
/// left pixel's census `cl` against the reversed right censuses `rrev`, with the small-jump
/// penalty `p1`.
#[derive(Clone, Copy)]
pub(crate) struct PathStep<'a> {
    pub n: usize,
    pub cl: u64,
    pub rrev: &'a [u64],
    pub p1: u16,
}

/// The census costs of one pixel's `n` disparities, kept between the sweeps of a row: the
/// first sweep computes them and fills the pixel's cache, the second reads them back, so each
/// cost is computed once per row.
pub(crate) enum CostCache<'a> {
    /// Compute the costs and store them here (`n` bytes).
    Fill(&'a mut [u8]),
    /// Read the costs stored by an earlier `Fill` of the same pixel and row.
    Read(&'a [u8]),
}

/// Whether a path step stores its paths' sum in the total row or adds it to what is there.
#[derive(Clone, Copy, PartialEq, Eq)]
pub(crate) enum SumMode {
    /// The first paths of a pixel: the total is their sum.
    Store,
    /// Later paths: added to the total.
    Add,
}

/// What both sweeps of a row read, for a backend's whole-row kernels: the row's `width`, the
/// `nd` disparities searched a pixel, the penalties (`p2t` by grey-level step), the left
/// descriptors `cl` and reversed right ones `rrev`, the row's grey levels `cur`, and in a
/// coarse-to-fine search each pixel's first searched disparity `offs` (`None`: the full
/// search, all 0).
#[derive(Clone, Copy)]
pub(crate) struct RowInputs<'r> {
    pub width: usize,
    pub nd: usize,
    pub p1: u16,
    pub p2: u16,
    pub p2t: &'r [u16; 256],
    pub cl: &'r [u64],
    pub rrev: &'r [u64],
    pub cur: &'r [u8],
    pub offs: Option<&'r [u16]>,
}

/// One row's forward sweep ([`Kernels::forward_row`]): its inputs, the grey levels of the row
/// above `up` (for the penalties), and the buffers the engine's generic sweep works in.
pub(crate) struct ForwardRow<'r, 'a> {
    pub row: RowInputs<'r>,
    pub y: usize,
    pub up: &'r [u8],
    pub trow: &'r mut [u16],
    pub l0: &'r mut [u8],
    pub paths: &'r mut [&'a mut [u8]; 3],
    pub mins: &'r mut [&'a mut [u16]; 3],
    pub costs: &'r mut [u8],
    /// The first disparity of what each top path slot holds (used with `row.offs`).
    pub slot_offs: &'r mut [&'a mut [u16]; 3],
}

/// One row's backward sweep ([`Kernels::backward_row`]): its inputs, its totals and costs from
/// the forward sweep, the right-to-left path's slot, and what to do with each pixel's totals.
pub(crate) struct BackwardRow<'r, 'f> {
    pub row: RowInputs<'r>,
    pub trow: &'r mut [u16],
    pub l4: &'r mut [u8],
    pub costs: &'r [u8],
    pub finish: &'r mut crate::stereo::engine::Finish<'f>,
}

/// One step of `N` path recurrences ([`Kernels::paths`]) over one [`PathStep`]: each path's
/// `u8` slot (`D + 2` long), its previous minimum `minprev` and its large-jump penalty `p2`;
/// `sum` receives the sum of the new path costs as `mode` says, from the costs `cache` holds
/// or is to hold.
pub(crate) struct PathCall<'s, const N: usize> {
    pub slots: [&'s mut [u8]; N],
    pub minprev: [u16; N],
    pub p2: [u16; N],
    pub sum: &'s mut [u16],
    pub mode: SumMode,
    pub cache: CostCache<'s>,
}

/// Which implementation of the kernels runs. Built only from a verified [`super::Backend`].
#[derive(Clone, Copy, Debug)]
pub(crate) enum Kernels {
    Scalar,
    #[cfg(target_arch = "x86_64")]
    Avx2(simd::Avx2),
    #[cfg(target_arch = "x86_64")]
    Avx512(simd::Avx512),
}

impl Kernels {
    /// One step of `N` path recurrences over the same costs, each in place on its `u8` slot
    /// (`D + 2` long); `sum` receives the sum of the new path costs as `mode` says. Returns
    /// the minimum of each new path. The forward sweep steps four paths at once
    /// (left-to-right, top-left, top, top-right), the backward sweep one.
    ///
    /// `L(d) = C(d) + min(L'(d), L'(d-1) + p1, L'(d+1) + p1, min L' + p2) - min L'`, where
    /// every `L` stays <= 62 + p2 <= 255 by the validation of `p2`. The costs `C` come from
    /// `cache` as [`CostCache`] says.
    #[inline(always)]
    pub(crate) fn paths<const N: usize>(
        self,
        step: PathStep<'_>,
        call: PathCall<'_, N>,
    ) -> [u16; N] {
        match self {
            Self::Scalar => paths_scalar(step, call),
            #[cfg(target_arch = "x86_64")]
            Self::Avx2(t) => simd::paths_avx2(t, step, call),
            #[cfg(target_arch = "x86_64")]
            Self::Avx512(t) => simd::paths_avx2(t.avx2(), step, call),
        }
    }

    /// The forward sweep of a row in one call, where the backend has such a
    /// kernel (AVX2; AVX-512, its census costs by VPOPCNTB): the same values as the engine's generic per-pixel loop. `false` (nothing
    /// done) tells the engine to run that loop.
    #[inline(always)]
    pub(crate) fn forward_row(self, row: ForwardRow<'_, '_>) -> bool {
        match self {
            #[cfg(target_arch = "x86_64")]
            Self::Avx2(t) => simd::forward_row_avx2(t, row),
            #[cfg(target_arch = "x86_64")]
            Self::Avx512(t) => simd::forward_row_avx512(t, row),
            _ => {
                let _ = row;
                false
            }
        }
    }

    /// The backward sweep of a row in one call, where the backend has such a
    /// kernel (AVX2, for the AVX-512 backend too): the same path values as the engine's generic loop, and
    /// `row.finish.pixel` with each pixel's complete totals, right to left. `false` (nothing
    /// done) tells the engine to run that loop.
    #[inline(always)]
    pub(crate) fn backward_row(self, row: BackwardRow<'_, '_>) -> bool {
        match self {
            #[cfg(target_arch = "x86_64")]
            Self::Avx2(t) => simd::backward_row_avx2(t, row),
            #[cfg(target_arch = "x86_64")]
            Self::Avx512(t) => simd::backward_row_avx2(t.avx2(), row),
            _ => {
                let _ = row;
                false
            }
        }
    }

    /// Sums of the gradient sub-pixel step over a `(2 LK_RX + 1) x (2 LK_RY + 1)` window:
    /// `(sum((R - L) gx), sum(gx^2))` with `gx = R(x' + 1) - R(x' - 1)`, the left window centred
    /// at `x`, the right one at `xr`. The caller checks that both windows (and one more column on
    /// each side of the right one) lie inside the rows.
    #[inline(always)]
    pub(crate) fn lk_sums(
        self,
        lrows: &[&[u8]; 2 * LK_RY + 1],
        rrows: &[&[u8]; 2 * LK_RY + 1],
        x: usize,
        xr: usize,
    ) -> (i32, i32) {
        match self {
            Self::Scalar => lk_sums_scalar(lrows, rrows, x, xr),
            #[cfg(target_arch = "x86_64")]
            Self::Avx2(t) => simd::lk_sums_avx2(t, lrows, rrows, x, xr),
            #[cfg(target_arch = "x86_64")]
            Self::Avx512(t) => simd::lk_sums_avx2(t.avx2(), lrows, rrows, x, xr),
        }
    }

    /// One left pixel's share of the right disparities of a coarse-to-fine search: right pixel
    /// `i` of `best` and `out` (as long as `tot`) takes the total `tot[len - 1 - i]`, at
    /// disparity `top_d - i`, where it is below `best[i]`.
    #[inline(always)]
    pub(crate) fn right_min_window(
        self,
        tot: &[u16],
        top_d: u16,
        best: &mut [u16],
        out: &mut [u16],
    ) {
        match self {
            Self::Scalar => right_min_window_scalar(tot, top_d, best, out),
            #[cfg(target_arch = "x86_64")]
            Self::Avx2(k) => simd::right_min_window_avx2(k, tot, top_d, best, out),
            #[cfg(target_arch = "x86_64")]
            Self::Avx512(k) => simd::right_min_window_avx2(k.avx2(), tot, top_d, best, out),
        }
    }

    /// Minimum of `t` and its first index.
    #[inline(always)]
    pub(crate) fn wta(self, t: &[u16]) -> (u16, usize) {
        match self {
            Self::Scalar => wta_scalar(t),
            #[cfg(target_arch = "x86_64")]
            Self::Avx2(k) => simd::wta_avx2(k, t),
            #[cfg(target_arch = "x86_64")]
            Self::Avx512(k) => simd::wta_avx512(k, t),
        }
    }

    /// Minimum of `t[d]` over `d` outside `lo..=hi` ([`PAD`] if there is none).
    #[inline(always)]
    pub(crate) fn second_min(self, t: &[u16], lo: usize, hi: usize) -> u16 {
        match self {
            Self::Scalar => second_min_scalar(t, lo, hi),
            #[cfg(target_arch = "x86_64")]
            Self::Avx2(k) => simd::second_min_avx2(k, t, lo, hi),
            #[cfg(target_arch = "x86_64")]
            Self::Avx512(k) => simd::second_min_avx512(k, t, lo, hi),
        }
    }

    /// Disparities of the right image from a total row (layout in the module docs):
    /// `out[xr] = argmin_d total(xr + d, d)` over `d < D`, `xr + d < width`, first minimum.
    #[inline(always)]
    pub(crate) fn right_min(self, trow: &[u16], width: usize, d: usize, out: &mut [u16]) {
        match self {
            Self::Scalar => right_min_scalar(trow, width, d, out),
            #[cfg(target_arch = "x86_64")]
            Self::Avx2(k) => simd::right_min_avx2(k, trow, width, d, out),
            #[cfg(target_arch = "x86_64")]
            Self::Avx512(k) => simd::right_min_avx2(k.avx2(), trow, width, d, out),
        }
    }
}

/// Scalar path step over the costs `costs[d]` (`popcount(cl ^ rrev[d])`).
pub(crate) fn path_scalar(
    step: PathStep<'_>,
    costs: &[u8],
    slot: &mut [u8],
    minprev: u16,
    p2: u16,
    sum: &mut [u16],
) -> u16 {
    let PathStep { n, p1, .. } = step;
    if slot.len() < n + 2 || sum.len() < n || costs.len() < n {
        return PAD;
    }
    let cap = minprev.wrapping_add(p2);
    let mut prev_m1 = u16::from(slot[0]);
    let mut lmin = PAD;
    for d in 0..n {
        let old = u16::from(slot[d + 1]);
        let next = u16::from(slot[d + 2]);
        let t = old
            .min(prev_m1.wrapping_add(p1))
            .min(next.wrapping_add(p1))
            .min(cap);
        let cost = u16::from(costs[d]);
        let v = cost.wrapping_add(t.wrapping_sub(minprev));
        prev_m1 = old;
        // Truncation, as the SIMD narrowing stores; v <= 255 by construction.
        slot[d + 1] = v as u8;
        lmin = lmin.min(v);
        sum[d] = sum[d].wrapping_add(v);
    }
    lmin
}

/// `N` scalar path steps over the same costs.
pub(crate) fn paths_scalar<const N: usize>(step: PathStep<'_>, call: PathCall<'_, N>) -> [u16; N] {
    let sum = call.sum;
    if call.mode == SumMode::Store {
        for v in sum.iter_mut().take(step.n) {
            *v = 0;
        }
    }
    let costs: &[u8] = match call.cache {
        CostCache::Fill(c) => {
            if step.rrev.len() < step.n {
                return [PAD; N];
            }
            for (c, &r) in c.iter_mut().zip(step.rrev).take(step.n) {
                *c = (step.cl ^ r).count_ones() as u8;
            }
            c
        }
        CostCache::Read(c) => c,
    };
    let mut out = [PAD; N];
    for (i, slot) in call.slots.into_iter().enumerate() {
        out[i] = path_scalar(step, costs, slot, call.minprev[i], call.p2[i], sum);
    }
    out
}

pub(crate) fn lk_sums_scalar(
    lrows: &[&[u8]; 2 * LK_RY + 1],
    rrows: &[&[u8]; 2 * LK_RY + 1],
    x: usize,
    xr: usize,
) -> (i32, i32) {
    let (mut num, mut den) = (0i32, 0i32);
    for (l, r) in lrows.iter().zip(rrows) {
        let (Some(lw), Some(rw)) = (
            l.get(x.wrapping_sub(LK_RX)..x + LK_RX + 1),
            r.get(xr.wrapping_sub(LK_RX + 1)..xr + LK_RX + 2),
        ) else {
            return (0, 0);
        };
        for i in 0..lw.len() {
            let gx = i32::from(rw[i + 2]) - i32::from(rw[i]);
            let e = i32::from(rw[i + 1]) - i32::from(lw[i]);
            num += e * gx;
            den += gx * gx;
        }
    }
    (num, den)
}

pub(crate) fn wta_scalar(t: &[u16]) -> (u16, usize) {
    first_min(t, PAD)
}

/// The smallest value below `ceiling` and its first index; `(ceiling, 0)` when there is none.
pub(crate) fn first_min<T: Copy + PartialOrd>(t: &[T], ceiling: T) -> (T, usize) {
    let mut best = ceiling;
    let mut idx = 0;
    for (d, &v) in t.iter().enumerate() {
        if v < best {
            best = v;
            idx = d;
        }
    }
    (best, idx)
}

pub(crate) fn second_min_scalar(t: &[u16], lo: usize, hi: usize) -> u16 {
    let mut best = PAD;
    for (d, &v) in t.iter().enumerate() {
        if (d < lo || d > hi) && v < best {
            best = v;
        }
    }
    best
}

pub(crate) fn right_min_window_scalar(tot: &[u16], top_d: u16, best: &mut [u16], out: &mut [u16]) {
    let m = tot.len();
    for (i, (b, o)) in best.iter_mut().zip(out.iter_mut()).take(m).enumerate() {
        let v = tot[m - 1 - i];
        if v < *b {
            *b = v;
            *o = top_d.wrapping_sub(i as u16);
        }
    }
}

pub(crate) fn right_min_scalar(trow: &[u16], width: usize, nd: usize, out: &mut [u16]) {
    let s = nd + SLOT_PAD;
    for xr in 0..width.min(out.len()) {
        let mut b = PAD;
        let mut bd = 0u16;
        let dmax = nd.min(width - xr);
        for d in 0..dmax {
            let x = xr + d;
            let v = trow.get(LEAD + x * s + d).copied().unwrap_or(PAD);
            if v < b {
                b = v;
                bd = d as u16;
            }
        }
        out[xr] = bd;
    }
}
