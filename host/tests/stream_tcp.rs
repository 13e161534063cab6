//! `autoscope stream` -> a TCP receiver that rebuilds frames with `FrameAssembler`: every
//! frame arrives intact (checksums match the source pixels); with injected chunk drops and
//! corruption, exactly the sabotaged frames are dropped and no corrupted frame is handed out.

mod common;

use std::io::Read;
use std::net::TcpListener;
use std::path::Path;
use std::thread::JoinHandle;

use autoscope_host::image_io::{RgbImage, save_png_rgb};
use autoscope_protocol::stream::{FrameAssembler, FrameHeader, Layout, frame_checksum};
use autoscope_protocol::{FrameDecoder, MAX_ENCODED_LEN, Message};
use autoscope_testkit::{RngCore as _, seeded};

const W: usize = 40;
const H: usize = 30;

fn image(seed: u64) -> RgbImage {
    let mut rng = seeded(seed, 1);
    RgbImage {
        width: W,
        height: H,
        data: (0..W * H * 3).map(|_| rng.next_u64() as u8).collect(),
    }
}

#[derive(Debug, Default)]
struct Received {
    frames: Vec<(FrameHeader, Vec<u8>)>,
    dropped: u32,
    decode_errors: u32,
}

fn receiver() -> (String, JoinHandle<Received>) {
    let listener = TcpListener::bind("127.0.0.1:0").unwrap();
    let addr = listener.local_addr().unwrap().to_string();
    let h = std::thread::spawn(move || {
        let (mut conn, _) = listener.accept().unwrap();
        let mut bytes = Vec::new();
        conn.read_to_end(&mut bytes).unwrap();
        let mut dec = FrameDecoder::<MAX_ENCODED_LEN>::new();
        let mut buf = vec![0u8; 1 << 20];
        let mut asm = FrameAssembler::new(&mut buf);
        let mut out = Received::default();
        dec.for_each_frame(&bytes, |r| {
            let Ok(frame) = r else {
                out.decode_errors += 1;
                return;
            };
            let Ok(Message::Stream(m)) = Message::parse(&frame) else {
                panic!("not a stream message");
            };
            if let Ok(Some((h, px))) = asm.push(&m) {
                out.frames.push((h, px.to_vec()));
            }
        });
        out.dropped = asm.frames_dropped;
        assert_eq!(asm.frames_completed as usize, out.frames.len());
        out
    });
    (addr, h)
}

fn stream(args: &[&str]) -> (i32, String, String) {
    common::autoscope("stream", args)
}

/// `autoscope stream --to ADDR --frames DIR --fps 0` (no pacing) with `extra` arguments.
fn stream_as_fast_as_possible(addr: &str, dir: &Path, extra: &[&str]) -> (i32, String, String) {
    let frames = dir.to_str().unwrap();
    let args = [&["--to", addr, "--frames", frames, "--fps", "0"], extra].concat();
    stream(&args)
}

fn write_pairs(dir: &Path, n: u64) -> Vec<Vec<u8>> {
    (0..n)
        .map(|i| {
            let (l, r) = (image(2 * i), image(2 * i + 1));
            save_png_rgb(&dir.join(format!("f{i:03}_left.png")), &l).unwrap();
            save_png_rgb(&dir.join(format!("f{i:03}_right.png")), &r).unwrap();
            [l.data, r.data].concat()
        })
        .collect()
}

#[test]
fn pairs_arrive_intact_with_matching_checksums() {
    let dir = tempfile::tempdir().unwrap();
    let expected = write_pairs(dir.path(), 4);
    let (addr, rx) = receiver();
    let (code, out, err) = stream_as_fast_as_possible(&addr, dir.path(), &["--json"]);
    assert_eq!(code, 0, "{err}");
    let stats: serde_json::Value = serde_json::from_str(out.trim()).unwrap();
    assert_eq!(stats["frames_sent"], 4);
    let got = rx.join().unwrap();
    assert_eq!(got.dropped, 0);
    assert_eq!(got.frames.len(), 4);
    for (i, (h, px)) in got.frames.iter().enumerate() {
        assert_eq!(h.frame_id, i as u32);
        assert_eq!(
            (h.width, h.height, h.layout),
            (W as u16, H as u16, Layout::Separate)
        );
        assert_eq!(px, &expected[i]);
        assert_eq!(frame_checksum(px), frame_checksum(&expected[i]));
    }
}

