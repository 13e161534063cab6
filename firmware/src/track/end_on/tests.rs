//! The end-on rule's tests: rendered markers seen nearly along their axis.

extern crate std;
use super::*;
use std::vec::Vec;

/// The emulator's FHD side-by-side eye: 960 x 1080 view px of 2:1 pixels, 70 degrees.
fn fhd_eye() -> EndOnModel {
    EndOnModel::for_view((960, 1080), 2.0, 70.0, (2.5, 3.5))
}

/// A marker `MARKER_MM` long (its cone included) on an endless shaft, apex `apex`, axis
/// `toward_shaft` (unit, from the apex back along the shaft): the view's marker pixels,
/// ray-cast as the emulator does (the first surface a pixel's ray meets, shaft or marker).
const MARKER_MM: f64 = 10.0;

/// How far along the instrument from the apex the ray through view pixel `(x, y)` first
/// meets it (`None`: it misses).
fn surface(m: &EndOnModel, apex: Vector3<f64>, u: Vector3<f64>, x: f64, y: f64) -> Option<f64> {
    let (r, cone) = (f64::from(m.radius_mm), f64::from(m.cone_mm));
    let k = (cone / libm::sqrt(cone * cone + r * r)).powi(2);
    let d = Vector3::new(
        (x - f64::from(m.principal[0])) / f64::from(m.focal[0]),
        (y - f64::from(m.principal[1])) / f64::from(m.focal[1]),
        1.0,
    );
    let mut best: Option<(f64, f64)> = None; // (t, s along u from the apex)
    // The cylinder beyond the cone: |(p - apex) x u| = r, s >= cone.
    let w = -apex;
    let (du, wu) = (d.dot(&u), w.dot(&u));
    let qa = d.dot(&d) - du * du;
    let qb = d.dot(&w) - du * wu;
    let qc = w.dot(&w) - wu * wu - r * r;
    let disc = qb * qb - qa * qc;
    if qa > 1e-12 && disc >= 0.0 {
        let t = (-qb - libm::sqrt(disc)) / qa;
        let s = wu + t * du;
        if t > 0.0 && s >= cone {
            best = Some((t, s));
        }
    }
    // The cone: apex at `apex`, opening along u.
    let qa = du * du - k * d.dot(&d);
    let qb = du * wu - k * d.dot(&w);
    let qc = wu * wu - k * w.dot(&w);
    let disc = qb * qb - qa * qc;
    if libm::fabs(qa) > 1e-12 && disc >= 0.0 {
        for t in [(-qb - libm::sqrt(disc)) / qa, (-qb + libm::sqrt(disc)) / qa] {
            let s = wu + t * du;
            if t > 0.0 && (0.0..=cone).contains(&s) && best.is_none_or(|b| t < b.0) {
                best = Some((t, s));
            }
        }
    }
    best.map(|(_, s)| s)
}

fn render(m: &EndOnModel, apex: Vector3<f64>, toward_shaft: Vector3<f64>) -> Vec<LabeledRun> {
    let u = toward_shaft.normalize();
    runs_where(|x, y| {
        surface(m, apex, u, f64::from(x), f64::from(y)).is_some_and(|s| s <= MARKER_MM)
    })
}

/// The runs, one component, of the pixels of a 960 x 1080 eye where `hit` holds.
fn runs_where(hit: impl Fn(u16, u16) -> bool) -> Vec<LabeledRun> {
    let mut runs = Vec::new();
    for y in 0..1080u16 {
        let mut open: Option<u16> = None;
        for x in 0..=960u16 {
            let hit = x < 960 && hit(x, y);
            match (hit, open) {
                (true, None) => open = Some(x),
                (false, Some(x0)) => {
                    runs.push(LabeledRun {
                        y,
                        x0,
                        x1: x - 1,
                        component: 1,
                    });
                    open = None;
                }
                _ => {}
            }
        }
    }
    runs
}

/// The colour the ray through view point `(x, y)` sees: a green marker on 30 mm of dark
/// shaft over reddish tissue.
fn colour_at(m: &EndOnModel, apex: Vector3<f64>, u: Vector3<f64>, x: f64, y: f64) -> [u8; 3] {
    match surface(m, apex, u, x, y) {
        Some(s) if s <= MARKER_MM => [40, 200, 90],
        // 30 mm of shaft: an endless one would fill the view near the lens.
        Some(s) if s <= MARKER_MM + 30.0 => [60, 60, 65],
        _ => [190, 90, 80],
    }
}

