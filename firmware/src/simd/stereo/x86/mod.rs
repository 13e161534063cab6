//! The x86-64 kernels: horizontal minima, census costs, winner-take-all and uniqueness,
//! gradient sub-pixel sums and the right-image minimum; the path recurrences are in
//! [`paths`].

use core::arch::x86_64::*;

pub(crate) use crate::simd::{Avx2, Avx512};
use crate::stereo::kernels::Kernels;
use crate::stereo::{Job, LK_RX, LK_RY, StereoStats, run_with};

use crate::stereo::kernels::{
    BackwardRow, CostCache, ForwardRow, LEAD, PAD, PathCall, PathStep, RowInputs, SLOT_PAD,
    SumMode, lk_sums_scalar, paths_scalar, right_min_scalar, right_min_window_scalar,
    second_min_scalar, wta_scalar,
};

mod paths;
mod rows;
pub(crate) use paths::*;
pub(crate) use rows::*;

// ----------------------------------------------------------------------------------------
// The engine compiled for each instruction set.

/// The engine ([`crate::stereo::engine::run_with`]) compiled for AVX2, its kernels inlined.
pub(crate) fn run_avx2(t: Avx2, job: Job<'_>) -> StereoStats {
    // SAFETY: the token proves AVX2; the function has no other precondition.
    unsafe { run_avx2_inner(t, job) }
}

#[target_feature(enable = "avx2")]
unsafe fn run_avx2_inner(t: Avx2, job: Job<'_>) -> StereoStats {
    run_with(Kernels::Avx2(t), job)
}

/// The engine compiled for AVX-512 (F, BW, VL, BITALG), its kernels inlined.
pub(crate) fn run_avx512(t: Avx512, job: Job<'_>) -> StereoStats {
    // SAFETY: the token proves AVX-512 F/BW/VL/BITALG; no other precondition.
    unsafe { run_avx512_inner(t, job) }
}

#[target_feature(enable = "avx512f,avx512bw,avx512vl,avx512bitalg,avx2")]
unsafe fn run_avx512_inner(t: Avx512, job: Job<'_>) -> StereoStats {
    run_with(Kernels::Avx512(t), job)
}

// ----------------------------------------------------------------------------------------
// Horizontal minimum helpers.

#[inline]
#[target_feature(enable = "avx2")]
fn hmin256(v: __m256i) -> u16 {
    let m = _mm_min_epu16(_mm256_castsi256_si128(v), _mm256_extracti128_si256::<1>(v));
    (_mm_cvtsi128_si32(_mm_minpos_epu16(m)) & 0xFFFF) as u16
}

#[inline]
#[target_feature(enable = "avx512f,avx512bw,avx512vl,avx2")]
fn hmin512(v: __m512i) -> u16 {
    let m = _mm256_min_epu16(_mm512_castsi512_si256(v), _mm512_extracti64x4_epi64::<1>(v));
    hmin256(m)
}

/// Lane mask of the chunk of 32 starting at `off` of a vector of `n` (a multiple of 16).
#[inline]
fn chunk_mask(off: usize, n: usize) -> u32 {
    if off + 32 <= n { u32::MAX } else { 0xFFFF }
}

// ----------------------------------------------------------------------------------------
// Census costs.

/// Constants of the AVX2 census cost: popcount by nibble lookup, then a reorder of the four
/// 64-bit sums of each of four vectors into 16 consecutive u16.
#[derive(Clone, Copy)]
pub(crate) struct CostAvx2 {
    lut: __m256i,
    low: __m256i,
    c: __m256i,
    masks: [__m256i; 4],
    perm: __m256i,
}

impl CostAvx2 {
    #[inline]
    #[target_feature(enable = "avx2")]
    pub(crate) fn new(cl: u64) -> Self {
        // Vector k of a group of 16 disparities holds d = 4k..4k+3, lanes 0,1 in the low
        // half and 2,3 in the high half; move the two sums of each half to dword k.
        let m = |k: usize| {
            let mut b = [-128i8; 16];
            b[4 * k] = 0;
            b[4 * k + 2] = 8;
            _mm256_setr_epi8(
                b[0], b[1], b[2], b[3], b[4], b[5], b[6], b[7], b[8], b[9], b[10], b[11], b[12],
                b[13], b[14], b[15], b[0], b[1], b[2], b[3], b[4], b[5], b[6], b[7], b[8], b[9],
                b[10], b[11], b[12], b[13], b[14], b[15],
            )
        };
        Self {
            lut: _mm256_setr_epi8(
                0, 1, 1, 2, 1, 2, 2, 3, 1, 2, 2, 3, 2, 3, 3, 4, 0, 1, 1, 2, 1, 2, 2, 3, 1, 2, 2, 3,
                2, 3, 3, 4,
            ),
            low: _mm256_set1_epi8(0x0F),
            c: _mm256_set1_epi64x(cl as i64),
            masks: [m(0), m(1), m(2), m(3)],
            perm: _mm256_setr_epi32(0, 4, 1, 5, 2, 6, 3, 7),
        }
    }

