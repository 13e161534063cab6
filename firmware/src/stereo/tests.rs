extern crate std;
use std::vec;
use std::vec::Vec;

use super::*;

/// Deterministic LCG for test images.
struct Lcg(u64);
impl Lcg {
    fn next(&mut self) -> u32 {
        self.0 = self
            .0
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        (self.0 >> 33) as u32
    }
}

/// A continuous texture: two octaves of bilinear value noise (grid spacing 4 and 2 px).
struct Texture {
    g1: Vec<f64>,
    g2: Vec<f64>,
    gw: usize,
}

impl Texture {
    fn new(seed: u64, w: usize, h: usize) -> Self {
        let mut r = Lcg(seed);
        let gw = w + 8;
        let n = gw * (h + 8);
        let g1 = (0..n).map(|_| f64::from(r.next() % 256)).collect();
        let g2 = (0..n).map(|_| f64::from(r.next() % 256)).collect();
        Self { g1, g2, gw }
    }

    fn octave(&self, g: &[f64], u: f64, v: f64) -> f64 {
        let (iu, iv) = (u.floor(), v.floor());
        let (fu, fv) = (u - iu, v - iv);
        let (iu, iv) = (iu.max(0.0) as usize, iv.max(0.0) as usize);
        let at = |a: usize, b: usize| g[(b * self.gw + a).min(g.len() - 1)];
        let top = at(iu, iv) * (1.0 - fu) + at(iu + 1, iv) * fu;
        let bot = at(iu, iv + 1) * (1.0 - fu) + at(iu + 1, iv + 1) * fu;
        top * (1.0 - fv) + bot * fv
    }

    /// Grey value at continuous column `u` (>= -8) and row `y`.
    fn at(&self, u: f64, y: usize) -> u8 {
        let u = u + 8.0;
        let a = self.octave(&self.g1, u / 4.0, y as f64 / 4.0);
        let b = self.octave(&self.g2, u / 2.0, y as f64 / 2.0);
        (0.6 * a + 0.4 * b).round().clamp(0.0, 255.0) as u8
    }
}

/// A pair whose left pixel `x` has disparity `disp(x)`; the right image is rendered at the
/// inverse mapping `xr -> x` given by `inv(xr)`.
fn render(w: usize, h: usize, seed: u64, inv: impl Fn(f64) -> f64) -> (Vec<u8>, Vec<u8>) {
    let t = Texture::new(seed, 2 * w, h);
    let mut l = vec![0u8; w * h];
    let mut r = vec![0u8; w * h];
    for y in 0..h {
        for x in 0..w {
            l[y * w + x] = t.at(x as f64, y);
            r[y * w + x] = t.at(inv(x as f64), y);
        }
    }
    (l, r)
}

fn run_cfg(l: &[u8], r: &[u8], w: usize, h: usize, cfg: &StereoConfig) -> (Vec<i16>, StereoStats) {
    let lv = Gray8View::packed(l, w, h).unwrap();
    let rv = Gray8View::packed(r, w, h).unwrap();
    let mut out = vec![0i16; w * h];
    let mut scratch = vec![0u8; scratch_len_for(w, h, cfg)];
    let st = compute_disparity(&lv, &rv, cfg, &mut out, &mut scratch).unwrap();
    (out, st)
}

/// Fraction of interior pixels within `tol` px of `gt(x)`, and the median absolute error.
fn score(out: &[i16], w: usize, h: usize, x0: usize, gt: impl Fn(usize) -> f64) -> (f64, f64) {
    let mut errs = Vec::new();
    for y in 8..h - 8 {
        for x in x0..w - 8 {
            let v = out[y * w + x];
            let e = if v < 0 {
                f64::INFINITY
            } else {
                (f64::from(v) / 16.0 - gt(x)).abs()
            };
            errs.push(e);
        }
    }
    errs.sort_by(f64::total_cmp);
    let within = errs.iter().filter(|&&e| e <= 0.25).count() as f64 / errs.len() as f64;
    (within, errs[errs.len() / 2])
}

