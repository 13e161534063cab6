//! x86-64 SIMD versions of the stereo kernels in `crate::stereo::kernels` (AVX2 and
//! AVX-512), reached only through the tokens of [`super`].
//!
//! Each crate-visible wrapper checks every slice length the raw-pointer loop relies on, and
//! returns the scalar result when a check fails (never reached from the engine, whose buffers
//! are laid out for these sizes). Semantics are those of the scalar kernels, integer for
//! integer: same saturation-free arithmetic (all values stay below `PAD` + 255), same
//! first-minimum tie breaking.

#[cfg(target_arch = "x86_64")]
pub(crate) use x86::*;

#[cfg(target_arch = "x86_64")]
mod x86 {
    use core::arch::x86_64::*;

    pub(crate) use crate::simd::{Avx2, Avx512};
    use crate::stereo::{LK_RX, LK_RY};

    use crate::stereo::kernels::{
        LEAD, PAD, Planes, SLOT_PAD, lk_sums_scalar, path1_scalar, path4_scalar, right_min_scalar,
        second_min_scalar, wta_scalar,
    };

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

    // ----------------------------------------------------------------------------------------
    // Census costs.

    /// Constants of the AVX2 census cost: popcount by nibble lookup, then a reorder of the four
    /// 64-bit sums of each of four vectors into 16 consecutive u16.
    #[derive(Clone, Copy)]
    struct CostAvx2 {
        lut: __m256i,
        low: __m256i,
        c: __m256i,
        masks: [__m256i; 4],
        perm: __m256i,
    }

