//! AVX2 path of the colour binarization (x86-64 only), bit-identical to the scalar path in
//! `crate::track::binarize`. It runs only with the [`super::Avx2`] token, and reads memory
//! only through unaligned loads from slices whose length is checked before each load.

use crate::track::binarize::Kernel;

/// Binarizes the first `out.len()` whole 64-pixel words of `px` (192 bytes each) with the AVX2
/// path. Returns the number of words written (0 when AVX2 is not available).
pub(crate) fn words(k: &Kernel, px: &[u8], out: &mut [u64]) -> usize {
    #[cfg(target_arch = "x86_64")]
    {
        if super::Avx2::detect().is_some() {
            let n = out.len().min(px.len() / 192);
            // SAFETY: AVX2 support was checked at run time just above; `words_avx2` reads
            // `px[..192 * n]` and writes `out[..n]`, both in bounds by the `min` above.
            unsafe { words_avx2(k, &px[..192 * n], &mut out[..n]) };
            return n;
        }
    }
    let _ = (k, px, out);
    0
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn words_avx2(k: &Kernel, px: &[u8], out: &mut [u64]) {
    use core::arch::x86_64::*;

    // Deinterleave masks for one 128-bit lane holding 48 bytes (16 pixels) as a, b, c.
    const Z: i8 = -128;
    #[rustfmt::skip]
    const M: [[i8; 16]; 9] = [
        // R from a, b, c
        [0, 3, 6, 9, 12, 15, Z, Z, Z, Z, Z, Z, Z, Z, Z, Z],
        [Z, Z, Z, Z, Z, Z, 2, 5, 8, 11, 14, Z, Z, Z, Z, Z],
        [Z, Z, Z, Z, Z, Z, Z, Z, Z, Z, Z, 1, 4, 7, 10, 13],
        // G
        [1, 4, 7, 10, 13, Z, Z, Z, Z, Z, Z, Z, Z, Z, Z, Z],
        [Z, Z, Z, Z, Z, 0, 3, 6, 9, 12, 15, Z, Z, Z, Z, Z],
        [Z, Z, Z, Z, Z, Z, Z, Z, Z, Z, Z, 2, 5, 8, 11, 14],
        // B
        [2, 5, 8, 11, 14, Z, Z, Z, Z, Z, Z, Z, Z, Z, Z, Z],
        [Z, Z, Z, Z, Z, 1, 4, 7, 10, 13, Z, Z, Z, Z, Z, Z],
        [Z, Z, Z, Z, Z, Z, Z, Z, Z, Z, 0, 3, 6, 9, 12, 15],
    ];
    // SAFETY (whole function): only called with AVX2 available (see `words`); every load reads
    // 16 bytes at an offset `o` with `o + 16 <= px.len()`, checked by the slice bounds below.
    unsafe {
        let mut m = [_mm256_setzero_si256(); 9];
        for (mm, src) in m.iter_mut().zip(M.iter()) {
            let v = _mm_loadu_si128(src.as_ptr().cast());
            *mm = _mm256_set_m128i(v, v);
        }
        let (rlo, rspan) = (
            _mm256_set1_epi8(k.rlo as i8),
            _mm256_set1_epi8(k.rspan as i8),
        );
        let (glo, gspan) = (
            _mm256_set1_epi8(k.glo as i8),
            _mm256_set1_epi8(k.gspan as i8),
        );
        let (blo, bspan) = (
            _mm256_set1_epi8(k.blo as i8),
            _mm256_set1_epi8(k.bspan as i8),
        );
        let t_lo = _mm256_set1_epi16(k.t_lo as i16);
        let t_lo1 = _mm256_set1_epi16(k.t_lo1 as i16);
        let t_hi = _mm256_set1_epi16(k.t_hi as i16);
        let t_hi1 = _mm256_set1_epi16(k.t_hi1 as i16);
        let zero = _mm256_setzero_si256();
        // Macros, not closures: closures would not inherit the AVX2 target feature.
        macro_rules! in_range {
            ($x:expr, $lo:expr, $span:expr) => {{
                let d = _mm256_sub_epi8($x, $lo);
                _mm256_cmpeq_epi8(_mm256_min_epu8(d, $span), d)
            }};
        }
        // S >= t per 16-bit lane: 255 d + (mx >> 1) >= max(t mx, t1), unsigned.
        macro_rules! sat_ge {
            ($mx:expr, $d:expr, $t:expr, $t1:expr) => {{
                let lhs = _mm256_add_epi16(
                    _mm256_sub_epi16(_mm256_slli_epi16($d, 8), $d),
                    _mm256_srli_epi16($mx, 1),
                );
                let rhs = _mm256_max_epu16(_mm256_mullo_epi16($mx, $t), $t1);
                _mm256_cmpeq_epi16(_mm256_max_epu16(lhs, rhs), lhs)
            }};
        }
        for (w, chunk) in out.iter_mut().zip(px.chunks_exact(192)) {
            let mut word = 0u64;
            for half in 0..2 {
                let base = &chunk[96 * half..96 * half + 96];
                macro_rules! ld {
                    ($o:expr) => {
                        _mm_loadu_si128(base[$o..$o + 16].as_ptr().cast())
                    };
                }
                let a = _mm256_set_m128i(ld!(48), ld!(0));
                let b = _mm256_set_m128i(ld!(64), ld!(16));
                let c = _mm256_set_m128i(ld!(80), ld!(32));
                macro_rules! pick {
                    ($i:expr) => {
                        _mm256_or_si256(
                            _mm256_or_si256(
                                _mm256_shuffle_epi8(a, m[3 * $i]),
                                _mm256_shuffle_epi8(b, m[3 * $i + 1]),
                            ),
                            _mm256_shuffle_epi8(c, m[3 * $i + 2]),
                        )
                    };
                }
                // A marker colour is a small part of a surgical view, so most groups of 32
                // pixels have no pixel in the red range, or none in all three: stop there (the
                // bits are 0 then, as the full test gives). Two tests a group at worst.
                let r = pick!(0);
                let rgb = in_range!(r, rlo, rspan);
                if _mm256_testz_si256(rgb, rgb) != 0 {
                    continue;
                }
                let (g, bl) = (pick!(1), pick!(2));
                let rgb = _mm256_and_si256(
                    _mm256_and_si256(rgb, in_range!(g, glo, gspan)),
                    in_range!(bl, blo, bspan),
                );
                if _mm256_testz_si256(rgb, rgb) != 0 {
                    continue;
                }
                let mx = _mm256_max_epu8(_mm256_max_epu8(r, g), bl);
                let mn = _mm256_min_epu8(_mm256_min_epu8(r, g), bl);
                let d = _mm256_sub_epi8(mx, mn);
                let (mx_l, mx_h) = (
                    _mm256_unpacklo_epi8(mx, zero),
                    _mm256_unpackhi_epi8(mx, zero),
                );
                let (d_l, d_h) = (_mm256_unpacklo_epi8(d, zero), _mm256_unpackhi_epi8(d, zero));
                let mut s_l = sat_ge!(mx_l, d_l, t_lo, t_lo1);
                let mut s_h = sat_ge!(mx_h, d_h, t_lo, t_lo1);
                if k.has_hi {
                    s_l = _mm256_andnot_si256(sat_ge!(mx_l, d_l, t_hi, t_hi1), s_l);
                    s_h = _mm256_andnot_si256(sat_ge!(mx_h, d_h, t_hi, t_hi1), s_h);
                }
                let s = _mm256_packs_epi16(s_l, s_h);
                let bits = _mm256_movemask_epi8(_mm256_and_si256(rgb, s)) as u32;
                word |= u64::from(bits) << (32 * half);
            }
            *w = word;
        }
    }
}
