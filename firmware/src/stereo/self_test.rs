//! A start-up self-test of a SIMD backend against the scalar engine, on a pair built here.
//!
//! The test suite checks every backend bit for bit against the scalar code, but only on the
//! CPUs it runs on: the AVX-512 kernels, for one, have had no such CPU in this project's CI.
//! On another CPU, from a miscompiled build or on a faulty core, a backend could hand the
//! controller disparities nobody checked. So before a backend computes a depth that may drive
//! the holder, it computes the maps of a small pair and they must equal the scalar engine's
//! bit for bit, counts included: a staircase on which the coarse-to-fine windows move every
//! 16 pixels, then a step to a nearer depth, on a two-scale texture; the full search with
//! every check, and windows of 16 and 32 with other checks. Work: 3 runs of each engine over
//! 128 x 24 pixels x 48 disparities (32 + 16, so the SIMD kernels' whole and half chunks both
//! run).

use super::{
    Backend, BandPolicy, StereoConfig, StereoError, StereoStats, compute_disparity, scratch_len_for,
};
use crate::image::Gray8View;

/// Width of the self-test pair.
const WIDTH: usize = 128;
/// Height of the self-test pair.
const HEIGHT: usize = 24;
/// Pixels of the self-test pair.
const PIXELS: usize = WIDTH * HEIGHT;

/// The configurations the self-test runs.
fn cases() -> [StereoConfig; 3] {
    let full = StereoConfig::with_max_disp(48);
    [
        full,
        StereoConfig {
            search_window: 16,
            uniqueness: 30,
            lr_max_diff: 0,
            ..full
        },
        StereoConfig {
            search_window: 32,
            uniqueness: 0,
            lr_max_diff: u8::MAX,
            subpixel: false,
            fill_holes: false,
            band: BandPolicy::Invalid,
            ..full
        },
    ]
}

/// Bytes of scratch [`self_test`] and [`verified_backend`] need: the pair, two maps and the
/// engine's own scratch.
pub fn self_test_scratch_len() -> usize {
    let engine = cases()
        .iter()
        .map(|c| scratch_len_for(WIDTH, HEIGHT, c))
        .max()
        .unwrap_or(0);
    2 * PIXELS + 2 * 2 * PIXELS + 2 + engine
}

fn hash(x: i32, y: i32) -> u32 {
    let mut h = (x as u32).wrapping_mul(0x9E37_79B1) ^ (y as u32).wrapping_mul(0x85EB_CA77);
    h ^= h >> 15;
    h = h.wrapping_mul(0x2C1B_3C6D);
    h ^ (h >> 12)
}

/// Value noise: hashed grey levels on a grid of `cell` pixels, bilinear between them.
fn noise(x: i32, y: i32, cell: i32, seed: i32) -> u32 {
    let (gx, gy) = (x.div_euclid(cell), y.div_euclid(cell));
    let (fx, fy) = (x.rem_euclid(cell) as u32, y.rem_euclid(cell) as u32);
    let c = cell as u32;
    let at = |a: i32, b: i32| hash(a + seed, b) & 0xFF;
    let top = at(gx, gy) * (c - fx) + at(gx + 1, gy) * fx;
    let bottom = at(gx, gy + 1) * (c - fx) + at(gx + 1, gy + 1) * fx;
    (top * (c - fy) + bottom * fy) / (c * c)
}

/// A texture with structure at two scales (4 and 2 px), defined for every column (also left
/// of 0).
fn texture(x: i32, y: i32) -> u8 {
    ((3 * noise(x, y, 4, 0) + 2 * noise(x, y, 2, 7919)) / 5) as u8
}

/// The disparity of left column `x`: a staircase 6, 12, 18, 24 of 16 px wide treads (the
/// engine holds a slant as steep as the windows need to move flat, so stairs stand in for
/// it), then a step to 40.
fn true_disparity(x: i32) -> i32 {
    if x < 64 { 6 + 6 * (x / 16) } else { 40 }
}

/// The left and right views of the pair.
fn render(left: &mut [u8], right: &mut [u8]) {
    for (i, (l, r)) in left.iter_mut().zip(right.iter_mut()).enumerate() {
        let (x, y) = ((i % WIDTH) as i32, (i / WIDTH) as i32);
        *r = texture(x, y);
        *l = texture(x - true_disparity(x), y);
    }
}

/// One engine run, as [`compute_disparity`] takes it.
type Run<'a> = dyn FnMut(
        &Gray8View<'_>,
        &Gray8View<'_>,
        &StereoConfig,
        &mut [i16],
        &mut [u8],
    ) -> Result<StereoStats, StereoError>
    + 'a;

