//! The control cycle end to end on synthetic stereo frames with known geometry: tip
//! measurement, arming, motion only when safe, replay determinism, the external-depth mode.

use autoscope_firmware::cycle::{
    Controller, ControllerConfig, DepthView, Frame, FrameViews, Inputs, Outputs, ViewMode,
};
use autoscope_firmware::heap::leak_memory;
use autoscope_firmware::image::Rgb8View;
use autoscope_firmware::stereo::Backend;
use autoscope_firmware::track::PixelAspect;
use autoscope_protocol::console::{ConsoleCommand, EventCode, SupervisorState, TelemetryFlags};
use autoscope_protocol::robot::{Command, LimitFlags, Reply, RobotFaults, Status};
use autoscope_testkit::scene::{hash, tissue_at as tissue};
use rand_pcg::Pcg32;

const W: usize = 640;
const H: usize = 480;
const BG_DISP: f32 = 20.0;
const PERIOD: u64 = 33_333;

/// The instrument: a dark shaft from the top edge down to a green marker ending at the tip.
struct Tool {
    tip: [f32; 2],
    disp: f32,
}

fn tool_color(t: &Tool, x: f32, y: f32) -> Option<[u8; 3]> {
    let half = 8.0;
    if (x - t.tip[0]).abs() > half || y > t.tip[1] {
        return None;
    }
    let stripe = ((hash(x as i32, 7) & 0x1F) as u8).saturating_add(0);
    if y > t.tip[1] - 60.0 {
        Some([40, 175u8.saturating_add(stripe), 110])
    } else {
        Some([55 + stripe / 2, 55 + stripe / 2, 62])
    }
}

/// Renders frame number `frame`: the scene, with one level of sensor noise on the tissue that
/// differs from frame to frame (a camera never delivers the same image twice; one that does is
/// frozen, and the controller does not use the repeat).
fn render(tool: Option<&Tool>, frame: usize) -> (Vec<u8>, Vec<u8>) {
    let noise = |x: usize, y: usize, eye: i32, mut px: [u8; 3]| {
        let n = hash(
            x as i32 + eye * 100_003,
            y as i32 ^ (frame as i32).wrapping_mul(7919),
        );
        px[0] = px[0].saturating_add((n & 1) as u8);
        px
    };
    let mut left = vec![0u8; W * H * 3];
    let mut right = vec![0u8; W * H * 3];
    for y in 0..H {
        for x in 0..W {
            let (xf, yf) = (x as f32 + 0.5, y as f32 + 0.5);
            let l = tool
                .and_then(|t| tool_color(t, xf, yf))
                .unwrap_or_else(|| noise(x, y, 0, tissue(xf, yf)));
            // The right view sees a left-view point at x_l at x_r = x_l - d.
            let r = tool
                .and_then(|t| tool_color(t, xf + t.disp, yf))
                .unwrap_or_else(|| noise(x, y, 1, tissue(xf + BG_DISP, yf)));
            left[3 * (y * W + x)..3 * (y * W + x) + 3].copy_from_slice(&l);
            right[3 * (y * W + x)..3 * (y * W + x) + 3].copy_from_slice(&r);
        }
    }
    (left, right)
}

/// The operator's console input at cycle `i`: ARM at the third cycle, heartbeats otherwise.
fn operator(i: usize) -> &'static [ConsoleCommand] {
    if i == 2 {
        &[ConsoleCommand::Arm]
    } else {
        &[ConsoleCommand::Heartbeat]
    }
}

/// Frame `id` of a stereo pair, taken 5 ms before `now`.
fn stereo_frame<'a>(id: u32, now: u64, left: Rgb8View<'a>, right: Rgb8View<'a>) -> Frame<'a> {
    Frame {
        id,
        timestamp_us: now - 5_000,
        views: FrameViews::Stereo { left, right },
    }
}

fn config(mode: ViewMode) -> ControllerConfig {
    let mut c = ControllerConfig::for_eye(W, H, PixelAspect::SQUARE, 64, 32.0);
    c.mode = mode;
    c
}

