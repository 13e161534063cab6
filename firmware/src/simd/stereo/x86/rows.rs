//! Whole-row sweeps in AVX2: the per-pixel bookkeeping of the engine's generic sweep (slot
//! indices, fresh slots, penalties, the windows' slot moves, bounds) on raw pointers checked
//! once a row, and the path kernel inlined into the pixel loop. The AVX-512 backend runs the
//! same sweeps, the forward one computing its census costs with VPOPCNTB, 8 disparities a
//! step instead of the nibble table's 4: on the one AVX-512 machine measured (AMD Zen 4) these
//! sweeps beat the 64-lane generic loop (docs/stereo.md, section 3).

use super::*;
use crate::stereo::realign;

/// Whether every pixel's window (`offs`, or 0 in a full search) keeps its `nd` right
/// descriptors inside `rrev`, as the generic sweep requires of each pixel it steps.
fn windows_fit(offs: Option<&[u16]>, w: usize, nd: usize, rrev: usize) -> bool {
    match offs {
        None => rrev >= w - 1 + nd,
        Some(o) => {
            o.len() >= w
                && o[..w]
                    .iter()
                    .enumerate()
                    .all(|(x, &o)| w - 1 - x + usize::from(o) + nd <= rrev)
        }
    }
}

/// Whether the buffers both sweeps use fit the row: its inputs, a total row of `trow`
/// entries, a single path slot of `single` bytes and a cost row of `costs` bytes.
fn row_fits(r: &RowInputs<'_>, trow: usize, single: usize, costs: usize) -> bool {
    let (w, nd) = (r.width, r.nd);
    w > 0
        && nd > 0
        && nd.is_multiple_of(16)
        && r.cl.len() >= w
        && windows_fit(r.offs, w, nd, r.rrev.len())
        && r.cur.len() >= w
        && trow >= LEAD + (w - 1) * (nd + SLOT_PAD) + nd
        && single > LEAD + nd
        && costs >= w * nd
}

/// Whether the buffers of the forward sweep fit the row ([`row_fits`] and the top paths').
fn forward_fits(r: &ForwardRow<'_, '_>) -> bool {
    let (w, nd) = (r.row.width, r.row.nd);
    row_fits(&r.row, r.trow.len(), r.l0.len(), r.costs.len())
        && r.slot_offs.iter().all(|so| so.len() >= w)
        && r.up.len() >= w
        && r.paths
            .iter()
            .all(|p| p.len() > LEAD + (w - 1) * (nd + SLOT_PAD) + nd)
        && r.mins.iter().all(|m| m.len() >= w)
}

/// The forward sweep of one row, as the engine's generic loop computes it (the same values,
/// bit for bit), over each pixel's window when `r.row.offs` is given. Returns `false`, having
/// done nothing, when a buffer is shorter than the row needs (the engine then runs its generic
/// loop).
pub(crate) fn forward_row_avx2(_t: Avx2, r: ForwardRow<'_, '_>) -> bool {
    // SAFETY: the token proves AVX2.
    unsafe { forward_row_checked::<false>(r) }
}

/// [`forward_row_avx2`] with the census costs from VPOPCNTB (the same costs).
pub(crate) fn forward_row_avx512(_t: Avx512, r: ForwardRow<'_, '_>) -> bool {
    // SAFETY: the token proves AVX-512 F/BW/VL/BITALG (and so AVX2).
    unsafe { forward_row_checked::<true>(r) }
}

/// Checks the lengths the sweep relies on, then runs the sweep compiled for its instruction
/// set (AVX-512 when `VPOPCNT`).
///
/// # Safety
/// AVX2 available, and AVX-512 F/BW/VL/BITALG too when `VPOPCNT`.
unsafe fn forward_row_checked<const VPOPCNT: bool>(r: ForwardRow<'_, '_>) -> bool {
    if !forward_fits(&r) {
        return false;
    }
    // SAFETY: the instruction sets by the caller's contract; the lengths checked above.
    unsafe {
        match (VPOPCNT, r.row.offs.is_some()) {
            (false, true) => forward_row_avx2_inner::<true>(r),
            (false, false) => forward_row_avx2_inner::<false>(r),
            (true, true) => forward_row_avx512_inner::<true>(r),
            (true, false) => forward_row_avx512_inner::<false>(r),
        }
    }
    true
}