    /// Costs of 16 consecutive disparities from 16 right descriptors at `p`.
    ///
    /// # Safety
    /// AVX2 available, `p` valid for reading 16 `u64`.
    #[inline]
    #[target_feature(enable = "avx2")]
    pub(crate) unsafe fn cost16(&self, p: *const u64) -> __m256i {
        let zero = _mm256_setzero_si256();
        let mut acc = zero;
        for (k, mask) in self.masks.iter().enumerate() {
            // SAFETY: 4k + 4 <= 16 descriptors, by the contract.
            let v = unsafe { _mm256_loadu_si256(p.add(4 * k) as *const __m256i) };
            let x = _mm256_xor_si256(v, self.c);
            let lo = _mm256_and_si256(x, self.low);
            let hi = _mm256_and_si256(_mm256_srli_epi16::<4>(x), self.low);
            let cnt = _mm256_add_epi8(
                _mm256_shuffle_epi8(self.lut, lo),
                _mm256_shuffle_epi8(self.lut, hi),
            );
            let s = _mm256_sad_epu8(cnt, zero);
            acc = _mm256_or_si256(acc, _mm256_shuffle_epi8(s, *mask));
        }
        _mm256_permutevar8x32_epi32(acc, self.perm)
    }

    /// Costs of 32 consecutive disparities as bytes (every cost is at most 64).
    ///
    /// # Safety
    /// AVX2 available, `p` valid for reading 32 `u64`.
    #[inline(always)]
    pub(crate) unsafe fn cost32_u8(&self, p: *const u64) -> __m256i {
        // SAFETY: AVX2 and descriptors 0..32 of `p`, by the contract (inlined, so into the
        // AVX2 caller's code).
        unsafe {
            let (a, b) = (self.cost16(p), self.cost16(p.add(16)));
            _mm256_permute4x64_epi64::<0b11_01_10_00>(_mm256_packus_epi16(a, b))
        }
    }

    /// Costs of 16 consecutive disparities as bytes.
    ///
    /// # Safety
    /// AVX2 available, `p` valid for reading 16 `u64`.
    #[inline(always)]
    pub(crate) unsafe fn cost16_u8(&self, p: *const u64) -> __m128i {
        // SAFETY: AVX2 and descriptors 0..16 of `p`, by the contract (inlined, as above).
        unsafe {
            let a = self.cost16(p);
            _mm_packus_epi16(_mm256_castsi256_si128(a), _mm256_extracti128_si256::<1>(a))
        }
    }
}

// ----------------------------------------------------------------------------------------
// Winner-take-all and uniqueness.

#[inline]
pub(crate) fn wta_avx2(_t: Avx2, t: &[u16]) -> (u16, usize) {
    if t.is_empty() || !t.len().is_multiple_of(16) {
        return wta_scalar(t);
    }
    // SAFETY: the token proves AVX2; length checked above.
    unsafe { wta_avx2_inner(t) }
}

#[inline]
#[target_feature(enable = "avx2")]
unsafe fn wta_avx2_inner(t: &[u16]) -> (u16, usize) {
    let n = t.len();
    let p = t.as_ptr();
    let mut acc = _mm256_set1_epi16(PAD as i16);
    let mut off = 0;
    while off < n {
        // SAFETY: off + 16 <= n.
        let v = unsafe { _mm256_loadu_si256(p.add(off) as *const __m256i) };
        acc = _mm256_min_epu16(acc, v);
        off += 16;
    }
    let m = hmin256(acc);
    if m == PAD {
        return wta_scalar(t);
    }
    let mv = _mm256_set1_epi16(m as i16);
    let mut off = 0;
    while off < n {
        // SAFETY: off + 16 <= n.
        let v = unsafe { _mm256_loadu_si256(p.add(off) as *const __m256i) };
        let bits = _mm256_movemask_epi8(_mm256_cmpeq_epi16(v, mv)) as u32;
        if bits != 0 {
            return (m, off + bits.trailing_zeros() as usize / 2);
        }
        off += 16;
    }
    wta_scalar(t)
}

