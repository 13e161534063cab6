//! The path recurrences on u8 slots in AVX2 (the AVX-512 backend runs them too).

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
#[inline]
pub(crate) fn paths_avx2<const N: usize>(
    _t: Avx2,
    step: PathStep<'_>,
    call: PathCall<'_, N>,
) -> [u16; N] {
    let cache_ok = match &call.cache {
        CostCache::Fill(c) => c.len() >= step.n,
        CostCache::Read(c) => c.len() >= step.n,
    };
    if !cache_ok || !call.slots.iter().all(|s| path_ok(step, s, call.sum)) {
        return paths_scalar(step, call);
    }
    let ptrs = call.slots.map(|s| s.as_mut_ptr());
    let (cp, fill) = match call.cache {
        CostCache::Fill(c) => (c.as_mut_ptr(), true),
        CostCache::Read(c) => (c.as_ptr() as *mut u8, false),
    };
    let costs = PathCosts {
        cl: step.cl,
        rrev: step.rrev.as_ptr(),
        cache: cp,
        fill,
    };
    // SAFETY: the token proves AVX2; lengths of every slot, of `rrev`, `sum` and the cache
    // checked above, and the slots are distinct `&mut` borrows, so the pointers do not alias
    // each other, `sum` or the cache (which is written only when it came as `&mut`).
    unsafe {
        path_n_avx2::<N, false, false, false>(
            step.n,
            step.p1,
            costs,
            ptrs,
            call.minprev,
            call.p2,
            call.sum.as_mut_ptr(),
            call.mode == SumMode::Store,
        )
    }
}

/// Where a path step's census costs come from: the left descriptor `cl` against the reversed
/// right descriptors at `rrev`, computed and written to `cache` (`fill`) or read from it.
#[derive(Clone, Copy)]
pub(crate) struct PathCosts {
    pub cl: u64,
    pub rrev: *const u64,
    pub cache: *mut u8,
    pub fill: bool,
}

/// One chunk of the recurrence of one path on `u8` lanes, 32 (`_mm256`) or 16 (`_mm`)
/// disparities at `off`; the new values become `$pending` and are stored by the caller only
/// after the next chunk has been loaded (they overlap its element `d - 1`).
macro_rules! path_chunk {
    (256, $($a:expr),*) => {
        path_chunk!(@ _mm256_loadu_si256, __m256i, _mm256_adds_epu8, _mm256_min_epu8,
            _mm256_sub_epi8, _mm256_add_epi8, $($a),*)
    };
    (128, $($a:expr),*) => {
        path_chunk!(@ _mm_loadu_si128, __m128i, _mm_adds_epu8, _mm_min_epu8, _mm_sub_epi8,
            _mm_add_epi8, $($a),*)
    };
    (@ $load:ident, $Vec:ty, $adds:ident, $min:ident, $sub:ident, $add:ident,
     $b:expr, $off:expr, $c:expr, $p1:expr, $cap:expr, $mp:expr) => {{
        let m1 = $load($b.add($off) as *const $Vec);
        let cur = $load($b.add($off + 1) as *const $Vec);
        let pl = $load($b.add($off + 2) as *const $Vec);
        let t = $min(cur, $min($adds(m1, $p1), $adds(pl, $p1)));
        $add($c, $sub($min(t, $cap), $mp))
    }};
}

/// `N` paths over the same costs on `u8` lanes, 32 disparities per step and 16 in a last step
/// when `n` is an odd multiple of 16. Saturating adds equal the scalar `u16` arithmetic because
/// every path cost stays <= 255 (`MAX_P2` = 255 - 62 bounds `min L' + P2` plus a cost) and
/// the cap is clamped to 255, which never binds below a slot value. `store` = store the sum at `sp` (else add to
/// it); the costs come as `costs` says.
///
/// # Safety
/// AVX2 available; `n` a multiple of 16, `costs.rrev` valid for reads of `n` descriptors, `sp`
/// for reads and writes of `n` u16, each pointer of `bp` for reads and writes of `n + 2` bytes,
/// `costs.cache` for reads of `n` bytes and for writes when `costs.fill`; no two of them
/// aliasing. `ROW`, `WINDOW` and `SWEEP512` only tell the call sites apart (the generic
/// sweep, the whole-row sweeps of each search, the AVX-512 backend's forward sweep): each gets
/// its own instance, which LLVM then inlines into its only caller (it did not inline one
/// shared by several: the AVX2 forward sweep cost 5 % more instructions so).
#[inline]
#[allow(clippy::too_many_arguments)]
#[target_feature(enable = "avx2")]
pub(crate) unsafe fn path_n_avx2<
    const N: usize,
    const ROW: bool,
    const WINDOW: bool,
    const SWEEP512: bool,