#[test]
fn shifted_textures_recovered_within_quarter_pixel() {
    let (w, h) = (192, 48);
    for (i, &d) in [9.0, 9.25, 9.5, 14.75, 21.4].iter().enumerate() {
        let (l, r) = render(w, h, 11 + i as u64, |xr| xr + d);
        let (out, _) = run_cfg(&l, &r, w, h, &StereoConfig::with_max_disp(32));
        let (within, median) = score(&out, w, h, 40, |_| d);
        assert!(within >= 0.95, "d {d}: only {within} within 0.25 px");
        assert!(median <= 0.15, "d {d}: median error {median}");
    }
}

/// The coarse-to-fine map (windows of 32 over a range of 96) and the full search's, and the
/// fraction of each within 0.25 px of `gt` right of `x0`.
fn windowed_and_full(
    l: &[u8],
    r: &[u8],
    w: usize,
    h: usize,
    x0: usize,
    gt: impl Fn(usize) -> f64 + Copy,
) -> (Vec<i16>, Vec<i16>, (f64, f64), f64) {
    let cfg = StereoConfig {
        search_window: 32,
        ..StereoConfig::with_max_disp(96)
    };
    let out = run_cfg(l, r, w, h, &cfg).0;
    let full = run_cfg(l, r, w, h, &StereoConfig::with_max_disp(96)).0;
    let scored = score(&out, w, h, x0, gt);
    let within_full = score(&full, w, h, x0, gt).0;
    (out, full, scored, within_full)
}

#[test]
fn the_coarse_to_fine_search_finds_disparities_far_beyond_its_window() {
    // A range of 96 searched 32 at a time: the coarse pass must place each window.
    let (w, h) = (256, 48);
    for (i, &d) in [9.5, 41.25, 70.75].iter().enumerate() {
        let (l, r) = render(w, h, 21 + i as u64, |xr| xr + d);
        let (_, _, (within, median), within_full) = windowed_and_full(&l, &r, w, h, 104, |_| d);
        assert!(within >= 0.93, "d {d}: only {within} within 0.25 px");
        assert!(
            within >= within_full - 0.01,
            "d {d}: {within}, full search {within_full}"
        );
        assert!(median <= 0.15, "d {d}: median error {median}");
    }
}

#[test]
fn a_window_along_an_edge_holds_both_depths_when_it_can() {
    // Coarse disparities (1/16 px of the halved pair) of two depths side by side: columns
    // 0..4 at 20 coarse px (40 full), 4..8 at `far`; windows of 32 over a range of 128.
    let offsets = |far: i16| {
        let map: Vec<i16> = (0..3 * 8)
            .map(|i| if i % 8 < 4 { 20 * 16 } else { far * 16 })
            .collect();
        let c = Coarse {
            map: &map,
            width: 8,
            height: 3,
            window: 32,
        };
        let mut out = [0u16; 16];
        c.row_offsets(2, 128, &mut out);
        out
    };
    // 40 and 56 full px fit one window (with 2 px to spare): along the edge (coarse columns 3
    // and 4, full pixels 6..10) the window is centred on 48; elsewhere on the pixel's own.
    let near = offsets(28);
    assert_eq!(near[..6], [24; 6]);
    assert_eq!(near[6..10], [32; 4]);
    assert_eq!(near[10..], [40; 6]);
    // 40 and 70 would fill a window to its edges, 40 and 90 do not fit: every window is then
    // centred on its own pixel's depth.
    for (far, o) in [(35, 54), (45, 74)] {
        let apart = offsets(far);
        assert_eq!(apart[..8], [24; 8], "{far}");
        assert_eq!(apart[8..], [o; 8], "{far}");
    }
}

#[test]
fn the_coarse_to_fine_windows_slide_along_a_steep_slant() {
    // d(x) = a + b x from 8 to about 60: the windows move every few pixels, and the paths
    // carry their costs from one window to the next.
    let (w, h) = (256, 40);
    let (a, b) = (8.0, 0.2);
    let (l, r) = render(w, h, 17, |xr| (xr + a) / (1.0 - b));
    let gt = |x: usize| a + b * x as f64;
    let (out, full, (within, median), within_full) = windowed_and_full(&l, &r, w, h, 100, gt);
    // Where every disparity the full search weighs near the answer is inside the window, the
    // windowed paths reach the same totals: the maps agree bit for bit almost everywhere.
    let same = (0..w * h)
        .filter(|&i| i % w >= 100 && out[i] == full[i])
        .count() as f64
        / ((w - 100) * h) as f64;
    std::println!("slant: {same} of the pixels equal to the full search");
    assert!(
        same >= 0.99,
        "only {same} of the pixels equal to the full search"
    );
    assert!(
        within >= within_full - 0.01,
        "{within} within 0.25 px, full search {within_full}"
    );
    assert!(median <= 0.15, "median error {median}");
}

