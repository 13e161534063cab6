//! `autoscope console` against the real controller: the firmware runtime (`autoscope-rt`'s
//! loop) drives the HIL emulator's AESOP-class robot and tracks frames rendered by the HIL
//! stereo endoscope; its console link is a real pty pair whose other end is the `autoscope
//! console` process. The console shows the controller's telemetry, and ARM and EMERGENCY_STOP
//! typed into it take effect: the robot receives SET_LIMIT after arming, and a STOP and stands
//! still after the e-stop.

use std::io::{BufRead, BufReader, Write};
use std::process::{Command as Process, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex, mpsc};
use std::time::{Duration, Instant};

use autoscope_firmware::cycle::Controller;
use autoscope_firmware::heap::leak_memory;
use autoscope_firmware::node::Node;
use autoscope_hil::camera::{CameraConfig, ScopePose, StereoRenderer};
use autoscope_hil::robot::{RobotConfig, RobotEmulator};
use autoscope_hil::surgeon::{ScenarioKind, SurgeonScript, TISSUE_Z};
use autoscope_protocol::robot::Command;
use autoscope_protocol::stream::{FrameHeader, Layout, PixelFormat};
use autoscope_rt::config::parse_rt_config;
use autoscope_rt::{FrameSlot, MemPort, Port, RNG_STREAM, Runtime};
use serialport::{SerialPort, TTYPort};

const CONFIG: &str = r#"
[ports]
robot = "emulated"
console = "pty"
[view]
eye_width = 640
eye_height = 480
pixel_aspect = 1
max_disp = 96
working_disp = 38
[track]
# The emulator's 10 mm marker on a 5 mm shaft, seen at an angle (docs/hil.md).
min_elongation = 1.1
"#;

const WAIT: Duration = Duration::from_secs(30);

fn wait_line(rx: &mpsc::Receiver<String>, what: &str, pred: impl Fn(&str) -> bool) -> String {
    let t0 = Instant::now();
    while t0.elapsed() < WAIT {
        match rx.recv_timeout(WAIT) {
            Ok(l) if pred(&l) => return l,
            Ok(_) => {}
            Err(_) => break,
        }
    }
    panic!("console never printed {what}");
}

