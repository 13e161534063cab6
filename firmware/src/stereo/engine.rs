//! The engine: the buffers of one run, the census costs, the path aggregation, the
//! winner-take-all with sub-pixel fit and consistency check, the Lucas-Kanade refinement and
//! the filling of invalid runs.

use super::*;
use crate::stereo::coarse::{Coarse, realign, right_min_windowed};
use crate::stereo::kernels::{
    BackwardRow, CostCache, ForwardRow, PathCall, PathStep, RowInputs, SumMode,
};

pub(crate) struct Buffers<'a> {
    trow: &'a mut [u16],
    mins: [&'a mut [u16]; 3],
    dl: &'a mut [u16],
    dr: &'a mut [u16],
    ctmp: &'a mut [u8],
    paths: [&'a mut [u8]; 3],
    l0: &'a mut [u8],
    l4: &'a mut [u8],
    /// The census costs of the current row, pixel after pixel (`D` each).
    costs: &'a mut [u8],
    /// Each pixel's first searched disparity in the current row (all 0 in a full search).
    offs: &'a mut [u16],
    /// The first disparity of what each top path slot holds.
    slot_offs: [&'a mut [u16]; 3],
    /// The right image's best totals in the windowed left-right check.
    rbest: &'a mut [u16],
}

/// One run of the engine: the pair, the configuration, the output and the working memory, and
/// in the fine pass of a coarse-to-fine search the coarse map that places the windows.
pub(crate) struct Job<'a> {
    pub left: &'a Gray8View<'a>,
    pub right: &'a Gray8View<'a>,
    pub cfg: &'a StereoConfig,
    pub out: &'a mut [i16],
    pub cl: &'a mut [u64],
    pub rrev: &'a mut [u64],
    pub bufs: Buffers<'a>,
    pub coarse: Option<Coarse<'a>>,
}

impl<'a> Buffers<'a> {
    pub(crate) fn split(h: &'a mut [u16], b: &'a mut [u8], l: &Layout) -> Self {
        let (trow, h) = h.split_at_mut(l.trow);
        let (m0, h) = h.split_at_mut(l.mins);
        let (m1, h) = h.split_at_mut(l.mins);
        let (m2, h) = h.split_at_mut(l.mins);
        let (dl, h) = h.split_at_mut(l.small);
        let (dr, h) = h.split_at_mut(l.small);
        let (offs, h) = h.split_at_mut(l.offs);
        let (so0, h) = h.split_at_mut(l.offs);
        let (so1, h) = h.split_at_mut(l.offs);
        let (so2, h) = h.split_at_mut(l.offs);
        let (rbest, _) = h.split_at_mut(l.offs);
        let (ctmp, b) = b.split_at_mut(l.ctmp);
        let (p0, b) = b.split_at_mut(l.path);
        let (p1, b) = b.split_at_mut(l.path);
        let (p2, b) = b.split_at_mut(l.path);
        let (l0, b) = b.split_at_mut(l.single);
        let (l4, b) = b.split_at_mut(l.single);
        let (costs, _) = b.split_at_mut(l.costs);
        Self {
            trow,
            mins: [m0, m1, m2],
            dl,
            dr,
            ctmp,
            paths: [p0, p1, p2],
            l0,
            l4,
            costs,
            offs,
            slot_offs: [so0, so1, so2],
            rbest,
        }
    }
}

/// `P2` per absolute grey-level difference.
pub(crate) fn p2_table(cfg: &StereoConfig) -> [u16; 256] {
    let mut t = [cfg.p2; 256];
    if cfg.p2_adapt > 0 {
        let a = u32::from(cfg.p2_adapt);
        for (g, v) in t.iter_mut().enumerate() {
            let p = u32::from(cfg.p2) * a / (a + g as u32);
            *v = p.max(u32::from(cfg.p1) + 1) as u16;
        }
    }
    t
}

#[inline]
pub(crate) fn zero_slot(arr: &mut [u8], slot: usize, s: usize, nd: usize) {
    let start = LEAD + slot * s;
    if let Some(v) = arr.get_mut(start..start + nd) {
        v.fill(0);
    }
}

/// Parabolic sub-pixel disparity in 1/16 px (OpenCV's formula, integer).
#[inline]
pub(crate) fn subpixel16(t: &[u16], d: usize) -> i32 {
    let base = (d as i32) << DISP_FRAC_BITS;
    if d == 0 || d + 1 >= t.len() {
        return base;
    }
    let (cm, c0, cp) = (i32::from(t[d - 1]), i32::from(t[d]), i32::from(t[d + 1]));
    let denom2 = (cm + cp - 2 * c0).max(1);
    base + ((cm - cp) * 16 + denom2) / (denom2 * 2)
}

/// The whole engine on one pair with the kernels `k`. The SIMD backends run it inside a
/// function compiled for their instruction set ([`run_with`] is inlined there), so that their
/// kernels inline into the sweeps and the loop-invariant set-up of each kernel call leaves the
/// pixel loop.
pub(crate) fn run(k: Kernels, job: Job<'_>) -> StereoStats {
    match k {
        Kernels::Scalar => run_with(k, job),
        #[cfg(target_arch = "x86_64")]
        Kernels::Avx2(t) => simd::run_avx2(t, job),
        #[cfg(target_arch = "x86_64")]
        Kernels::Avx512(t) => simd::run_avx512(t, job),
    }
}

/// The body of [`run`], compiled once for the full search and once for the windows, so that
/// the full search does not carry the windows' offsets and slot moves.
#[inline(always)]
pub(crate) fn run_with(k: Kernels, job: Job<'_>) -> StereoStats {
    if job.coarse.is_some() {
        sweeps::<true>(k, job)
    } else {
        sweeps::<false>(k, job)
    }
}

/// [`run_with`] for a search with (`WINDOWED`, `job.coarse` given) or without windows.
#[inline(always)]
fn sweeps<const WINDOWED: bool>(k: Kernels, job: Job<'_>) -> StereoStats {
    let Job {
        left,
        right,
        cfg,
        out,
        cl,
        rrev,
        mut bufs,
        coarse,
    } = job;
    let b = &mut bufs;
    let (w, h) = (left.width(), left.height());
    let range = cfg.max_disp as usize;
    // Disparities searched a pixel: the whole range, or the coarse-to-fine window.
    let nd = coarse.map_or(range, |c| c.window);
    let s = nd + SLOT_PAD;
    let p1 = cfg.p1;
    let p2t = p2_table(cfg);
    let mut stats = StereoStats::default();

    for p in b.paths.iter_mut() {
        p.fill(PAD8);
        for slot in 0..w {
            zero_slot(p, slot, s, nd);
        }
    }
    for m in b.mins.iter_mut() {
        m.fill(0);
    }
    b.l0.fill(PAD8);
    b.l4.fill(PAD8);
    b.trow.fill(PAD);
    rrev.fill(0);
    b.offs.fill(0);
    for so in b.slot_offs.iter_mut() {
        so.fill(0);
    }
    let (mut l0_off, mut l4_off) = (0u16, 0u16);
    let band_end = match cfg.band {
        BandPolicy::Fill => 0,
        BandPolicy::Invalid => range.min(w),
    };

    for y in 0..h {
        if !census::census_row(left, y, cl, b.ctmp) || !census::census_row(right, y, rrev, b.ctmp) {
            break;
        }
        rrev[..w].reverse();
        if let Some(c) = coarse {
            c.row_offsets(y, range, b.offs);
        }
        let offs: &[u16] = b.offs;
        let (census_l, census_r): (&[u64], &[u64]) = (cl, rrev);
        // The path step of pixel x: its census against the right censuses of its range.
        let step_at = |x: usize| {
            let o = if WINDOWED { *offs.get(x)? } else { 0 };
            let start = w - 1 - x + usize::from(o);
            Some(PathStep {
                n: nd,
                cl: *census_l.get(x)?,
                rrev: census_r.get(start..start + nd)?,
                p1,
            })
        };
        let (Some(cur), Some(out_row)) = (left.row(y), out.get_mut(y * w..(y + 1) * w)) else {
            break;
        };
        let up = left.row(y.saturating_sub(1)).unwrap_or(cur);
        let grad = |a: u8, c: u8| p2t[usize::from(a.abs_diff(c))];

        // Forward sweep: left-to-right, top-left, top, top-right; in one call where the
        // backend has a whole-row kernel.
        let row = RowInputs {
            width: w,
            nd,
            p1,
            p2: cfg.p2,
            p2t: &p2t,
            cl: census_l,
            rrev: census_r,
            cur,
            offs: WINDOWED.then_some(offs),
        };
        let whole_row = k.forward_row(ForwardRow {
            row,
            y,
            up,
            trow: b.trow,
            l0: b.l0,
            paths: &mut b.paths,
            mins: &mut b.mins,
            costs: b.costs,
            slot_offs: &mut b.slot_offs,
        });
        let mut m0 = 0u16;
        let ys = y % w;
        for x in 0..if whole_row { 0 } else { w } {
            let Some(step) = step_at(x) else {
                break;
            };
            let Some(tot) = b.trow.get_mut(LEAD + x * s..LEAD + x * s + nd) else {
                break;
            };
            let c = cur[x];
            let o = if WINDOWED { offs[x] } else { 0 };
            if x == 0 {
                zero_slot(b.l0, 0, s, nd);
                m0 = 0;
                l0_off = o;
            }
            // Slot index of each top path and the neighbour's column in the row above.
            let wrap = |v: usize| if v >= w { v - w } else { v };
            let slots = [wrap(x + w - ys), x, wrap(x + ys)];
            let fresh = [x == 0 || y == 0, y == 0, x + 1 == w || y == 0];
            let nbx = [x.saturating_sub(1), x, (x + 1).min(w - 1)];
            let mut p2 = [cfg.p2; 4];
            if x > 0 {
                p2[0] = grad(c, cur[x - 1]);
            }
            let mut minprev = [m0, 0, 0, 0];
            for i in 0..3 {
                if fresh[i] {
                    zero_slot(b.paths[i], slots[i], s, nd);
                    b.mins[i][slots[i]] = 0;
                    b.slot_offs[i][slots[i]] = o;
                }
                minprev[i + 1] = b.mins[i][slots[i]];
                if y > 0 {
                    p2[i + 1] = grad(c, up[nbx[i]]);
                }
            }
            let [pa, pb, pc] = &mut b.paths;
            let st = |i: usize| LEAD + slots[i] * s;
            let (Some(s0), Some(s1), Some(s2), Some(s3)) = (
                b.l0.get_mut(LEAD - 1..LEAD + nd + 1),
                pa.get_mut(st(0) - 1..st(0) + nd + 1),
                pb.get_mut(st(1) - 1..st(1) + nd + 1),
                pc.get_mut(st(2) - 1..st(2) + nd + 1),
            ) else {
                break;
            };
            if WINDOWED {
                realign(s0, nd, l0_off, o);
                l0_off = o;
                for (i, slot) in [&mut *s1, &mut *s2, &mut *s3].into_iter().enumerate() {
                    let so = &mut b.slot_offs[i][slots[i]];
                    realign(slot, nd, *so, o);
                    *so = o;
                }
            }
            let Some(cache) = b.costs.get_mut(x * nd..(x + 1) * nd) else {
                break;
            };
            let cache = CostCache::Fill(cache);
            let m = k.paths(
                step,
                PathCall {
                    slots: [s0, s1, s2, s3],
                    minprev,
                    p2,
                    sum: tot,
                    mode: SumMode::Store,
                    cache,
                },
            );
            m0 = m[0];
            for i in 0..3 {
                b.mins[i][slots[i]] = m[i + 1];
            }
        }

        // Backward sweep: right-to-left, then winner-take-all on the totals of each pixel
        // (`finish`); in one call where the backend has a whole-row kernel.
        let lk = lk_rows(left, right, y);
        let mut finish = Finish {
            k,
            cfg,
            lk: lk.as_ref(),
            width: w,
            dl: b.dl,
            out: out_row,
            rejected_unique: &mut stats.rejected_unique,
        };
        let whole_row = k.backward_row(BackwardRow {
            row,
            trow: b.trow,
            l4: b.l4,
            costs: b.costs,
            finish: &mut finish,
        });
        let mut m4 = 0u16;
        for x in (0..if whole_row { 0 } else { w }).rev() {
            let Some(step) = step_at(x) else {
                break;
            };
            let Some(tot) = b.trow.get_mut(LEAD + x * s..LEAD + x * s + nd) else {
                break;
            };
            let o = if WINDOWED { offs[x] } else { 0 };
            if x + 1 == w {
                zero_slot(b.l4, 0, s, nd);
                m4 = 0;
                l4_off = o;
            }
            let p2 = if x + 1 < w {
                grad(cur[x], cur[x + 1])
            } else {
                cfg.p2
            };
            if let (Some(slot), Some(cache)) = (
                b.l4.get_mut(LEAD - 1..LEAD + nd + 1),
                b.costs.get(x * nd..(x + 1) * nd),
            ) {
                if WINDOWED {
                    realign(slot, nd, l4_off, o);
                    l4_off = o;
                }
                let cache = CostCache::Read(cache);
                let call = PathCall {
                    slots: [slot],
                    minprev: [m4],
                    p2: [p2],
                    sum: tot,
                    mode: SumMode::Add,
                    cache,
                };
                m4 = k.paths(step, call)[0];
            }
            finish.pixel(x, tot, o);
        }

        // Left-right consistency from the same totals.
        if cfg.lr_max_diff != u8::MAX {
            if WINDOWED {
                right_min_windowed(k, b.trow, w, nd, offs, b.dr, b.rbest);
            } else {
                k.right_min(b.trow, w, nd, b.dr);
            }
            for (x, (o, &dl)) in out_row.iter_mut().zip(b.dl.iter()).enumerate() {
                if *o < 0 {
                    continue;
                }
                let d = usize::from(dl);
                let ok = x
                    .checked_sub(d)
                    .and_then(|xr| b.dr.get(xr))
                    .is_some_and(|&dr| dr.abs_diff(dl) <= u16::from(cfg.lr_max_diff));
                if !ok {
                    *o = INVALID_DISPARITY;
                    stats.rejected_lr += 1;
                }
            }
        }
        for v in out_row[..band_end].iter_mut() {
            *v = INVALID_DISPARITY;
        }
        if cfg.fill_holes {
            stats.filled += fill_row(&mut out_row[band_end..]);
        }
        stats.valid += out_row.iter().filter(|&&v| v >= 0).count() as u32;
    }
    stats
}

/// What the backward sweep does with each pixel's complete totals: the winner-take-all, the
/// sub-pixel step and the uniqueness test, into the row's integer disparities `dl` and its
/// output `out`.
pub(crate) struct Finish<'r> {
    pub k: Kernels,
    pub cfg: &'r StereoConfig,
    pub lk: Option<&'r LkRows<'r>>,
    pub width: usize,
    pub dl: &'r mut [u16],
    pub out: &'r mut [i16],
    pub rejected_unique: &'r mut u32,
}