#[inline]
pub(crate) fn wta_avx512(_t: Avx512, t: &[u16]) -> (u16, usize) {
    if t.is_empty() || !t.len().is_multiple_of(16) {
        return wta_scalar(t);
    }
    // SAFETY: the token proves AVX-512 F/BW/VL; length checked above.
    unsafe { wta_avx512_inner(t) }
}

#[inline]
#[target_feature(enable = "avx512f,avx512bw,avx512vl,avx2")]
unsafe fn wta_avx512_inner(t: &[u16]) -> (u16, usize) {
    let n = t.len();
    let p = t.as_ptr();
    let mut acc = _mm512_set1_epi16(PAD as i16);
    let mut off = 0;
    while off < n {
        let mk = chunk_mask(off, n);
        // SAFETY: the lanes of `mk` lie inside t.
        let v = unsafe { _mm512_maskz_loadu_epi16(mk, p.add(off) as *const i16) };
        acc = _mm512_mask_min_epu16(acc, mk, acc, v);
        off += 32;
    }
    let m = hmin512(acc);
    if m == PAD {
        return wta_scalar(t);
    }
    let mv = _mm512_set1_epi16(m as i16);
    let mut off = 0;
    while off < n {
        let mk = chunk_mask(off, n);
        // SAFETY: the lanes of `mk` lie inside t.
        let v = unsafe { _mm512_maskz_loadu_epi16(mk, p.add(off) as *const i16) };
        let bits = _mm512_mask_cmpeq_epi16_mask(mk, v, mv);
        if bits != 0 {
            return (m, off + bits.trailing_zeros() as usize);
        }
        off += 32;
    }
    wta_scalar(t)
}

#[inline]
pub(crate) fn second_min_avx2(_t: Avx2, t: &[u16], lo: usize, hi: usize) -> u16 {
    if !t.len().is_multiple_of(16) || t.len() > i16::MAX as usize / 2 || hi > t.len() {
        return second_min_scalar(t, lo, hi);
    }
    // SAFETY: the token proves AVX2; length checked above.
    unsafe { second_min_avx2_inner(t, lo, hi) }
}

#[inline]
#[target_feature(enable = "avx2")]
unsafe fn second_min_avx2_inner(t: &[u16], lo: usize, hi: usize) -> u16 {
    let n = t.len();
    let p = t.as_ptr();
    let iota = _mm256_setr_epi16(0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15);
    let lo1 = _mm256_set1_epi16(lo as i16 - 1);
    let hi1 = _mm256_set1_epi16(hi as i16 + 1);
    let padv = _mm256_set1_epi16(PAD as i16);
    let mut acc = padv;
    let mut off = 0;
    while off < n {
        let idx = _mm256_add_epi16(iota, _mm256_set1_epi16(off as i16));
        let inside = _mm256_and_si256(_mm256_cmpgt_epi16(idx, lo1), _mm256_cmpgt_epi16(hi1, idx));
        // SAFETY: off + 16 <= n.
        let v = unsafe { _mm256_loadu_si256(p.add(off) as *const __m256i) };
        acc = _mm256_min_epu16(acc, _mm256_blendv_epi8(v, padv, inside));
        off += 16;
    }
    hmin256(acc)
}

#[inline]
pub(crate) fn second_min_avx512(_t: Avx512, t: &[u16], lo: usize, hi: usize) -> u16 {
    if !t.len().is_multiple_of(16) || t.len() > i16::MAX as usize / 2 || hi > t.len() {
        return second_min_scalar(t, lo, hi);
    }
    // SAFETY: the token proves AVX-512 F/BW/VL; length checked above.
    unsafe { second_min_avx512_inner(t, lo, hi) }
}

static IOTA32: [u16; 32] = {
    let mut a = [0u16; 32];
    let mut i = 0;
    while i < 32 {
        a[i] = i as u16;
        i += 1;
    }
    a
};