#[test]
fn the_coarse_to_fine_search_follows_a_step_between_two_depths() {
    // Left half at disparity 12, right half at 60: windows of 32 cannot hold both, the ones
    // along the edge must pick a side.
    let (w, h) = (256, 40);
    let edge = 150.0;
    let dl = |x: f64| if x < edge { 12.0 } else { 60.0 };
    let (l, _) = render(w, h, 3, |xr| xr);
    let t = Texture::new(3, w, h);
    let mut r = vec![0u8; w * h];
    // The right image seen from x - d(x) for every left x; the background shows where nothing
    // lands (occlusion).
    for y in 0..h {
        for xr in 0..w {
            r[y * w + xr] = t.at(xr as f64 + 12.0, y);
        }
        for x in (edge as usize)..w {
            let xr = x as f64 - 60.0;
            if xr >= 0.0 {
                r[y * w + xr as usize] = l[y * w + x];
            }
        }
    }
    let (_, _, (within, _), within_full) = windowed_and_full(&l, &r, w, h, 100, |x| dl(x as f64));
    // Left pixels 102..150 are hidden in the right image (a third of those scored): the full
    // search gets about 0.65 within 0.25 px, and the windows must lose nothing of it.
    assert!(
        within >= within_full - 0.01,
        "{within} within 0.25 px, full search {within_full}"
    );
    assert!(within >= 0.6, "only {within} within 0.25 px");
}

#[test]
fn slanted_plane_recovered_within_quarter_pixel() {
    // Left disparity d(x) = a + b x; the right pixel xr = x - d(x) = (1 - b) x - a.
    let (w, h) = (240, 48);
    let (a, b) = (6.0, 0.06);
    let (l, r) = render(w, h, 5, |xr| (xr + a) / (1.0 - b));
    let (out, _) = run_cfg(&l, &r, w, h, &StereoConfig::with_max_disp(32));
    let (within, median) = score(&out, w, h, 40, |x| a + b * x as f64);
    assert!(within >= 0.95, "only {within} within 0.25 px");
    assert!(median <= 0.1, "median error {median}");
}

fn random_pair(g: &mut Lcg, w: usize, h: usize) -> (Vec<u8>, Vec<u8>) {
    let d = (g.next() % 20) as f64 + 0.5;
    let (l, mut r) = render(w, h, u64::from(g.next()), |xr| xr + d);
    // Noise and an occluding block, so that every check and the hole filling trigger.
    for v in r.iter_mut() {
        *v = v.saturating_add((g.next() % 9) as u8);
    }
    for y in h / 3..h / 2 {
        for x in w / 2..w / 2 + 12 {
            r[y * w + x] = (g.next() % 256) as u8;
        }
    }
    (l, r)
}

#[test]
fn backends_are_bit_identical_on_random_images() {
    let backends = [Backend::Scalar, Backend::Avx2, Backend::Avx512];
    let mut g = Lcg(99);
    let sizes = [
        (61usize, 17usize, 16u16),
        (130, 29, 48),
        (97, 20, 64),
        (40, 12, 32),
        (260, 10, 112),
    ];
    for (case, &(w, h, nd)) in sizes.iter().enumerate() {
        for variant in 0..3 {
            let (l, r) = random_pair(&mut g, w, h);
            let mut cfg = StereoConfig::with_max_disp(nd);
            cfg.uniqueness = [0, 15, 30][variant];
            cfg.lr_max_diff = [u8::MAX, 1, 0][variant];
            cfg.p2_adapt = [0, 16, 4][variant];
            cfg.subpixel = variant != 2;
            cfg.fill_holes = variant != 1;
            cfg.band = if variant == 1 {
                BandPolicy::Invalid
            } else {
                BandPolicy::Fill
            };
            // The full search, and the coarse-to-fine one where the range allows a window.
            let window = [16, 32, 16][variant].min(nd - 16);
            let windowed = (window >= 16).then_some(window);
            for window in core::iter::once(0).chain(windowed) {
                cfg.search_window = window;
                cfg.backend = Backend::Scalar;
                let reference = run_cfg(&l, &r, w, h, &cfg);
                for b in backends {
                    if !b.is_supported() {
                        std::println!("backend {b:?} not supported here, skipped");
                        continue;
                    }
                    cfg.backend = b;
                    let got = run_cfg(&l, &r, w, h, &cfg);
                    let at = std::format!("case {case} variant {variant} window {window} {b:?}");
                    assert_eq!(got.0, reference.0, "{at}");
                    assert_eq!(got.1, reference.1, "{at}");
                }
            }
        }
    }
}

