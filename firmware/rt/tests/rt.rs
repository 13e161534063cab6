//! The runtime around the node: configuration errors, the frame stream server, cycles over
//! in-memory ports, the safe shutdown.

use std::sync::Arc;
use std::time::Duration;

use autoscope_firmware::cycle::Controller;
use autoscope_firmware::heap::leak_memory;
use autoscope_firmware::node::Node;
use autoscope_protocol::console::ConsoleCommand;
use autoscope_protocol::robot::{Command, Reply};
use autoscope_protocol::stream::*;
use autoscope_protocol::{FrameDecoder, Message, MessageType};
use autoscope_rt::config::parse_rt_config;
use autoscope_rt::{FrameSlot, MemPort, Port, Runtime, serve_stream};
use autoscope_testkit::{AckRobot, MemRig, STILL, wire};

/// The test kit's smallest configuration (64 x 48 eyes, 32 disparities).
const MINIMAL: &str = autoscope_testkit::rig::MEM_CONFIG;

#[test]
fn config_errors_name_key_value_and_range() {
    let base = std::path::Path::new(".");
    assert!(parse_rt_config(MINIMAL, base).is_ok());
    let bad = MINIMAL.replace("max_disp = 32", "max_disp = 4000");
    let e = parse_rt_config(&bad, base).unwrap_err();
    assert_eq!(e.key, "view.max_disp");
    assert_eq!(e.value, "4000");
    assert_eq!(e.allowed, "16..=512");
    let e = parse_rt_config(
        &format!("{MINIMAL}\n[safety]\nrobot_reply_timeout_ms = 5\n"),
        base,
    )
    .unwrap_err();
    assert_eq!(e.key, "safety.robot_reply_timeout_ms");
    let e = parse_rt_config(&format!("{MINIMAL}\n[cycle]\nperoid_us = 5\n"), base).unwrap_err();
    assert_eq!(e.key, "<syntax>", "{e}");
    assert!(e.value.contains("peroid_us"), "{e}");
    let e = parse_rt_config("[ports]\nrobot = \"x\"\n", base).unwrap_err();
    assert_eq!(e.key, "ports.console");
    let e = parse_rt_config(
        &MINIMAL.replace("[view]", "[stream]\nlisten = \"nowhere\"\n[view]"),
        base,
    )
    .unwrap_err();
    assert_eq!(e.key, "stream.listen");
    // A name outside a fixed set is refused with the names it could have been.
    let e = parse_rt_config(&MINIMAL.replace("[view]", "[view]\nmode = \"zoom\""), base);
    let e = e.unwrap_err();
    assert_eq!((e.key.as_str(), e.value.as_str()), ("view.mode", "zoom"));
    assert_eq!(e.allowed, "\"attractor\", \"fixed\" or \"teach\"");
    let e = parse_rt_config(
        &format!("{MINIMAL}\n[safety]\nconsole_loss = \"x\"\n"),
        base,
    );
    assert_eq!(e.unwrap_err().allowed, "\"hold\" or \"continue\"");
    let fixed = MINIMAL.replace("[view]", "[view]\nmode = \"fixed\"");
    let c = parse_rt_config(&fixed, base).unwrap();
    assert!(matches!(
        c.controller.mode,
        autoscope_firmware::cycle::ViewMode::Fixed(_)
    ));
}

#[test]
fn activity_control_and_fixed_target_tables_are_read_and_checked() {
    let base = std::path::Path::new(".");
    let text = format!(
        "{MINIMAL}mode = \"fixed\"\ntarget = [20.5, 30.0, 12.0]\n\
         [control]\nfull_speed_at = 3.0\nhysteresis = 0.5\n\
         [activity]\ndepth_band = [8.0, 20.0]\ncentral_zone = 0.9\nweights = [4.0, 0.5, 0.5]\n\
         smoothing_tau_ms = 100\n"
    );
    let c = parse_rt_config(&text, base).unwrap().controller;
    assert!(
        matches!(c.mode, autoscope_firmware::cycle::ViewMode::Fixed(t) if t == [20.5, 30.0, 12.0])
    );
    assert_eq!(c.control.full_speed_at, 3.0);
    assert_eq!(c.control.hysteresis, 0.5);
    assert_eq!(c.activity.depth_band, [8.0, 20.0]);
    assert_eq!(c.activity.weights, [4.0, 0.5, 0.5]);
    assert_eq!(c.activity.smoothing_tau_us, 100_000);
    let e = parse_rt_config(
        &text.replace("central_zone = 0.9", "central_zone = 1.5"),
        base,
    )
    .unwrap_err();
    assert_eq!(
        (e.key.as_str(), e.value.as_str()),
        ("activity.central_zone", "1.5"),
        "{e}"
    );
    let e = parse_rt_config(
        &text.replace("smoothing_tau_ms = 100", "smoothing_tau_ms = 90000"),
        base,
    )
    .unwrap_err();
    assert_eq!(e.key, "activity.smoothing_tau_ms", "{e}");
    assert_eq!(e.allowed, "0..=60000", "{e}");
    // A target outside the view, or a target without the fixed mode, is refused.
    let e = parse_rt_config(&text.replace("20.5, 30.0", "70.0, 30.0"), base).unwrap_err();
    assert_eq!(e.key, "view.target[0]", "{e}");
    let e =
        parse_rt_config(&text.replace("mode = \"fixed\"", "mode = \"teach\""), base).unwrap_err();
    assert_eq!(e.key, "view.target", "{e}");
    let e = parse_rt_config(
        &text.replace("full_speed_at = 3.0", "full_speed_at = 1.2"),
        base,
    )
    .unwrap_err();
    assert_eq!(e.key, "control.full_speed_at", "{e}");
}

