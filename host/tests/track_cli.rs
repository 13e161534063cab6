//! `autoscope track` as other tools call it: JSON contract, side-by-side input, config, errors.

use autoscope_testkit::scene::laparoscope as common;

use std::path::{Path, PathBuf};
use std::process::Command;

use common::{FrameSpec, INSTRUMENTS, Scene};

fn tmp(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("autoscope-track-cli-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    dir.join(name)
}

fn write_png(path: &Path, rgb: &[u8], w: usize, h: usize) {
    autoscope_host::image_io::save_png_rgb_bytes(path, w, h, rgb).unwrap();
}

fn track(args: &[&str]) -> (i32, serde_json::Value, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_autoscope"))
        .arg("track")
        .args(args)
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout).to_string();
    let json = serde_json::from_str(&stdout).unwrap_or(serde_json::Value::Null);
    (
        out.status.code().unwrap_or(-1),
        json,
        String::from_utf8_lossy(&out.stderr).to_string(),
    )
}

fn check(json: &serde_json::Value, truth: &[(f64, f64)], w: u64, h: u64) {
    assert_eq!(json["width"], w);
    assert_eq!(json["height"], h);
    assert!(json["ms_median"].as_f64().unwrap() > 0.0);
    let tips = json["tips"].as_array().unwrap();
    assert_eq!(tips.len(), truth.len(), "{json}");
    for g in truth {
        let d = tips
            .iter()
            .map(|t| (t["x"].as_f64().unwrap() - g.0).hypot(t["y"].as_f64().unwrap() - g.1))
            .fold(f64::INFINITY, f64::min);
        assert!(d <= 2.0, "{g:?}: nearest tip {d:.2} px away: {json}");
    }
    for t in tips {
        for key in ["id", "x", "y", "area", "axis_deg", "class"] {
            assert!(t.get(key).is_some(), "missing {key}");
        }
    }
}

#[test]
fn a_coded_thin_apex_behind_the_masks_extreme_is_found() {
    // A real H.264 frame of the HIL's camera (data/README.md, codec/): the chroma bleeds the
    // colour mask about 2 display px past the apex, so the sides' colour edges meet behind
    // the distal band's mean. Measured: 1.02 px off; 3.55 px (the band's mean) when the
    // corner rule may not place the apex behind it.
    let path =
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../data/codec/follow52-frame95-left-crop.png");
    let image = path.to_str().unwrap();
    let (code, json, err) = track(&["--image", image, "--pixel-aspect", "2", "--json"]);
    assert_eq!(code, 0, "{err}");
    let tips = json["tips"].as_array().unwrap();
    assert_eq!(tips.len(), 1, "{json}");
    let (x, y) = (
        tips[0]["x"].as_f64().unwrap(),
        tips[0]["y"].as_f64().unwrap(),
    );
    let e = (x - 259.270).hypot(y - 179.819);
    assert!(e <= 1.5, "{e:.2} px off: {json}");
}

#[test]
fn vga_frame_json_overlay_and_repeat() {
    let spec = FrameSpec::VGA;
    let scene = Scene::new(5, &INSTRUMENTS[..2]);
    let png = tmp("vga.png");
    write_png(&png, &scene.render(&spec), spec.w, spec.h);
    let overlay = tmp("vga_overlay.png");
    let (code, json, err) = track(&[
        "--image",
        png.to_str().unwrap(),
        "--overlay",
        overlay.to_str().unwrap(),
        "--repeat",
        "3",
        "--json",
    ]);
    assert_eq!(code, 0, "{err}");
    check(&json, &scene.truth(&spec), 640, 480);
    let meta = std::fs::metadata(&overlay).unwrap();
    assert!(meta.len() > 1000);
}