#[test]
fn backends_are_bit_identical_where_the_windows_move() {
    // Random pairs give a coarse map whose windows hardly move; on a steep slant and on a
    // step between two depths they move every few pixels, and each backend must move the
    // path slots between them exactly as the scalar engine does.
    let (w, h) = (200, 24);
    let scenes: [fn(f64) -> f64; 2] = [
        |xr| (xr + 8.0) / 0.8,
        |xr| {
            if xr < 90.0 { xr + 12.0 } else { xr + 50.0 }
        },
    ];
    for (scene, disparity) in scenes.into_iter().enumerate() {
        let (l, r) = render(w, h, 5 + scene as u64, disparity);
        for (window, uniqueness, lr) in [(32, 0, u8::MAX), (16, 15, 1), (48, 30, 0)] {
            let mut cfg = StereoConfig::with_max_disp(96);
            cfg.search_window = window;
            cfg.uniqueness = uniqueness;
            cfg.lr_max_diff = lr;
            cfg.backend = Backend::Scalar;
            let reference = run_cfg(&l, &r, w, h, &cfg);
            for b in [Backend::Avx2, Backend::Avx512] {
                if !b.is_supported() {
                    continue;
                }
                cfg.backend = b;
                let got = run_cfg(&l, &r, w, h, &cfg);
                let at = std::format!("scene {scene} window {window} {b:?}");
                assert_eq!(got.0, reference.0, "{at}");
                assert_eq!(got.1, reference.1, "{at}");
            }
        }
    }
}

#[test]
fn band_policy_and_hole_filling() {
    let (w, h) = (120, 24);
    let (l, r) = render(w, h, 3, |xr| xr + 7.0);
    let mut cfg = StereoConfig::with_max_disp(32);
    cfg.band = BandPolicy::Invalid;
    let (out, st) = run_cfg(&l, &r, w, h, &cfg);
    for y in 0..h {
        assert!(
            out[y * w..y * w + 32]
                .iter()
                .all(|&v| v == INVALID_DISPARITY)
        );
        assert!(out[y * w + 32..(y + 1) * w].iter().all(|&v| v >= 0));
    }
    assert_eq!(st.valid as usize, (w - 32) * h);
    cfg.band = BandPolicy::Fill;
    let (out, st) = run_cfg(&l, &r, w, h, &cfg);
    assert!(out.iter().all(|&v| v >= 0));
    assert_eq!(st.valid as usize, w * h);
    cfg.fill_holes = false;
    cfg.uniqueness = 0;
    let (out, st) = run_cfg(&l, &r, w, h, &cfg);
    let invalid = out.iter().filter(|&&v| v < 0).count();
    assert_eq!(invalid as u32, st.rejected_lr);
    // The band cannot all be matched: pixels with x < d fail the left-right check.
    assert!(invalid >= 5 * h, "{invalid}");
}

#[test]
fn fill_row_takes_the_farther_neighbour() {
    let mut row = [-1i16, 5, -1, -1, 9, -1, 3, -1];
    assert_eq!(fill_row(&mut row), 5);
    assert_eq!(row, [5, 5, 5, 5, 9, 3, 3, 3]);
    let mut none = [-1i16; 4];
    assert_eq!(fill_row(&mut none), 0);
    assert_eq!(none, [-1; 4]);
}

