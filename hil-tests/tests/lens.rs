//! The closed loop through a real lens: the emulator renders raw views through a calibration's
//! wide-angle distortion and eye misalignment (hil-tests/calib/test-distorted.yml, k1 -0.30),
//! the controller rectifies them with the same calibration and meets the scenario's thresholds
//! with the tracker's precision. The same run with a controller given no calibration measures
//! raw pixels: tips away from the centre come out displaced.

use autoscope_firmware::calib::StereoCalibration;
use autoscope_hil::controller::{FirmwareController, firmware_config};
use autoscope_hil::lens;
use autoscope_hil::scenario::{self, ScenarioConfig, check};
use autoscope_hil::surgeon::ScenarioKind;

#[test]
fn the_controller_rectifies_a_distorted_camera_and_keeps_the_tip() {
    // Two instruments: the one not of interest, and the swap, put tips off the centre.
    let mut cfg = ScenarioConfig::new(ScenarioKind::TwoTools, 5);
    cfg.seconds = 8.0;
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/calib/test-distorted.yml");
    let cal = StereoCalibration::load(std::path::Path::new(path), None).unwrap();
    cfg.camera = lens::calibrated(&cfg.camera, cal).unwrap();
    let margin = cfg.camera.lens.as_ref().unwrap().margin_px;
    assert!(margin > 10.0, "the lens moves pixels: {margin}");

    let mut rectifying = FirmwareController::new(&cfg).unwrap();
    let m = scenario::run(&cfg, &mut rectifying, None).unwrap().metrics;
    let missed = check(cfg.kind, &m, cfg.console_timeout_us as f64 / 1e3);
    assert!(missed.is_empty(), "{missed:?}\n{m:#?}");
    assert!(m.tip_tracked_pct.is_some_and(|r| r >= 99.0), "{m:#?}");
    assert!(m.tip_precision_pct.is_some_and(|p| p >= 99.0), "{m:#?}");
    let with = m.tip_error_px.unwrap();
    assert!(with.p95 <= 3.0, "{m:#?}");

    // The same lens, a controller given no calibration.
    let mut raw = FirmwareController::with_config(firmware_config(&cfg), cfg.seed).unwrap();
    let r = scenario::run(&cfg, &mut raw, None).unwrap().metrics;
    let without = r.tip_error_px.unwrap();
    assert!(
        r.tip_precision_pct.is_some_and(|p| p < 98.0) && without.p95 > with.p95,
        "rectified {with:?} {:?} vs raw {without:?} {:?}",
        m.tip_precision_pct,
        r.tip_precision_pct
    );
}
