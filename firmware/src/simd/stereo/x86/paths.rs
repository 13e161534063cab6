//! The path recurrences on u8 slots, AVX2 and AVX-512.

use super::*;

// ----------------------------------------------------------------------------------------
// Path recurrences on u8 slots.
//
// Every slot is updated in place: the new values of a chunk overlap element `off` of the
// next chunk (read there as d - 1), so each chunk's store waits until the next chunk has
// been loaded (`pending`).

fn path_ok(step: PathStep<'_>, slot: &[u8], sum: &[u16]) -> bool {
    let n = step.n;
    n > 0 && n.is_multiple_of(16) && step.rrev.len() >= n && slot.len() >= n + 2 && sum.len() >= n
}

/// `N` path steps in AVX2 (the scalar steps where the lengths do not fit the kernel).
pub(crate) fn paths_avx2<const N: usize>(
    _t: Avx2,
    step: PathStep<'_>,
    slots: [&mut [u8]; N],
    minprev: [u16; N],
    p2: [u16; N],
    sum: &mut [u16],
    mode: SumMode,
) -> [u16; N] {
    if !slots.iter().all(|s| path_ok(step, s, sum)) {
        return paths_scalar(step, slots, minprev, p2, sum, mode);
    }
    let ptrs = slots.map(|s| s.as_mut_ptr());
    // SAFETY: the token proves AVX2; lengths of every slot checked above, and the slots are
    // distinct `&mut` borrows, so the pointers do not alias each other or `sum`.
    unsafe { path_n_avx2::<N>(step, ptrs, minprev, p2, sum, mode == SumMode::Store) }
}

/// `N` paths over the same costs; `store` = store the sum (else add to it).
///
/// # Safety
/// AVX2 available; `n` a multiple of 16, `rrev.len() >= n`, `sum.len() >= n`, each pointer
/// valid for reads and writes of `n + 2` bytes, not aliasing each other or `sum`/`cost`.
#[target_feature(enable = "avx2")]
unsafe fn path_n_avx2<const N: usize>(
    step: PathStep<'_>,
    bp: [*mut u8; N],
    minprev: [u16; N],
    p2: [u16; N],
    sum: &mut [u16],
    store: bool,
) -> [u16; N] {
    let PathStep {
        n, cl, rrev, p1, ..
    } = step;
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
                let cur = _mm256_cvtepu8_epi16(_mm_loadu_si128(b.add(off + 1) as *const __m128i));
                let pl = _mm256_cvtepu8_epi16(_mm_loadu_si128(b.add(off + 2) as *const __m128i));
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

/// `N` path steps in AVX-512 (the scalar steps where the lengths do not fit the kernel).
pub(crate) fn paths_avx512<const N: usize>(
    _t: Avx512,
    step: PathStep<'_>,
    slots: [&mut [u8]; N],
    minprev: [u16; N],
    p2: [u16; N],
    sum: &mut [u16],
    mode: SumMode,
) -> [u16; N] {
    if !slots.iter().all(|s| path_ok(step, s, sum)) || !planes_ok(step.n, &step.planes) {
        return paths_scalar(step, slots, minprev, p2, sum, mode);
    }
    let ptrs = slots.map(|s| s.as_mut_ptr());
    // SAFETY: the token proves AVX-512 F/BW/VL/BITALG; lengths of every slot and the planes
    // checked above, distinct `&mut` borrows do not alias.
    unsafe { path_n_avx512::<N>(step, ptrs, minprev, p2, sum, mode == SumMode::Store) }
}

/// `N` paths, 64 disparities per step in `u8` lanes (saturating adds; equal to the scalar
/// `u16` arithmetic because every path cost stays <= 255 and the cap is clamped to 255,
/// which never binds below a slot value). Costs from the byte planes with VPOPCNTB.
///
/// # Safety
/// AVX-512 F/BW/VL/BITALG available; `n` a multiple of 16, `planes_ok(n, planes)`,
/// `sum.len() >= n`, each pointer valid for reads and writes of `n + 2` bytes, no aliasing.
#[target_feature(enable = "avx512f,avx512bw,avx512vl,avx512bitalg,avx2")]
unsafe fn path_n_avx512<const N: usize>(
    step: PathStep<'_>,
    bp: [*mut u8; N],
    minprev: [u16; N],
    p2: [u16; N],
    sum: &mut [u16],
    store: bool,
) -> [u16; N] {
    let PathStep {
        n, cl, planes, p1, ..
    } = step;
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
                shi =
                    _mm512_add_epi16(shi, _mm512_cvtepu8_epi16(_mm512_extracti64x4_epi64::<1>(v)));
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