/// The view as RGB, edges sharp (one ray a pixel).
fn render_rgb(m: &EndOnModel, apex: Vector3<f64>, toward_shaft: Vector3<f64>) -> Vec<u8> {
    let u = toward_shaft.normalize();
    let mut rgb = Vec::with_capacity(960 * 1080 * 3);
    for y in 0..1080u16 {
        for x in 0..960u16 {
            rgb.extend_from_slice(&colour_at(m, apex, u, f64::from(x), f64::from(y)));
        }
    }
    rgb
}

/// [`render_rgb`] with the edges' pixels the mean of 4 x 4 rays over their area, as a
/// camera integrates them.
fn render_rgb_soft(m: &EndOnModel, apex: Vector3<f64>, toward_shaft: Vector3<f64>) -> Vec<u8> {
    let u = toward_shaft.normalize();
    let sharp = render_rgb(m, apex, toward_shaft);
    let mut rgb = sharp.clone();
    let at = |x: usize, y: usize| &sharp[3 * (y * 960 + x)..3 * (y * 960 + x) + 3];
    for y in 1..1079 {
        for x in 1..959 {
            let c = at(x, y);
            if [(x - 1, y), (x + 1, y), (x, y - 1), (x, y + 1)]
                .iter()
                .all(|&(i, j)| at(i, j) == c)
            {
                continue;
            }
            let mut sum = [0.0f64; 3];
            for sy in 0..4 {
                for sx in 0..4 {
                    let (px, py) = (
                        x as f64 - 0.5 + (f64::from(sx) + 0.5) / 4.0,
                        y as f64 - 0.5 + (f64::from(sy) + 0.5) / 4.0,
                    );
                    let c = colour_at(m, apex, u, px, py);
                    for (s, v) in sum.iter_mut().zip(c) {
                        *s += f64::from(v) / 16.0;
                    }
                }
            }
            for (k, v) in sum.into_iter().enumerate() {
                rgb[3 * (y * 960 + x) + k] = v.round() as u8;
            }
        }
    }
    rgb
}

#[test]
fn the_tracker_puts_the_tip_on_the_hidden_apex_and_measures_depth_at_the_outline() {
    use crate::track::{PixelAspect, TrackConfig, TrackScratch, Tracker};
    let m = fhd_eye();
    let apex = Vector3::new(-14.0, -8.0, 48.0);
    // 28 degrees off the line of sight, pointing away: the apex 9 px inside the outline.
    let toward_shaft = away(apex, 28.0);
    let rgb = render_rgb(&m, apex, toward_shaft);
    let view = Rgb8View::packed(&rgb, 960, 1080).expect("view");
    let want = truth(&m, apex);
    let mut scratch = std::boxed::Box::new(TrackScratch::new());
    let mut track = |end_on: Option<EndOnModel>| {
        let cfg = TrackConfig {
            end_on,
            ..TrackConfig::default()
        };
        let mut tracker = Tracker::new(cfg).expect("tracker");
        let out = tracker
            .process(&view, PixelAspect::SIDE_BY_SIDE, &mut scratch)
            .expect("tracked");
        *out.detections().first().expect("a detection")
    };
    let (with, without) = (track(Some(m)), track(None));
    let off = |p: [f32; 2]| libm::hypot(f64::from(p[0]) - want.0, f64::from(p[1]) - want.1);
    assert!(off(with.tip) < 2.0, "tip {:?}, apex {want:?}", with.tip);
    // Without the model the tip is the outline's extreme, well off the apex.
    assert!(
        off(without.tip) > 5.0,
        "tip {:?}, apex {want:?}",
        without.tip
    );
    assert_eq!(without.depth_at, without.tip);
    // The depth is measured where the marker's end shows, not at the hidden apex.
    assert_eq!(with.depth_at, without.tip);
}

/// The model's apex for a rendered marker, the tip direction from the projected axis.
fn placed(m: &EndOnModel, apex: Vector3<f64>, toward_shaft: Vector3<f64>) -> Option<(f64, f64)> {
    let runs = render(m, apex, toward_shaft);
    hidden_apex_for(&runs, m, apex, toward_shaft, m)
}

/// [`hidden_apex`] with `model` over `runs` rendered through `camera`.
fn hidden_apex_for(
    runs: &[LabeledRun],
    model: &EndOnModel,
    apex: Vector3<f64>,
    toward_shaft: Vector3<f64>,
    camera: &EndOnModel,
) -> Option<(f64, f64)> {
    hidden_apex_in(runs, None, model, apex, toward_shaft, camera)
}