/// Runs every case with the scalar engine and with `candidate` set to `backend`; the first
/// case whose map or counts differ fails the test.
fn compare(
    candidate: &mut Run<'_>,
    backend: Backend,
    scratch: &mut [u8],
) -> Result<(), StereoError> {
    let needed = self_test_scratch_len();
    let too_small = StereoError::ScratchTooSmall {
        needed,
        got: scratch.len(),
    };
    let scratch = scratch.get_mut(..needed).ok_or(too_small)?;
    let (images, rest) = scratch.split_at_mut(2 * PIXELS);
    let (map_bytes, engine) = rest.split_at_mut(4 * PIXELS + 2);
    let (_, maps, _) = bytemuck::pod_align_to_mut::<u8, i16>(map_bytes);
    let maps = maps.get_mut(..2 * PIXELS).ok_or(too_small)?;
    let (reference, got) = maps.split_at_mut(PIXELS);
    let (lbytes, rbytes) = images.split_at_mut(PIXELS);
    render(lbytes, rbytes);
    let left = Gray8View::packed(lbytes, WIDTH, HEIGHT).map_err(|_| too_small)?;
    let right = Gray8View::packed(rbytes, WIDTH, HEIGHT).map_err(|_| too_small)?;
    for (case, cfg) in cases().iter().enumerate() {
        let scalar = StereoConfig {
            backend: Backend::Scalar,
            ..*cfg
        };
        let want = compute_disparity(&left, &right, &scalar, reference, engine)?;
        let under_test = StereoConfig { backend, ..*cfg };
        let seen = candidate(&left, &right, &under_test, got, engine)?;
        if seen != want || got != reference {
            return Err(StereoError::SelfTestFailed {
                backend,
                case: case as u8,
            });
        }
    }
    Ok(())
}

/// Checks that `backend` (`Auto`: the one it resolves to) computes the self-test pair's maps
/// exactly as the scalar engine does (see the module docs). `scratch` has at least
/// [`self_test_scratch_len`] bytes.
pub fn self_test(backend: Backend, scratch: &mut [u8]) -> Result<(), StereoError> {
    let backend = match backend {
        Backend::Auto => Backend::best(),
        b => b,
    };
    if !backend.is_supported() {
        return Err(StereoError::BackendUnsupported { backend });
    }
    if backend == Backend::Scalar {
        return Ok(());
    }
    let mut engine = compute_disparity;
    compare(&mut engine, backend, scratch)
}

/// The backend to compute with: `requested` when it passes [`self_test`] (its error
/// otherwise); for `Auto` the fastest backend of this CPU that passes, down to the scalar
/// engine, which is the reference. Compare with [`Backend::best`] to see whether one failed.
pub fn verified_backend(requested: Backend, scratch: &mut [u8]) -> Result<Backend, StereoError> {
    first_passing(requested, |b| self_test(b, scratch))
}

/// [`verified_backend`] with the test `test` (the scalar engine is never tested: it is the
/// reference).
fn first_passing(
    requested: Backend,
    mut test: impl FnMut(Backend) -> Result<(), StereoError>,
) -> Result<Backend, StereoError> {
    if requested != Backend::Auto {
        return test(requested).map(|()| requested);
    }
    for b in Backend::FASTEST_FIRST {
        if b == Backend::Scalar {
            break;
        }
        if b.is_supported() {
            match test(b) {
                Ok(()) => return Ok(b),
                Err(StereoError::SelfTestFailed { .. }) => {}
                Err(e) => return Err(e),
            }
        }
    }
    Ok(Backend::Scalar)
}

#[cfg(test)]
mod tests {
    extern crate std;
    use std::vec;

    use super::*;

    #[test]
    fn every_backend_of_this_cpu_passes_and_auto_keeps_the_fastest() {
        let mut scratch = vec![0u8; self_test_scratch_len()];
        for b in [
            Backend::Scalar,
            Backend::Avx2,
            Backend::Avx512,
            Backend::Auto,
        ] {
            if b.is_supported() {
                assert_eq!(self_test(b, &mut scratch), Ok(()), "{b:?}");
            } else {
                assert_eq!(
                    self_test(b, &mut scratch),
                    Err(StereoError::BackendUnsupported { backend: b })
                );
            }
        }
        assert_eq!(
            verified_backend(Backend::Auto, &mut scratch),
            Ok(Backend::best())
        );
        assert_eq!(
            verified_backend(Backend::Scalar, &mut scratch),
            Ok(Backend::Scalar)
        );
    }