/// A robot that answers every frame with an ACK and a STATUS.
fn robot_replies(cmd: Command, seq: u16) -> Vec<Reply> {
    vec![
        Reply::Ack {
            seq,
            acked: cmd.msg_type(),
        },
        Reply::Status(Status {
            pan_mdeg: 0,
            tilt_mdeg: 0,
            insertion_um: 80_000,
            moving: cmd.is_motion(),
            limits_reached: LimitFlags::empty(),
            faults: RobotFaults::empty(),
        }),
    ]
}

/// Runs `n` cycles of a tip moving along a path (None: no instrument) and returns the outputs.
fn run(seed: u64, mode: ViewMode, n: usize, path: impl Fn(usize) -> Option<Tool>) -> Vec<Outputs> {
    run_config(config(mode), seed, n, path)
}

/// [`run`] with a configuration of the caller's.
fn run_config(
    cfg: ControllerConfig,
    seed: u64,
    n: usize,
    path: impl Fn(usize) -> Option<Tool>,
) -> Vec<Outputs> {
    let mem = leak_memory(&cfg);
    let mut ctl = Controller::new(cfg, mem, Pcg32::new(seed, 0xda3e_39cb_94b9_5bdb)).unwrap();
    let mut replies: Vec<Reply> = Vec::new();
    let mut outs = Vec::new();
    for i in 0..n {
        let now = (i as u64 + 1) * PERIOD;
        let tool = path(i);
        let (l, r) = render(tool.as_ref(), i);
        let left = Rgb8View::packed(&l, W, H).unwrap();
        let right = Rgb8View::packed(&r, W, H).unwrap();
        let console = operator(i);
        let out = ctl.step(
            now,
            &Inputs {
                frame: Some(stereo_frame(i as u32, now, left, right)),
                robot: &replies,
                console,
                ..Inputs::default()
            },
        );
        replies = robot_replies(out.robot.command(), out.robot.seq());
        outs.push(out);
    }
    outs
}

fn tool_at(x: f32, y: f32, disp: f32) -> Option<Tool> {
    Some(Tool { tip: [x, y], disp })
}

#[test]
fn measures_the_tip_and_its_disparity() {
    let outs = run(1, ViewMode::Attractor, 4, |_| tool_at(400.0, 300.0, 36.0));
    for o in &outs {
        let tip = o.tip.expect("tip measured");
        assert!((tip[0] - 400.0).abs() <= 2.0, "x {}", tip[0]);
        assert!((tip[1] - 300.0).abs() <= 2.0, "y {}", tip[1]);
        assert!((tip[2] - 36.0).abs() <= 0.5, "d {}", tip[2]);
        assert!(o.telemetry.flags.contains(TelemetryFlags::TIP_VALID));
    }
}

#[test]
fn moves_only_when_armed_and_tracking_and_toward_the_target() {
    // Tip right of and below the centre, nearer than the working disparity.
    let outs = run(2, ViewMode::Attractor, 14, |_| tool_at(520.0, 260.0, 32.0));
    for (i, o) in outs.iter().enumerate() {
        if o.robot.command().is_motion() {
            assert!(i >= 2, "moved before arming");
            assert_eq!(o.telemetry.state, SupervisorState::Tracking);
        }
    }
    let moves: Vec<_> = outs
        .iter()
        .filter_map(|o| match o.robot.command() {
            Command::Move { direction, .. } => Some(direction),
            _ => None,
        })
        .collect();
    assert!(!moves.is_empty(), "never moved");
    // dx = 520 - 320 = 200 px dominates: pan right.
    assert!(
        moves
            .iter()
            .all(|d| *d == autoscope_protocol::robot::Direction::Right)
    );
}

#[test]
fn losing_the_instrument_stops_the_robot() {
    let outs = run(3, ViewMode::Attractor, 16, |i| {
        (i < 11).then_some(Tool {
            tip: [520.0, 240.0],
            disp: 32.0,
        })
    });
    assert!(
        outs[10].robot.command().is_motion(),
        "{:?}",
        outs[10].robot.command()
    );
    let lost = &outs[11];
    assert_eq!(lost.robot.command(), Command::Stop);
    assert!(lost.events.iter().any(|e| e.code == EventCode::TrackLost));
    assert!(outs[12..].iter().all(|o| !o.robot.command().is_motion()));
}

