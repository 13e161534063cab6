//! Behaviour of the tracking core on rendered frames with ground truth, against plain reference
//! implementations, on adversarial images, and over time.

use autoscope_testkit::scene::laparoscope as common;

use autoscope_firmware::image::Rgb8View;
use autoscope_firmware::track::binarize::pixel_in_class;
use autoscope_firmware::track::morph::reference_pass;
use autoscope_firmware::track::{
    BitMask, ColorClass, Detection, InterestRule, Labeler, MAX_DETECTIONS, MAX_INSTRUMENTS,
    PixelAspect, Range8, TrackConfig, TrackError, TrackOutput, TrackScratch, Tracker, binarize,
    morph,
};
use common::{FrameSpec, INSTRUMENTS, Instrument, Rng, Scene};
use proptest::prelude::*;

/// Tracks one frame with a fresh tracker.
fn track(rgb: &Rgb8View<'_>, aspect: u8, scratch: &mut TrackScratch) -> TrackOutput {
    let mut t = Tracker::new(TrackConfig::default()).unwrap();
    t.process(rgb, PixelAspect::new(aspect).unwrap(), scratch)
        .unwrap()
}

/// Every ground-truth tip has a tracked tip within 2 px, and nothing else is tracked.
fn check_tips(out: &TrackOutput, truth: &[(f64, f64)], insts: &[Instrument], what: &str) {
    let tips = out.instruments();
    assert_eq!(
        tips.len(),
        truth.len(),
        "{what}: {} tracked, {} instruments: {tips:?}",
        tips.len(),
        truth.len()
    );
    let mut used = [false; MAX_INSTRUMENTS];
    for (g, inst) in truth.iter().zip(insts) {
        let (k, d) = tips
            .iter()
            .enumerate()
            .filter(|(k, _)| !used[*k])
            .map(|(k, t)| (k, (f64::from(t.x) - g.0).hypot(f64::from(t.y) - g.1)))
            .min_by(|a, b| a.1.total_cmp(&b.1))
            .unwrap();
        assert!(
            d <= 2.0,
            "{what}: tip {:?} is {d:.2} px from {g:?}",
            tips[k]
        );
        used[k] = true;
        // The axis points from the entry to the tip (square-pixel display coordinates).
        let u = inst.dir();
        let want = u.1.atan2(u.0).to_degrees();
        let err = (f64::from(tips[k].axis_deg) - want + 540.0) % 360.0 - 180.0;
        assert!(
            err.abs() < 3.0,
            "{what}: axis {} vs {want}",
            tips[k].axis_deg
        );
    }
}

fn scene_case(spec: FrameSpec, n: usize, seed: u64, scratch: &mut TrackScratch) {
    let scene = Scene::new(seed, &INSTRUMENTS[..n]);
    let rgb = scene.render(&spec);
    let view = Rgb8View::packed(&rgb, spec.w, spec.h).unwrap();
    let out = track(&view, spec.aspect(), scratch);
    check_tips(
        &out,
        &scene.truth(&spec),
        &INSTRUMENTS[..n],
        &format!("{}x{} n={n} seed={seed}", spec.w, spec.h),
    );
}

#[test]
fn tips_within_2px_fhd() {
    let mut scratch = Box::new(TrackScratch::new());
    for (n, seed) in [(1, 11), (4, 12)] {
        scene_case(FrameSpec::FHD, n, seed, &mut scratch);
    }
}

#[test]
fn tips_within_2px_side_by_side_eye() {
    let mut scratch = Box::new(TrackScratch::new());
    for (n, seed) in [(2, 21), (3, 22), (4, 23)] {
        scene_case(FrameSpec::SBS_EYE, n, seed, &mut scratch);
    }
}

#[test]
fn tips_within_2px_vga() {
    let mut scratch = Box::new(TrackScratch::new());
    for (n, seed) in [(1, 31), (2, 32), (3, 33), (4, 34)] {
        scene_case(FrameSpec::VGA, n, seed, &mut scratch);
    }
}

#[test]
fn whole_side_by_side_frame_tracks_its_left_view() {
    // Left eye: instruments 0..3; right eye: the same scene shifted by a disparity of 30
    // canvas px. The whole frame is 1920x1080; its left half is tracked.
    let spec = FrameSpec::SBS_EYE;
    let left = Scene::new(41, &INSTRUMENTS[..3]);
    let shifted: Vec<Instrument> = INSTRUMENTS[..3]
        .iter()
        .map(|i| Instrument {
            entry: (i.entry.0 - 30.0, i.entry.1),
            tip: (i.tip.0 - 30.0, i.tip.1),
            ..*i
        })
        .collect();
    let right = Scene::new(41, &shifted);
    let (l, r) = (left.render(&spec), right.render(&spec));
    let mut frame = vec![0u8; 1920 * 1080 * 3];
    for y in 0..1080 {
        frame[y * 5760..y * 5760 + 2880].copy_from_slice(&l[y * 2880..(y + 1) * 2880]);
        frame[y * 5760 + 2880..(y + 1) * 5760].copy_from_slice(&r[y * 2880..(y + 1) * 2880]);
    }
    let whole = Rgb8View::packed(&frame, 1920, 1080).unwrap();
    let (lv, _) = whole.split_side_by_side().unwrap();
    let mut scratch = Box::new(TrackScratch::new());
    let out = track(&lv, 2, &mut scratch);
    check_tips(&out, &left.truth(&spec), &INSTRUMENTS[..3], "SBS frame");
}