#[inline]
#[target_feature(enable = "avx512f,avx512bw,avx512vl,avx2")]
unsafe fn second_min_avx512_inner(t: &[u16], lo: usize, hi: usize) -> u16 {
    let n = t.len();
    let p = t.as_ptr();
    // SAFETY: IOTA32 holds 32 u16 = 64 bytes.
    let iota = unsafe { _mm512_loadu_si512(IOTA32.as_ptr() as *const __m512i) };
    let lov = _mm512_set1_epi16(lo as i16);
    let hiv = _mm512_set1_epi16(hi as i16);
    let padv = _mm512_set1_epi16(PAD as i16);
    let mut acc = padv;
    let mut off = 0;
    while off < n {
        let mk = chunk_mask(off, n);
        let idx = _mm512_add_epi16(iota, _mm512_set1_epi16(off as i16));
        let inside = _mm512_cmpge_epu16_mask(idx, lov) & _mm512_cmple_epu16_mask(idx, hiv);
        // SAFETY: the lanes of `mk` lie inside t.
        let v = unsafe { _mm512_maskz_loadu_epi16(mk, p.add(off) as *const i16) };
        let v = _mm512_mask_mov_epi16(v, inside, padv);
        acc = _mm512_mask_min_epu16(acc, mk, acc, v);
        off += 32;
    }
    hmin512(acc)
}

// ----------------------------------------------------------------------------------------
// Gradient sub-pixel sums (window 7 x 5).

#[inline]
pub(crate) fn lk_sums_avx2(
    _t: Avx2,
    lrows: &[&[u8]; 2 * LK_RY + 1],
    rrows: &[&[u8]; 2 * LK_RY + 1],
    x: usize,
    xr: usize,
) -> (i32, i32) {
    // 8-byte loads: left x - 3..x + 5, right xr - 4..xr + 6.
    let ok = LK_RX == 3
        && x >= LK_RX
        && xr > LK_RX
        && lrows.iter().all(|l| x + 5 <= l.len())
        && rrows.iter().all(|r| xr + 6 <= r.len());
    if !ok {
        return lk_sums_scalar(lrows, rrows, x, xr);
    }
    // SAFETY: the token proves AVX2; the 8-byte windows were checked above.
    unsafe { lk_sums_avx2_inner(lrows, rrows, x, xr) }
}

#[inline]
#[target_feature(enable = "avx2")]
unsafe fn lk_sums_avx2_inner(
    lrows: &[&[u8]; 2 * LK_RY + 1],
    rrows: &[&[u8]; 2 * LK_RY + 1],
    x: usize,
    xr: usize,
) -> (i32, i32) {
    // Lane 7 is outside the 7-wide window.
    let keep = _mm_setr_epi16(-1, -1, -1, -1, -1, -1, -1, 0);
    let mut num = _mm_setzero_si128();
    let mut den = _mm_setzero_si128();
    for (l, r) in lrows.iter().zip(rrows) {
        // SAFETY: x - 3 + 8 <= l.len() and xr - 4 + 10 <= r.len(), checked by the caller.
        let (lv, r0, r1, r2) = unsafe {
            (
                _mm_loadl_epi64(l.as_ptr().add(x - 3) as *const __m128i),
                _mm_loadl_epi64(r.as_ptr().add(xr - 4) as *const __m128i),
                _mm_loadl_epi64(r.as_ptr().add(xr - 3) as *const __m128i),
                _mm_loadl_epi64(r.as_ptr().add(xr - 2) as *const __m128i),
            )
        };
        let gx = _mm_and_si128(
            _mm_sub_epi16(_mm_cvtepu8_epi16(r2), _mm_cvtepu8_epi16(r0)),
            keep,
        );
        let e = _mm_sub_epi16(_mm_cvtepu8_epi16(r1), _mm_cvtepu8_epi16(lv));
        num = _mm_add_epi32(num, _mm_madd_epi16(e, gx));
        den = _mm_add_epi32(den, _mm_madd_epi16(gx, gx));
    }
    let hsum = |v: __m128i| {
        let v = _mm_add_epi32(v, _mm_shuffle_epi32::<0b01_00_11_10>(v));
        let v = _mm_add_epi32(v, _mm_shuffle_epi32::<0b10_11_00_01>(v));
        _mm_cvtsi128_si32(v)
    };
    (hsum(num), hsum(den))
}

// ----------------------------------------------------------------------------------------
// Right disparities from the total row.

#[inline]
pub(crate) fn right_min_window_avx2(
    _t: Avx2,
    tot: &[u16],
    top_d: u16,
    best: &mut [u16],
    out: &mut [u16],
) {
    let m = tot.len();
    if best.len() != m || out.len() != m || !m.is_multiple_of(16) || usize::from(top_d) + 1 < m {
        return right_min_window_scalar(tot, top_d, best, out);
    }
    // SAFETY: the token proves AVX2; the three lengths are equal multiples of 16.
    unsafe { right_min_window_avx2_inner(tot, top_d, best, out) }
}