/// # Safety
/// AVX2 available and the lengths checked by [`forward_row_avx2`]; `r.row.offs` given exactly
/// when `WINDOWED`.
#[target_feature(enable = "avx2")]
unsafe fn forward_row_avx2_inner<const WINDOWED: bool>(r: ForwardRow<'_, '_>) {
    // SAFETY: the caller's contract, passed on; AVX2 filling.
    unsafe { forward_row_body::<WINDOWED, false>(r) }
}

/// # Safety
/// AVX-512 F/BW/VL/BITALG available and the lengths checked by [`forward_row_avx512`];
/// `r.row.offs` given exactly when `WINDOWED`.
#[target_feature(enable = "avx512f,avx512bw,avx512vl,avx512bitalg,avx2")]
unsafe fn forward_row_avx512_inner<const WINDOWED: bool>(r: ForwardRow<'_, '_>) {
    // SAFETY: the caller's contract, passed on; VPOPCNTB filling.
    unsafe { forward_row_body::<WINDOWED, true>(r) }
}

/// The forward sweep's body, inlined into each instruction set's function above (so that
/// its kernels inline too); `VPOPCNT` fills the costs with [`fill_costs_avx512`].
///
/// # Safety
/// The lengths checked by [`forward_fits`]; AVX2 available, and AVX-512 F/BW/VL/BITALG too
/// when `VPOPCNT`; `r.row.offs` given exactly when `WINDOWED`.
#[inline(always)]
unsafe fn forward_row_body<const WINDOWED: bool, const VPOPCNT: bool>(r: ForwardRow<'_, '_>) {
    let (w, nd, y) = (r.row.width, r.row.nd, r.y);
    let s = nd + SLOT_PAD;
    let ys = y % w;
    let (cur, up, cl, p2t) = (r.row.cur, r.up, r.row.cl, r.row.p2t);
    let grad = |a: u8, b: u8| p2t[usize::from(a.abs_diff(b))];
    // SAFETY (all pointer arithmetic below): slot `k < w` of a path array spans bytes
    // `LEAD - 1 + k * s ..= LEAD + k * s + nd`, inside its length checked by the caller; the
    // single slot `l0` bytes `LEAD - 1 ..= LEAD + nd`; pixel `x < w` with window `o` (0 in a
    // full search) reads descriptors `w - 1 - x + o ..` (`nd`) of `rrev` (checked by
    // `windows_fit`), writes totals `LEAD + x * s ..` (`nd`) and costs `x * nd ..` (`nd`).
    // The three top paths live in three arrays and the left path in a fourth, so the slots of
    // one step never alias, and a slot slice made for a window move is the only live access
    // to those bytes.
    let l0 = unsafe { r.l0.as_mut_ptr().add(LEAD - 1) };
    let pp = r
        .paths
        .each_mut()
        .map(|p| unsafe { p.as_mut_ptr().add(LEAD - 1) });
    let mp = r.mins.each_mut().map(|m| m.as_mut_ptr());
    let (tp, cp, rp) = unsafe {
        (
            r.trow.as_mut_ptr().add(LEAD),
            r.costs.as_mut_ptr(),
            r.row.rrev.as_ptr(),
        )
    };
    let offs = r.row.offs.unwrap_or(&[]);
    let so = r.slot_offs;
    // A slot as the window moves see it: its `nd + 2` bytes.
    let slot_bytes = |p: *mut u8| unsafe { core::slice::from_raw_parts_mut(p, nd + 2) };
    let wrap = |v: usize| if v >= w { v - w } else { v };
    let mut m0 = 0u16;
    let mut l0_off = 0u16;
    for x in 0..w {
        let c = cur[x];
        let o = if WINDOWED { offs[x] } else { 0 };
        if x == 0 {
            unsafe { core::ptr::write_bytes(l0.add(1), 0, nd) };
            m0 = 0;
            l0_off = o;
        }
        // Slot index of each top path and the neighbour's column in the row above, as in
        // the generic sweep.
        let slots = [wrap(x + w - ys), x, wrap(x + ys)];
        let fresh = [x == 0 || y == 0, y == 0, x + 1 == w || y == 0];
        let nbx = [x.saturating_sub(1), x, (x + 1).min(w - 1)];
        let mut p2 = [r.row.p2; 4];
        if x > 0 {
            p2[0] = grad(c, cur[x - 1]);
        }
        let mut minprev = [m0, 0, 0, 0];
        let mut bp = [l0; 4];
        for i in 0..3 {
            unsafe {
                let slot = pp[i].add(slots[i] * s);
                let min = mp[i].add(slots[i]);
                if fresh[i] {
                    core::ptr::write_bytes(slot.add(1), 0, nd);
                    *min = 0;
                    if WINDOWED {
                        so[i][slots[i]] = o;
                    }
                }
                minprev[i + 1] = *min;
                bp[i + 1] = slot;
            }
            if y > 0 {
                p2[i + 1] = grad(c, up[nbx[i]]);
            }
        }
        if WINDOWED {
            // Each slot moved to this pixel's window, as the generic sweep does.
            realign(slot_bytes(l0), nd, l0_off, o);
            l0_off = o;
            for i in 0..3 {
                let from = &mut so[i][slots[i]];
                realign(slot_bytes(bp[i + 1]), nd, *from, o);
                *from = o;
            }
        }
        let m = unsafe {
            let cache = cp.add(x * nd);
            let rx = rp.add(w - 1 - x + usize::from(o));
            if VPOPCNT {
                fill_costs_avx512(cl[x], rx, cache, nd);
            } else {
                fill_costs_avx2(cl[x], rx, cache, nd);
            }
            let costs = PathCosts {
                cl: cl[x],
                rrev: rx,
                cache,
                fill: false,
            };
            path_n_avx2::<4, true, WINDOWED, VPOPCNT>(
                nd,
                r.row.p1,
                costs,
                bp,
                minprev,
                p2,
                tp.add(x * s),
                true,
            )
        };
        m0 = m[0];
        for i in 0..3 {
            unsafe { *mp[i].add(slots[i]) = m[i + 1] };
        }
    }
}