#[test]
fn console_watches_and_commands_the_controller_driving_the_emulated_robot() {
    // Frames from the emulated endoscope at the robot's initial pose.
    let cam = CameraConfig::test();
    let script = SurgeonScript::new(ScenarioKind::Follow, 12.0, 3);
    let mut renderer = StereoRenderer::new(cam.clone(), 3, TISSUE_Z);
    let init = RobotConfig::default().initial;
    let pose = ScopePose::from_joints(init[0], init[1], init[2]);
    let frames: Vec<Vec<u8>> = (0..3)
        .map(|i| {
            let (mut l, mut r) = (Vec::new(), Vec::new());
            renderer.render(
                &pose,
                &script.at(f64::from(i) * 0.2).instruments,
                &mut l,
                &mut r,
            );
            l.extend_from_slice(&r);
            l
        })
        .collect();

    let (master, slave) = TTYPort::pair().expect("pty pair");
    let port = slave.name().expect("pty name");
    let stop = Arc::new(AtomicBool::new(false));
    let (robot_ctl, mut robot_peer) = MemPort::pair(1 << 16);
    let slot = FrameSlot::new(cam.width * cam.height * 6);

    // The controller: the runtime's fixed-period loop on its own thread.
    let rt_stop = stop.clone();
    let rt_slot = slot.clone();
    let controller = std::thread::spawn(move || {
        let cfg = parse_rt_config(CONFIG, std::path::Path::new(".")).expect("config");
        let mem = leak_memory(&cfg.controller);
        let ctl = Controller::new(
            cfg.controller.clone(),
            mem,
            rand_pcg::Pcg32::new(cfg.seed, RNG_STREAM),
        )
        .expect("controller");
        let console: Box<dyn SerialPort> = Box::new(master);
        let mut rt = Runtime::new(
            Node::new(ctl),
            Box::new(robot_ctl),
            Box::new(console),
            None,
            rt_slot,
            cfg.period_us,
        );
        let r = rt.run(&rt_stop);
        rt.stop_robot(Duration::from_millis(200));
        r.is_ok()
    });

    // The emulated robot, in real time, and the camera publishing frames at 30 Hz.
    let log = Arc::new(Mutex::new(Vec::new()));
    let still = Arc::new(AtomicBool::new(true));
    let (robot_stop, robot_log, robot_still) = (stop.clone(), log.clone(), still.clone());
    let robot = std::thread::spawn(move || {
        let mut emu = RobotEmulator::new(RobotConfig::default());
        let t0 = Instant::now();
        let (mut rx, mut tx) = (vec![0u8; 1 << 16], Vec::new());
        let mut last = 0u64;
        let mut frame = 0u32;
        while !robot_stop.load(Ordering::Relaxed) {
            std::thread::sleep(Duration::from_millis(1));
            let now = t0.elapsed().as_micros() as u64;
            let n = robot_peer.read_available(&mut rx).unwrap_or(0);
            emu.receive(now, &rx[..n]);
            emu.step(now, now - last);
            last = now;
            tx.clear();
            emu.poll_tx(now, &mut tx);
            if !tx.is_empty() && robot_peer.write_bytes(&tx).is_err() {
                break;
            }
            robot_log.lock().unwrap().extend(emu.take_log());
            robot_still.store(emu.is_still(), Ordering::Relaxed);
            if u64::from(frame) * 33_333 <= now {
                let hdr = FrameHeader {
                    frame_id: frame + 1,
                    width: cam.width as u16,
                    height: cam.height as u16,
                    layout: Layout::Separate,
                    pixel_format: PixelFormat::Rgb8,
                    timestamp_us: now,
                };
                slot.publish(hdr, &frames[frame as usize % frames.len()]);
                frame += 1;
            }
        }
    });

    // The operator's console on the other end of the pty.
    let mut child = Process::new(env!("CARGO_BIN_EXE_autoscope"))
        .args(["console", "--port", &port, "--json"])
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("spawn the console");
    let mut stdin = child.stdin.take().unwrap();
    let (tx, lines) = mpsc::channel();
    let out = child.stdout.take().unwrap();
    std::thread::spawn(move || {
        for l in BufReader::new(out).lines().map_while(Result::ok) {
            let _ = tx.send(l);
        }
    });

    let first = wait_line(&lines, "telemetry", |l| l.contains("\"telemetry\""));
    let v: serde_json::Value = serde_json::from_str(&first).unwrap();
    assert_eq!(v["state"], "disarmed", "{first}");
    wait_line(&lines, "a tracked tip", |l| {
        l.contains("\"telemetry\"") && l.contains("\"tip_valid\":true")
    });

    writeln!(stdin, "arm").unwrap();
    wait_line(&lines, "armed telemetry", |l| {
        l.contains("\"armed-idle\"") || l.contains("\"tracking\"")
    });
    let t0 = Instant::now();
    while t0.elapsed() < WAIT
        && !log
            .lock()
            .unwrap()
            .iter()
            .any(|r| r.accepted && matches!(r.command, Command::SetLimit(_)))
    {
        std::thread::sleep(Duration::from_millis(10));
    }
    assert!(
        log.lock()
            .unwrap()
            .iter()
            .any(|r| matches!(r.command, Command::SetLimit(_))),
        "arming sends SET_LIMIT to the robot"
    );

    // The STOP can reach the robot before the console prints the e-stopped telemetry (the
    // controller acts on the e-stop in its next 1 ms poll): look from the e-stop on.
    let n_before = log.lock().unwrap().len();
    writeln!(stdin, "estop").unwrap();
    wait_line(&lines, "e-stopped telemetry", |l| {
        l.contains("\"e-stopped\"")
    });
    let t0 = Instant::now();
    loop {
        let stopped = log.lock().unwrap()[n_before.saturating_sub(1)..]
            .iter()
            .any(|r| r.command == Command::Stop);
        if stopped && still.load(Ordering::Relaxed) {
            break;
        }
        assert!(
            t0.elapsed() < WAIT,
            "the robot never stopped after the e-stop"
        );
        std::thread::sleep(Duration::from_millis(10));
    }
    // Latched: nothing but STOP (or heartbeats) from now on.
    std::thread::sleep(Duration::from_millis(300));
    let log_after = log.lock().unwrap();
    let first_stop = n_before
        + log_after[n_before..]
            .iter()
            .position(|r| r.command == Command::Stop)
            .expect("a STOP after the e-stop");
    assert!(
        log_after[first_stop..]
            .iter()
            .all(|r| !matches!(r.command, Command::Move { .. })),
        "no move after the e-stop's STOP"
    );
    drop(log_after);

    // `quit` right after `status` waits for the controller's status report.
    write!(stdin, "status\nquit\n").unwrap();
    let status = child.wait().unwrap();
    assert!(status.success(), "console exited with {status}");
    let report = wait_line(&lines, "the status report before quitting", |l| {
        l.contains("\"type\":\"status\"")
    });
    assert!(report.contains("\"e-stopped\""), "{report}");
    stop.store(true, Ordering::Relaxed);
    assert!(
        controller.join().unwrap(),
        "the runtime loop ended without an error"
    );
    robot.join().unwrap();
    drop(slave);
}
