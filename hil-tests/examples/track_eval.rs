//! The firmware tracker alone on the frames of a recorded HIL run, against the emulator's
//! ground truth: re-renders every frame from the scope pose of a `--trace` CSV and reports,
//! per frame that shows the tip and is missed (or tracked far from the truth), what the
//! tracker saw. A development tool for the tracker; the closed-loop figures are in every
//! run's JSON (`tip_tracked_pct`, `tip_precision_pct`, `tip_error_px`). With `DUMP_DIR` set,
//! each missed frame's left image is written there as `miss-T.png` (T in ms); `EXPOSURE_MS`
//! and `MARKER_GLOSS` override the camera's (as `run --marker-gloss` does).
//!
//! ```sh
//! autoscope-hil run --scenario follow --seed 1 --trace /tmp/follow.csv
//! cargo run --release -p autoscope-hil --example track_eval -- follow 1 /tmp/follow.csv
//! ```

use autoscope_firmware::image::Rgb8View;
use autoscope_firmware::track::{PixelAspect, TrackScratch, Tracker};
use autoscope_hil::camera::{
    ScopePose, StereoRenderer, exposure_moments, marker_visibility, truth,
};
use autoscope_hil::controller::firmware_config;
use autoscope_hil::scenario::{ScenarioConfig, TIP_PRECISE_PX};
use autoscope_hil::surgeon::{ScenarioKind, SurgeonScript, TISSUE_Z};

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let [_, scenario, seed, trace] = &args[..] else {
        eprintln!("usage: track_eval SCENARIO SEED TRACE.csv");
        std::process::exit(2);
    };
    let kind = ScenarioKind::from_name(scenario).expect("scenario");
    let seed: u64 = seed.parse().expect("seed");
    let cfg = ScenarioConfig::new(kind, seed);
    let mut cam = cfg.camera.clone();
    if let Some(e) = std::env::var("EXPOSURE_MS")
        .ok()
        .and_then(|v| v.parse().ok())
    {
        cam.exposure_ms = e;
    }
    if let Some(g) = std::env::var("MARKER_GLOSS")
        .ok()
        .and_then(|v| v.parse().ok())
    {
        cam.marker_gloss = g;
    }
    let fw = firmware_config(&cfg);
    let min_px = fw.track.area_bounds(cam.width * cam.height).0;
    let aspect = if cam.pixel_aspect >= 1.5 {
        PixelAspect::SIDE_BY_SIDE
    } else {
        PixelAspect::SQUARE
    };
    let mut tracker = Tracker::new(fw.track).expect("track config");
    let mut scratch = Box::new(TrackScratch::new());
    let script = SurgeonScript::new(kind, cfg.seconds, seed);
    let mut renderer = StereoRenderer::new(cam.clone(), seed, TISSUE_Z);
    let text = std::fs::read_to_string(trace).expect("trace");
    let (mut vis, mut found, mut near, mut n_int, mut int_precise) = (0, 0, 0, 0, 0);
    let (mut l, mut r) = (Vec::new(), Vec::new());
    // (t ms, pan, tilt, insertion) of every frame.
    let rows: Vec<(f64, [f64; 3])> = text
        .lines()
        .skip(1)
        .map(|line| {
            let f: Vec<&str> = line.split(',').collect();
            let t_ms: f64 = f[0].parse().expect("t");
            let pose: [f64; 3] = core::array::from_fn(|k| f[14 + k].parse().expect("pose"));
            (t_ms, pose)
        })
        .collect();
    for (k, &(t_ms, pose)) in rows.iter().enumerate() {
        let spose = ScopePose::from_joints(pose[0], pose[1], pose[2]);
        let st = script.at(t_ms * 1e-3);
        // The scope's joint velocities from the neighbouring frames (the trace has none).
        let (a, b) = (rows[k.saturating_sub(1)], rows[(k + 1).min(rows.len() - 1)]);
        let span_s = (b.0 - a.0) * 1e-3;
        let vel: [f64; 3] = core::array::from_fn(|i| {
            if span_s > 0.0 {
                (b.1[i] - a.1[i]) / span_s
            } else {
                0.0
            }
        });
        let pose_at = |ts: f64| {
            let dt = ts - t_ms * 1e-3;
            let p: [f64; 3] = core::array::from_fn(|i| pose[i] + vel[i] * dt);
            ScopePose::from_joints(p[0], p[1], p[2])
        };
        let moments = exposure_moments(&cam, t_ms * 1e-3, pose_at, |ts| script.at(ts).instruments);
        renderer.render_exposure(&moments, &mut l, &mut r);
        let g = truth(&cam, &spose, &st.instruments)[st.of_interest];
        let view = Rgb8View::packed(&l, cam.width, cam.height).expect("view");
        let out = tracker.process(&view, aspect, &mut scratch).expect("track");
        let Some(g) = g.filter(|g| g.in_view) else {
            continue;
        };
        let v = marker_visibility(
            renderer.left_marker_owner(),
            cam.width,
            cam.pixel_aspect,
            st.of_interest,
            (g.x, g.y),
        );
        let err =
            |x: f32, y: f32| ((f64::from(x) - g.x) * cam.pixel_aspect).hypot(f64::from(y) - g.y);
        if let Some(i) = out.interest.filter(|i| i.frames_since_seen == 0) {
            n_int += 1;
            int_precise += u32::from(err(i.x, i.y) <= TIP_PRECISE_PX);
            if err(i.x, i.y) > TIP_PRECISE_PX && std::env::var_os("SHOW_INTEREST").is_some() {
                println!(
                    "t {t_ms:8.1} interest id {} at ({:.1},{:.1}) err {:.1}",
                    i.id,
                    i.x,
                    i.y,
                    err(i.x, i.y)
                );
            }
        }
        if !v.shows_tip(min_px) {
            continue;
        }
        vis += 1;
        let best = out
            .detections()
            .iter()
            .map(|d| (err(d.tip[0], d.tip[1]), d))
            .min_by(|a, b| a.0.total_cmp(&b.0));
        found += u32::from(best.is_some());
        near += u32::from(best.is_some_and(|b| b.0 <= TIP_PRECISE_PX));
        if best.is_none_or(|b| b.0 > TIP_PRECISE_PX) {
            print!(
                "t {t_ms:8.1} truth ({:6.1},{:6.1}) marker_px {:5} comps {:3}",
                g.x, g.y, v.marker_px, out.n_components
            );
            if let Some(dir) = std::env::var_os("DUMP_DIR") {
                let path = std::path::Path::new(&dir).join(format!("miss-{t_ms:.0}.png"));
                if let Err(e) =
                    autoscope_host::image_io::save_png_rgb_bytes(&path, cam.width, cam.height, &l)
                {
                    eprintln!("{e}");
                }
            }
            if let Some((e, d)) = best {
                print!(
                    "  best det err {e:5.1} tip ({:6.1},{:6.1}) area {} elong {:.2} len {:.1} scores {:?}",
                    d.tip[0], d.tip[1], d.area, d.elongation, d.length, d.scores
                );
            }
            println!();
        }
    }
    println!(
        "visible {vis}  with a detection {found}  detection within {TIP_PRECISE_PX} px {near} \
         ({:.1} %)  interest precise {int_precise}/{n_int}",
        100.0 * f64::from(near) / f64::from(vis.max(1))
    );
}