/// The backward sweep of one row, as the engine's generic loop computes it, calling
/// `r.finish.pixel` for each pixel right to left once its totals are complete. Returns
/// `false`, having done nothing, when a buffer is shorter than the row needs.
pub(crate) fn backward_row_avx2(_t: Avx2, r: BackwardRow<'_, '_>) -> bool {
    if !row_fits(&r.row, r.trow.len(), r.l4.len(), r.costs.len()) {
        return false;
    }
    // SAFETY: the token proves AVX2; the lengths the inner loop relies on are checked above.
    unsafe {
        if r.row.offs.is_some() {
            backward_row_avx2_inner::<true>(r)
        } else {
            backward_row_avx2_inner::<false>(r)
        }
    };
    true
}

/// # Safety
/// AVX2 available and the lengths checked by [`backward_row_avx2`]; `r.row.offs` given
/// exactly when `WINDOWED`.
#[target_feature(enable = "avx2")]
unsafe fn backward_row_avx2_inner<const WINDOWED: bool>(r: BackwardRow<'_, '_>) {
    let (w, nd) = (r.row.width, r.row.nd);
    let s = nd + SLOT_PAD;
    let (cur, p2t) = (r.row.cur, r.row.p2t);
    // SAFETY (pointer arithmetic): the slot `l4` spans bytes `LEAD - 1 ..= LEAD + nd`; pixel
    // `x < w` adds to totals `LEAD + x * s ..` (`nd`) and reads costs `x * nd ..` (`nd`), all
    // inside the lengths checked by the caller. The costs are only read, so the pointer made
    // from a shared slice is never written (`fill` false).
    let l4 = unsafe { r.l4.as_mut_ptr().add(LEAD - 1) };
    let (tp, cp) = (r.trow.as_mut_ptr(), r.costs.as_ptr());
    let offs = r.row.offs.unwrap_or(&[]);
    let mut m4 = 0u16;
    let mut l4_off = 0u16;
    for x in (0..w).rev() {
        let o = if WINDOWED { offs[x] } else { 0 };
        if x + 1 == w {
            unsafe { core::ptr::write_bytes(l4.add(1), 0, nd) };
            m4 = 0;
            l4_off = o;
        }
        if WINDOWED {
            // The slot moved to this pixel's window (its only live access).
            realign(
                unsafe { core::slice::from_raw_parts_mut(l4, nd + 2) },
                nd,
                l4_off,
                o,
            );
            l4_off = o;
        }
        let p2 = if x + 1 < w {
            p2t[usize::from(cur[x].abs_diff(cur[x + 1]))]
        } else {
            r.row.p2
        };
        let tot = unsafe {
            let sum = tp.add(LEAD + x * s);
            let costs = PathCosts {
                cl: 0,
                rrev: core::ptr::null(),
                cache: cp.add(x * nd) as *mut u8,
                fill: false,
            };
            m4 = path_n_avx2::<1, true, WINDOWED, false>(
                nd,
                r.row.p1,
                costs,
                [l4],
                [m4],
                [p2],
                sum,
                false,
            )[0];
            core::slice::from_raw_parts(sum, nd)
        };
        r.finish.pixel(x, tot, o);
    }
}