>(
    n: usize,
    p1: u16,
    costs: PathCosts,
    bp: [*mut u8; N],
    minprev: [u16; N],
    p2: [u16; N],
    sp: *mut u16,
    store: bool,
) -> [u16; N] {
    let PathCosts {
        cl,
        rrev: rp,
        cache: cp,
        fill,
    } = costs;
    let ck = CostAvx2::new(cl);
    let p1b = p1.min(255) as u8 as i8;
    let capb: [i8; N] =
        core::array::from_fn(|i| minprev[i].saturating_add(p2[i]).min(255) as u8 as i8);
    let mpb = minprev.map(|m| m.min(255) as u8 as i8);
    let (p1v, capv, mpv) = (
        _mm256_set1_epi8(p1b),
        capb.map(|v| _mm256_set1_epi8(v)),
        mpb.map(|v| _mm256_set1_epi8(v)),
    );
    let mut acc = [_mm256_set1_epi8(-1); N];
    let mut pending = [_mm256_setzero_si256(); N];
    let mut off = 0;
    while off + 32 <= n {
        // SAFETY: off + 32 <= n: slot bytes off..off + 34 <= n + 2, rrev, cache and sum
        // elements off..off + 32 <= n; the pending stores cover slot bytes off - 31..=off.
        unsafe {
            let c = if fill {
                let c = ck.cost32_u8(rp.add(off));
                _mm256_storeu_si256(cp.add(off) as *mut __m256i, c);
                c
            } else {
                _mm256_loadu_si256(cp.add(off) as *const __m256i)
            };
            let (mut slo, mut shi) = if store {
                (_mm256_setzero_si256(), _mm256_setzero_si256())
            } else {
                (
                    _mm256_loadu_si256(sp.add(off) as *const __m256i),
                    _mm256_loadu_si256(sp.add(off + 16) as *const __m256i),
                )
            };
            for i in 0..N {
                let b = bp[i];
                let v = path_chunk!(256, b, off, c, p1v, capv[i], mpv[i]);
                if off > 0 {
                    _mm256_storeu_si256(b.add(off - 31) as *mut __m256i, pending[i]);
                }
                pending[i] = v;
                acc[i] = _mm256_min_epu8(acc[i], v);
                slo = _mm256_add_epi16(slo, _mm256_cvtepu8_epi16(_mm256_castsi256_si128(v)));
                shi = _mm256_add_epi16(shi, _mm256_cvtepu8_epi16(_mm256_extracti128_si256::<1>(v)));
            }
            _mm256_storeu_si256(sp.add(off) as *mut __m256i, slo);
            _mm256_storeu_si256(sp.add(off + 16) as *mut __m256i, shi);
        }
        off += 32;
    }
    let mut acc16 = [_mm_set1_epi8(-1); N];
    if off < n {
        // The last 16 (n = off + 16).
        // SAFETY: off + 16 == n: slot bytes off..off + 18 <= n + 2, rrev, cache and sum
        // elements below n; the pending 32-lane stores (off >= 32) cover slot bytes
        // off - 31..=off, this chunk's stores bytes off + 1..=n.
        unsafe {
            let c = if fill {
                let c = ck.cost16_u8(rp.add(off));
                _mm_storeu_si128(cp.add(off) as *mut __m128i, c);
                c
            } else {
                _mm_loadu_si128(cp.add(off) as *const __m128i)
            };
            let mut s = if store {
                _mm256_setzero_si256()
            } else {
                _mm256_loadu_si256(sp.add(off) as *const __m256i)
            };
            for i in 0..N {
                let b = bp[i];
                let cap = _mm256_castsi256_si128(capv[i]);
                let mp = _mm256_castsi256_si128(mpv[i]);
                let v = path_chunk!(128, b, off, c, _mm256_castsi256_si128(p1v), cap, mp);
                if off > 0 {
                    _mm256_storeu_si256(b.add(off - 31) as *mut __m256i, pending[i]);
                }
                _mm_storeu_si128(b.add(off + 1) as *mut __m128i, v);
                acc16[i] = v;
                s = _mm256_add_epi16(s, _mm256_cvtepu8_epi16(v));
            }
            _mm256_storeu_si256(sp.add(off) as *mut __m256i, s);
        }
    } else {
        for i in 0..N {
            // SAFETY: n >= 32 here; the last chunk's slot bytes n - 31..=n.
            unsafe { _mm256_storeu_si256(bp[i].add(n - 31) as *mut __m256i, pending[i]) };
        }
    }
    core::array::from_fn(|i| {
        let a = acc[i];
        let m = _mm_min_epu8(_mm256_castsi256_si128(a), _mm256_extracti128_si256::<1>(a));
        hmin256(_mm256_cvtepu8_epi16(_mm_min_epu8(m, acc16[i])))
    })
}