fn random_image(w: usize, h: usize, p_marker: f64, seed: u64) -> Vec<u8> {
    let mut rng = Rng::new(seed);
    let mut v = vec![0u8; w * h * 3];
    for px in v.chunks_exact_mut(3) {
        if rng.f() < p_marker {
            // A marker-like colour with jitter (some fall out of the ranges).
            px[0] = (40.0 + rng.range(-40.0, 80.0)) as u8;
            px[1] = (185.0 + rng.range(-110.0, 70.0)) as u8;
            px[2] = (70.0 + rng.range(-70.0, 100.0)) as u8;
        } else {
            let r = rng.next_u64();
            px.copy_from_slice(&r.to_le_bytes()[..3]);
        }
    }
    v
}

/// Plain unpacked closing: per-pixel rule, then single 3x3 passes.
fn reference_closed(rgb: &Rgb8View<'_>, c: &ColorClass, d: u8, e: u8) -> Vec<u8> {
    let (w, h) = (rgb.width(), rgb.height());
    let a: Vec<u8> = (0..w * h)
        .map(|i| {
            let [r, g, b] = rgb.pixel(i % w, i / w).unwrap();
            u8::from(pixel_in_class(c, r, g, b))
        })
        .collect();
    reference_close(a, w, h, d, e)
}

/// `d` then `e` single 3x3 passes of the plain reference over a one-byte-per-pixel mask.
fn reference_close(mut a: Vec<u8>, w: usize, h: usize, d: u8, e: u8) -> Vec<u8> {
    let mut b = vec![0u8; w * h];
    for _ in 0..d {
        reference_pass(&a, &mut b, w, h, true);
        std::mem::swap(&mut a, &mut b);
    }
    for _ in 0..e {
        reference_pass(&a, &mut b, w, h, false);
        std::mem::swap(&mut a, &mut b);
    }
    a
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 48, ..ProptestConfig::default() })]

    #[test]
    fn closed_mask_equals_unpacked_reference(
        w in 1usize..200, h in 1usize..40, seed in any::<u64>(),
        p in prop_oneof![Just(0.01), Just(0.05), Just(0.3), Just(0.9)],
        d in 0u8..5, e in 0u8..5,
    ) {
        let rgb = random_image(w, h, p, seed);
        let view = Rgb8View::packed(&rgb, w, h).unwrap();
        let c = ColorClass::GREEN_MARKER;
        let want = reference_closed(&view, &c, d, e);
        let mut m = Box::new(BitMask::new());
        let mut tmp = Box::new(BitMask::new());
        prop_assert!(binarize(&view, &c, &mut m));
        morph::close(&mut m, &mut tmp, d, e);
        for y in 0..h {
            for x in 0..w {
                prop_assert_eq!(m.get(x, y), want[y * w + x] == 1, "({}, {})", x, y);
            }
            // padding stays clear
            let row = m.row(y).unwrap();
            prop_assert_eq!(row[row.len() - 1] & !m.last_word_mask(), 0);
        }
    }

    /// Masks as a camera gives them: a few blobs on wide rows of empty words, so the passes
    /// that skip the words no row of the window holds are checked where they skip.
    #[test]
    fn closing_of_sparse_wide_masks_equals_unpacked_reference(
        w in 1usize..1921, h in 1usize..24, seed in any::<u64>(),
        blobs in 0usize..6, d in 0u8..5, e in 0u8..5,
    ) {
        let mut rng = Rng::new(seed);
        let mut a = vec![0u8; w * h];
        for _ in 0..blobs {
            let (bw, bh) = (1 + (rng.f() * 140.0) as usize, 1 + (rng.f() * 10.0) as usize);
            // Half the blobs start or end within a few pixels of a word's edge, where a pass
            // reaches into the neighbouring word.
            let near_edge = 64.0 * (rng.f() * (w / 64 + 1) as f64).floor() + rng.range(-9.0, 9.0);
            let x0 = if rng.f() < 0.25 {
                near_edge
            } else if rng.f() < 0.33 {
                near_edge - bw as f64
            } else {
                rng.f() * w as f64
            };
            let (x0, y0) = (x0.clamp(0.0, (w - 1) as f64) as usize, (rng.f() * h as f64) as usize);
            for y in y0..(y0 + bh).min(h) {
                for x in x0..(x0 + bw).min(w) {
                    // Mostly set, with holes for the closing to fill.
                    a[y * w + x] = u8::from(rng.f() < 0.8);
                }
            }
        }
        let mut m = Box::new(BitMask::new());
        let mut tmp = Box::new(BitMask::new());
        // The scratch mask as a previous frame leaves it: full.
        m.reset(w, h);
        for i in 0..w * h {
            m.set(i % w, i / w, true);
        }
        morph::close(&mut m, &mut tmp, 1, 0);
        m.reset(w, h);
        for (i, &v) in a.iter().enumerate() {
            m.set(i % w, i / w, v == 1);
        }
        let a = reference_close(a, w, h, d, e);
        morph::close(&mut m, &mut tmp, d, e);
        for y in 0..h {
            for x in 0..w {
                prop_assert_eq!(m.get(x, y), a[y * w + x] == 1, "({}, {})", x, y);
            }
            let row = m.row(y).unwrap();
            prop_assert_eq!(row[row.len() - 1] & !m.last_word_mask(), 0);
        }
    }

    #[test]
    fn labelling_equals_flood_fill(
        w in 1usize..150, h in 1usize..40, seed in any::<u64>(),
        p in prop_oneof![Just(0.1), Just(0.4), Just(0.6)],
    ) {
        let mut rng = Rng::new(seed);
        let mut m = Box::new(BitMask::new());
        m.reset(w, h);
        let mut px = vec![false; w * h];
        for (i, v) in px.iter_mut().enumerate() {
            *v = rng.f() < p;
            m.set(i % w, i / w, *v);
        }
        let mut lab = Box::new(Labeler::new());
        lab.label(&m);
        prop_assert!(!lab.conditions.labels_exhausted || lab.conditions.stopped_at_row.is_some());
        if !lab.conditions.labels_exhausted && !lab.conditions.runs_exhausted {
            let mut got: Vec<_> = lab.components().map(|c| (c.n, c.sx, c.sy, c.sxx, c.syy, c.sxy, c.x_min, c.x_max, c.y_min, c.y_max)).collect();
            let mut want = flood_fill(&px, w, h);
            got.sort_unstable();
            want.sort_unstable();
            prop_assert_eq!(got, want);
        }
    }
}