#[test]
fn replay_with_the_same_seed_is_bit_identical() {
    let path = |i: usize| tool_at(300.0 + 6.0 * i as f32, 200.0 + 2.0 * i as f32, 30.0);
    let a = run(42, ViewMode::Attractor, 24, path);
    let b = run(42, ViewMode::Attractor, 24, path);
    let key = |o: &Outputs| {
        (
            o.robot,
            o.telemetry,
            o.events.clone(),
            o.desired.map(f32::to_bits),
        )
    };
    assert!(a.iter().map(key).eq(b.iter().map(key)));
    // Another seed explores differently.
    let c = run(43, ViewMode::Attractor, 24, path);
    assert!(a.iter().zip(&c).any(|(x, y)| x.desired != y.desired));
}

#[test]
fn the_activity_lead_of_the_wells_memory_reaches_the_explorer() {
    use autoscope_firmware::attractor::{HabituationConfig, MAX_WELLS};
    // A tip sweeping across the view: the activity changes from frame to frame.
    let path = |i: usize| tool_at(150.0 + 12.0 * i as f32, 120.0 + 8.0 * i as f32, 30.0);
    let with = |lead_s: f32| {
        let mut c = config(ViewMode::Attractor);
        c.habituation = Some(HabituationConfig {
            fatigue_s: 1.5,
            recover_s: 8.0,
            good_activity: 0.6,
            max_fatigue: 0.9,
            unexpected_depth: 1.0,
            lead_s,
            expected_depth: 1.0,
            next: [[0.0; MAX_WELLS]; MAX_WELLS],
        });
        run_config(c, 7, 30, path)
    };
    let activity = |outs: &[Outputs]| {
        outs.iter()
            .map(|o| o.telemetry.activity)
            .collect::<Vec<_>>()
    };
    let (plain, led) = (with(0.0), with(1.0));
    // The same measurements (the lead acts on the explorer alone) ...
    assert_eq!(activity(&plain), activity(&led));
    assert!(activity(&plain).windows(2).any(|w| w[0] != w[1]));
    // ... but another desired view: the explorer is driven by the led activity.
    assert!(plain.iter().zip(&led).any(|(a, b)| a.desired != b.desired));
}

#[test]
fn baseline_holds_a_fixed_target() {
    let target = [320.0, 240.0, 32.0];
    let outs = run(5, ViewMode::Fixed(target), 8, |_| {
        tool_at(330.0, 250.0, 32.0)
    });
    for o in &outs {
        assert_eq!(o.desired, target);
        assert!(o.telemetry.flags.contains(TelemetryFlags::BASELINE));
        // Inside the dead band: never a move.
        assert!(!o.robot.command().is_motion());
    }
}

#[test]
fn teach_by_showing_holds_the_view_shown_when_armed() {
    // The tip rests at (300, 200) until the arming (cycle 2) and a little after, then moves.
    let path = |i: usize| {
        if i < 6 {
            tool_at(300.0, 200.0, 30.0)
        } else {
            tool_at(300.0 + 12.0 * (i - 5) as f32, 200.0, 30.0)
        }
    };
    let outs = run(5, ViewMode::Teach, 14, path);
    // Before it is armed nothing is taught: the desired view is the tip itself, no motion.
    for o in &outs[..2] {
        let (tip, desired) = (o.tip.expect("tip"), o.desired);
        assert!((tip[0] - desired[0]).abs() < 1e-3, "{tip:?} {desired:?}");
        assert!(!o.robot.command().is_motion());
    }
    // Armed: the first consistent view is taught and then held while the tip moves away.
    let taught = outs[5].desired;
    assert!(
        (taught[0] - 300.0).abs() <= 2.0 && (taught[1] - 200.0).abs() <= 2.0,
        "{taught:?}"
    );
    for o in &outs[5..] {
        assert_eq!(o.desired, taught);
        assert!(o.telemetry.flags.contains(TelemetryFlags::BASELINE));
    }
    // The tip now lies far right of the taught view: the holder is sent after it.
    assert!(
        outs[10..].iter().any(|o| o.robot.command().is_motion()),
        "{:?}",
        outs.iter().map(|o| o.robot.command()).collect::<Vec<_>>()
    );
}