#[test]
fn a_controller_configuration_is_written_as_runtime_toml_that_reads_back_exactly() {
    use autoscope_firmware::cycle::{ControllerConfig, ViewMode};
    use autoscope_firmware::track::PixelAspect;
    use autoscope_rt::config::render::{RenderInputs, rt_config_text};
    let mut c = ControllerConfig::for_eye(320, 240, PixelAspect::SQUARE, 64, 21.7);
    c.mode = ViewMode::Fixed([159.5, 119.5, 21.7]);
    c.control.full_speed_at = 3.0;
    c.activity.central_zone = 0.9;
    c.track.n_classes = 2;
    c.track.min_elongation = 1.1;
    c.safety.limits.pan_mdeg = (-30_000, 25_000);
    // The runtime caps the supervisor at the selector's top speed; so must the original.
    c.safety.max_speed = c.control.max_speed;
    let inputs = RenderInputs {
        max_disp: 64,
        working_disp: 21.7,
        seed: i64::MAX as u64,
        potential: None,
    };
    let text = rt_config_text(&c, inputs).unwrap();
    let back = parse_rt_config(&text, std::path::Path::new(".")).unwrap();
    assert_eq!(format!("{:?}", back.controller), format!("{c:?}"));
    assert_eq!(back.seed, i64::MAX as u64);
    let too_big = RenderInputs {
        seed: u64::MAX,
        ..inputs
    };
    let e = rt_config_text(&c, too_big).unwrap_err();
    assert!(e.detail.contains("cycle.seed"), "{e}");
    let mut fast = c.clone();
    fast.safety.max_speed = 1000;
    let e = rt_config_text(&fast, inputs).unwrap_err();
    assert!(e.detail.starts_with("safety.max_speed = `1000`"), "{e}");
    // What the runtime's TOML cannot say is refused, never written approximately.
    c.max_tip_jump_px = 33.0;
    let e = rt_config_text(&c, inputs).unwrap_err();
    assert!(e.detail.contains("max_tip_jump_px"), "{e}");
}