type Comp = (u64, u64, u64, u64, u64, u64, u16, u16, u16, u16);

fn flood_fill(px: &[bool], w: usize, h: usize) -> Vec<Comp> {
    let mut seen = vec![false; w * h];
    let mut out = Vec::new();
    for start in 0..w * h {
        if !px[start] || seen[start] {
            continue;
        }
        let mut stack = vec![start];
        seen[start] = true;
        let mut c: Comp = (0, 0, 0, 0, 0, 0, u16::MAX, 0, u16::MAX, 0);
        while let Some(i) = stack.pop() {
            let (x, y) = ((i % w) as u64, (i / w) as u64);
            c.0 += 1;
            c.1 += x;
            c.2 += y;
            c.3 += x * x;
            c.4 += y * y;
            c.5 += x * y;
            c.6 = c.6.min(x as u16);
            c.7 = c.7.max(x as u16);
            c.8 = c.8.min(y as u16);
            c.9 = c.9.max(y as u16);
            for dy in -1i64..=1 {
                for dx in -1i64..=1 {
                    let (nx, ny) = (x as i64 + dx, y as i64 + dy);
                    if nx < 0 || ny < 0 || nx >= w as i64 || ny >= h as i64 {
                        continue;
                    }
                    let j = ny as usize * w + nx as usize;
                    if px[j] && !seen[j] {
                        seen[j] = true;
                        stack.push(j);
                    }
                }
            }
        }
        out.push(c);
    }
    out
}

#[test]
fn adversarial_images_give_defined_results() {
    let (w, h) = (1920, 1080);
    let mut scratch = Box::new(TrackScratch::new());
    let no_morph = TrackConfig {
        dilations: 0,
        erosions: 0,
        ..TrackConfig::default()
    };
    for (name, rgb) in common::adversarial(w, h) {
        let view = Rgb8View::packed(&rgb, w, h).unwrap();
        for cfg in [TrackConfig::default(), no_morph] {
            let mut t = Tracker::new(cfg).unwrap();
            let a = t.process(&view, PixelAspect::SQUARE, &mut scratch).unwrap();
            let mut t2 = Tracker::new(cfg).unwrap();
            let b = t2
                .process(&view, PixelAspect::SQUARE, &mut scratch)
                .unwrap();
            assert_eq!(a, b, "{name}: deterministic");
            assert!(a.n_instruments as usize <= MAX_INSTRUMENTS);
            assert!(
                a.n_runs as usize <= autoscope_firmware::track::MAX_RUNS,
                "{name}"
            );
            let c = a.conditions;
            match (name, cfg.dilations) {
                // One component covering the frame: beyond the area filter, nothing tracked.
                ("all foreground", _) => {
                    assert_eq!(a.n_components, 1);
                    assert_eq!(a.n_instruments, 0);
                    assert!(!c.labels_exhausted && !c.runs_exhausted);
                }
                // 8-connected: the checkerboard is one component of 1M runs.
                ("pixel checkerboard", 0) => assert!(c.runs_exhausted, "{name}: {c:?}"),
                ("isolated dots, 8 px grid", _) => {
                    assert!(c.labels_exhausted, "{name}: {c:?}");
                    assert_eq!(
                        a.n_components as usize,
                        autoscope_firmware::track::MAX_LABELS
                    );
                }
                _ => {}
            }
        }
    }
}

#[test]
fn oversized_frames_are_an_error() {
    let rgb = vec![0u8; 1921 * 2 * 3];
    let view = Rgb8View::packed(&rgb, 1921, 2).unwrap();
    let mut scratch = Box::new(TrackScratch::new());
    let mut t = Tracker::new(TrackConfig::default()).unwrap();
    assert_eq!(
        t.process(&view, PixelAspect::SQUARE, &mut scratch),
        Err(TrackError::FrameTooLarge {
            width: 1921,
            height: 2
        })
    );
}

fn det(class: u8, x: f32, y: f32, area: u32) -> Detection {
    Detection {
        class,
        area,
        tip: [x, y],
        depth_at: [x, y],
        centroid: [x, y],
        ..Detection::default()
    }
}