#[test]
fn the_dense_maps_backend_is_self_tested_at_start_up() {
    // Auto becomes the backend that reproduced the scalar engine (the fastest, on a healthy
    // machine); a backend the CPU lacks is refused before any frame.
    let cfg = config(ViewMode::Attractor);
    assert_eq!(cfg.dense.backend, Backend::Auto);
    let ctl = Controller::new(cfg.clone(), leak_memory(&cfg), Pcg32::new(1, 2)).unwrap();
    assert_eq!(ctl.config().dense.backend, Backend::best());
    let mut scalar = cfg.clone();
    scalar.dense.backend = Backend::Scalar;
    let ctl = Controller::new(scalar.clone(), leak_memory(&scalar), Pcg32::new(1, 2)).unwrap();
    assert_eq!(ctl.config().dense.backend, Backend::Scalar);
    for b in [Backend::Avx2, Backend::Avx512] {
        let mut named = cfg.clone();
        named.dense.backend = b;
        let r = Controller::new(named.clone(), leak_memory(&named), Pcg32::new(1, 2));
        match r {
            Ok(c) => assert!(b.is_supported() && c.config().dense.backend == b),
            Err(e) => assert!(!b.is_supported(), "{b:?}: {e}"),
        }
    }
}

#[test]
fn a_fixed_target_is_set_only_inside_the_view() {
    let cfg = config(ViewMode::Attractor);
    let mem = leak_memory(&cfg);
    let mut ctl = Controller::new(cfg, mem, Pcg32::new(1, 2)).unwrap();
    assert!(ctl.set_fixed_target([100.0, 50.0, 20.0]).is_ok());
    assert_eq!(ctl.config().mode, ViewMode::Fixed([100.0, 50.0, 20.0]));
    for bad in [
        [f32::NAN, 50.0, 20.0],
        [-1.0, 50.0, 20.0],
        [100.0, 1.0e6, 20.0],
        [100.0, 50.0, 1.0e4],
    ] {
        assert!(ctl.set_fixed_target(bad).is_err(), "{bad:?}");
        assert_eq!(ctl.config().mode, ViewMode::Fixed([100.0, 50.0, 20.0]));
    }
}

/// What a test camera delivers in one cycle.
enum Shot {
    /// A fresh image of the tool.
    Good(Tool),
    /// An image of the wrong size (corrupted geometry).
    WrongSize,
    /// The previous image again, with a fresh id and timestamp (a frozen camera or host).
    SameImage,
    /// A fresh image with the previous frame's id.
    OldId,
}

/// Runs `n` cycles with a robot that answers everything, armed at cycle 2, a console
/// heartbeat every cycle, and the camera doing `shot(i)`.
fn drive(n: usize, shot: impl Fn(usize) -> Shot) -> Vec<Outputs> {
    let cfg = config(ViewMode::Attractor);
    let mem = leak_memory(&cfg);
    let mut ctl = Controller::new(cfg, mem, Pcg32::new(5, 1)).unwrap();
    let mut replies: Vec<Reply> = Vec::new();
    let mut outs = Vec::new();
    let small = vec![0u8; 320 * 240 * 3];
    let mut last: Option<(Vec<u8>, Vec<u8>)> = None;
    let mut id = 0u32;
    for i in 0..n {
        let now = (i as u64 + 1) * PERIOD;
        let (l, r, frame_id) = match shot(i) {
            Shot::Good(tool) => {
                let (l, r) = render(Some(&tool), i);
                id += 1;
                (l, r, id)
            }
            Shot::WrongSize => (small.clone(), small.clone(), {
                id += 1;
                id
            }),
            Shot::SameImage => {
                let (l, r) = last.clone().expect("an earlier image");
                id += 1;
                (l, r, id)
            }
            Shot::OldId => {
                let (l, r) = render(
                    Some(&Tool {
                        tip: [520.0, 260.0],
                        disp: 32.0,
                    }),
                    i,
                );
                (l, r, id)
            }
        };
        let (w, h) = if l.len() == small.len() {
            (320, 240)
        } else {
            (W, H)
        };
        let left = Rgb8View::packed(&l, w, h).unwrap();
        let right = Rgb8View::packed(&r, w, h).unwrap();
        let console = operator(i);
        let out = ctl.step(
            now,
            &Inputs {
                frame: Some(stereo_frame(frame_id, now, left, right)),
                robot: &replies,
                console,
                ..Inputs::default()
            },
        );
        replies = robot_replies(out.robot.command(), out.robot.seq());
        if w == W {
            last = Some((l, r));
        }
        outs.push(out);
    }
    outs
}