/// # Safety
/// AVX2 available; `tot`, `best` and `out` of the same length, a multiple of 16, and
/// `top_d + 1 >= tot.len()`.
#[inline]
#[target_feature(enable = "avx2")]
unsafe fn right_min_window_avx2_inner(tot: &[u16], top_d: u16, best: &mut [u16], out: &mut [u16]) {
    let m = tot.len();
    // Reverses the 8 u16 of each 128-bit half; the halves are then swapped.
    let rev = _mm256_setr_epi8(
        14, 15, 12, 13, 10, 11, 8, 9, 6, 7, 4, 5, 2, 3, 0, 1, 14, 15, 12, 13, 10, 11, 8, 9, 6, 7,
        4, 5, 2, 3, 0, 1,
    );
    let iota = _mm256_setr_epi16(0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15);
    let (tp, bp, op) = (tot.as_ptr(), best.as_mut_ptr(), out.as_mut_ptr());
    let mut i = 0;
    while i < m {
        // Lanes i..i + 16 take tot[m - 1 - i - q], q = 0..16: tot[m - 16 - i..m - i] reversed.
        // SAFETY: i + 16 <= m, so m - 16 - i..m - i and i..i + 16 lie inside the slices.
        unsafe {
            let t = _mm256_loadu_si256(tp.add(m - 16 - i) as *const __m256i);
            let t = _mm256_permute4x64_epi64::<0b01_00_11_10>(_mm256_shuffle_epi8(t, rev));
            let b = _mm256_loadu_si256(bp.add(i) as *const __m256i);
            let o = _mm256_loadu_si256(op.add(i) as *const __m256i);
            // Totals and PAD are below 0x8000: the signed compare is the unsigned one.
            let lt = _mm256_cmpgt_epi16(b, t);
            _mm256_storeu_si256(bp.add(i) as *mut __m256i, _mm256_min_epi16(b, t));
            let d = _mm256_sub_epi16(_mm256_set1_epi16((top_d as usize - i) as i16), iota);
            _mm256_storeu_si256(op.add(i) as *mut __m256i, _mm256_blendv_epi8(o, d, lt));
        }
        i += 16;
    }
}

pub(crate) fn right_min_avx2(_t: Avx2, trow: &[u16], width: usize, nd: usize, out: &mut [u16]) {
    let s = nd + SLOT_PAD;
    if nd == 0
        || !nd.is_multiple_of(16)
        || width > i16::MAX as usize / 2
        || out.len() < width
        || trow.len() < LEAD + width * s + SLOT_PAD
    {
        return right_min_scalar(trow, width, nd, out);
    }
    // SAFETY: the token proves AVX2; lengths checked above.
    unsafe { right_min_avx2_inner(trow, width, nd, out) }
}

#[target_feature(enable = "avx2")]
unsafe fn right_min_avx2_inner(trow: &[u16], width: usize, nd: usize, out: &mut [u16]) {
    let s = nd + SLOT_PAD;
    let p = trow.as_ptr();
    let iota = _mm256_setr_epi16(0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15);
    let mut base = 0usize;
    while base < width {
        // Lane q holds the right pixel xr = hi - q.
        let hi = base + 15;
        let mut best = _mm256_set1_epi16(PAD as i16);
        let mut bx = _mm256_setzero_si256();
        let end = (hi + nd).min(width);
        for x in base..end {
            // Lane q reads total(x, d) with d = x - hi + q, in -15..nd + 15: outside 0..nd
            // that is a PAD of this slot or of the previous one (or the leading PADs).
            // SAFETY: index LEAD + x*s + x - hi >= LEAD - 15 >= 1 and its last lane is
            // at most LEAD + (width - 1) * s + nd + 15 < trow.len().
            let v = unsafe { _mm256_loadu_si256(p.add(LEAD + x * s + x - hi) as *const __m256i) };
            let lt = _mm256_cmpgt_epi16(best, v);
            best = _mm256_min_epi16(best, v);
            bx = _mm256_blendv_epi8(bx, _mm256_set1_epi16(x as i16), lt);
        }
        let d = _mm256_add_epi16(_mm256_sub_epi16(bx, _mm256_set1_epi16(hi as i16)), iota);
        let mut tmp = [0u16; 16];
        // SAFETY: tmp holds 16 u16.
        unsafe { _mm256_storeu_si256(tmp.as_mut_ptr() as *mut __m256i, d) };
        for (q, &v) in tmp.iter().enumerate() {
            let xr = hi - q;
            if let Some(o) = out.get_mut(xr).filter(|_| xr < width) {
                *o = v;
            }
        }
        base += 16;
    }
}