/// The same sabotage against the controller's own stream server (`autoscope-rt`'s): every
/// sabotaged frame is dropped and counted, every other one is published, and the frame the
/// controller takes is exactly the one sent.
#[test]
fn the_controller_stream_server_drops_sabotaged_frames_and_publishes_intact_ones() {
    use autoscope_rt::{FrameSlot, StreamSecurity, spawn_stream_server};
    use std::sync::atomic::Ordering;
    let dir = tempfile::tempdir().unwrap();
    let expected = write_pairs(dir.path(), 3);
    let slot = FrameSlot::new(W * H * 6);
    let (addr, _server) = spawn_stream_server(
        "127.0.0.1:0".parse().unwrap(),
        slot.clone(),
        StreamSecurity::default(),
    )
    .unwrap();
    let (code, out, err) = stream_as_fast_as_possible(
        &addr.to_string(),
        dir.path(),
        &[
            "--loop",
            "--count",
            "40",
            "--inject-drop",
            "0.05",
            "--inject-corrupt",
            "0.05",
            "--seed",
            "11",
            "--json",
        ],
    );
    assert_eq!(code, 0, "{err}");
    let stats: serde_json::Value = serde_json::from_str(out.trim()).unwrap();
    let faulted = stats["frames_fault_injected"].as_u64().unwrap();
    assert!(faulted > 0 && faulted < 40, "{stats}");
    let t0 = std::time::Instant::now();
    let (frames, dropped) = loop {
        let f = u64::from(slot.stats.frames.load(Ordering::Relaxed));
        let d = u64::from(slot.stats.dropped.load(Ordering::Relaxed));
        if f + d >= 40 || t0.elapsed() > std::time::Duration::from_secs(20) {
            break (f, d);
        }
        std::thread::sleep(std::time::Duration::from_millis(10));
    };
    assert_eq!(frames, 40 - faulted, "published frames");
    assert_eq!(dropped, faulted, "dropped frames");
    assert!(
        slot.stats.malformed.load(Ordering::Relaxed) > 0,
        "corrupt chunks fail their CRC"
    );
    let mut seen = 0;
    let mut buf = Vec::new();
    let (h, _) = slot
        .take_newer(&mut seen, &mut buf)
        .expect("a published frame");
    assert_eq!(
        buf,
        expected[h.frame_id as usize % 3],
        "frame {}",
        h.frame_id
    );
    assert_eq!(
        frame_checksum(&buf),
        frame_checksum(&expected[h.frame_id as usize % 3])
    );
}

#[test]
fn injected_drops_lose_exactly_the_sabotaged_frames_and_nothing_corrupt_gets_through() {
    let dir = tempfile::tempdir().unwrap();
    // left/ and right/ subfolders this time.
    std::fs::create_dir(dir.path().join("left")).unwrap();
    std::fs::create_dir(dir.path().join("right")).unwrap();
    let mut expected = Vec::new();
    for i in 0..3u64 {
        let (l, r) = (image(10 + i), image(20 + i));
        save_png_rgb(&dir.path().join(format!("left/{i}.png")), &l).unwrap();
        save_png_rgb(&dir.path().join(format!("right/{i}.png")), &r).unwrap();
        expected.push([l.data, r.data].concat());
    }
    let (addr, rx) = receiver();
    let (code, out, err) = stream_as_fast_as_possible(
        &addr,
        dir.path(),
        &[
            "--loop",
            "--count",
            "60",
            "--inject-drop",
            "0.05",
            "--inject-corrupt",
            "0.05",
            "--seed",
            "7",
            "--json",
        ],
    );
    assert_eq!(code, 0, "{err}");
    let stats: serde_json::Value = serde_json::from_str(out.trim()).unwrap();
    assert_eq!(stats["frames_sent"], 60);
    let faulted = stats["frames_fault_injected"].as_u64().unwrap();
    assert!(faulted > 0 && faulted < 60, "{stats}");
    assert!(stats["chunks_corrupted"].as_u64().unwrap() > 0);
    assert!(stats["chunks_dropped"].as_u64().unwrap() > 0);
    let got = rx.join().unwrap();
    assert!(
        got.decode_errors > 0,
        "corrupted chunks must fail their CRC"
    );
    assert_eq!(u64::from(got.dropped), faulted);
    assert_eq!(got.frames.len() as u64, 60 - faulted);
    for (h, px) in &got.frames {
        assert_eq!(
            px,
            &expected[h.frame_id as usize % 3],
            "frame {}",
            h.frame_id
        );
    }
}

#[test]
fn raw_side_by_side_video_is_split_into_frames() {
    let dir = tempfile::tempdir().unwrap();
    let raw = dir.path().join("video.rgb");
    let frames: Vec<Vec<u8>> = (0..3).map(|i| image(100 + i).data).collect();
    // Each frame: 2 views of 20x30 side by side = one 40x30 image.
    std::fs::write(&raw, frames.concat()).unwrap();
    let (addr, rx) = receiver();
    let (code, _out, err) = stream(&[
        "--to",
        &addr,
        "--frames",
        raw.to_str().unwrap(),
        "--size",
        "20x30",
        "--layout",
        "sbs",
        // Unpaced: at a fixed rate a loaded machine makes frames late, and late frames are
        // dropped by design; this test is about the split.
        "--fps",
        "0",
    ]);
    assert_eq!(code, 0, "{err}");
    let got = rx.join().unwrap();
    assert_eq!(got.frames.len(), 3);
    for (i, (h, px)) in got.frames.iter().enumerate() {
        assert_eq!((h.width, h.height, h.layout), (40, 30, Layout::SideBySide));
        assert_eq!(px, &frames[i]);
    }
}

