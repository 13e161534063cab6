//! `autoscope-rt --record` then `autoscope replay`: the runtime over in-memory ports with an
//! acknowledging robot, console commands and streamed frames, recorded; the replay matches bit
//! for bit; a changed output byte is found at its cycle; a torn tail replays the complete
//! cycles; the command's exit codes.

use std::path::{Path, PathBuf};
use std::process::Command as Process;

use autoscope_host::record::{RecordKind, RecordReader, RecordWriter, Role};
use autoscope_host::replay::{ReplayArgs, replay};
use autoscope_protocol::Message;
use autoscope_protocol::console::ConsoleCommand;
use autoscope_protocol::robot::{Command, Status};
use autoscope_protocol::stream::{FrameHeader, Layout, PixelFormat};
use autoscope_rt::config::parse_rt_config;
use autoscope_rt::{Port, RNG_STREAM};
use autoscope_testkit::scene::{MarkerBox, marker_pair};
use autoscope_testkit::{AckRobot, MemRig, STILL, wire};

const CONFIG: &str = r#"
[cycle]
seed = 42
[ports]
robot = "/dev/null-robot"
console = "/dev/null-console"
[view]
eye_width = 64
eye_height = 48
pixel_aspect = 1
max_disp = 32
working_disp = 12
"#;

const W: usize = 64;
const H: usize = 48;
const CYCLES: u32 = 40;

/// A textured left/right pair (disparity 8) with a green marker whose tip moves with `i`.
fn frame(i: u32) -> Vec<u8> {
    let tip_y = 20 + (i % 10) as usize;
    let marker = MarkerBox {
        x0: 28,
        x1: 34,
        y0: tip_y - 14,
        y1: tip_y,
    };
    marker_pair(W, H, 8, marker)
}

/// Runs the runtime for `CYCLES` cycles with a recording into `path`.
fn record_session(path: &Path) {
    let cfg = parse_rt_config(CONFIG, Path::new(".")).unwrap();
    let MemRig {
        runtime: mut rt,
        mut robot,
        mut console,
        slot,
    } = MemRig::new(
        &cfg.controller,
        rand_pcg::Pcg32::new(cfg.seed, RNG_STREAM),
        33_333,
    );
    let writer = RecordWriter::create(path, Role::Controller).unwrap();
    rt.record_to(writer, CONFIG, ".", cfg.seed).unwrap();
    let mut peer = AckRobot::new();
    for i in 0..CYCLES {
        if i == 2 {
            console
                .write_bytes(&wire(&Message::Console(ConsoleCommand::Arm), 0))
                .unwrap();
        }
        if i % 2 == 0 {
            let hdr = FrameHeader {
                frame_id: i + 1,
                width: W as u16,
                height: H as u16,
                layout: Layout::Separate,
                pixel_format: PixelFormat::Rgb8,
                timestamp_us: u64::from(i) * 33_333,
            };
            slot.publish(hdr, &frame(i));
        }
        rt.cycle(u64::from(i) * 33_333).unwrap();
        // The robot acknowledges every command and reports its status.
        peer.answer(&mut robot, |c| Status {
            insertion_um: 70_000,
            moving: matches!(c, Command::Move { .. }),
            ..STILL
        });
    }
    assert!(rt.recording_error().is_none(), "{:?}", rt.recording_error());
}

fn args(file: &Path) -> ReplayArgs {
    ReplayArgs {
        file: file.to_path_buf(),
        config_base: None,
        json: false,
    }
}

/// Copies a recording, changing the payload of the `nth` record of `kind` with `f`.
fn rewrite(src: &Path, dst: &Path, kind: RecordKind, nth: usize, f: impl Fn(&mut Vec<u8>)) {
    let mut reader = RecordReader::open(src).unwrap();
    let mut w = RecordWriter::create(dst, Role::Controller).unwrap();
    let mut seen = 0;
    while let Some(mut r) = reader.next_record().unwrap() {
        if r.kind() == Some(kind) {
            if seen == nth {
                f(&mut r.payload);
            }
            seen += 1;
        }
        w.write_at(r.kind, r.time_us, &r.payload).unwrap();
    }
}

fn session() -> (tempfile::TempDir, PathBuf) {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("session.aslog");
    record_session(&path);
    (dir, path)
}

#[test]
fn a_recorded_session_replays_bit_for_bit() {
    let (_dir, path) = session();
    let r = replay(&args(&path)).unwrap();
    assert!(r.matches, "{r:?}");
    assert_eq!(r.cycles, CYCLES);
    assert_eq!(r.frames, CYCLES / 2);
    assert!(r.robot_bytes > 0 && r.console_bytes > 0);
    assert!(!r.torn_tail);
}

#[test]
fn a_changed_output_byte_is_found_at_its_cycle() {
    let (dir, path) = session();
    let bad = dir.path().join("bad.aslog");
    rewrite(&path, &bad, RecordKind::ConsoleTx, 17, |p| p[5] ^= 1);
    let r = replay(&args(&bad)).unwrap();
    assert!(!r.matches);
    let m = r.first_mismatch.unwrap();
    assert_eq!((m.cycle, m.link, m.first_difference), (17, "console", 5));
}

#[test]
fn a_changed_input_changes_the_outputs() {
    // Replay is a real re-run: a different recorded frame gives different telemetry.
    let (dir, path) = session();
    let bad = dir.path().join("frame.aslog");
    rewrite(&path, &bad, RecordKind::Frame, 5, |p| {
        let n = p.len();
        p[FrameHeader::LEN..n].fill(128);
    });
    let r = replay(&args(&bad)).unwrap();
    assert!(!r.matches, "{r:?}");
    assert_eq!(
        r.first_mismatch.unwrap().cycle,
        10,
        "frame 5 is taken in cycle 10"
    );
}

#[test]
fn a_torn_tail_replays_the_complete_cycles() {
    let (dir, path) = session();
    let torn = dir.path().join("torn.aslog");
    let bytes = std::fs::read(&path).unwrap();
    std::fs::write(&torn, &bytes[..bytes.len() - 7]).unwrap();
    let r = replay(&args(&torn)).unwrap();
    assert!(r.matches, "{r:?}");
    assert!(r.torn_tail);
    assert_eq!(
        r.cycles,
        CYCLES - 1,
        "the last cycle lost its console output"
    );
}

#[test]
fn the_command_exit_codes() {
    let (dir, path) = session();
    let exe = env!("CARGO_BIN_EXE_autoscope");
    let out = Process::new(exe)
        .args(["replay", path.to_str().unwrap(), "--json"])
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(0), "{out:?}");
    let j: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(j["match"], true);
    assert_eq!(j["cycles"], CYCLES);

    let bad = dir.path().join("bad.aslog");
    rewrite(&path, &bad, RecordKind::RobotTx, 3, |p| p[2] ^= 0x10);
    let out = Process::new(exe)
        .args(["replay", bad.to_str().unwrap()])
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(1), "{out:?}");
    assert!(String::from_utf8_lossy(&out.stdout).contains("MISMATCH"));

    let missing = dir.path().join("missing.aslog");
    let out = Process::new(exe)
        .args(["replay", missing.to_str().unwrap()])
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2), "{out:?}");
    assert!(!out.stderr.is_empty());
}
