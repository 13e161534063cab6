//! `autoscope depth --video` as other tools call it: the JSON fields, the depth unit's output
//! video (left RGB | grey disparity on the documented scale), the same maps whatever the thread
//! count, and clear errors for videos that are not side-by-side stereo.

mod common;

use std::path::Path;

use autoscope_host::video::{Encoding, VideoReader, VideoWriter};

fn depth(args: &[&str]) -> (i32, String, String) {
    common::autoscope("depth", args)
}

const EYE_W: usize = 160;
const EYE_H: usize = 96;
/// Disparity of the background plane and of a nearer square, eye pixels.
const FAR: usize = 8;
const NEAR: usize = 24;

fn in_square(x: usize, y: usize) -> bool {
    (60..110).contains(&x) && (30..70).contains(&y)
}

/// A textured side-by-side pair: the right eye sees the background `FAR` and the square `NEAR`
/// pixels to the left; frame `k` moves the texture so no two frames are the same.
fn sbs_frame(k: usize) -> Vec<u8> {
    let tex = |x: i64, y: i64| {
        let mut z = (x.wrapping_mul(0x9E37_79B9) ^ y.wrapping_mul(0x85EB_CA6B)) as u64;
        z = (z ^ (z >> 15)).wrapping_mul(0x2C1B_3C6D);
        z = (z ^ (z >> 12)).wrapping_mul(0x297A_2D39);
        (z >> 24) as u8
    };
    let mut f = vec![0u8; 2 * EYE_W * EYE_H * 3];
    for y in 0..EYE_H {
        for x in 0..EYE_W {
            let left = tex(x as i64 + 3 * k as i64, y as i64);
            // The right eye's pixel x shows the left eye's x + d.
            let d = if in_square(x + NEAR, y) { NEAR } else { FAR };
            let right = tex((x + d) as i64 + 3 * k as i64, y as i64);
            for (eye, v) in [(0, left), (1, right)] {
                let i = (y * 2 * EYE_W + eye * EYE_W + x) * 3;
                f[i..i + 3].copy_from_slice(&[v, v / 2 + 40, 255 - v]);
            }
        }
    }
    f
}

fn write_video(path: &Path, frames: usize, width: usize) {
    let mut v = VideoWriter::create(path, width, EYE_H, 30.0, Encoding::Lossless).unwrap();
    for k in 0..frames {
        let f = sbs_frame(k);
        if width == 2 * EYE_W {
            v.write(&f).unwrap();
        } else {
            v.write(&vec![90u8; width * EYE_H * 3]).unwrap();
        }
    }
    v.finish().unwrap();
}

fn frames_of(path: &Path) -> Vec<Vec<u8>> {
    let mut r = VideoReader::open_file(path).unwrap();
    let mut out = Vec::new();
    while let Some(f) = r.next_frame().unwrap() {
        assert_eq!((f.width, f.height), (2 * EYE_W, EYE_H));
        out.push(f.rgb);
    }
    out
}

#[test]
fn json_fields_grey_scale_and_the_same_maps_on_any_thread_count() {
    let dir = tempfile::tempdir().unwrap();
    let input = dir.path().join("sbs.mkv");
    write_video(&input, 5, 2 * EYE_W);
    let mut outputs = Vec::new();
    for threads in ["1", "2", "3"] {
        let out = dir.path().join(format!("depth{threads}.mkv"));
        let (code, stdout, err) = depth(&[
            "--video",
            input.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
            "--max-disp",
            "64",
            "--threads",
            threads,
            "--lossless",
            "--json",
        ]);
        assert_eq!(code, 0, "{err}");
        let j: serde_json::Value = serde_json::from_str(stdout.trim()).unwrap();
        for k in [
            "frames",
            "fps",
            "ms_median",
            "ms_max",
            "width",
            "height",
            "max_disp",
            "threads",
        ] {
            assert!(j.get(k).is_some(), "{k} missing: {j}");
        }
        assert_eq!(j["frames"], 5);
        assert_eq!(
            (j["width"].as_u64(), j["height"].as_u64()),
            (Some(160), Some(96))
        );
        assert_eq!(j["max_disp"], 64);
        assert_eq!(j["threads"].as_u64(), Some(threads.parse().unwrap()));
        assert!(j["fps"].as_f64().unwrap() > 0.0);
        assert!(j["ms_max"].as_f64().unwrap() >= j["ms_median"].as_f64().unwrap());
        outputs.push(frames_of(&out));
    }
    assert_eq!(outputs[0].len(), 5);
    assert!(
        outputs.iter().all(|o| *o == outputs[0]),
        "maps depend on --threads"
    );

    // Left half: the left eye as it came in. Right half: grey = round(255 d / 64), read where
    // the engine sees both eyes (x >= max disparity) and away from the square's edges.
    let (mut far, mut near) = (Vec::new(), Vec::new());
    for (k, f) in outputs[0].iter().enumerate() {
        let input = sbs_frame(k);
        for y in 0..EYE_H {
            let row = &f[y * 2 * EYE_W * 3..(y + 1) * 2 * EYE_W * 3];
            let src = &input[y * 2 * EYE_W * 3..y * 2 * EYE_W * 3 + EYE_W * 3];
            assert_eq!(
                &row[..EYE_W * 3],
                src,
                "frame {k} row {y}: left eye changed"
            );
            for x in 64..EYE_W - 4 {
                let g = row[(EYE_W + x) * 3];
                assert_eq!(row[(EYE_W + x) * 3 + 1], g);
                let inner = (66..104).contains(&x) && (34..66).contains(&y);
                let outer = !((54..116).contains(&x) && (24..76).contains(&y));
                if inner {
                    near.push(g);
                } else if outer {
                    far.push(g);
                }
            }
        }
    }
    let median = |v: &mut Vec<u8>| {
        v.sort_unstable();
        v[v.len() / 2]
    };
    let want = |d: usize| (255.0 * d as f64 / 64.0).round() as u8;
    assert_eq!(median(&mut far), want(FAR), "background");
    assert_eq!(median(&mut near), want(NEAR), "square");
}

#[test]
fn videos_that_are_not_side_by_side_stereo_are_named_errors() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("o.mkv");
    let o = out.to_str().unwrap();

    let missing = dir.path().join("missing.mp4");
    let (code, _, err) = depth(&["--video", missing.to_str().unwrap(), "--out", o]);
    assert_ne!(code, 0);
    assert!(err.contains("missing.mp4"), "{err}");

    let garbage = dir.path().join("garbage.mp4");
    std::fs::write(&garbage, b"not a video at all, just bytes").unwrap();
    let (code, _, err) = depth(&["--video", garbage.to_str().unwrap(), "--out", o]);
    assert_ne!(code, 0);
    assert!(err.contains("garbage.mp4"), "{err}");

    let odd = dir.path().join("odd.mkv");
    write_video(&odd, 2, 2 * EYE_W + 1);
    let (code, _, err) = depth(&["--video", odd.to_str().unwrap(), "--out", o]);
    assert_eq!(code, 2, "{err}");
    assert!(err.contains("side-by-side"), "{err}");

    let good = dir.path().join("sbs.mkv");
    write_video(&good, 1, 2 * EYE_W);
    let g = good.to_str().unwrap();
    let (code, _, err) = depth(&["--video", g, "--out", o, "--threads", "0"]);
    assert_eq!(code, 2, "{err}");
    assert!(err.contains("--threads"), "{err}");
    let (code, _, err) = depth(&["--video", g, "--sbs", g, "--out", o]);
    assert_eq!(code, 2, "{err}");
    assert!(!out.exists(), "no output from refused arguments");
}