fn far_right() -> Shot {
    Shot::Good(Tool {
        tip: [520.0, 260.0],
        disp: 32.0,
    })
}

fn has_event(o: &Outputs, code: EventCode) -> bool {
    o.events.iter().any(|e| e.code == code)
}

#[test]
fn bad_frames_are_rejected_and_never_move_the_robot() {
    // Moving on good frames; one of the wrong size stops the robot in that very cycle; only
    // N = 5 good frames after it resume.
    let outs = drive(30, |i| {
        if i == 15 {
            Shot::WrongSize
        } else {
            far_right()
        }
    });
    assert!(
        outs[14].robot.command().is_motion(),
        "moving before the bad frame"
    );
    let bad = &outs[15];
    assert!(has_event(bad, EventCode::FrameRejected));
    assert!(
        !bad.robot.command().is_motion(),
        "{:?}",
        bad.robot.command()
    );
    assert!(!bad.telemetry.flags.contains(TelemetryFlags::TIP_VALID));
    for (k, o) in outs[16..20].iter().enumerate() {
        assert!(
            !o.robot.command().is_motion(),
            "good frame {} after the bad one",
            k + 1
        );
    }
    assert!(
        outs[20..].iter().any(|o| o.robot.command().is_motion()),
        "resumed"
    );
}

#[test]
fn a_repeated_image_is_not_a_new_frame_and_stops_the_robot() {
    // From cycle 15 the camera re-sends one image with fresh ids and timestamps.
    let outs = drive(30, |i| {
        if i >= 15 {
            Shot::SameImage
        } else {
            far_right()
        }
    });
    assert!(outs[14].robot.command().is_motion());
    assert!(
        outs[15]
            .events
            .iter()
            .any(|e| e.code == EventCode::FrameRepeated && e.value == 3),
        "{:?}",
        outs[15].events
    );
    // The last image stands for at most the frame-age limit (2 periods), then a stop.
    assert!(outs[15].track.is_none(), "the repeat was not processed");
    for o in &outs[18..] {
        assert!(
            !o.robot.command().is_motion(),
            "cycle {}",
            o.telemetry.cycle
        );
        assert!(o.telemetry.flags.contains(TelemetryFlags::FRAME_STALE));
    }
}

#[test]
fn a_frame_id_that_does_not_increase_is_not_a_new_frame() {
    let outs = drive(30, |i| if i >= 15 { Shot::OldId } else { far_right() });
    assert!(outs[14].robot.command().is_motion());
    assert!(
        outs[15]
            .events
            .iter()
            .any(|e| e.code == EventCode::FrameRepeated && e.value == 1)
    );
    for o in &outs[18..] {
        assert!(!o.robot.command().is_motion());
    }
}

#[test]
fn a_depth_outlier_drives_no_depth_motion() {
    // The tip at the image centre, at the working disparity, except one frame whose disparity
    // jumps far nearer: no MOVE_BACK from it.
    let centre = |disp: f32| {
        Shot::Good(Tool {
            tip: [320.0, 300.0],
            disp,
        })
    };
    let outs = drive(30, |i| if i == 15 { centre(52.0) } else { centre(32.0) });
    let depth_moves = |o: &Outputs| {
        matches!(
            o.robot.command(),
            Command::Move {
                direction: autoscope_protocol::robot::Direction::Back
                    | autoscope_protocol::robot::Direction::Forward,
                ..
            }
        )
    };
    assert!(
        (outs[15].tip.unwrap()[2] - 32.0).abs() < 1.0,
        "{:?}",
        outs[15].tip
    );
    assert!(!outs.iter().any(depth_moves));
    // A depth that stays changed for N frames is accepted, and then it drives depth.
    let outs = drive(30, |i| if i >= 15 { centre(52.0) } else { centre(32.0) });
    assert!((outs[15].tip.unwrap()[2] - 32.0).abs() < 1.0);
    assert!(
        (outs[25].tip.unwrap()[2] - 52.0).abs() < 1.0,
        "{:?}",
        outs[25].tip
    );
    assert!(
        outs[20..].iter().any(depth_moves),
        "the new depth drives insertion"
    );
}

