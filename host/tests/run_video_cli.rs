//! `autoscope run-video` as other tools call it: the JSON fields, one CSV row per frame, and
//! clear errors for a video that does not fit the configuration, a broken video, a missing
//! configuration. (Tips against ground truth: hil-tests/tests/run_video.rs.)

mod common;

use autoscope_host::video::{Encoding, VideoWriter};

fn run_video(args: &[&str]) -> (i32, String, String) {
    common::autoscope("run-video", args)
}

#[test]
fn json_fields_one_row_per_frame_and_named_errors() {
    let dir = tempfile::tempdir().unwrap();
    let video = dir.path().join("sbs.mp4");
    let (w, h) = (128usize, 48usize);
    let mut v = VideoWriter::create(&video, w, h, 30.0, Encoding::H264 { crf: 20 }).unwrap();
    for i in 0..12u8 {
        v.write(&vec![60u8.wrapping_add(i); w * h * 3]).unwrap();
    }
    v.finish().unwrap();
    let config = dir.path().join("rt.toml");
    std::fs::write(
        &config,
        "[view]\neye_width = 64\neye_height = 48\npixel_aspect = 1\nmax_disp = 32\nworking_disp = 16\n",
    )
    .unwrap();
    let out = dir.path().join("out");
    let (v, c, o) = (
        video.to_str().unwrap(),
        config.to_str().unwrap(),
        out.to_str().unwrap(),
    );
    let (code, stdout, err) = run_video(&["--video", v, "--config", c, "--out", o, "--json"]);
    assert_eq!(code, 0, "{err}");
    let j: serde_json::Value = serde_json::from_str(stdout.trim()).unwrap();
    for k in ["frames", "tip_valid_pct", "commands", "ms_median"] {
        assert!(j.get(k).is_some(), "{k} missing: {j}");
    }
    assert_eq!(j["frames"], 12);
    // No instrument in a flat grey video: no tip, and never a motion command.
    assert_eq!(j["tip_valid_pct"], 0.0);
    let commands = j["commands"].as_object().unwrap();
    assert!(commands.keys().all(|k| !k.starts_with("MOVE_")), "{j}");
    assert_eq!(
        commands.values().map(|n| n.as_u64().unwrap()).sum::<u64>(),
        12
    );
    let csv = std::fs::read_to_string(out.join("cycles.csv")).unwrap();
    assert_eq!(csv.lines().count(), 13);
    assert!(csv.starts_with(
        "frame,t,tip_x,tip_y,tip_d,desired_x,desired_y,desired_d,activity,command,state\n"
    ));

    // The eyes of another size.
    std::fs::write(&config, "[view]\neye_width = 96\neye_height = 48\npixel_aspect = 1\nmax_disp = 32\nworking_disp = 16\n").unwrap();
    let (code, _, err) = run_video(&["--video", v, "--config", c, "--out", o]);
    assert_eq!(code, 2, "{err}");
    assert!(err.contains("128 x 48") && err.contains("96 x 48"), "{err}");
    // A file that is not a video, and a missing configuration.
    let bad = dir.path().join("bad.mp4");
    std::fs::write(&bad, b"\x00\x01garbage").unwrap();
    let (code, _, err) = run_video(&["--video", bad.to_str().unwrap(), "--config", c, "--out", o]);
    assert_eq!(code, 2, "{err}");
    let (code, _, err) = run_video(&["--video", v, "--config", "/nonexistent.toml", "--out", o]);
    assert_eq!(code, 2, "{err}");
    assert!(err.contains("nonexistent.toml"), "{err}");
}