impl Finish<'_> {
    /// Pixel `x` of the row, its totals `tot` over the disparities `o..o + tot.len()`.
    #[inline(always)]
    pub(crate) fn pixel(&mut self, x: usize, tot: &[u16], o: u16) {
        let (k, cfg) = (self.k, self.cfg);
        let range = cfg.max_disp as usize;
        // `j` in the window, `d` in the range.
        let (best, j) = k.wta(tot);
        let d = usize::from(o) + j;
        if let Some(dl) = self.dl.get_mut(x) {
            *dl = d as u16;
        }
        let mut v = if cfg.subpixel {
            refine_lk(k, self.lk, self.width, x, d)
                .unwrap_or_else(|| subpixel16(tot, j) + (i32::from(o) << DISP_FRAC_BITS))
                .clamp(0, ((range as i32) - 1) << DISP_FRAC_BITS)
        } else {
            (d as i32) << DISP_FRAC_BITS
        } as i16;
        if cfg.uniqueness > 0 {
            let second = k.second_min(tot, j.saturating_sub(1), j + 1);
            if u32::from(second) * (100 - u32::from(cfg.uniqueness)) < u32::from(best) * 100 {
                v = INVALID_DISPARITY;
                *self.rejected_unique += 1;
            }
        }
        if let Some(o) = self.out.get_mut(x) {
            *o = v;
        }
    }
}