#[test]
fn external_depth_mode_skips_the_stereo_engine() {
    let cfg = config(ViewMode::Attractor);
    let mem = leak_memory(&cfg);
    let mut ctl = Controller::new(cfg, mem, Pcg32::new(11, 1)).unwrap();
    let tool = Tool {
        tip: [400.0, 300.0],
        disp: 36.0,
    };
    let (l, _) = render(Some(&tool), 0);
    let depth: Vec<u16> = (0..W * H)
        .map(|i| {
            let (x, y) = ((i % W) as f32, (i / W) as f32);
            if tool_color(&tool, x + 0.5, y + 0.5).is_some() {
                36 * 16
            } else {
                (BG_DISP * 16.0) as u16
            }
        })
        .collect();
    let out = ctl.step(
        PERIOD,
        &Inputs {
            frame: Some(Frame {
                id: 0,
                timestamp_us: PERIOD,
                views: FrameViews::LeftDepth {
                    left: Rgb8View::packed(&l, W, H).unwrap(),
                    depth: DepthView {
                        data: &depth,
                        width: W,
                        height: H,
                    },
                },
            }),
            ..Inputs::default()
        },
    );
    let tip = out.tip.expect("tip");
    assert_eq!(tip[2], 36.0);
    assert!(out.telemetry.flags.contains(TelemetryFlags::EXTERNAL_DEPTH));
}

#[test]
fn console_parameters_are_validated_and_answered() {
    use autoscope_protocol::console::{ControllerMessage, RefuseReason};
    let cfg = config(ViewMode::Attractor);
    let mem = leak_memory(&cfg);
    let mut ctl = Controller::new(cfg, mem, Pcg32::new(1, 1)).unwrap();
    let step = |ctl: &mut Controller<'_, Pcg32>, cmds: &[ConsoleCommand], now: u64| {
        ctl.step(
            now,
            &Inputs {
                console: cmds,
                ..Inputs::default()
            },
        )
        .console_replies
    };
    use ConsoleCommand::{Arm, GetParam, SetParam};
    let value = |param, value| Some(ControllerMessage::ParamValue { param, value });
    let refused = |param, value, reason| {
        Some(ControllerMessage::ParamRefused {
            param,
            value,
            reason,
        })
    };
    // Each request and the controller's answer, one cycle each.
    let exchange = [
        (
            SetParam {
                param: 1,
                value: 25,
            },
            value(1, 25),
        ),
        (GetParam { param: 1 }, value(1, 25)),
        (
            SetParam { param: 1, value: 0 },
            refused(1, 0, RefuseReason::OutOfRange),
        ),
        (
            GetParam { param: 99 },
            refused(99, 0, RefuseReason::UnknownParam),
        ),
        // Mode changes only while disarmed...
        (Arm, None),
        (
            SetParam { param: 5, value: 1 },
            refused(5, 1, RefuseReason::NotWhileArmed),
        ),
        // ...and the refused value changed nothing.
        (GetParam { param: 5 }, value(5, 0)),
    ];
    for (k, (request, answer)) in exchange.into_iter().enumerate() {
        let r = step(&mut ctl, &[request], (k as u64 + 1) * PERIOD);
        assert_eq!(r.first().cloned(), answer, "{request:?}");
    }
}