    #[test]
    fn auto_falls_back_past_a_failing_backend_and_a_named_one_is_refused() {
        let fails = |bad: Backend| {
            move |b: Backend| {
                if b == bad {
                    Err(StereoError::SelfTestFailed {
                        backend: b,
                        case: 1,
                    })
                } else {
                    Ok(())
                }
            }
        };
        let best = Backend::best();
        // The fastest backend failing: Auto takes the next one this CPU has, down to scalar.
        let next = match best {
            Backend::Avx512 if Backend::Avx2.is_supported() => Backend::Avx2,
            _ => Backend::Scalar,
        };
        assert_eq!(first_passing(Backend::Auto, fails(best)), Ok(next));
        assert_eq!(
            first_passing(Backend::Auto, fails(Backend::Scalar)),
            Ok(best)
        );
        // Every SIMD backend failing: the scalar engine.
        let none = |b: Backend| {
            Err(StereoError::SelfTestFailed {
                backend: b,
                case: 0,
            })
        };
        assert_eq!(first_passing(Backend::Auto, none), Ok(Backend::Scalar));
        // A named backend that fails is an error, not a quiet substitute.
        assert_eq!(
            first_passing(Backend::Avx2, fails(Backend::Avx2)),
            Err(StereoError::SelfTestFailed {
                backend: Backend::Avx2,
                case: 1
            })
        );
    }

    #[test]
    fn a_backend_off_by_one_sixteenth_at_one_pixel_or_by_one_count_fails() {
        let mut scratch = vec![0u8; self_test_scratch_len()];
        for case in 0..3u8 {
            // One pixel of one case's map a sixteenth of a pixel off.
            let mut calls = 0u8;
            let mut off_pixel = |l: &Gray8View<'_>,
                                 r: &Gray8View<'_>,
                                 c: &StereoConfig,
                                 out: &mut [i16],
                                 s: &mut [u8]| {
                let st = compute_disparity(l, r, c, out, s)?;
                if calls == case {
                    out[5 * WIDTH + 70] += 1;
                }
                calls += 1;
                Ok(st)
            };
            assert_eq!(
                compare(&mut off_pixel, Backend::Scalar, &mut scratch),
                Err(StereoError::SelfTestFailed {
                    backend: Backend::Scalar,
                    case
                })
            );
        }
        let mut off_count = |l: &Gray8View<'_>,
                             r: &Gray8View<'_>,
                             c: &StereoConfig,
                             out: &mut [i16],
                             s: &mut [u8]| {
            let mut st = compute_disparity(l, r, c, out, s)?;
            st.filled += 1;
            Ok(st)
        };
        assert!(compare(&mut off_count, Backend::Scalar, &mut scratch).is_err());
        // The same engine passes: the comparison itself is not what fails.
        let mut same = compute_disparity;
        assert_eq!(compare(&mut same, Backend::Scalar, &mut scratch), Ok(()));
    }

    #[test]
    fn the_pair_is_textured_and_its_scalar_map_follows_the_stairs_and_the_step() {
        let (mut l, mut r) = (vec![0u8; PIXELS], vec![0u8; PIXELS]);
        render(&mut l, &mut r);
        // Textured (no flat run of 8 equal grey levels), the left view a shifted right view.
        assert!(r.windows(8).all(|w| w.iter().any(|&v| v != w[0])));
        for x in [0usize, 30, 63, 64, 127] {
            let d = true_disparity(x as i32) as usize;
            if x >= d {
                assert_eq!(l[3 * WIDTH + x], r[3 * WIDTH + x - d]);
            }
        }
        // The scalar map follows the stairs and the step.
        let mut scratch = vec![0u8; scratch_len_for(WIDTH, HEIGHT, &cases()[0])];
        let mut out = vec![0i16; PIXELS];
        let lv = Gray8View::packed(&l, WIDTH, HEIGHT).unwrap();
        let rv = Gray8View::packed(&r, WIDTH, HEIGHT).unwrap();
        let scalar = StereoConfig {
            backend: Backend::Scalar,
            ..cases()[0]
        };
        compute_disparity(&lv, &rv, &scalar, &mut out, &mut scratch).unwrap();
        let row = 4 * WIDTH;
        let near =
            |x: usize| (f32::from(out[row + x]) / 16.0 - true_disparity(x as i32) as f32).abs();
        let good = (8..124).filter(|&x| near(x) <= 1.0).count();
        assert!(good >= 95, "{good} of 116 columns within 1 px");
    }
}