fn frame(dets: &[Detection]) -> TrackOutput {
    let mut o = TrackOutput::default();
    for (slot, d) in o.detections.iter_mut().zip(dets) {
        *slot = *d;
    }
    o.n_detections = dets.len().min(MAX_DETECTIONS) as u8;
    o
}

#[test]
fn ids_are_stable_and_losses_counted() {
    let cfg = TrackConfig {
        max_missed: 2,
        gate_px: 50.0,
        ..TrackConfig::default()
    };
    let mut t = Tracker::new(cfg).unwrap();
    let a = PixelAspect::SQUARE;
    let mut o = frame(&[det(0, 100.0, 100.0, 500), det(0, 400.0, 300.0, 400)]);
    t.associate(&mut o, a);
    let ids: Vec<u32> = o.instruments().iter().map(|i| i.id).collect();
    assert_eq!(ids, [1, 2]);
    // Both move by 20 px, listed in the other order: ids follow the positions.
    let mut o = frame(&[det(0, 420.0, 300.0, 400), det(0, 100.0, 120.0, 500)]);
    t.associate(&mut o, a);
    let i1 = o.instruments().iter().find(|i| i.id == 1).unwrap();
    assert_eq!((i1.x, i1.y, i1.frames_since_seen), (100.0, 120.0, 0));
    assert!(i1.confidence > cfg.confidence_gain);
    // Instrument 2 disappears: kept for max_missed frames with a growing loss counter.
    for k in 1..=2u16 {
        let mut o = frame(&[det(0, 100.0, 120.0, 500)]);
        t.associate(&mut o, a);
        let i2 = o.instruments().iter().find(|i| i.id == 2).unwrap();
        assert_eq!(i2.frames_since_seen, k);
        assert_eq!((i2.x, i2.y), (420.0, 300.0));
    }
    let mut o = frame(&[det(0, 100.0, 120.0, 500)]);
    t.associate(&mut o, a);
    assert_eq!(o.n_instruments, 1, "dropped after max_missed");
    // A detection outside the gate is a new instrument with a new id.
    let mut o = frame(&[det(0, 100.0, 120.0, 500), det(0, 420.0, 300.0, 400)]);
    t.associate(&mut o, a);
    let ids: Vec<u32> = o.instruments().iter().map(|i| i.id).collect();
    assert_eq!(ids, [1, 3]);
    // A jump beyond the gate is not followed.
    let mut o = frame(&[det(0, 300.0, 120.0, 500), det(0, 420.0, 300.0, 400)]);
    t.associate(&mut o, a);
    let i1 = o.instruments().iter().find(|i| i.id == 1).unwrap();
    assert_eq!(i1.frames_since_seen, 1);
    assert!(o.conditions.tracks_full || o.n_instruments == 3);
}

#[test]
fn gating_uses_square_pixel_distances() {
    // 30 px in x on a 2:1 pixel grid is 60 display px: outside a 50 px gate.
    let cfg = TrackConfig {
        gate_px: 50.0,
        ..TrackConfig::default()
    };
    let mut t = Tracker::new(cfg).unwrap();
    let a = PixelAspect::SIDE_BY_SIDE;
    let mut o = frame(&[det(0, 100.0, 100.0, 500)]);
    t.associate(&mut o, a);
    let mut o = frame(&[det(0, 130.0, 100.0, 500)]);
    t.associate(&mut o, a);
    let ids: Vec<u32> = o.instruments().iter().map(|i| i.id).collect();
    assert_eq!(ids, [1, 2]);
}

#[test]
fn classes_never_swap_and_capacity_is_reported() {
    let mut t = Tracker::new(TrackConfig {
        n_classes: 2,
        ..TrackConfig::default()
    })
    .unwrap();
    let a = PixelAspect::SQUARE;
    let mut o = frame(&[det(0, 100.0, 100.0, 500)]);
    t.associate(&mut o, a);
    // Same place, other class: a new track, not a match.
    let mut o = frame(&[det(1, 101.0, 100.0, 500)]);
    t.associate(&mut o, a);
    assert_eq!(o.n_instruments, 2);
    let dets: Vec<Detection> = (0..6)
        .map(|k| det(0, 500.0 + 100.0 * k as f32, 500.0, 600 - k))
        .collect();
    let mut o = frame(&dets);
    t.associate(&mut o, a);
    assert_eq!(o.n_instruments as usize, MAX_INSTRUMENTS);
    assert!(o.conditions.tracks_full);
}

/// Paints a streak `half_width` px either side of instrument 0's axis over its whole marker
/// band, distal edge included, in colour `rgb` (FHD canvas = frame pixels).
fn paint_streak(img: &mut [u8], w: usize, inst: &Instrument, half_width: f64, rgb: [u8; 3]) {
    paint_patch(img, w, inst, (half_width, -inst.band_len - 4.0..=2.0), rgb);
}

/// Paints `rgb` over the pixels within `half_width` px of the instrument's axis whose distance
/// along it from the marker's distal edge (positive toward the tip) lies in `along`.
fn paint_patch(
    img: &mut [u8],
    w: usize,
    inst: &Instrument,
    (half_width, along): (f64, std::ops::RangeInclusive<f64>),
    rgb: [u8; 3],
) {
    let u = inst.dir();
    let d = inst.marker_distal();
    for (k, px) in img.chunks_exact_mut(3).enumerate() {
        let (x, y) = ((k % w) as f64 - d.0, (k / w) as f64 - d.1);
        let a = x * u.0 + y * u.1;
        let across = -x * u.1 + y * u.0;
        if across.abs() <= half_width && along.contains(&a) {
            px.copy_from_slice(&rgb);
        }
    }
}