    impl CostAvx2 {
        #[inline]
        #[target_feature(enable = "avx2")]
        fn new(cl: u64) -> Self {
            // Vector k of a group of 16 disparities holds d = 4k..4k+3, lanes 0,1 in the low
            // half and 2,3 in the high half; move the two sums of each half to dword k.
            let m = |k: usize| {
                let mut b = [-128i8; 16];
                b[4 * k] = 0;
                b[4 * k + 2] = 8;
                _mm256_setr_epi8(
                    b[0], b[1], b[2], b[3], b[4], b[5], b[6], b[7], b[8], b[9], b[10], b[11],
                    b[12], b[13], b[14], b[15], b[0], b[1], b[2], b[3], b[4], b[5], b[6], b[7],
                    b[8], b[9], b[10], b[11], b[12], b[13], b[14], b[15],
                )
            };
            Self {
                lut: _mm256_setr_epi8(
                    0, 1, 1, 2, 1, 2, 2, 3, 1, 2, 2, 3, 2, 3, 3, 4, 0, 1, 1, 2, 1, 2, 2, 3, 1, 2,
                    2, 3, 2, 3, 3, 4,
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
        unsafe fn cost16(&self, p: *const u64) -> __m256i {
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
    }

    // ----------------------------------------------------------------------------------------
    // Path recurrences on u8 slots.
    //
    // Every slot is updated in place: the new values of a chunk overlap element `off` of the
    // next chunk (read there as d - 1), so each chunk's store waits until the next chunk has
    // been loaded (`pending`).

    fn path_ok(n: usize, rrev: &[u64], slot: &[u8], sum: &[u16]) -> bool {
        n > 0 && n.is_multiple_of(16) && rrev.len() >= n && slot.len() >= n + 2 && sum.len() >= n
    }

    #[allow(clippy::too_many_arguments)]
    pub(crate) fn path1_avx2(
        _t: Avx2,
        n: usize,
        cl: u64,
        rrev: &[u64],
        slot: &mut [u8],
        minprev: u16,
        p1: u16,
        p2: u16,
        sum: &mut [u16],
    ) -> u16 {
        if !path_ok(n, rrev, slot, sum) {
            return path1_scalar(n, cl, rrev, slot, minprev, p1, p2, sum);
        }
        // SAFETY: the token proves AVX2; lengths checked above.
        unsafe {
            path_n_avx2::<1>(
                n,
                cl,
                rrev,
                [slot.as_mut_ptr()],
                [minprev],
                p1,
                [p2],
                sum,
                false,
            )[0]
        }
    }

    #[allow(clippy::too_many_arguments)]
    pub(crate) fn path4_avx2(
        _t: Avx2,
        n: usize,
        cl: u64,
        rrev: &[u64],
        slots: [&mut [u8]; 4],
        minprev: [u16; 4],
        p1: u16,
        p2: [u16; 4],
        sum: &mut [u16],
    ) -> [u16; 4] {
        if !slots.iter().all(|s| path_ok(n, rrev, s, sum)) {
            return path4_scalar(n, cl, rrev, slots, minprev, p1, p2, sum);
        }
        let ptrs = slots.map(|s| s.as_mut_ptr());
        // SAFETY: the token proves AVX2; lengths of all four slots checked above, and the
        // slots are distinct `&mut` borrows, so the pointers do not alias.
        unsafe { path_n_avx2::<4>(n, cl, rrev, ptrs, minprev, p1, p2, sum, true) }
    }

    /// `N` paths over the same costs; `store` = store the sum (else add to it).
    ///
    /// # Safety
    /// AVX2 available; `n` a multiple of 16, `rrev.len() >= n`, `sum.len() >= n`, each pointer
    /// valid for reads and writes of `n + 2` bytes, not aliasing each other or `sum`/`cost`.
    #[target_feature(enable = "avx2")]
    #[allow(clippy::too_many_arguments)]
    unsafe fn path_n_avx2<const N: usize>(
        n: usize,
        cl: u64,
        rrev: &[u64],
        bp: [*mut u8; N],
        minprev: [u16; N],
        p1: u16,
        p2: [u16; N],
        sum: &mut [u16],
        store: bool,
    ) -> [u16; N] {
        let ck = CostAvx2::new(cl);
        let rp = rrev.as_ptr();
        let p1v = _mm256_set1_epi16(p1 as i16);
        let capv = core::array::from_fn::<_, N, _>(|i| {
            _mm256_set1_epi16(minprev[i].wrapping_add(p2[i]) as i16)
        });
        let mpv = minprev.map(|m| _mm256_set1_epi16(m as i16));
        let mut acc = [_mm256_set1_epi16(PAD as i16); N];
        let mut pending = [_mm256_setzero_si256(); N];
        let sp = sum.as_mut_ptr();
        let mut off = 0;
        while off < n {
            // SAFETY: off + 16 <= n: slot bytes off..off + 18 <= n + 2, rrev and sum elements
            // off..off + 16 <= n; pending stores cover slot bytes off - 15..=off <= n.
            unsafe {
                let c = ck.cost16(rp.add(off));
                let mut s = if store {
                    _mm256_setzero_si256()
                } else {
                    _mm256_loadu_si256(sp.add(off) as *const __m256i)
                };
                for i in 0..N {
                    let b = bp[i];
                    let m1 = _mm256_cvtepu8_epi16(_mm_loadu_si128(b.add(off) as *const __m128i));
                    let cur =
                        _mm256_cvtepu8_epi16(_mm_loadu_si128(b.add(off + 1) as *const __m128i));
                    let pl =
                        _mm256_cvtepu8_epi16(_mm_loadu_si128(b.add(off + 2) as *const __m128i));
                    let t = _mm256_min_epu16(
                        cur,
                        _mm256_min_epu16(_mm256_add_epi16(m1, p1v), _mm256_add_epi16(pl, p1v)),
                    );
                    let t = _mm256_min_epu16(t, capv[i]);
                    let v = _mm256_add_epi16(c, _mm256_sub_epi16(t, mpv[i]));
                    if off > 0 {
                        store8_avx2(b.add(off - 15), pending[i]);
                    }
                    pending[i] = v;
                    acc[i] = _mm256_min_epu16(acc[i], v);
                    s = _mm256_add_epi16(s, v);
                }
                _mm256_storeu_si256(sp.add(off) as *mut __m256i, s);
            }
            off += 16;
        }
        for i in 0..N {
            // SAFETY: n >= 16; slot bytes n - 15..=n.
            unsafe { store8_avx2(bp[i].add(n - 15), pending[i]) };
        }
        acc.map(|a| hmin256(a))
    }

    /// Stores the low bytes of 16 u16 lanes (all <= 255) to `p..p + 16`.
    ///
    /// # Safety
    /// AVX2 available, `p` valid for 16 bytes of writes.
    #[inline]
    #[target_feature(enable = "avx2")]
    unsafe fn store8_avx2(p: *mut u8, v: __m256i) {
        let packed = _mm256_permute4x64_epi64::<0b1000>(_mm256_packus_epi16(v, v));
        // SAFETY: by the contract of the function.
        unsafe { _mm_storeu_si128(p as *mut __m128i, _mm256_castsi256_si128(packed)) };
    }

    /// The AVX-512 kernel reads the right descriptors as 8 byte planes (see [`Planes`]).
    fn planes_ok(n: usize, p: &Planes<'_>) -> bool {
        p.start.checked_add(n + 64).is_some_and(|e| {
            e <= p.stride && p.stride.checked_mul(8).is_some_and(|t| t <= p.bytes.len())
        })
    }

    #[allow(clippy::too_many_arguments)]
    pub(crate) fn path1_avx512(
        _t: Avx512,
        n: usize,
        cl: u64,
        rrev: &[u64],
        planes: &Planes<'_>,
        slot: &mut [u8],
        minprev: u16,
        p1: u16,
        p2: u16,
        sum: &mut [u16],
    ) -> u16 {
        if !path_ok(n, rrev, slot, sum) || !planes_ok(n, planes) {
            return path1_scalar(n, cl, rrev, slot, minprev, p1, p2, sum);
        }
        // SAFETY: the token proves AVX-512 F/BW/VL/BITALG; lengths checked above.
        unsafe {
            path_n_avx512::<1>(
                n,
                cl,
                planes,
                [slot.as_mut_ptr()],
                [minprev],
                p1,
                [p2],
                sum,
                false,
            )[0]
        }
    }

    #[allow(clippy::too_many_arguments)]
    pub(crate) fn path4_avx512(
        _t: Avx512,
        n: usize,
        cl: u64,
        rrev: &[u64],
        planes: &Planes<'_>,
        slots: [&mut [u8]; 4],
        minprev: [u16; 4],
        p1: u16,
        p2: [u16; 4],
        sum: &mut [u16],
    ) -> [u16; 4] {
        if !slots.iter().all(|s| path_ok(n, rrev, s, sum)) || !planes_ok(n, planes) {
            return path4_scalar(n, cl, rrev, slots, minprev, p1, p2, sum);
        }
        let ptrs = slots.map(|s| s.as_mut_ptr());
        // SAFETY: the token proves AVX-512 F/BW/VL/BITALG; lengths of all four slots checked
        // above, distinct `&mut` borrows do not alias.
        unsafe { path_n_avx512::<4>(n, cl, planes, ptrs, minprev, p1, p2, sum, true) }
    }

    /// Lane mask of the chunk of 32 starting at `off` of a vector of `n` (a multiple of 16).
    #[inline]
    fn chunk_mask(off: usize, n: usize) -> u32 {
        if off + 32 <= n { u32::MAX } else { 0xFFFF }
    }

    /// `N` paths, 64 disparities per step in `u8` lanes (saturating adds; equal to the scalar
    /// `u16` arithmetic because every path cost stays <= 255 and the cap is clamped to 255,
    /// which never binds below a slot value). Costs from the byte planes with VPOPCNTB.
    ///
    /// # Safety
    /// AVX-512 F/BW/VL/BITALG available; `n` a multiple of 16, `planes_ok(n, planes)`,
    /// `sum.len() >= n`, each pointer valid for reads and writes of `n + 2` bytes, no aliasing.
    #[target_feature(enable = "avx512f,avx512bw,avx512vl,avx512bitalg,avx2")]
    #[allow(clippy::too_many_arguments)]
    unsafe fn path_n_avx512<const N: usize>(
        n: usize,
        cl: u64,
        planes: &Planes<'_>,
        bp: [*mut u8; N],
        minprev: [u16; N],
        p1: u16,
        p2: [u16; N],
        sum: &mut [u16],
        store: bool,
    ) -> [u16; N] {
        let cb: [__m512i; 8] = core::array::from_fn(|b| _mm512_set1_epi8((cl >> (8 * b)) as i8));
        let pp = planes.bytes.as_ptr();
        let p1v = _mm512_set1_epi8(p1.min(255) as i8);
        let capv = core::array::from_fn::<_, N, _>(|i| {
            _mm512_set1_epi8(minprev[i].saturating_add(p2[i]).min(255) as u8 as i8)
        });
        let mpv = minprev.map(|m| _mm512_set1_epi8(m.min(255) as u8 as i8));
        let mut acc = [_mm512_set1_epi8(-1); N];
        let mut pending = [_mm512_setzero_si512(); N];
        let mut pending_off = 0usize;
        let mut pending_mask = 0u64;
        let sp = sum.as_mut_ptr();
        let mut off = 0;
        while off < n {
            let mk: u64 = if off + 64 <= n {
                u64::MAX
            } else {
                (1u64 << (n - off)) - 1
            };
            let (mlo, mhi) = (mk as u32, (mk >> 32) as u32);
            // SAFETY: the lanes enabled by `mk` are off..min(off + 64, n): slot bytes up to
            // n + 2, sum elements below n, plane bytes below start + n <= stride in each of the
            // 8 planes. Masked-off lanes are not accessed. Pending stores cover the previous
            // chunk, slot bytes 1..=n.
            unsafe {
                let mut c = _mm512_setzero_si512();
                for (b, cbb) in cb.iter().enumerate() {
                    let r = _mm512_maskz_loadu_epi8(
                        mk,
                        pp.add(b * planes.stride + planes.start + off) as *const i8,
                    );
                    c = _mm512_add_epi8(c, _mm512_popcnt_epi8(_mm512_xor_si512(r, *cbb)));
                }
                let (mut slo, mut shi) = if store {
                    (_mm512_setzero_si512(), _mm512_setzero_si512())
                } else {
                    (
                        _mm512_maskz_loadu_epi16(mlo, sp.add(off) as *const i16),
                        _mm512_maskz_loadu_epi16(mhi, sp.add(off + 32) as *const i16),
                    )
                };
                for i in 0..N {
                    let b = bp[i];
                    let m1 = _mm512_maskz_loadu_epi8(mk, b.add(off) as *const i8);
                    let cur = _mm512_maskz_loadu_epi8(mk, b.add(off + 1) as *const i8);
                    let pl = _mm512_maskz_loadu_epi8(mk, b.add(off + 2) as *const i8);
                    let t = _mm512_min_epu8(
                        cur,
                        _mm512_min_epu8(_mm512_adds_epu8(m1, p1v), _mm512_adds_epu8(pl, p1v)),
                    );
                    let t = _mm512_min_epu8(t, capv[i]);
                    let v = _mm512_add_epi8(c, _mm512_sub_epi8(t, mpv[i]));
                    if off > 0 {
                        _mm512_mask_storeu_epi8(
                            b.add(pending_off + 1) as *mut i8,
                            pending_mask,
                            pending[i],
                        );
                    }
                    pending[i] = v;
                    acc[i] = _mm512_mask_min_epu8(acc[i], mk, acc[i], v);
                    slo = _mm512_add_epi16(slo, _mm512_cvtepu8_epi16(_mm512_castsi512_si256(v)));
                    shi = _mm512_add_epi16(
                        shi,
                        _mm512_cvtepu8_epi16(_mm512_extracti64x4_epi64::<1>(v)),
                    );
                }
                _mm512_mask_storeu_epi16(sp.add(off) as *mut i16, mlo, slo);
                _mm512_mask_storeu_epi16(sp.add(off + 32) as *mut i16, mhi, shi);
            }
            pending_off = off;
            pending_mask = mk;
            off += 64;
        }
        for i in 0..N {
            // SAFETY: the last chunk's lanes lie in pending_off + 1..=n of each slot.
            unsafe {
                _mm512_mask_storeu_epi8(
                    bp[i].add(pending_off + 1) as *mut i8,
                    pending_mask,
                    pending[i],
                )
            };
        }
        acc.map(|a| {
            let m = _mm256_min_epu8(_mm512_castsi512_si256(a), _mm512_extracti64x4_epi64::<1>(a));
            let m = _mm_min_epu8(_mm256_castsi256_si128(m), _mm256_extracti128_si256::<1>(m));
            hmin256(_mm256_cvtepu8_epi16(m))
        })
    }

    // ----------------------------------------------------------------------------------------
    // Winner-take-all and uniqueness.

    pub(crate) fn wta_avx2(_t: Avx2, t: &[u16]) -> (u16, usize) {
        if t.is_empty() || !t.len().is_multiple_of(16) {
            return wta_scalar(t);
        }
        // SAFETY: the token proves AVX2; length checked above.
        unsafe { wta_avx2_inner(t) }
    }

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

    pub(crate) fn wta_avx512(_t: Avx512, t: &[u16]) -> (u16, usize) {
        if t.is_empty() || !t.len().is_multiple_of(16) {
            return wta_scalar(t);
        }
        // SAFETY: the token proves AVX-512 F/BW/VL; length checked above.
        unsafe { wta_avx512_inner(t) }
    }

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

    pub(crate) fn second_min_avx2(_t: Avx2, t: &[u16], lo: usize, hi: usize) -> u16 {
        if !t.len().is_multiple_of(16) || t.len() > i16::MAX as usize / 2 || hi > t.len() {
            return second_min_scalar(t, lo, hi);
        }
        // SAFETY: the token proves AVX2; length checked above.
        unsafe { second_min_avx2_inner(t, lo, hi) }
    }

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
            let inside =
                _mm256_and_si256(_mm256_cmpgt_epi16(idx, lo1), _mm256_cmpgt_epi16(hi1, idx));
            // SAFETY: off + 16 <= n.
            let v = unsafe { _mm256_loadu_si256(p.add(off) as *const __m256i) };
            acc = _mm256_min_epu16(acc, _mm256_blendv_epi8(v, padv, inside));
            off += 16;
        }
        hmin256(acc)
    }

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
                let v =
                    unsafe { _mm256_loadu_si256(p.add(LEAD + x * s + x - hi) as *const __m256i) };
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
}