#[test]
fn errors_not_panics() {
    let img = [0u8; 64 * 8];
    let small = [0u8; 32 * 8];
    let l = Gray8View::packed(&img, 64, 8).unwrap();
    let r = Gray8View::packed(&small, 32, 8).unwrap();
    let cfg = StereoConfig::with_max_disp(16);
    let mut out = vec![0i16; 64 * 8];
    let mut scratch = vec![0u8; scratch_len(64, 8, 16)];
    assert_eq!(
        compute_disparity(&l, &r, &cfg, &mut out, &mut scratch),
        Err(StereoError::SizeMismatch {
            left: (64, 8),
            right: (32, 8)
        })
    );
    assert_eq!(
        compute_disparity(&l, &l, &cfg, &mut out[1..], &mut scratch),
        Err(StereoError::OutputSize {
            needed: 512,
            got: 511
        })
    );
    let n = scratch.len();
    assert_eq!(
        compute_disparity(&l, &l, &cfg, &mut out, &mut scratch[..n - 1]),
        Err(StereoError::ScratchTooSmall {
            needed: n,
            got: n - 1
        })
    );
    // Scratch that is long enough but misaligned still works (alignment slack).
    assert!(compute_disparity(&l, &l, &cfg, &mut out, &mut scratch[1..]).is_err());
    let mut big = vec![0u8; n + 8];
    assert!(compute_disparity(&l, &l, &cfg, &mut out, &mut big[3..]).is_ok());
    for (bad, field) in [
        (StereoConfig::with_max_disp(0), "max_disp"),
        (StereoConfig::with_max_disp(1024), "max_disp"),
        (
            StereoConfig {
                p2: MAX_P2 + 1,
                ..cfg
            },
            "p2",
        ),
        (StereoConfig { p1: 0, ..cfg }, "p1"),
        (
            StereoConfig {
                uniqueness: 100,
                ..cfg
            },
            "uniqueness",
        ),
        // A window must be a multiple of 16 and leave part of the range out.
        (
            StereoConfig {
                search_window: 16,
                ..cfg
            },
            "search_window",
        ),
    ] {
        match compute_disparity(&l, &l, &bad, &mut out, &mut scratch) {
            Err(StereoError::InvalidConfig { field: f, .. }) => assert_eq!(f, field),
            other => panic!("{field}: {other:?}"),
        }
    }
    assert_eq!(
        StereoConfig::with_max_disp(24).validate(),
        Err(StereoError::MaxDispNotMultiple { max_disp: 24 })
    );
    let odd_window = StereoConfig {
        search_window: 24,
        ..StereoConfig::with_max_disp(64)
    };
    assert_eq!(
        odd_window.validate(),
        Err(StereoError::WindowNotMultiple { search_window: 24 })
    );
    // The coarse-to-fine search sizes its own scratch, and a pair too small to halve is
    // searched in full.
    let c2f = StereoConfig {
        search_window: 32,
        ..StereoConfig::with_max_disp(64)
    };
    let need = scratch_len_for(64, 8, &c2f);
    assert!(matches!(
        compute_disparity(&l, &l, &c2f, &mut out, &mut vec![0u8; need - 1]),
        Err(StereoError::ScratchTooSmall { .. })
    ));
    assert!(compute_disparity(&l, &l, &c2f, &mut out, &mut vec![0u8; need]).is_ok());
    let one = Gray8View::packed(&img[..64], 64, 1).unwrap();
    assert_eq!(scratch_len_for(64, 1, &c2f), scratch_len(64, 1, 64));
    let mut s1 = vec![0u8; scratch_len_for(64, 1, &c2f)];
    assert!(compute_disparity(&one, &one, &c2f, &mut out[..64], &mut s1).is_ok());
    assert_eq!(scratch_len(0, 8, 16), usize::MAX);
    assert_eq!(scratch_len(MAX_WIDTH + 1, 8, 16), usize::MAX);
    // Disparity range wider than the image: works, everything is in the band.
    let mut out2 = vec![0i16; 64 * 8];
    let mut s2 = vec![0u8; scratch_len(64, 8, 128)];
    assert!(
        compute_disparity(
            &l,
            &l,
            &StereoConfig::with_max_disp(128),
            &mut out2,
            &mut s2
        )
        .is_ok()
    );
    // Errors display their context.
    let e = StereoConfig::with_max_disp(0).validate().unwrap_err();
    assert_eq!(
        std::format!("{e}"),
        "stereo config: max_disp = 0 is outside 16..=512"
    );
}