/// [`fill_costs_avx2`] with VPOPCNTB: the eight bytes of each XOR counted, summed by VPSADBW
/// and narrowed to a byte (every cost is at most 64), eight disparities a step.
///
/// # Safety
/// AVX-512 F/BW/BITALG available; `rp` valid for reads of `n` descriptors (`n` a multiple
/// of 8), `out` for writes of `n` bytes.
#[inline]
#[target_feature(enable = "avx512f,avx512bw,avx512bitalg")]
unsafe fn fill_costs_avx512(cl: u64, rp: *const u64, out: *mut u8, n: usize) {
    let c = _mm512_set1_epi64(cl as i64);
    let zero = _mm512_setzero_si512();
    let mut off = 0;
    while off + 8 <= n {
        // SAFETY: descriptors and bytes off..off + 8 <= n.
        unsafe {
            let v = _mm512_loadu_si512(rp.add(off) as *const __m512i);
            let sums = _mm512_sad_epu8(_mm512_popcnt_epi8(_mm512_xor_si512(v, c)), zero);
            _mm_storel_epi64(out.add(off) as *mut __m128i, _mm512_cvtepi64_epi8(sums));
        }
        off += 8;
    }
}

/// The census costs of `n` disparities (a multiple of 16) of the left descriptor `cl` against
/// the reversed right descriptors at `rp`, written to `out`.
///
/// # Safety
/// AVX2 available; `rp` valid for reads of `n` descriptors, `out` for writes of `n` bytes.
#[inline]
#[target_feature(enable = "avx2")]
unsafe fn fill_costs_avx2(cl: u64, rp: *const u64, out: *mut u8, n: usize) {
    let ck = CostAvx2::new(cl);
    let mut off = 0;
    while off + 32 <= n {
        // SAFETY: descriptors and bytes off..off + 32 <= n.
        unsafe {
            _mm256_storeu_si256(out.add(off) as *mut __m256i, ck.cost32_u8(rp.add(off)));
        }
        off += 32;
    }
    if off < n {
        // SAFETY: off + 16 == n.
        unsafe {
            _mm_storeu_si128(out.add(off) as *mut __m128i, ck.cost16_u8(rp.add(off)));
        }
    }
}