#[test]
fn a_potential_file_is_loaded_with_its_explorer_and_refused_when_unstable_or_outside() {
    let dir = std::env::temp_dir().join(format!("autoscope-rt-potential-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let well = |center: &str, depth: f32, width: &str| {
        format!("[[well]]\ncenter = [{center}]\ndepth = {depth:?}\nwidth = [{width}]\n")
    };
    let explorer = "[explorer]\ndt = 1.0\nsteps_per_frame = 16\nsigma = [1.0, 1.0, 0.2]\n\
                    max_step = 4.0\nmargin = 0.1\n";
    let with = |potential: &str| {
        std::fs::write(dir.join("p.toml"), potential).unwrap();
        parse_rt_config(
            &format!("{MINIMAL}\n[attractor]\npotential = \"p.toml\"\n"),
            &dir,
        )
    };
    let good = format!(
        "{explorer}{}",
        well("20.0, 30.0, 16.0", 2.0, "5.0, 5.0, 2.0")
    );
    let c = with(&good).unwrap().controller;
    assert_eq!(c.wells.len(), 1);
    assert_eq!((c.explorer.steps_per_frame, c.explorer.margin), (16, 0.1));
    assert_eq!(c.explorer.bounds.width, 64.0, "the bounds stay the eye's");
    // dt * depth / width^2 = 1 * 50 / 4 > 1: the Euler step would overshoot.
    let stiff = format!(
        "{explorer}{}",
        well("20.0, 30.0, 16.0", 50.0, "5.0, 5.0, 2.0")
    );
    let e = with(&stiff).unwrap_err();
    // The error names the file's key and, within the file, the table at fault.
    assert!(e.key.starts_with("attractor.potential ("), "{e}");
    assert!(e.key.ends_with("p.toml): explorer"), "{e}");
    assert!(e.allowed.contains("stably"), "{e}");
    // Habituation deepens the expected well: stiffness 0.75 is stable alone, not doubled.
    let habituation = |expected: f32| {
        format!(
            "[habituation]\nfatigue_s = 1.5\nrecover_s = 8\ngood_activity = 0.6\n\
             max_fatigue = 0.9\nunexpected_depth = 0.3\nnext = [[0]]\n\
             expected_depth = {expected:?}\n"
        )
    };
    let firm = well("20.0, 30.0, 16.0", 3.0, "5.0, 5.0, 2.0");
    assert!(with(&format!("{explorer}{}{firm}", habituation(1.3))).is_ok());
    let e = with(&format!("{explorer}{}{firm}", habituation(2.0))).unwrap_err();
    assert!(e.key.ends_with(": habituation.expected_depth"), "{e}");
    assert_eq!(e.value, "2", "{e}");
    assert!(e.allowed.contains("stably"), "{e}");
    let outside = format!(
        "{explorer}{}",
        well("200.0, 30.0, 16.0", 2.0, "5.0, 5.0, 2.0")
    );
    let e = with(&outside).unwrap_err();
    assert!(e.key.ends_with(": well[0].center"), "{e}");
    assert_eq!(e.value, "[200, 30, 16]", "{e}");
    assert!(e.allowed.contains("inside the view"), "{e}");
    let bad_key = good.replace("margin = 0.1", "margin = 0.1\nseed = 4");
    let e = with(&bad_key).unwrap_err();
    assert!(
        e.key.ends_with(": potential") && e.value.contains("seed"),
        "{e}"
    );
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn the_example_configuration_is_valid() {
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("config");
    let text = std::fs::read_to_string(dir.join("rt.example.toml")).unwrap();
    let c = parse_rt_config(&text, &dir).unwrap();
    assert_eq!(
        (c.controller.eye_width, c.controller.eye_height),
        (960, 1080)
    );
    assert_eq!(c.listen, "127.0.0.1:7700");
    assert_eq!(c.controller.safety.limits.pan_mdeg, (-40_000, 40_000));
}

#[test]
fn the_track_table_sets_marker_classes_and_filters() {
    let base = std::path::Path::new(".");
    let text = format!(
        "{MINIMAL}\n[track]\nmin_elongation = 1.1\ninterest = 1\n\
         [[track.class]]\ng = [90, 255]\n[[track.class]]\nr = [0, 110]\nb = [120, 255]\n"
    );
    let c = parse_rt_config(&text, base).unwrap().controller.track;
    assert_eq!(c.n_classes, 2);
    assert_eq!((c.classes[0].g.lo, c.classes[1].b.lo), (90, 120));
    assert_eq!(c.min_elongation, 1.1);
    let bad = format!("{MINIMAL}\n[track]\nmin_elongation = 0.5\n");
    let e = parse_rt_config(&bad, base).unwrap_err();
    assert_eq!(e.key, "track");
    assert!(e.value.contains("min_elongation"), "{e}");
    let bad = format!("{MINIMAL}\n[track]\nelongation = 2\n");
    assert_eq!(parse_rt_config(&bad, base).unwrap_err().key, "<syntax>");
}

fn stream_bytes(id: u32, w: u16, h: u16, payload: &[u8]) -> Vec<u8> {
    let hdr = FrameHeader {
        frame_id: id,
        width: w,
        height: h,
        layout: Layout::Separate,
        pixel_format: PixelFormat::Rgb8,
        timestamp_us: 0,
    };
    let mut out = wire(&Message::Stream(StreamMessage::Header(hdr)), 0);
    for (i, c) in payload.chunks(MAX_CHUNK_DATA).enumerate() {
        out.extend(wire(
            &Message::Stream(StreamMessage::Chunk(FrameChunk {
                frame_id: id,
                offset: (i * MAX_CHUNK_DATA) as u32,
                data: c,
            })),
            0,
        ));
    }
    out.extend(wire(
        &Message::Stream(StreamMessage::End(FrameEnd {
            frame_id: id,
            checksum: frame_checksum(payload),
        })),
        0,
    ));
    out
}

#[test]
fn stream_server_publishes_only_verified_frames() {
    let payload: Vec<u8> = (0..64 * 48 * 3 * 2).map(|i| (i % 251) as u8).collect();
    let good = stream_bytes(1, 64, 48, &payload);
    // A second frame with one corrupted pixel byte inside a chunk: its chunk fails the CRC,
    // so the frame is dropped whole.
    let mut bad = stream_bytes(2, 64, 48, &payload);
    let mid = bad.len() / 2;
    bad[mid] ^= 0x40;
    let third = stream_bytes(3, 64, 48, &payload);
    let mut all = good.clone();
    all.extend(&bad);
    all.extend(&third);
    let slot = FrameSlot::new(payload.len());
    serve_stream(&all[..], &slot).unwrap();
    let stats = &slot.stats;
    assert_eq!(stats.frames.load(std::sync::atomic::Ordering::Relaxed), 2);
    assert!(stats.dropped.load(std::sync::atomic::Ordering::Relaxed) >= 1);
}

fn runtime() -> (
    Runtime<'static, rand_pcg::Pcg32>,
    MemPort,
    MemPort,
    Arc<FrameSlot>,
) {
    runtime_with_period(33_333)
}

fn runtime_with_period(
    period_us: u64,
) -> (
    Runtime<'static, rand_pcg::Pcg32>,
    MemPort,
    MemPort,
    Arc<FrameSlot>,
) {
    let cfg = parse_rt_config(MINIMAL, std::path::Path::new(".")).unwrap();
    let rig = MemRig::new(&cfg.controller, rand_pcg::Pcg32::new(1, 1), period_us);
    (rig.runtime, rig.robot, rig.console, rig.slot)
}

#[test]
fn the_runtime_reports_its_deadline_misses_in_telemetry_and_status() {
    use autoscope_protocol::console::{ControllerMessage, StatusReport, Telemetry};
    // A period of 1 us: every cycle overruns it.
    let (mut rt, _robot, mut console, _slot) = runtime_with_period(1);
    for i in 0..3 {
        rt.cycle(i * 33_333).unwrap();
    }
    let mut buf = vec![0u8; 1 << 16];
    console.read_available(&mut buf).unwrap();
    console
        .write_bytes(&wire(&Message::Console(ConsoleCommand::StatusRequest), 0))
        .unwrap();
    let before = rt.deadline_misses();
    assert!(before >= 1, "a 1 us period is overrun");
    rt.cycle(3 * 33_333).unwrap();
    let n = console.read_available(&mut buf).unwrap();
    let mut dec = FrameDecoder::<128>::new();
    let mut telemetry: Vec<Telemetry> = Vec::new();
    let mut status: Vec<StatusReport> = Vec::new();
    dec.for_each_frame(&buf[..n], |f| match f.map(|f| Message::parse(&f)) {
        Ok(Ok(Message::Controller(ControllerMessage::Telemetry(t)))) => telemetry.push(t),
        Ok(Ok(Message::Controller(ControllerMessage::Status(s)))) => status.push(s),
        _ => {}
    });
    // The cycle reports the misses counted before it, in its telemetry and its status answer.
    assert_eq!(telemetry.len(), 1);
    assert_eq!(telemetry[0].deadline_misses, before);
    assert!(telemetry[0].cycle_us > 0, "the cycle before was timed");
    assert_eq!(status.len(), 1, "the status request is answered");
    assert_eq!(status[0].deadline_misses, before);
}

fn robot_frames(peer: &mut MemPort) -> Vec<(u16, Command)> {
    AckRobot::new().commands(peer)
}

#[test]
fn cycles_over_in_memory_ports_and_stops_safely() {
    let (mut rt, mut robot, mut console, _slot) = runtime();
    for i in 0..5 {
        rt.cycle(i * 33_333).unwrap();
    }
    let sent = robot_frames(&mut robot);
    assert_eq!(sent.len(), 5, "one robot frame per cycle");
    // Never acknowledged: the start-up STOP is repeated.
    assert!(sent.iter().all(|(_, c)| *c == Command::Stop));
    let mut tel = vec![0u8; 1 << 16];
    assert!(
        console.read_available(&mut tel).unwrap() > 0,
        "telemetry sent"
    );

    // Shutdown: a robot peer thread acknowledges STOP.
    let peer = std::thread::spawn(move || {
        for _ in 0..50 {
            std::thread::sleep(Duration::from_millis(5));
            for (seq, c) in robot_frames(&mut robot) {
                if c == Command::Stop {
                    let ack = wire(
                        &Message::RobotReply(Reply::Ack {
                            seq,
                            acked: MessageType::StopManipulation,
                        }),
                        seq,
                    );
                    robot.write_bytes(&ack).unwrap();
                    return true;
                }
            }
        }
        false
    });
    assert!(rt.stop_robot(Duration::from_millis(500)));
    assert!(peer.join().unwrap());
}

#[test]
fn robot_link_losses_reach_the_console_as_link_health() {
    use autoscope_protocol::console::{ControllerMessage, LinkHealth, LinkId};
    let (mut rt, mut robot, mut console, _slot) = runtime();
    // A good STATUS, garbage, a frame whose CRC is broken, a console frame on the robot link,
    // an ACK naming a frame never sent, then a jump of the sequence number from 3 to 7.
    let status = Reply::Status(STILL);
    let mut bytes = wire(&Message::RobotReply(status), 0);
    bytes.extend_from_slice(&[0x37, 0x13, 0x00]);
    let mut bad = wire(&Message::RobotReply(status), 1);
    bad[4] ^= 0x10;
    bytes.extend_from_slice(&bad);
    bytes.extend(wire(&Message::Console(ConsoleCommand::Arm), 2));
    bytes.extend(wire(
        &Message::RobotReply(Reply::Ack {
            seq: 0x7000,
            acked: MessageType::StopManipulation,
        }),
        3,
    ));
    bytes.extend(wire(&Message::RobotReply(status), 7));
    robot.write_bytes(&bytes).unwrap();
    for i in 0..4 {
        rt.cycle(i * 33_333).unwrap();
    }
    let mut buf = vec![0u8; 1 << 16];
    let n = console.read_available(&mut buf).unwrap();
    let mut dec = FrameDecoder::<128>::new();
    let mut reports: Vec<LinkHealth> = Vec::new();
    let mut robot_reports = Vec::new();
    dec.for_each_frame(&buf[..n], |f| match f.map(|f| Message::parse(&f)) {
        Ok(Ok(Message::Controller(ControllerMessage::LinkHealth(h)))) => reports.push(h),
        Ok(Ok(Message::Controller(ControllerMessage::RobotHealth(h)))) => robot_reports.push(h),
        _ => {}
    });
    // The fourth cycle's turn is the robot's: the pose of its STATUS (the first, at 0 us; the
    // last arrived with it), its age at the fourth cycle, no ACK matched, no camera frame.
    assert_eq!(robot_reports.len(), 1, "{robot_reports:?}");
    let h = robot_reports[0];
    assert_eq!(h.time_us, 99_999);
    assert_eq!(h.status.map(|s| s.insertion_um), Some(80_000), "{h:?}");
    assert_eq!(h.status_age_ms, 99, "{h:?}");
    assert_eq!((h.acks, h.nacks, h.timeouts, h.camera_frames), (0, 0, 0, 0));
    assert_eq!(h.ack_latency_us, u32::MAX, "no ACK yet");
    let links: Vec<LinkId> = reports.iter().map(|h| h.link).collect();
    assert_eq!(links, [LinkId::Robot, LinkId::Sensor, LinkId::Console]);
    let r = reports[0];
    assert_eq!(r.frames, 3, "{r:?}");
    assert_eq!(r.decode_errors, 2, "{r:?}");
    assert_eq!(r.rejected, 1, "{r:?}");
    assert_eq!(r.unmatched, 1, "{r:?}");
    // Seq 1 (its CRC broken) and 4..=6 never arrived.
    assert_eq!(r.seq_gaps, 4, "{r:?}");
    assert_eq!(r.last_rx_age_ms, 0, "{r:?}");
    assert_eq!(
        reports[1].last_rx_age_ms,
        u32::MAX,
        "the sensor never spoke"
    );
}

#[test]
fn a_noisy_robot_link_is_counted_and_a_cable_pulled_mid_frame_ends_the_loop() {
    use autoscope_protocol::console::{ControllerMessage, LinkId};
    use autoscope_testkit::{ByteFaults, FaultyPort};
    let cfg = parse_rt_config(MINIMAL, std::path::Path::new(".")).unwrap();
    let faults = |corrupt, drop, stream| {
        ByteFaults::new(corrupt, drop, autoscope_testkit::seeded(9, stream))
    };
    let mut rig =
        MemRig::with_robot_port(&cfg.controller, rand_pcg::Pcg32::new(1, 1), 33_333, |p| {
            let (tx, rx) = (faults(0.01, 0.0, 1), faults(0.02, 0.01, 2));
            Box::new(FaultyPort::new(p, tx, rx).unplug_after(4_001))
        });
    let mut robot = AckRobot::new();
    let (mut cycles, mut failure) = (0u64, None);
    let mut console = Vec::new();
    let mut buf = vec![0u8; 1 << 16];
    while failure.is_none() && cycles < 5_000 {
        robot.answer(&mut rig.robot, |_| STILL);
        match rig.runtime.cycle(cycles * 33_333) {
            Ok(_) => cycles += 1,
            Err(e) => failure = Some(e),
        }
        let n = rig.console.read_available(&mut buf).unwrap();
        console.extend_from_slice(&buf[..n]);
    }
    // The damaged replies were seen and counted as the robot link's decode errors, and the
    // loop ran on through them until the cable came out.
    let mut dec = FrameDecoder::<128>::new();
    let mut decode_errors = 0;
    dec.for_each_frame(&console, |f| {
        if let Ok(Ok(Message::Controller(ControllerMessage::LinkHealth(h)))) =
            f.map(|f| Message::parse(&f))
            && h.link == LinkId::Robot
        {
            decode_errors = decode_errors.max(h.decode_errors);
        }
    });
    assert!(decode_errors > 0, "no damaged robot reply was counted");
    assert!(cycles > 20, "the loop stopped after {cycles} cycles");
    let failure = failure.expect("the pulled cable ends the loop");
    assert!(
        failure.to_string().contains("robot port failed"),
        "{failure}"
    );
}

#[test]
fn a_closed_port_ends_the_loop_with_an_error() {
    let (mut rt, robot, _console, _slot) = runtime();
    rt.cycle(0).unwrap();
    robot.close();
    let err = rt.cycle(33_333).unwrap_err();
    assert!(err.to_string().contains("robot port failed"), "{err}");
    assert!(!rt.stop_robot(Duration::from_millis(50)));
}

/// A port whose reads panic: a defect inside the loop.
struct PanickingPort;

impl Port for PanickingPort {
    fn read_available(&mut self, _buf: &mut [u8]) -> std::io::Result<usize> {
        panic!("injected defect");
    }
    fn write_bytes(&mut self, _bytes: &[u8]) -> std::io::Result<()> {
        Ok(())
    }
}

#[test]
fn a_panic_in_the_loop_still_sends_stop() {
    let cfg = parse_rt_config(MINIMAL, std::path::Path::new(".")).unwrap();
    let mem = leak_memory(&cfg.controller);
    let ctl = Controller::new(cfg.controller.clone(), mem, rand_pcg::Pcg32::new(1, 1)).unwrap();
    let (robot_ctl, mut robot_peer) = MemPort::pair(1 << 16);
    let mut rt = Runtime::new(
        Node::new(ctl),
        Box::new(robot_ctl),
        Box::new(PanickingPort),
        None,
        FrameSlot::new(64 * 48 * 3 * 2),
        33_333,
    );
    let stop = std::sync::atomic::AtomicBool::new(false);
    let end = rt.run_guarded(&stop, Duration::from_millis(50));
    assert!(
        matches!(&end.result, Err(e) if e.to_string().contains("injected defect")),
        "{:?}",
        end.result
    );
    let sent = robot_frames(&mut robot_peer);
    assert!(
        sent.iter().any(|(_, c)| *c == Command::Stop),
        "STOP after the panic: {sent:?}"
    );
    assert!(!sent.iter().any(|(_, c)| c.is_motion()));
}

mod stream_access {
    use super::*;
    use autoscope_rt::{StreamSecurity, spawn_stream_server, stream_auth};
    use std::io::Write;
    use std::net::TcpStream;
    use std::sync::atomic::Ordering;

    const KEY: &[u8] = b"0123456789abcdef-test-key";
    const W: u16 = 64;
    const H: u16 = 48;

    fn frame(id: u32) -> Vec<u8> {
        let payload: Vec<u8> = (0..usize::from(W) * usize::from(H) * 6)
            .map(|i| (i % 253) as u8)
            .collect();
        stream_bytes(id, W, H, &payload)
    }

    fn server(security: StreamSecurity) -> (std::net::SocketAddr, Arc<FrameSlot>) {
        let slot = FrameSlot::new(usize::from(W) * usize::from(H) * 6);
        let (addr, _) = spawn_stream_server("127.0.0.1:0".parse().unwrap(), slot.clone(), security)
            .expect("listening");
        (addr, slot)
    }

    fn frames(slot: &FrameSlot) -> u32 {
        slot.stats.frames.load(Ordering::Relaxed)
    }

    fn wait_for(slot: &FrameSlot, n: u32, within: Duration) -> bool {
        let t0 = std::time::Instant::now();
        while t0.elapsed() < within {
            if frames(slot) >= n {
                return true;
            }
            std::thread::sleep(Duration::from_millis(5));
        }
        false
    }

    #[test]
    fn the_stream_listens_on_loopback_unless_remote_is_allowed_with_a_key() {
        let any: std::net::SocketAddr = "0.0.0.0:0".parse().unwrap();
        let slot = FrameSlot::new(16);
        let refused = |s: StreamSecurity| {
            spawn_stream_server(any, slot.clone(), s)
                .err()
                .map(|e| e.to_string())
        };
        let e = refused(StreamSecurity::default()).expect("refused by default");
        assert!(e.contains("--allow-remote"), "{e}");
        let e = refused(StreamSecurity {
            allow_remote: true,
            ..StreamSecurity::default()
        })
        .expect("refused without a key");
        assert!(e.contains("pre-shared key"), "{e}");
        assert!(
            StreamSecurity {
                allow_remote: true,
                key: Some(KEY.to_vec()),
                ..StreamSecurity::default()
            }
            .check_listen(&any)
            .is_ok()
        );
    }

    #[test]
    fn a_keyed_stream_takes_frames_only_from_a_client_that_proves_the_key() {
        let (addr, slot) = server(StreamSecurity {
            key: Some(KEY.to_vec()),
            ..StreamSecurity::default()
        });
        // A client that knows nothing of the handshake: its bytes are a wrong answer.
        let mut naive = TcpStream::connect(addr).unwrap();
        let _ = naive.write_all(&frame(1));
        // A client with the wrong key is refused.
        let mut wrong = TcpStream::connect(addr).unwrap();
        let e = stream_auth::client_handshake(
            &mut wrong,
            b"another-key-of-enough-bytes",
            Duration::from_secs(2),
        )
        .unwrap_err();
        assert_eq!(e.kind(), std::io::ErrorKind::PermissionDenied, "{e}");
        let _ = wrong.write_all(&frame(2));
        std::thread::sleep(Duration::from_millis(200));
        assert_eq!(frames(&slot), 0, "no frame from an unauthenticated client");
        // The right key.
        let mut good = TcpStream::connect(addr).unwrap();
        stream_auth::client_handshake(&mut good, KEY, Duration::from_secs(2)).unwrap();
        good.write_all(&frame(3)).unwrap();
        assert!(
            wait_for(&slot, 1, Duration::from_secs(2)),
            "authenticated frame"
        );
    }

    #[test]
    fn a_silent_client_does_not_block_the_real_streamer() {
        let (addr, slot) = server(StreamSecurity {
            idle_timeout: Duration::from_secs(30),
            ..StreamSecurity::default()
        });
        // It connects first and says nothing, far shorter than its idle timeout.
        let _silent = TcpStream::connect(addr).unwrap();
        std::thread::sleep(Duration::from_millis(100));
        let mut real = TcpStream::connect(addr).unwrap();
        real.write_all(&frame(1)).unwrap();
        assert!(
            wait_for(&slot, 1, Duration::from_secs(2)),
            "the real streamer's frame arrived while the silent client is connected"
        );
    }

    #[test]
    fn a_client_silent_for_the_idle_timeout_is_closed() {
        let (addr, _slot) = server(StreamSecurity {
            idle_timeout: Duration::from_millis(200),
            ..StreamSecurity::default()
        });
        let mut silent = TcpStream::connect(addr).unwrap();
        silent
            .set_read_timeout(Some(Duration::from_secs(3)))
            .unwrap();
        let mut b = [0u8; 1];
        // The server closes it: the read ends (0 bytes or a reset) well before 3 s.
        let t0 = std::time::Instant::now();
        let _ = std::io::Read::read(&mut silent, &mut b);
        assert!(t0.elapsed() < Duration::from_secs(2), "{:?}", t0.elapsed());
    }
}

#[test]
fn record_refuses_to_overwrite_without_force() {
    let dir = tempfile::tempdir().unwrap();
    let existing = dir.path().join("session.aslog");
    std::fs::write(&existing, b"an earlier session").unwrap();
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_autoscope-rt"))
        .args(["--config", "/nonexistent.toml", "--record"])
        .arg(&existing)
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("--force"), "{err}");
    assert_eq!(std::fs::read(&existing).unwrap(), b"an earlier session");
}

#[test]
fn the_loop_takes_a_frame_while_the_stream_thread_is_copying_the_next() {
    let slot = FrameSlot::new(64);
    let header = FrameHeader {
        frame_id: 1,
        width: 4,
        height: 2,
        layout: Layout::SideBySide,
        pixel_format: PixelFormat::Rgb8,
        timestamp_us: 0,
    };
    slot.publish(header, &[7u8; 24]);
    // The stream thread is in the middle of the next frame's copy.
    let busy = slot.hold_publisher();
    let (mut seen, mut buf) = (0u64, Vec::with_capacity(64));
    let got = slot.take_newer(&mut seen, &mut buf);
    assert_eq!(
        got.map(|(h, _)| h.frame_id),
        Some(1),
        "no waiting, no lost frame"
    );
    assert_eq!(buf, vec![7u8; 24]);
    drop(busy);
    assert!(slot.take_newer(&mut seen, &mut buf).is_none(), "taken once");
}

#[test]
fn a_frame_that_arrives_while_the_cycle_starts_is_used() {
    use autoscope_protocol::console::{ControllerMessage, EventCode};
    let (mut rt, _robot, mut console, slot) = runtime();
    // Published after the cycle's clock was read (2 ms into the run, the cycle runs at 0): it
    // arrived "after now".
    std::thread::sleep(Duration::from_millis(2));
    let payload = vec![9u8; 64 * 48 * 3 * 2];
    slot.publish(
        FrameHeader {
            frame_id: 1,
            width: 64,
            height: 48,
            layout: Layout::Separate,
            pixel_format: PixelFormat::Rgb8,
            timestamp_us: 0,
        },
        &payload,
    );
    assert!(rt.cycle(0).unwrap().new_frame);
    let mut buf = vec![0u8; 1 << 16];
    let n = console.read_available(&mut buf).unwrap();
    let mut dec = FrameDecoder::<256>::new();
    let mut events = Vec::new();
    dec.for_each_frame(&buf[..n], |r| {
        if let Ok(frame) = r
            && let Ok(Message::Controller(ControllerMessage::Event(e))) = Message::parse(&frame)
        {
            events.push(e.code);
        }
    });
    assert!(
        !events.contains(&EventCode::FrameRepeated),
        "the frame was refused as captured in the future: {events:?}"
    );
}

#[test]
fn a_camera_calibration_sets_the_eye_and_the_disparities_and_typed_ones_are_refused() {
    let base = std::path::Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/../../data"));
    let cam = "[ports]\nrobot = \"r\"\nconsole = \"c\"\n[view]\npixel_aspect = 1\n[camera]\n\
               calibration = \"calib-chessboard/stereo_calibration.yml\"\nworking_distance_mm = 60\n\
               nearest_mm = 20\n";
    let cfg = parse_rt_config(cam, base).unwrap();
    let rig = cfg.calibration.as_ref().expect("the rig");
    // f * B / Z = 528.587 * 3.3263 / 60 and / 20 (the rig's T is in mm here).
    assert!(
        (rig.working_disp - 29.30).abs() < 0.01,
        "{}",
        rig.working_disp
    );
    assert!(
        (rig.nearest_disp - 87.91).abs() < 0.01,
        "{}",
        rig.nearest_disp
    );
    let c = &cfg.controller;
    assert_eq!((c.eye_width, c.eye_height), (640, 480));
    assert_eq!(c.tip.max_disp, 96);
    assert!((c.wells[0].center[2] - 29.30).abs() < 0.01);
    let mem = autoscope_rt::config::controller_memory(&cfg);
    assert!(mem.rectify.is_some());
    Controller::new(cfg.controller.clone(), mem, rand_pcg::Pcg32::new(1, 1)).unwrap();

    let typed = cam.replace("[view]\n", "[view]\nmax_disp = 64\n");
    assert_eq!(
        parse_rt_config(&typed, base).unwrap_err().key,
        "view.max_disp"
    );
    let other_size = cam.replace("[view]\n", "[view]\neye_width = 960\neye_height = 1080\n");
    let e = parse_rt_config(&other_size, base).unwrap_err();
    assert_eq!(e.key, "camera.calibration", "{e}");
    assert!(e.allowed.contains("640 x 480"), "{e}");
    let missing = cam.replace("stereo_calibration.yml", "nope.yml");
    assert_eq!(
        parse_rt_config(&missing, base).unwrap_err().key,
        "camera.calibration"
    );
    let near = cam.replace("nearest_mm = 20", "nearest_mm = 2");
    let e = parse_rt_config(&near, base).unwrap_err();
    assert_eq!(e.key, "camera.nearest_mm", "{e}");
    assert!(e.allowed.contains("879"), "{e}");
    let stray = "[ports]\nrobot = \"r\"\nconsole = \"c\"\n[camera]\nalpha = 0\n";
    assert_eq!(
        parse_rt_config(stray, base).unwrap_err().key,
        "camera.alpha"
    );
}

#[test]
fn a_port_opened_by_the_runtime_starts_empty_of_what_waited_in_it() {
    use serialport::{SerialPort, TTYPort};
    use std::io::{Read, Write};
    let (mut master, slave) = TTYPort::pair().expect("pty pair");
    let name = slave.name().expect("pty name");
    // An operator's ARM, typed while no controller was running.
    let arm = wire(&Message::Console(ConsoleCommand::Arm), 0);
    master.write_all(&arm).unwrap();
    master.flush().unwrap();
    std::thread::sleep(Duration::from_millis(50));
    let mut port = autoscope_rt::open_serial(&name, 115_200).expect("open");
    port.set_timeout(Duration::from_millis(100)).unwrap();
    let mut buf = [0u8; 64];
    let got = match port.read(&mut buf) {
        Ok(n) => n,
        Err(e) if e.kind() == std::io::ErrorKind::TimedOut => 0,
        Err(e) => panic!("read: {e}"),
    };
    assert_eq!(
        got,
        0,
        "the runtime read {:?} from before it opened",
        &buf[..got]
    );
    // What comes after the open is read.
    master.write_all(&arm).unwrap();
    master.flush().unwrap();
    let mut n = 0;
    let t0 = std::time::Instant::now();
    while n < arm.len() && t0.elapsed() < Duration::from_secs(5) {
        n += port.read(&mut buf[n..]).unwrap_or(0);
    }
    assert_eq!(&buf[..n], &arm[..]);
    drop(slave);
}

#[test]
fn a_cycle_too_short_for_the_console_link_is_warned_of() {
    let dir = tempfile::tempdir().unwrap();
    let run = |period_us: u32| {
        let cfg = dir.path().join(format!("rt{period_us}.toml"));
        std::fs::write(
            &cfg,
            format!(
                "[ports]\nrobot = \"/dev/autoscope-none-robot\"\nconsole = \
                 \"/dev/autoscope-none-console\"\n[cycle]\nperiod_us = {period_us}\n"
            ),
        )
        .unwrap();
        let out = std::process::Command::new(env!("CARGO_BIN_EXE_autoscope-rt"))
            .arg("--config")
            .arg(&cfg)
            .output()
            .unwrap();
        // The ports do not exist: it stops there, after the configuration's checks.
        assert_eq!(out.status.code(), Some(3));
        String::from_utf8_lossy(&out.stderr).into_owned()
    };
    // 115 200 baud: about 384 bytes per 33 ms cycle, 115 per 10 ms; a cycle sends about 200.
    let slow = run(33_333);
    assert!(!slow.contains("warning: the console link"), "{slow}");
    let fast = run(10_000);
    assert!(
        fast.contains("warning: the console link at 115200 baud"),
        "{fast}"
    );
}