/// [`hidden_apex_for`], with the image the runs came from.
fn hidden_apex_in(
    runs: &[LabeledRun],
    image: Option<&Rgb8View<'_>>,
    model: &EndOnModel,
    apex: Vector3<f64>,
    toward_shaft: Vector3<f64>,
    camera: &EndOnModel,
) -> Option<(f64, f64)> {
    let m = camera;
    let a = 2.0;
    let (mut n, mut sx, mut sy) = (0.0, 0.0, 0.0);
    let mut bbox = [u16::MAX, u16::MAX, 0, 0];
    for r in runs {
        let k = f64::from(r.x1 - r.x0 + 1);
        n += k;
        sx += k * 0.5 * (f64::from(r.x0) + f64::from(r.x1));
        sy += k * f64::from(r.y);
        bbox = [
            bbox[0].min(r.x0),
            bbox[1].min(r.y),
            bbox[2].max(r.x1),
            bbox[3].max(r.y),
        ];
    }
    let c = (sx / n, sy / n);
    let k = Intrinsics {
        fx: f64::from(m.focal[0]),
        fy: f64::from(m.focal[1]),
        cx: f64::from(m.principal[0]),
        cy: f64::from(m.principal[1]),
        a,
    };
    let (p, q) = (
        project(&k, &(apex + toward_shaft.normalize() * 5.0))?,
        project(&k, &apex)?,
    );
    let len = libm::sqrt((q.0 - p.0).powi(2) + (q.1 - p.1).powi(2));
    let v = ((q.0 - p.0) / len, (q.1 - p.1) / len);
    let far = runs
        .iter()
        .flat_map(|r| {
            [r.x0, r.x1].map(|x| (f64::from(x) - c.0) * a * v.0 + (f64::from(r.y) - c.1) * v.1)
        })
        .fold(f64::NEG_INFINITY, f64::max);
    hidden_apex(
        runs.iter(),
        c,
        a,
        v,
        (far, bbox),
        model,
        ((960, 1080), image),
    )
}

fn truth(m: &EndOnModel, apex: Vector3<f64>) -> (f64, f64) {
    (
        f64::from(m.principal[0]) + f64::from(m.focal[0]) * apex.x / apex.z,
        f64::from(m.principal[1]) + f64::from(m.focal[1]) * apex.y / apex.z,
    )
}

/// The shaft's direction `deg` degrees off the line of sight to `apex`, leaning along
/// `side` (away from the lens when `away`).
fn shaft(apex: Vector3<f64>, deg: f64, side: Vector3<f64>, away: bool) -> Vector3<f64> {
    let sight = apex.normalize();
    let along = if away { -sight } else { sight };
    let side = (side - sight * side.dot(&sight)).normalize();
    (along * libm::cos(deg.to_radians()) + side * libm::sin(deg.to_radians())).normalize()
}

/// [`shaft`] leaning right and up, away from the lens.
fn away(apex: Vector3<f64>, deg: f64) -> Vector3<f64> {
    shaft(apex, deg, Vector3::new(0.8, -0.6, 0.0), true)
}

fn error(m: &EndOnModel, apex: Vector3<f64>, toward_shaft: Vector3<f64>) -> Option<f64> {
    let got = placed(m, apex, toward_shaft)?;
    let want = truth(m, apex);
    Some(libm::hypot(got.0 - want.0, got.1 - want.1))
}

#[test]
fn markers_seen_nearly_end_on_have_their_apex_placed() {
    let m = fhd_eye();
    let side = Vector3::new(0.8, -0.6, 0.0);
    for (apex, deg, away) in [
        // Pointing away from the lens, the apex behind the rim (below 20 degrees the
        // shaft, nearer the lens, hides the marker's sides: no apex).
        (Vector3::new(-14.0, -8.0, 48.0), 20.0, true),
        (Vector3::new(6.0, 10.0, 60.0), 30.0, true),
        (Vector3::new(-10.0, 4.0, 50.0), 35.0, true),
        // Pointing at the lens, the apex in front of the rim, inside the cone's outline
        // (from 10 degrees; within 5 the outline leaves the axis's tilt open).
        (Vector3::new(-14.0, -8.0, 48.0), 10.0, false),
        (Vector3::new(-10.0, 4.0, 50.0), 20.0, false),
        (Vector3::new(6.0, 10.0, 60.0), 30.0, false),
    ] {
        let toward_shaft = shaft(apex, deg, side, away);
        let err = error(&m, apex, toward_shaft)
            .unwrap_or_else(|| panic!("no apex for {apex:?} at {deg} deg"));
        assert!(err < 2.0, "apex {apex:?} at {deg} deg: {err} px off");
    }
}