#[test]
fn the_protocol_parameter_table_gives_exactly_the_ranges_the_controller_accepts() {
    use autoscope_protocol::console::{ControllerMessage, RefuseReason};
    use autoscope_protocol::params::PARAMS;
    let set = |ctl: &mut Controller<'_, Pcg32>, now: &mut u64, param: u16, value: i32| {
        *now += PERIOD;
        let out = ctl.step(
            *now,
            &Inputs {
                console: &[ConsoleCommand::SetParam { param, value }],
                ..Inputs::default()
            },
        );
        out.console_replies[0]
    };
    for p in PARAMS {
        for (value, accepted) in [
            (p.min - 1, false),
            (p.min, true),
            (p.max, true),
            (p.max + 1, false),
        ] {
            // A fresh, disarmed controller whose speeds leave each other the whole range.
            let cfg = config(ViewMode::Attractor);
            let mem = leak_memory(&cfg);
            let mut ctl = Controller::new(cfg, mem, Pcg32::new(1, 1)).unwrap();
            let mut now = 0;
            set(&mut ctl, &mut now, 4, 1000);
            set(&mut ctl, &mut now, 3, 1);
            let reply = set(&mut ctl, &mut now, p.id, value);
            let want = if accepted {
                ControllerMessage::ParamValue { param: p.id, value }
            } else {
                ControllerMessage::ParamRefused {
                    param: p.id,
                    value,
                    reason: RefuseReason::OutOfRange,
                }
            };
            assert_eq!(reply, want, "{} = {value}", p.name);
        }
        // And the ones marked so change only while disarmed.
        let cfg = config(ViewMode::Attractor);
        let mem = leak_memory(&cfg);
        let mut ctl = Controller::new(cfg, mem, Pcg32::new(1, 1)).unwrap();
        let mut now = PERIOD;
        ctl.step(
            now,
            &Inputs {
                console: &[ConsoleCommand::Arm],
                ..Inputs::default()
            },
        );
        let armed = set(&mut ctl, &mut now, p.id, p.min);
        let refused = matches!(
            armed,
            ControllerMessage::ParamRefused {
                reason: RefuseReason::NotWhileArmed,
                ..
            }
        );
        assert_eq!(
            refused, p.disarmed_only,
            "{} while armed: {armed:?}",
            p.name
        );
    }
}

/// The tips a controller measures over `n` frames of a still tool, each frame passed through
/// `prepare` (left, right) before the controller sees it.
fn tips_of(
    mut ctl: Controller<'static, Pcg32>,
    n: usize,
    tool: &Tool,
    prepare: impl Fn(Vec<u8>, Vec<u8>) -> (Vec<u8>, Vec<u8>),
) -> Vec<Option<[f32; 3]>> {
    (0..n)
        .map(|i| {
            let now = (i as u64 + 1) * PERIOD;
            let (l, r) = render(Some(tool), i);
            let (l, r) = prepare(l, r);
            let left = Rgb8View::packed(&l, W, H).unwrap();
            let right = Rgb8View::packed(&r, W, H).unwrap();
            ctl.step(
                now,
                &Inputs {
                    frame: Some(stereo_frame(i as u32, now, left, right)),
                    console: &[ConsoleCommand::Heartbeat],
                    ..Inputs::default()
                },
            )
            .tip
        })
        .collect()
}

#[test]
fn a_calibrated_controller_rectifies_every_frame_before_it_measures() {
    use autoscope_firmware::calib::StereoCalibration;
    use autoscope_firmware::heap::leak_rectifier;
    use autoscope_firmware::rectify::RemapTable;
    // The shared rig (640 x 480, k1 = -0.27): a tool near a corner moves by pixels when
    // rectified.
    let cal = StereoCalibration::parse(
        include_str!("../../data/calib-chessboard/stereo_calibration.yml"),
        None,
    )
    .unwrap();
    let rect = cal.rectify(-1.0);
    let tool = Tool {
        tip: [150.0, 390.0],
        disp: 24.0,
    };
    let cfg = config(ViewMode::Attractor);
    let build = |rectify: bool| {
        let mut mem = leak_memory(&cfg);
        if rectify {
            mem.rectify = Some(leak_rectifier(&cfg, cal.remap_tables(&rect)));
        }
        Controller::new(cfg.clone(), mem, Pcg32::new(3, 0xda3e_39cb_94b9_5bdb)).unwrap()
    };
    let [tl, tr] = cal.remap_tables(&rect);
    let by_hand = |l: Vec<u8>, r: Vec<u8>| {
        let mut out = (vec![0u8; W * H * 3], vec![0u8; W * H * 3]);
        for (raw, table, o) in [(&l, &tl, &mut out.0), (&r, &tr, &mut out.1)] {
            let view = Rgb8View::packed(raw, W, H).unwrap();
            RemapTable::new(table, W, H)
                .unwrap()
                .apply(&view, o)
                .unwrap();
        }
        out
    };
    let inside = tips_of(build(true), 6, &tool, |l, r| (l, r));
    let outside = tips_of(build(false), 6, &tool, by_hand);
    let raw = tips_of(build(false), 6, &tool, |l, r| (l, r));
    assert!(inside.iter().all(Option::is_some), "{inside:?}");
    // Rectified inside the controller = rectified before it, bit for bit.
    assert_eq!(inside, outside);
    // And the rectification matters here: the raw views put the tip elsewhere.
    let (a, b) = (inside[5].unwrap(), raw[5].unwrap());
    let moved = ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2)).sqrt();
    assert!(moved > 3.0, "rectified {a:?} vs raw {b:?}");
}