#[test]
fn a_highlight_over_the_markers_end_does_not_move_its_tip_and_a_white_beyond_it_does_not_either() {
    // The coaxial light whitens the distal 12 px of the marker across its whole width (a
    // pointed end seen nearly end-on): the marker's own colour with white added, out of the
    // class (red 175 > 110). Its mask stops 12 px short of the true tip unless it grows back
    // over the tinted pixels.
    let spec = FrameSpec::FHD;
    let inst = INSTRUMENTS[0];
    let scene = Scene::new(23, &[inst]);
    let truth = scene.truth(&spec)[0];
    let mut scratch = Box::new(TrackScratch::new());
    let err_of = |img: &[u8], scratch: &mut TrackScratch| {
        let view = Rgb8View::packed(img, spec.w, spec.h).unwrap();
        let out = track(&view, 1, scratch);
        assert_eq!(out.n_detections, 1, "{:?}", out.detections());
        let d = out.detections()[0];
        (f64::from(d.tip[0]) - truth.0).hypot(f64::from(d.tip[1]) - truth.1)
    };
    let mut img = scene.render(&spec);
    paint_patch(
        &mut img,
        spec.w,
        &inst,
        (30.0, -12.0..=0.0),
        [175, 250, 200],
    );
    let err = err_of(&img, &mut scratch);
    assert!(
        err <= 2.5,
        "the whitened end: tip {err:.2} px from {truth:?}"
    );
    // A clipped white highlight on what lies beyond the marker (tissue, the shaft) touches its
    // end: it has no tint of the marker's colour, and the marker does not grow into it.
    let mut img = scene.render(&spec);
    paint_patch(
        &mut img,
        spec.w,
        &inst,
        (30.0, -1.0..=14.0),
        [252, 254, 250],
    );
    let err = err_of(&img, &mut scratch);
    assert!(
        err <= 2.5,
        "the white beyond the end: tip {err:.2} px from {truth:?}"
    );
    // Nor into a tinted blend darker than the marker in its key channel (the outline mixed with
    // the tissue behind it): a highlight adds light.
    let mut img = scene.render(&spec);
    paint_patch(&mut img, spec.w, &inst, (30.0, -1.0..=8.0), [120, 130, 100]);
    let err = err_of(&img, &mut scratch);
    assert!(
        err <= 2.5,
        "the darker blend beyond the end: tip {err:.2} px from {truth:?}"
    );
}

#[test]
fn a_marker_split_by_a_white_highlight_is_one_marker_with_its_tip() {
    // A streak 18 px wide (0.7 of the radius, three times what the closing bridges) over the
    // whole band, its distal edge included: two slivers, each with a "tip" 6-9 px beside the
    // true one unless they are joined and the streak filled in.
    let spec = FrameSpec::FHD;
    let inst = INSTRUMENTS[0];
    let scene = Scene::new(21, &[inst]);
    let truth = scene.truth(&spec)[0];
    let mut scratch = Box::new(TrackScratch::new());
    let mut img = scene.render(&spec);
    paint_streak(&mut img, spec.w, &inst, 9.0, [252, 254, 250]);
    let view = Rgb8View::packed(&img, spec.w, spec.h).unwrap();
    let out = track(&view, 1, &mut scratch);
    assert_eq!(out.n_detections, 1, "{:?}", out.detections());
    let d = out.detections()[0];
    let err = (f64::from(d.tip[0]) - truth.0).hypot(f64::from(d.tip[1]) - truth.1);
    assert!(err <= 2.5, "tip {:?} is {err:.2} px from {truth:?}", d.tip);
    // The same gap in the shaft's dark grey (another instrument across the marker, a shadow)
    // is not a highlight: two slivers stay two.
    let mut img = scene.render(&spec);
    paint_streak(&mut img, spec.w, &inst, 9.0, [45, 45, 50]);
    let view = Rgb8View::packed(&img, spec.w, spec.h).unwrap();
    let out = track(&view, 1, &mut scratch);
    assert_eq!(out.n_detections, 2, "{:?}", out.detections());
}

#[test]
fn a_new_detection_replaces_the_track_unseen_for_longest_when_the_table_is_full() {
    // A camera that swept past four positions leaves four coasting tracks; the instrument seen
    // now, at a fifth place, must still be tracked (and the tracks seen now never given up).
    let mut t = Tracker::new(TrackConfig::default()).unwrap();
    let a = PixelAspect::SQUARE;
    for k in 0..MAX_INSTRUMENTS {
        let mut o = frame(&[det(0, 100.0 + 300.0 * k as f32, 100.0, 500)]);
        t.associate(&mut o, a);
    }
    // Track 1 is unseen for 4 frames, track 4 for 1; track 4 is seen again now.
    let mut o = frame(&[det(0, 1000.0, 100.0, 500), det(0, 500.0, 700.0, 500)]);
    t.associate(&mut o, a);
    assert!(!o.conditions.tracks_full);
    let ids: Vec<u32> = o.instruments().iter().map(|i| i.id).collect();
    assert_eq!(
        ids,
        [2, 3, 4, 5],
        "track 1 (unseen longest) gave its slot to the new one"
    );
    let new = o.instruments().iter().find(|i| i.id == 5).unwrap();
    assert_eq!((new.x, new.y, new.frames_since_seen), (500.0, 700.0, 0));
    // With every track seen in this frame, a fifth detection is the one left out.
    let dets: Vec<Detection> = (0..5)
        .map(|k| det(0, 100.0 + 300.0 * k as f32, 1000.0, 600 - k))
        .collect();
    let mut t = Tracker::new(TrackConfig::default()).unwrap();
    let mut o = frame(&dets);
    t.associate(&mut o, a);
    assert_eq!(o.n_instruments as usize, MAX_INSTRUMENTS);
    assert!(o.conditions.tracks_full);
}