#[test]
fn tiny_images_work() {
    let c2f = StereoConfig {
        search_window: 16,
        ..StereoConfig::with_max_disp(64)
    };
    for (w, h) in [
        (1usize, 1usize),
        (2, 1),
        (1, 5),
        (17, 3),
        (2, 2),
        (3, 3),
        (5, 2),
    ] {
        let img: Vec<u8> = (0..w * h).map(|i| (i * 37) as u8).collect();
        let (out, _) = run_cfg(&img, &img, w, h, &StereoConfig::with_max_disp(16));
        assert_eq!(out.len(), w * h);
        // The coarse-to-fine search on pairs that halve to a pixel or two, or not at all.
        let (out, _) = run_cfg(&img, &img, w, h, &c2f);
        assert_eq!(out.len(), w * h);
        assert!(
            out.iter()
                .all(|&d| d == INVALID_DISPARITY || (0..64 * 16).contains(&d))
        );
    }
}

#[test]
fn tip_disparity_on_shifted_texture() {
    let (w, h) = (200, 40);
    let d = 17.3;
    let (l, r) = render(w, h, 21, |xr| xr + d);
    let lv = Gray8View::packed(&l, w, h).unwrap();
    let rv = Gray8View::packed(&r, w, h).unwrap();
    let cfg = TipConfig {
        max_disp: 40,
        radius: 3,
    };
    let mut good = 0;
    for (x, y) in [(60u32, 20u32), (100, 10), (150, 30), (190, 20), (45, 15)] {
        let t = tip_disparity(&lv, &rv, x, y, &cfg).unwrap();
        assert!(t.consistent, "({x}, {y})");
        assert!(t.confidence.to_num::<f32>() > 0.2, "{t:?}");
        if (t.disparity.to_num::<f64>() - d).abs() <= 0.25 {
            good += 1;
        }
        assert!((t.disparity.to_num::<f64>() - d).abs() <= 0.5, "{t:?}");
    }
    assert!(good >= 4);
    // A flat image has no confidence.
    let flat = vec![128u8; w * h];
    let fv = Gray8View::packed(&flat, w, h).unwrap();
    let t = tip_disparity(&fv, &fv, 100, 20, &cfg).unwrap();
    assert_eq!(t.confidence.to_bits(), 0);
    assert_eq!(
        tip_disparity(&lv, &rv, 200, 0, &cfg),
        Err(StereoError::PointOutOfBounds {
            x: 200,
            y: 0,
            width: 200,
            height: 40
        })
    );
    assert!(matches!(
        tip_disparity(&lv, &rv, 0, 0, &TipConfig { radius: 0, ..cfg }),
        Err(StereoError::InvalidConfig {
            field: "radius",
            ..
        })
    ));
    // Corners and the band do not panic.
    for (x, y) in [(0u32, 0u32), (199, 39), (0, 39), (3, 2)] {
        assert!(tip_disparity(&lv, &rv, x, y, &cfg).is_ok());
    }
}

#[test]
fn downsample_by_two() {
    let src = [
        0u8, 2, 4, 6, 8, 10, 1, 3, 5, 7, 9, 11, 100, 100, 50, 50, 0, 0,
    ];
    let sv = Gray8View::packed(&src, 6, 3).unwrap();
    let mut dst = [0u8; 3];
    let mut dv = Gray8Mut::packed(&mut dst, 3, 1).unwrap();
    downsample2(&sv, &mut dv).unwrap();
    assert_eq!(dst, [2, 6, 10]);
    let mut wrong = [0u8; 4];
    let mut wv = Gray8Mut::packed(&mut wrong, 2, 2).unwrap();
    assert_eq!(
        downsample2(&sv, &mut wv),
        Err(StereoError::DestinationSize {
            needed: (3, 1),
            got: (2, 2)
        })
    );
}