/// The runs of the pixels of `rgb` (960 x 1080) that the default green class takes.
fn green_runs(rgb: &[u8]) -> Vec<LabeledRun> {
    let class = crate::track::ColorClass::GREEN_MARKER;
    runs_where(|x, y| {
        let i = 3 * (usize::from(y) * 960 + usize::from(x));
        crate::track::pixel_in_class(&class, rgb[i], rgb[i + 1], rgb[i + 2])
    })
}

#[test]
fn sides_refitted_to_the_colour_edges_undo_a_codecs_chroma() {
    // The mask of 4:2:0 chroma is wavy along a side: lines fitted to it tilt, and the
    // apex moves with their tilt. Refitted to the colour's edges, they do not.
    let m = fhd_eye();
    let (mut mask_errors, mut edge_errors) = (Vec::new(), Vec::new());
    for (apex, deg) in [
        (Vector3::new(-14.0, -8.0, 48.0), 25.0),
        (Vector3::new(6.0, 10.0, 60.0), 30.0),
        (Vector3::new(-10.0, 4.0, 50.0), 22.0),
    ] {
        let toward_shaft = away(apex, deg);
        let mut rgb = render_rgb_soft(&m, apex, toward_shaft);
        autoscope_testkit::scene::chroma_420(&mut rgb, 960, 1080);
        let runs = green_runs(&rgb);
        let view = Rgb8View::packed(&rgb, 960, 1080).expect("view");
        let want = truth(&m, apex);
        let off = |p: (f64, f64)| libm::hypot(p.0 - want.0, p.1 - want.1);
        let mask = hidden_apex_in(&runs, None, &m, apex, toward_shaft, &m);
        let edges = hidden_apex_in(&runs, Some(&view), &m, apex, toward_shaft, &m);
        mask_errors.push(mask.map_or(f64::INFINITY, off));
        edge_errors.push(edges.map_or(f64::INFINITY, off));
    }
    // Measured: 1.62, 2.83 and 0.92 px from the mask, 0.50, 1.94 and 0.53 px from the
    // edges (0.16 to 0.90 px either way without the chroma's coding).
    let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len() as f64;
    let worst = edge_errors.iter().copied().fold(0.0, f64::max);
    assert!(
        worst < 2.0 && mean(&edge_errors) < 1.2,
        "edges {edge_errors:?}"
    );
    assert!(
        mean(&mask_errors) > 1.5 * mean(&edge_errors),
        "mask {mask_errors:?}, edges {edge_errors:?}"
    );
}

#[test]
fn an_apex_at_the_outline_past_the_half_angle_is_still_placed() {
    // Just past the cone's half-angle (35.5 degrees) the apex reaches the outline's
    // extreme, and the fitted apex may lie a little ahead of it: it is kept (with the
    // outline's extreme as the limit, the 38 degrees at 60 mm here was refused).
    let m = fhd_eye();
    let up = Vector3::new(0.0, -1.0, 0.0);
    for (apex, deg, side) in [
        (
            Vector3::new(-10.0, 4.0, 50.0),
            37.0,
            Vector3::new(0.8, -0.6, 0.0),
        ),
        (
            Vector3::new(6.0, 10.0, 60.0),
            38.0,
            Vector3::new(0.8, -0.6, 0.0),
        ),
        (Vector3::new(-10.0, 4.0, 50.0), 36.0, up),
        (Vector3::new(-10.0, 4.0, 50.0), 37.0, up),
        (Vector3::new(-10.0, 4.0, 50.0), 38.0, up),
        (Vector3::new(6.0, 10.0, 60.0), 36.0, up),
        (Vector3::new(6.0, 10.0, 60.0), 37.0, up),
        (Vector3::new(6.0, 10.0, 60.0), 39.0, up),
    ] {
        let toward_shaft = shaft(apex, deg, side, true);
        let err = error(&m, apex, toward_shaft)
            .unwrap_or_else(|| panic!("no apex for {apex:?} at {deg} deg"));
        // Measured: 0.35 to 1.13 px.
        assert!(err < 1.5, "apex {apex:?} at {deg} deg: {err} px off");
    }
}

#[test]
fn a_long_arc_is_thinned_evenly() {
    let mut arc = Arc {
        a: 1.0,
        dir: (1.0, 0.0),
        from: 0.0,
        pts: heapless::Vec::new(),
        stride: 1,
        seen: 0,
    };
    for i in 0..2000 {
        arc.add(f64::from(i), 0.0);
    }
    // Every fourth point: the whole arc, not its first 512.
    assert_eq!(arc.pts.len(), 500);
    assert!(
        arc.pts
            .iter()
            .enumerate()
            .all(|(k, p)| p.0 == (4 * k) as f64)
    );
}