/// Half-width and half-height of the window of [`refine_lk`].
pub(crate) const LK_RX: usize = 3;
pub(crate) const LK_RY: usize = 2;

/// The rows of the left and right images around row `y` that [`refine_lk`] reads, or `None`
/// where its window leaves the image.
pub(crate) type LkRows<'a> = ([&'a [u8]; 2 * LK_RY + 1], [&'a [u8]; 2 * LK_RY + 1]);

/// The [`LkRows`] of row `y` (gathered once a row, not once a pixel).
pub(crate) fn lk_rows<'a>(
    left: &Gray8View<'a>,
    right: &Gray8View<'a>,
    y: usize,
) -> Option<LkRows<'a>> {
    if y < LK_RY || y + LK_RY >= left.height() {
        return None;
    }
    let mut rows: LkRows<'a> = ([&[]; 2 * LK_RY + 1], [&[]; 2 * LK_RY + 1]);
    for i in 0..=2 * LK_RY {
        rows.0[i] = left.row(y - LK_RY + i)?;
        rows.1[i] = right.row(y - LK_RY + i)?;
    }
    Some(rows)
}

/// Gradient (Lucas-Kanade) sub-pixel refinement of an integer disparity `d` at `x` of the row
/// whose [`LkRows`] are `rows`: one Gauss-Newton step of the grey-level SSD between the left
/// window and the linearly interpolated right window (7 x 5),
/// `delta = 2 sum((R - L) gx) / sum(gx^2)` with `gx = R(x' + 1) - R(x' - 1)`. Returns the
/// disparity in 1/16 px, or `None` where the window leaves the image or has too little
/// horizontal texture.
#[inline(always)]
pub(crate) fn refine_lk(
    k: Kernels,
    rows: Option<&LkRows<'_>>,
    w: usize,
    x: usize,
    d: usize,
) -> Option<i32> {
    let (lrows, rrows) = rows?;
    let xr = x.checked_sub(d)?;
    if xr < LK_RX + 1 || x + LK_RX >= w || xr + LK_RX + 1 >= w {
        return None;
    }
    let (num, den) = k.lk_sums(lrows, rrows, x, xr);
    // Too little texture (mean |gx| below 8 grey levels): the step would be noise; keep the
    // parabola.
    if den < 64 * ((2 * LK_RX + 1) * (2 * LK_RY + 1)) as i32 {
        return None;
    }
    let num = i64::from(num) * 32;
    let den = i64::from(den);
    // Rounded to the nearest 1/16 (den > 0).
    let delta = (2 * num + if num >= 0 { den } else { -den }) / (2 * den);
    let delta = delta.clamp(-16, 16) as i32;
    Some(((d as i32) << DISP_FRAC_BITS) + delta)
}

/// Fills each run of invalid pixels with the smaller (farther) of its valid neighbours; a run
/// touching one end of the row takes its only neighbour. Returns the number of pixels filled.
pub(crate) fn fill_row(row: &mut [i16]) -> u32 {
    let n = row.len();
    let mut filled = 0u32;
    let mut x = 0;
    let mut last_valid: Option<i16> = None;
    while x < n {
        if row[x] >= 0 {
            last_valid = Some(row[x]);
            x += 1;
            continue;
        }
        let start = x;
        while x < n && row[x] < 0 {
            x += 1;
        }
        let next = row.get(x).copied();
        let v = match (last_valid, next) {
            (Some(a), Some(b)) => a.min(b),
            (Some(a), None) => a,
            (None, Some(b)) => b,
            (None, None) => return filled,
        };
        for p in row[start..x].iter_mut() {
            *p = v;
        }
        filled += (x - start) as u32;
    }
    filled
}
