//! Diagnostic: one rendered frame through the tracker and the tip disparity.
use autoscope_firmware::image::{Gray8Mut, Gray8View, Rgb8View};
use autoscope_firmware::stereo::tip_disparity;
use autoscope_firmware::track::{PixelAspect, TrackScratch, Tracker};
use autoscope_hil::camera::{CameraConfig, ScopePose, StereoRenderer, truth};
use autoscope_hil::controller::firmware_config_for;
use autoscope_hil::scenario::ControllerKind;
use autoscope_hil::surgeon::{ScenarioKind, SurgeonScript, TISSUE_Z};

fn main() {
    let cam = CameraConfig::test();
    let lim = autoscope_protocol::robot::Limits {
        pan_mdeg: (-25_000, 25_000),
        tilt_mdeg: (-20_000, 20_000),
        insertion_um: (40_000, 100_000),
    };
    let cfg = firmware_config_for(&cam, ControllerKind::Attractor, 30.0, lim, 48.0);
    let script = SurgeonScript::new(ScenarioKind::Follow, 12.0, 1);
    let mut r = StereoRenderer::new(cam.clone(), 1, TISSUE_Z);
    let pose = ScopePose::from_joints(0.0, 0.0, 70.0);
    let st = script.at(6.0);
    let (mut l, mut rr) = (Vec::new(), Vec::new());
    r.render(&pose, &st.instruments, &mut l, &mut rr);
    let gt = truth(&cam, &pose, &st.instruments);
    println!("gt {gt:?}");
    let (w, h) = (cam.width, cam.height);
    let lv = Rgb8View::packed(&l, w, h).unwrap();
    let rv = Rgb8View::packed(&rr, w, h).unwrap();
    let mut tc = cfg.track;
    tc.min_elongation = 1.0;
    tc.min_area_floor = 1;
    tc.min_area_ppm = 0;
    let mut tracker = Tracker::new(tc).unwrap();
    let mut scratch = Box::new(TrackScratch::new());
    let out = tracker
        .process(&lv, PixelAspect::SQUARE, &mut scratch)
        .unwrap();
    println!(
        "interest {:?} n_comp {} runs {} cond {:?}",
        out.interest, out.n_components, out.n_runs, out.conditions
    );
    let c = cfg.track.classes[0];
    let n = l
        .chunks(3)
        .filter(|p| c.r.contains(p[0]) && c.g.contains(p[1]) && c.b.contains(p[2]))
        .count();
    println!("rgb-pass {n} cfg {:?}", cfg.track);
    for d in out.detections() {
        println!("det {d:?}");
    }
    let (mut gl, mut gr) = (vec![0u8; w * h], vec![0u8; w * h]);
    lv.to_gray(&mut Gray8Mut::packed(&mut gl, w, h).unwrap())
        .unwrap();
    rv.to_gray(&mut Gray8Mut::packed(&mut gr, w, h).unwrap())
        .unwrap();
    let (gl, gr) = (
        Gray8View::packed(&gl, w, h).unwrap(),
        Gray8View::packed(&gr, w, h).unwrap(),
    );
    if let Some(d) = out.detections().first() {
        let (ux, uy) = (d.centroid[0] - d.tip[0], d.centroid[1] - d.tip[1]);
        let n = (ux * ux + uy * uy).sqrt();
        for k in [2.0f32, 4.0, 6.0, 8.0, 10.0, 14.0] {
            let (sx, sy) = (d.tip[0] + ux / n * k, d.tip[1] + uy / n * k);
            let t = tip_disparity(&gl, &gr, sx as u32, sy as u32, &cfg.tip);
            println!("tip at ({sx},{sy}): {t:?}");
        }
    }
}