#[test]
fn a_ragged_outline_still_gives_the_apex() {
    // The codec's chroma leaves a marker's edges ragged: every run's ends moved by a
    // pixel in or out, at random; the rim fitted to the whole distal arc averages that
    // out where its extreme alone does not.
    let m = fhd_eye();
    let mut worst: f64 = 0.0;
    for (apex, deg) in [
        (Vector3::new(-14.0, -8.0, 48.0), 25.0),
        (Vector3::new(6.0, 10.0, 60.0), 30.0),
        (Vector3::new(-10.0, 4.0, 50.0), 22.0),
    ] {
        let toward_shaft = away(apex, deg);
        let mut state = 0x853c_49e6_748f_ea9b_u64;
        let mut step = || {
            state = state
                .wrapping_mul(6_364_136_223_846_793_005)
                .wrapping_add(1);
            ((state >> 33) % 3) as i32 - 1
        };
        let runs: Vec<LabeledRun> = render(&m, apex, toward_shaft)
            .into_iter()
            .map(|r| {
                let x0 = (i32::from(r.x0) + step()).clamp(0, 959) as u16;
                let x1 = (i32::from(r.x1) + step()).clamp(i32::from(x0), 959) as u16;
                LabeledRun { x0, x1, ..r }
            })
            .collect();
        let got = hidden_apex_for(&runs, &m, apex, toward_shaft, &m).expect("an apex");
        let want = truth(&m, apex);
        worst = worst.max(libm::hypot(got.0 - want.0, got.1 - want.1));
    }
    assert!(worst < 2.0, "{worst} px off");
}

#[test]
fn a_marker_seen_from_the_side_is_left_to_the_corner_rule() {
    // 60 degrees off the line of sight the apex shows beyond the rim: not hidden.
    let m = fhd_eye();
    let apex = Vector3::new(-10.0, 4.0, 50.0);
    let toward_shaft = away(apex, 60.0);
    assert_eq!(placed(&m, apex, toward_shaft), None);
}

#[test]
fn a_wrong_focal_length_moves_the_apex_and_an_invalid_model_gives_none() {
    let m = fhd_eye();
    let apex = Vector3::new(-14.0, -8.0, 48.0);
    let toward_shaft = away(apex, 25.0);
    let runs = render(&m, apex, toward_shaft);
    let base = placed(&m, apex, toward_shaft).expect("an apex");
    // The same outline read with a focal length 15 % long: the apex moves.
    let long = EndOnModel {
        focal: [m.focal[0] * 1.15, m.focal[1] * 1.15],
        ..m
    };
    let c = base;
    let moved = hidden_apex_for(&runs, &long, apex, toward_shaft, &m);
    assert!(
        moved.is_none_or(|p| libm::hypot(p.0 - c.0, p.1 - c.1) > 1.0),
        "{moved:?} against {c:?}"
    );
    // 10 % either way moves it by more than 2 px (docs/tracking.md quotes this).
    for f in [0.9, 1.1] {
        let off = EndOnModel {
            focal: [m.focal[0] * f, m.focal[1] * f],
            ..m
        };
        let moved = hidden_apex_for(&runs, &off, apex, toward_shaft, &m);
        assert!(
            moved.is_some_and(|p| libm::hypot(p.0 - c.0, p.1 - c.1) > 2.0),
            "focal x {f}: {moved:?} against {c:?}"
        );
    }
    let bad = EndOnModel {
        radius_mm: f32::NAN,
        ..m
    };
    assert_eq!(hidden_apex_for(&runs, &bad, apex, toward_shaft, &m), None);
}

#[test]
fn a_marker_pointing_away_nearly_end_on_has_its_apex_placed() {
    let m = fhd_eye();
    // 48 mm away, left of centre, the shaft coming back toward the lens up and right at
    // 25 degrees from the line of sight.
    let apex = Vector3::new(-14.0, -8.0, 48.0);
    let sight = apex.normalize();
    let side = Vector3::new(0.8, -0.6, 0.0).normalize();
    let toward_shaft =
        (-sight * libm::cos(25f64.to_radians()) + side * libm::sin(25f64.to_radians())).normalize();
    let got = placed(&m, apex, toward_shaft).expect("placed");
    let want = truth(&m, apex);
    let err = libm::hypot(got.0 - want.0, got.1 - want.1);
    assert!(err < 1.0, "apex {got:?}, true {want:?}, {err} px off");
}
