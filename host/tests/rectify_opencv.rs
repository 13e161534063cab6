//! `autoscope rectify` and `calib-info` against OpenCV from the same calibration files: the
//! anchor script (tests/anchors/rectify_anchor.py) runs cv2.stereoRectify,
//! initUndistortRectifyMap + remap and the chessboard corners next to this binary, on the shared
//! rig in YAML and XML and on synthetic rigs it writes itself, and fails on any tolerance of
//! issue 18 (1e-6 relative, <= 1 grey level on average, corner rows within 0.1 px of OpenCV's).
//! CI installs numpy and opencv-python-headless (.ci/run).

use std::path::Path;
use std::process::Command;

#[test]
fn rectification_matches_opencv_on_real_and_synthetic_calibrations() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let work = tempfile::tempdir().unwrap();
    let out = Command::new("python3")
        .arg(root.join("host/tests/anchors/rectify_anchor.py"))
        .arg("--autoscope")
        .arg(env!("CARGO_BIN_EXE_autoscope"))
        .arg("--data")
        .arg(root.join("data/calib-chessboard"))
        .arg("--work")
        .arg(work.path())
        .output()
        .expect("python3 runs (CI installs it with numpy and opencv-python-headless)");
    let report = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "the anchor failed:\n{report}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let j: serde_json::Value = serde_json::from_str(&report).unwrap();
    // Both sides measured the same corners, and rectification removed the raw misalignment.
    assert_eq!(j["corners"]["corners"], 702, "{report}");
    assert!(
        j["corners"]["rms_dy_raw"].as_f64().unwrap() > 5.0,
        "{report}"
    );
    assert_eq!(j["matrices"].as_object().unwrap().len(), 8, "{report}");
}