/// The robot was moving in cycle `from - 1`, and from cycle `from` on there is no tip and no
/// motion command.
fn moving_then_still_from(outs: &[Outputs], from: usize) {
    assert!(
        outs[from - 1].robot.command().is_motion(),
        "{:?}",
        outs[from - 1].robot.command()
    );
    for (i, o) in outs.iter().enumerate().skip(from) {
        assert!(o.tip.is_none(), "cycle {i}: tip {:?}", o.tip);
        assert!(
            !o.robot.command().is_motion(),
            "cycle {i}: {:?}",
            o.robot.command()
        );
    }
}

#[test]
fn a_tip_beyond_the_image_border_moves_nothing_while_its_marker_is_in_view() {
    // The tip right of and below the centre (the robot follows), then down past the bottom
    // border by 20 px: the marker's upper 40 px and the shaft stay in view, its distal end is
    // cut. Where the view ends is not where the tip is: no tip, no motion.
    let below = H as f32 + 20.0;
    let outs = run(4, ViewMode::Attractor, 16, |i| {
        tool_at(520.0, if i < 11 { 260.0 } else { below }, 32.0)
    });
    moving_then_still_from(&outs, 11);
}

#[test]
fn a_marker_nearer_than_the_disparity_range_moves_nothing() {
    // The tip right of the centre at disparity 32 (the robot follows), then at 90: nearer
    // than the 64 disparities searched cover. No census match can be right there, and the
    // dense map sees the tissue behind: no depth to be had, so no tip and no motion.
    let outs = run(5, ViewMode::Attractor, 16, |i| {
        tool_at(520.0, 260.0, if i < 11 { 32.0 } else { 90.0 })
    });
    moving_then_still_from(&outs, 11);
}

#[test]
fn the_status_report_counts_the_events_a_cycle_could_not_report() {
    use autoscope_firmware::safety::MAX_EVENTS;
    use autoscope_protocol::MessageType;
    use autoscope_protocol::console::ControllerMessage;
    use autoscope_protocol::robot::NackReason;
    let cfg = config(ViewMode::Attractor);
    let mem = leak_memory(&cfg);
    let mut ctl = Controller::new(cfg, mem, Pcg32::new(1, 1)).unwrap();
    let status = |out: &Outputs| {
        out.console_replies.iter().find_map(|m| match m {
            ControllerMessage::Status(s) => Some(*s),
            _ => None,
        })
    };
    let out = ctl.step(
        PERIOD,
        &Inputs {
            console: &[ConsoleCommand::StatusRequest],
            ..Inputs::default()
        },
    );
    assert_eq!(status(&out).map(|s| s.events_dropped), Some(0));
    // More NACKs (one event each) in one cycle than a cycle reports.
    let nacks: Vec<Reply> = (0..(MAX_EVENTS as u16 + 3))
        .map(|i| Reply::Nack {
            seq: i,
            acked: MessageType::Heartbeat,
            reason: NackReason::InvalidParameter,
        })
        .collect();
    let out = ctl.step(
        2 * PERIOD,
        &Inputs {
            robot: &nacks,
            console: &[ConsoleCommand::StatusRequest],
            ..Inputs::default()
        },
    );
    assert_eq!(out.events.len(), MAX_EVENTS);
    let s = status(&out).expect("the status request is answered");
    assert!(s.events_dropped >= 3, "{s:?}");
    assert_eq!(s.events_dropped, ctl.events_dropped());
}