#[test]
fn instrument_of_interest_rules() {
    let base = TrackConfig {
        n_classes: 2,
        classes: [
            ColorClass::GREEN_MARKER,
            ColorClass {
                r: Range8::new(0, 80),
                g: Range8::new(0, 120),
                b: Range8::new(120, 255),
                s: Range8::new(110, 255),
            },
            ColorClass::GREEN_MARKER,
            ColorClass::GREEN_MARKER,
        ],
        ..TrackConfig::default()
    };
    let a = PixelAspect::SQUARE;
    // The one that moved last.
    let mut t = Tracker::new(base).unwrap();
    let mut o = frame(&[det(0, 100.0, 100.0, 500), det(1, 400.0, 100.0, 500)]);
    t.associate(&mut o, a);
    let mut o = frame(&[det(0, 100.0, 100.0, 500), det(1, 420.0, 100.0, 500)]);
    t.associate(&mut o, a);
    assert_eq!(o.interest.map(|i| i.class), Some(1));
    let mut o = frame(&[det(0, 130.0, 100.0, 500), det(1, 420.0, 100.0, 500)]);
    t.associate(&mut o, a);
    assert_eq!(o.interest.map(|i| i.class), Some(0));
    // Sub-threshold jitter does not steal the interest.
    let mut o = frame(&[det(0, 130.0, 100.0, 500), det(1, 421.0, 100.0, 500)]);
    t.associate(&mut o, a);
    assert_eq!(o.interest.map(|i| i.class), Some(0));
    // A fixed class.
    let mut t = Tracker::new(TrackConfig {
        interest: InterestRule::Class(1),
        ..base
    })
    .unwrap();
    let mut o = frame(&[det(0, 100.0, 100.0, 900), det(1, 400.0, 100.0, 500)]);
    t.associate(&mut o, a);
    assert_eq!(o.interest.map(|i| (i.class, i.id)), Some((1, 2)));
    let mut o = frame(&[det(0, 100.0, 100.0, 900)]);
    t.associate(&mut o, a);
    assert_eq!(o.interest.map(|i| i.frames_since_seen), Some(1));
}

/// The last-moved rule on rendered frames while the camera pans: both instruments shift in the
/// image, but only one moves against the tissue; the static one never takes the interest, and
/// when it starts moving (the other at rest) it does within a few frames.
#[test]
fn the_camera_panning_does_not_move_the_interest_to_a_resting_instrument() {
    let a0 = INSTRUMENTS[0];
    let b0 = INSTRUMENTS[1];
    let moved = |i: Instrument, d: (f64, f64)| Instrument {
        entry: (i.entry.0 + d.0, i.entry.1 + d.1),
        tip: (i.tip.0 + d.0, i.tip.1 + d.1),
        ..i
    };
    let spec = FrameSpec::VGA;
    let (cw, ch) = (480usize, 360usize);
    let mut tracker = Tracker::new(TrackConfig::default()).unwrap();
    let mut scratch = Box::new(TrackScratch::new());
    let mut interest_at = |a: Instrument, b: Instrument, pan: usize| {
        let img = Scene::new(5, &[a, b]).render(&spec);
        // The camera: a 480 x 360 window of the 640 x 480 frame, panned right.
        let (x0, y0) = (40 + pan, 60);
        let view = Rgb8View::new(&img[(y0 * 640 + x0) * 3..], cw, ch, 640 * 3).unwrap();
        let out = tracker
            .process(&view, PixelAspect::SQUARE, &mut scratch)
            .unwrap();
        let i = out.interest.expect("an instrument of interest");
        let near = |p: (f64, f64)| {
            let (x, y) = spec.map(p);
            (f64::from(i.x) - (x - x0 as f64)).hypot(f64::from(i.y) - (y - y0 as f64)) < 4.0
        };
        (near(a.marker_distal()), near(b.marker_distal()))
    };
    // A works (moves against the tissue, 4 px a frame) while the camera pans 2 px a frame.
    for k in 0..8 {
        let a = moved(a0, (9.0 * k as f64, 6.0 * k as f64));
        let got = interest_at(a, b0, 2 * k);
        if k >= 3 {
            assert_eq!(got, (true, false), "frame {k}: A should be of interest");
        }
    }
    // A rests, the camera still pans: B, resting too, must not take the interest.
    let a_end = moved(a0, (63.0, 42.0));
    for k in 8..16 {
        let got = interest_at(a_end, b0, 2 * k);
        assert_eq!(
            got,
            (true, false),
            "frame {k}: B took the interest while resting"
        );
    }
    // B starts working (6 px a frame), the camera stands: B takes the interest within 3 frames.
    let mut switched_at = None;
    for k in 0..8 {
        let b = moved(b0, (-12.0 * k as f64, 9.0 * k as f64));
        if interest_at(a_end, b, 32).1 && switched_at.is_none() {
            switched_at = Some(k);
        }
    }
    assert!(
        switched_at.is_some_and(|k| k <= 3),
        "B took the interest at {switched_at:?}"
    );
}