/// A reddish textured background with a uniform green marker: a band `x0..x0 + len` wide,
/// rows `y0..y1`, its tip at its left end, shifted by `d` in the right view; the background by
/// `bg` (packed RGB views).
fn marker_pair(
    w: usize,
    h: usize,
    band: (usize, usize, usize, usize),
    d: usize,
    bg: usize,
) -> (Vec<u8>, Vec<u8>) {
    let (x0, len, y0, y1) = band;
    let tex = Texture::new(9, w + bg, h);
    let paint = |x: usize, y: usize, shift: usize, bg_shift: usize| -> [u8; 3] {
        let on = (y0..y1).contains(&y) && (x + shift >= x0) && (x + shift < x0 + len);
        if on {
            [40, 190, 110]
        } else {
            let t = f64::from(tex.at((x + bg_shift) as f64, y));
            [
                (150.0 + 0.35 * t) as u8,
                (60.0 + 0.2 * t) as u8,
                (55.0 + 0.2 * t) as u8,
            ]
        }
    };
    let (mut l, mut r) = (vec![0u8; w * h * 3], vec![0u8; w * h * 3]);
    for y in 0..h {
        for x in 0..w {
            l[3 * (y * w + x)..][..3].copy_from_slice(&paint(x, y, 0, bg));
            r[3 * (y * w + x)..][..3].copy_from_slice(&paint(x, y, d, 0));
        }
    }
    (l, r)
}

#[test]
fn the_marker_outline_gives_the_tips_disparity_and_says_when_it_is_out_of_range() {
    use crate::image::Rgb8View;
    use crate::track::ColorClass;
    let (w, h) = (320, 120);
    let class = ColorClass::GREEN_MARKER;
    // A wide uniform marker (80 px, wider than any census window) at disparity 37.
    let (l, r) = marker_pair(w, h, (150, 80, 40, 80), 37, 12);
    let (lv, rv) = (
        Rgb8View::packed(&l, w, h).unwrap(),
        Rgb8View::packed(&r, w, h).unwrap(),
    );
    let bbox = [150, 40, 229, 79];
    match marker_edge_disparity(&lv, &rv, &class, bbox, [150.0, 60.0], 48) {
        MarkerEdges::Measured { disparity, rows } => {
            assert_eq!(disparity, 37.0);
            assert_eq!(usize::from(rows), 2 * EDGE_ROWS + 1);
        }
        other => panic!("{other:?}"),
    }
    // The tip at the right end: the right ends give it.
    match marker_edge_disparity(&lv, &rv, &class, bbox, [229.0, 60.0], 48) {
        MarkerEdges::Measured { disparity, .. } => assert_eq!(disparity, 37.0),
        other => panic!("{other:?}"),
    }
    // Nearer than the 48 disparities searched: the right outline runs off the search.
    let (l, r) = marker_pair(w, h, (150, 80, 40, 80), 60, 12);
    let (lv, rv) = (
        Rgb8View::packed(&l, w, h).unwrap(),
        Rgb8View::packed(&r, w, h).unwrap(),
    );
    assert_eq!(
        marker_edge_disparity(&lv, &rv, &class, bbox, [150.0, 60.0], 48),
        MarkerEdges::BeyondRange
    );
    // No marker in the right view, and a box without the marker: nothing to say.
    let (l2, _) = marker_pair(w, h, (150, 80, 40, 80), 37, 12);
    let (_, r2) = marker_pair(w, h, (150, 80, 200, 200), 37, 12);
    let (lv, rv) = (
        Rgb8View::packed(&l2, w, h).unwrap(),
        Rgb8View::packed(&r2, w, h).unwrap(),
    );
    assert_eq!(
        marker_edge_disparity(&lv, &rv, &class, bbox, [150.0, 60.0], 48),
        MarkerEdges::Unknown
    );
    assert_eq!(
        marker_edge_disparity(&lv, &lv, &class, [0, 0, 40, 20], [10.0, 10.0], 48),
        MarkerEdges::Unknown
    );
    // Hostile arguments are no panic.
    for tip in [[f32::NAN, 1.0], [1e9, -1e9]] {
        let _ = marker_edge_disparity(&lv, &rv, &class, [u16::MAX; 4], tip, 0);
    }
}

#[test]
fn a_dense_disparity_reads_in_pixels_and_a_negative_one_as_none() {
    assert_eq!(disparity_px(INVALID_DISPARITY), None);
    assert_eq!(disparity_px(-7), None);
    assert_eq!(disparity_px(0), Some(0.0));
    assert_eq!(disparity_px(40 << DISP_FRAC_BITS | 8), Some(40.5));
}