#[test]
fn bad_inputs_exit_2_and_refused_connections_exit_3() {
    let dir = tempfile::tempdir().unwrap();
    let raw = dir.path().join("odd.rgb");
    std::fs::write(&raw, [0u8; 1000]).unwrap();
    let missing = dir.path().join("nope");
    let cases: [(&[&str], &str); 4] = [
        (&["--frames", missing.to_str().unwrap()], "nope"),
        (&["--frames", raw.to_str().unwrap()], "--size"),
        (
            &["--frames", raw.to_str().unwrap(), "--size", "10x10"],
            "not a whole number",
        ),
        (
            &["--frames", dir.path().to_str().unwrap(), "--fps=-3"],
            "--fps",
        ),
    ];
    for (args, want) in cases {
        let mut a = vec!["--to", "127.0.0.1:9"];
        a.extend_from_slice(args);
        let (code, _, err) = stream(&a);
        assert_eq!(code, 2, "{a:?}: {err}");
        assert!(err.contains(want), "{a:?}: {err}");
    }
    let (code, _, err) = stream(&["--to", "127.0.0.1:9", "--frames", "x", "--size", "12"]);
    assert_eq!(code, 2, "{err}");
    // A port nobody listens on.
    let port = TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port();
    write_pairs(dir.path(), 1);
    let to = format!("127.0.0.1:{port}");
    let (code, _, err) = stream(&["--to", &to, "--frames", dir.path().to_str().unwrap()]);
    assert_eq!(code, 3, "{err}");
    assert!(err.contains("cannot connect") && err.contains(&to), "{err}");
}

#[test]
fn a_side_by_side_video_arrives_frame_by_frame_and_a_missing_device_is_named() {
    use autoscope_host::video::{Encoding, VideoWriter};
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("sbs.mkv");
    // Lossless, so the frames that arrive are the ones written, byte for byte.
    let frames: Vec<Vec<u8>> = (0..5)
        .map(|i| [image(i), image(100 + i)])
        .map(|[l, r]| {
            (0..H)
                .flat_map(|y| {
                    let row = y * W * 3..(y + 1) * W * 3;
                    [l.data[row.clone()].to_vec(), r.data[row].to_vec()].concat()
                })
                .collect()
        })
        .collect();
    let mut w = VideoWriter::create(&path, 2 * W, H, 25.0, Encoding::Lossless).unwrap();
    for f in &frames {
        w.write(f).unwrap();
    }
    w.finish().unwrap();
    // At the video's own 25 fps: five frames take 0.16 s or more (a frame late on a loaded
    // machine is dropped, never sent late).
    let (addr, rx) = receiver();
    let (code, out, err) = stream(&["--to", &addr, "--video", path.to_str().unwrap(), "--json"]);
    assert_eq!(code, 0, "{err}");
    let stats: serde_json::Value = serde_json::from_str(out.trim()).unwrap();
    let (sent, late) = (
        stats["frames_sent"].as_u64(),
        stats["frames_late_dropped"].as_u64(),
    );
    assert_eq!(sent.zip(late).map(|(s, l)| s + l), Some(5), "{stats}");
    assert!(stats["seconds"].as_f64().unwrap() >= 0.15, "{stats}");
    assert_eq!(rx.join().unwrap().frames.len() as u64, sent.unwrap());
    // As fast as the connection takes them: every frame, byte for byte.
    let (addr, rx) = receiver();
    let (code, out, err) = stream(&[
        "--to",
        &addr,
        "--video",
        path.to_str().unwrap(),
        "--fps",
        "0",
        "--json",
    ]);
    assert_eq!(code, 0, "{err}");
    let stats: serde_json::Value = serde_json::from_str(out.trim()).unwrap();
    assert_eq!(stats["frames_sent"], 5, "{stats}");
    let got = rx.join().unwrap();
    assert_eq!(got.frames.len(), 5);
    for (i, (h, px)) in got.frames.iter().enumerate() {
        assert_eq!(
            (h.width, h.height, h.layout),
            ((2 * W) as u16, H as u16, Layout::SideBySide)
        );
        assert_eq!(px, &frames[i], "frame {i}");
    }

    let (code, _, err) = stream(&["--to", "127.0.0.1:9", "--v4l2", "/dev/video-none"]);
    assert_eq!(code, 3, "{err}");
    assert!(
        err.contains("/dev/video-none") && err.contains("capture device"),
        "{err}"
    );
    let (code, _, err) = stream(&["--to", "127.0.0.1:9", "--video", "/nonexistent.mp4"]);
    assert_eq!(code, 2, "{err}");
    let bad = dir.path().join("bad.mp4");
    std::fs::write(&bad, b"not a video at all").unwrap();
    let (code, _, err) = stream(&["--to", "127.0.0.1:9", "--video", bad.to_str().unwrap()]);
    assert_eq!(code, 2, "{err}");
    assert!(err.contains("ffmpeg could not read it"), "{err}");
}