/// The detection of the one marker of a frame of `spec` showing the anchor's first instrument.
fn only_detection(spec: FrameSpec, scratch: &mut TrackScratch) -> Detection {
    let scene = Scene::new(51, &INSTRUMENTS[..1]);
    let rgb = scene.render(&spec);
    let view = Rgb8View::packed(&rgb, spec.w, spec.h).unwrap();
    let out = track(&view, spec.aspect(), scratch);
    assert_eq!(out.detections().len(), 1, "{:?}", out.detections());
    out.detections()[0]
}

#[test]
fn a_marker_whose_distal_end_the_border_cuts_points_out_of_the_view_and_gives_no_tip() {
    // The first instrument's band runs from about (463, 650) to its distal edge at (570, 576)
    // on the canvas, the dark shaft behind it. The frame's right border at canvas x = 520 cuts
    // the band across: the tip side lies beyond the border, the shaft is in sight.
    let mut scratch = Box::new(TrackScratch::new());
    let spec = FrameSpec {
        w: 520,
        h: 1080,
        crop: (0.0, 0.0, 520.0, 1080.0),
    };
    let d = only_detection(spec, &mut scratch);
    let u = INSTRUMENTS[0].dir();
    let want = u.1.atan2(u.0).to_degrees();
    let err = (f64::from(d.axis_deg) - want + 540.0) % 360.0 - 180.0;
    // The image border on the tip side must not turn the tip toward the shaft.
    assert!(err.abs() < 20.0, "axis {} vs {want}: {d:?}", d.axis_deg);
    assert!(d.tip_at_border, "{d:?}");

    // The left border at canvas x = 470 cutting the band's proximal end instead: the tip is in
    // view and measured along the band's axis (the border side alone, across the border, put
    // it at a corner of the distal edge, 29 px off; the cut shape's axis leans a few degrees,
    // hence 5 px rather than the 2 px of uncut bands).
    let spec = FrameSpec {
        w: 900,
        h: 1080,
        crop: (470.0, 0.0, 900.0, 1080.0),
    };
    let d = only_detection(spec, &mut scratch);
    let truth = spec.map(INSTRUMENTS[0].marker_distal());
    let off = (f64::from(d.tip[0]) - truth.0).hypot(f64::from(d.tip[1]) - truth.1);
    assert!(off <= 5.0, "tip {:?} is {off:.2} px from {truth:?}", d.tip);
    assert!(!d.tip_at_border, "{d:?}");
}

/// The end of a marker drawn by [`draw_marker_end`].
#[derive(Clone, Copy, Debug)]
enum MarkerEnd {
    /// A cone of this length seen side-on: a corner at the tip.
    Pointed(f64),
    /// A hemisphere: a round end with no corner.
    Rounded,
}

/// A green marker of radius `r` and length `len` ending at `apex` (display px) and pointing
/// along `deg` (display coordinates, y down), a dark shaft behind it out to the border, on a
/// pink background; supersampled 4 x 4, blurred twice with a 3 x 3 binomial kernel (the
/// scope's blur rounds the corner), for pixels of aspect `a`.
fn draw_marker_end(
    (w, h, a): (usize, usize, usize),
    apex: (f64, f64),
    deg: f64,
    r: f64,
    end: MarkerEnd,
) -> Vec<u8> {
    const LEN: f64 = 90.0;
    let (uy, ux) = deg.to_radians().sin_cos();
    let inside = |x: f64, y: f64| -> u8 {
        let (dx, dy) = (apex.0 - x, apex.1 - y);
        let behind = dx * ux + dy * uy;
        let off = (dx * uy - dy * ux).abs();
        if behind < 0.0 || off > r {
            return 0;
        }
        let half = match end {
            MarkerEnd::Pointed(cone) => r * (behind / cone).min(1.0),
            MarkerEnd::Rounded if behind < r => (r * r - (r - behind) * (r - behind)).sqrt(),
            MarkerEnd::Rounded => r,
        };
        if behind <= LEN && off <= half {
            1
        } else if behind > LEN {
            2
        } else {
            0
        }
    };
    const COLOURS: [[f64; 3]; 3] = [
        [205.0, 125.0, 115.0],
        [40.0, 200.0, 90.0],
        [45.0, 45.0, 50.0],
    ];
    let mut img = vec![0f64; w * h * 3];
    for y in 0..h {
        for x in 0..w {
            let mut sum = [0.0; 3];
            for sy in 0..4 {
                for sx in 0..4 {
                    // Pixel x spans display [(x - 0.5) a, (x + 0.5) a].
                    let px = (x as f64 - 0.5 + (sx as f64 + 0.5) / 4.0) * a as f64;
                    let py = y as f64 - 0.5 + (sy as f64 + 0.5) / 4.0;
                    let c = COLOURS[usize::from(inside(px, py))];
                    for k in 0..3 {
                        sum[k] += c[k] / 16.0;
                    }
                }
            }
            img[3 * (y * w + x)..3 * (y * w + x) + 3].copy_from_slice(&sum);
        }
    }
    for _ in 0..2 {
        let src = img.clone();
        for y in 0..h {
            for x in 0..w {
                for k in 0..3 {
                    let mut acc = 0.0;
                    for (j, wy) in [(-1i64, 1.0), (0, 2.0), (1, 1.0)] {
                        for (i, wx) in [(-1i64, 1.0), (0, 2.0), (1, 1.0)] {
                            let xx = (x as i64 + i).clamp(0, w as i64 - 1) as usize;
                            let yy = (y as i64 + j).clamp(0, h as i64 - 1) as usize;
                            acc += wx * wy * src[3 * (yy * w + xx) + k];
                        }
                    }
                    img[3 * (y * w + x) + k] = acc / 16.0;
                }
            }
        }
    }
    img.iter()
        .map(|&v| v.round().clamp(0.0, 255.0) as u8)
        .collect()
}