#[test]
fn side_by_side_frame_and_single_eye() {
    let spec = FrameSpec::SBS_EYE;
    let scene = Scene::new(6, &INSTRUMENTS[..3]);
    let eye = scene.render(&spec);
    // One eye with --pixel-aspect 2.
    let eye_png = tmp("eye.png");
    write_png(&eye_png, &eye, 960, 1080);
    let (code, json, err) = track(&[
        "--image",
        eye_png.to_str().unwrap(),
        "--pixel-aspect",
        "2",
        "--json",
    ]);
    assert_eq!(code, 0, "{err}");
    check(&json, &scene.truth(&spec), 960, 1080);
    // The whole frame with --sbs (right half: empty tissue-free grey).
    let mut frame = vec![90u8; 1920 * 1080 * 3];
    for y in 0..1080 {
        frame[y * 5760..y * 5760 + 2880].copy_from_slice(&eye[y * 2880..(y + 1) * 2880]);
    }
    let sbs_png = tmp("sbs.png");
    write_png(&sbs_png, &frame, 1920, 1080);
    let (code, json, err) = track(&["--image", sbs_png.to_str().unwrap(), "--sbs", "--json"]);
    assert_eq!(code, 0, "{err}");
    check(&json, &scene.truth(&spec), 1920, 1080);
}

#[test]
fn thresholds_and_config_apply() {
    let spec = FrameSpec::VGA;
    let scene = Scene::new(8, &INSTRUMENTS[..1]);
    let png = tmp("one.png");
    write_png(&png, &scene.render(&spec), spec.w, spec.h);
    let p = png.to_str().unwrap();
    // A green range no marker pixel reaches: nothing tracked.
    let (code, json, _) = track(&["--image", p, "--thresholds", "G=250..255", "--json"]);
    assert_eq!(code, 0);
    assert_eq!(json["tips"].as_array().unwrap().len(), 0);
    // The same through a config file, then --thresholds overriding it back.
    let cfg = tmp("cfg.toml");
    std::fs::write(
        &cfg,
        "dilations = 2\nerosions = 2\ninterest = 0\n[[class]]\ng = [250, 255]\n",
    )
    .unwrap();
    let c = cfg.to_str().unwrap();
    let (code, json, _) = track(&["--image", p, "--config", c, "--json"]);
    assert_eq!(code, 0);
    assert_eq!(json["tips"].as_array().unwrap().len(), 0);
    let (code, json, _) = track(&[
        "--image",
        p,
        "--config",
        c,
        "--thresholds",
        "G=80..255",
        "--json",
    ]);
    assert_eq!(code, 0);
    check(&json, &scene.truth(&spec), 640, 480);
    assert_eq!(json["interest_id"], json["tips"][0]["id"]);
}

#[test]
fn bad_input_exits_2_with_a_message() {
    let png = tmp("bad-args.png");
    write_png(&png, &[0u8; 4 * 4 * 3], 4, 4);
    let p = png.to_str().unwrap();
    let bad_cfg = tmp("bad.toml");
    std::fs::write(&bad_cfg, "dilatoins = 3\n").unwrap();
    let range_cfg = tmp("range.toml");
    std::fs::write(&range_cfg, "erosions = 12\n").unwrap();
    let not_png = tmp("not.png");
    std::fs::write(&not_png, "hello").unwrap();
    for args in [
        vec!["--image", "/nonexistent/frame.png", "--json"],
        vec!["--image", not_png.to_str().unwrap(), "--json"],
        vec!["--image", p, "--thresholds", "Q=0..1", "--json"],
        vec!["--image", p, "--thresholds", "R=0..300", "--json"],
        vec!["--image", p, "--pixel-aspect", "1.5", "--json"],
        vec!["--image", p, "--repeat", "0", "--json"],
        vec![
            "--image",
            p,
            "--config",
            bad_cfg.to_str().unwrap(),
            "--json",
        ],
        vec![
            "--image",
            p,
            "--config",
            range_cfg.to_str().unwrap(),
            "--json",
        ],
        vec!["--image", p, "--sbs", "--pixel-aspect", "2", "--json"],
    ] {
        let (code, _, err) = track(&args);
        assert_eq!(code, 2, "{args:?}: {err}");
        assert!(!err.trim().is_empty(), "{args:?}: no message");
    }
    // A readable error for a config value out of range.
    let (_, _, err) = track(&["--image", p, "--config", range_cfg.to_str().unwrap()]);
    assert!(err.contains("erosions"), "{err}");
}