/// The tracked tip of the one marker, view px, and its distance from the true tip.
fn marker_end_tip(
    (w, h, a): (usize, usize, usize),
    apex: (f64, f64),
    deg: f64,
    r: f64,
    end: MarkerEnd,
    scratch: &mut TrackScratch,
) -> ((f32, f32), f64) {
    let rgb = draw_marker_end((w, h, a), apex, deg, r, end);
    let view = Rgb8View::packed(&rgb, w, h).unwrap();
    let out = track(&view, a as u8, scratch);
    assert_eq!(out.instruments().len(), 1, "{end:?} at {deg} deg: {out:?}");
    let t = out.instruments()[0];
    // The truth in view px: display x over the aspect.
    let (tx, ty) = (apex.0 / a as f64, apex.1);
    ((t.x, t.y), (f64::from(t.x) - tx).hypot(f64::from(t.y) - ty))
}

#[test]
fn a_pointed_end_gives_its_apex_and_a_rounded_end_its_extreme() {
    // The distal band's mean, the rule alone, lies 1.5 to 3 px inside a blurred apex and off
    // it toward the steeper side; where the two sides meet is the apex. A rounded end has no
    // corner: its tip stays at its extreme, never ahead of it.
    let mut scratch = Box::new(TrackScratch::new());
    for (size, a) in [((640, 480, 1), 1.0), ((480, 540, 2), 2.0)] {
        let centre = (size.0 as f64 * a * 0.5 + 0.37, size.1 as f64 * 0.5 - 0.21);
        for deg in [0.0, 33.0, 78.0, 141.0, 200.0, 256.0, 307.0] {
            for r in [14.0, 24.0] {
                let end = MarkerEnd::Pointed(1.4 * r);
                let (tip, err) = marker_end_tip(size, centre, deg, r, end, &mut scratch);
                assert!(
                    err <= 1.3,
                    "aspect {a}, {deg} deg, r {r}: pointed tip {tip:?} is {err:.2} px off"
                );
                let (tip, err) =
                    marker_end_tip(size, centre, deg, r, MarkerEnd::Rounded, &mut scratch);
                // Ahead of the extreme along the axis, display px (positive = beyond it).
                let (uy, ux) = f64::to_radians(deg).sin_cos();
                let ahead =
                    (f64::from(tip.0) * a - centre.0) * ux + (f64::from(tip.1) - centre.1) * uy;
                assert!(
                    err <= 2.5 && ahead <= 0.5,
                    "aspect {a}, {deg} deg, r {r}: rounded tip {tip:?} is {err:.2} px off, {ahead:.2} ahead"
                );
            }
        }
    }
}

#[test]
fn a_pointed_end_under_a_codecs_chroma_keeps_its_apex() {
    // A 4:2:0 codec's chroma moves the colour mask's edges by up to a 2 x 2 block, which
    // tilts the sides fitted to it and shortens a thin apex; the corner rule moves each
    // outline point onto the image's colour edge first. Measured over these 28 poses: 0.04 to
    // 0.77 px off with that step but one (2.93 px, 141 degrees, r 14, 2:1 pixels: no corner
    // found, the band's mean), mean 0.43 px; without it (`corner::Outline::add_edge` left to
    // the mask's points) 0.14 to 5.14 px, mean 1.62 px.
    let mut scratch = Box::new(TrackScratch::new());
    let mut errors = Vec::new();
    for (size, a) in [((640, 480, 1), 1.0), ((480, 540, 2), 2.0)] {
        let centre = (size.0 as f64 * a * 0.5 + 0.37, size.1 as f64 * 0.5 - 0.21);
        for deg in [0.0, 33.0, 78.0, 141.0, 200.0, 256.0, 307.0] {
            for r in [14.0, 24.0] {
                let mut rgb = draw_marker_end(size, centre, deg, r, MarkerEnd::Pointed(1.4 * r));
                autoscope_testkit::scene::chroma_420(&mut rgb, size.0, size.1);
                let view = Rgb8View::packed(&rgb, size.0, size.1).unwrap();
                let out = track(&view, a as u8, &mut scratch);
                assert_eq!(out.instruments().len(), 1, "{deg} deg: {out:?}");
                let t = out.instruments()[0];
                errors.push((f64::from(t.x) - centre.0 / a).hypot(f64::from(t.y) - centre.1));
            }
        }
    }
    let mean = errors.iter().sum::<f64>() / errors.len() as f64;
    let over = errors.iter().filter(|&&e| e > 1.0).count();
    assert!(
        mean <= 0.6 && over <= 1,
        "mean {mean:.2} px, {over} over 1 px: {errors:.2?}"
    );
}
