//! The emulated robot's tests: motion, limits, replies and faults.

use super::*;
use autoscope_protocol::robot::Reply;

fn frame(cmd: Command, seq: u16) -> Vec<u8> {
    let mut b = [0u8; MAX_WIRE_LEN];
    let n = encode(&Message::RobotCommand(cmd), seq, &mut b).unwrap();
    b[..n].to_vec()
}

fn replies(bytes: &[u8]) -> Vec<Reply> {
    let mut dec = FrameDecoder::<CONTROL_LINK_ENCODED_LEN>::new();
    let mut out = Vec::new();
    dec.for_each_frame(bytes, |f| {
        if let Ok(frame) = f
            && let Ok(Message::RobotReply(r)) = Message::parse(&frame)
        {
            out.push(r);
        }
    });
    out
}

fn limits() -> Limits {
    Limits {
        pan_mdeg: (-10_000, 10_000),
        tilt_mdeg: (-8_000, 8_000),
        insertion_um: (50_000, 90_000),
    }
}

/// Runs `ms` milliseconds, sending `cmd` every `every_ms` (0 = never).
fn run(r: &mut RobotEmulator, t0: u64, ms: u64, cmd: Option<Command>, every_ms: u64) -> u64 {
    let mut t = t0;
    for k in 0..ms {
        if let Some(c) = cmd
            && every_ms > 0
            && k % every_ms == 0
        {
            r.receive(t, &frame(c, k as u16));
        }
        t += 1000;
        r.step(t, 1000);
    }
    t
}

#[test]
fn refuses_motion_before_set_limit_then_moves_right() {
    let mut r = RobotEmulator::new(RobotConfig::default());
    let mv = Command::Move {
        direction: Direction::Right,
        speed: 1000,
    };
    r.receive(0, &frame(mv, 1));
    let mut out = Vec::new();
    r.poll_tx(10_000, &mut out);
    let rep = replies(&out);
    assert_eq!(rep.len(), 2);
    assert!(matches!(
        rep[0],
        Reply::Nack {
            seq: 1,
            reason: NackReason::NoLimits,
            ..
        }
    ));
    match rep[1] {
        Reply::Status(s) => assert!(s.faults.contains(RobotFaults::NO_LIMITS)),
        _ => panic!("expected STATUS"),
    }
    r.receive(0, &frame(Command::SetLimit(limits()), 2));
    let t = run(&mut r, 0, 1000, Some(mv), 30);
    // Accelerates at 80 deg/s^2 to 20 deg/s: after 1 s pan = 20 - 20^2/(2*80) = 17.5 deg,
    // but the range ends at 10 deg: it stands there, exactly.
    assert_eq!(r.status().pan_mdeg, 10_000);
    assert!(r.is_still());
    assert!(r.limit_flags().contains(LimitFlags::PAN_MAX));
    // A further move right is refused with LimitReached; a move left is accepted.
    r.receive(t, &frame(mv, 100));
    r.receive(
        t,
        &frame(
            Command::Move {
                direction: Direction::Left,
                speed: 500,
            },
            101,
        ),
    );
    let mut out = Vec::new();
    r.poll_tx(t + 10_000, &mut out);
    let rep = replies(&out);
    assert!(rep.iter().any(|x| matches!(
        x,
        Reply::Nack {
            seq: 100,
            reason: NackReason::LimitReached,
            ..
        }
    )));
    assert!(rep.iter().any(|x| matches!(x, Reply::Ack { seq: 101, .. })));
}

#[test]
fn speed_and_acceleration_limits() {
    let mut r = RobotEmulator::new(RobotConfig::default());
    r.receive(0, &frame(Command::SetLimit(limits()), 0));
    let up = Command::Move {
        direction: Direction::Up,
        speed: 500,
    };
    // 0.1 s at 80 deg/s^2 reaches 8 deg/s; speed 500 caps at 10 deg/s.
    run(&mut r, 0, 100, Some(up), 30);
    assert!(
        (r.velocity()[TILT] - 8.0).abs() < 1e-9,
        "{:?}",
        r.velocity()
    );
    run(&mut r, 100_000, 200, Some(up), 30);
    assert!((r.velocity()[TILT] - 10.0).abs() < 1e-9);
    assert_eq!(r.velocity()[PAN], 0.0);
    // The limit of tilt is never exceeded over a long push.
    let mut max_tilt = f64::MIN;
    let mut t = 300_000;
    for _ in 0..2000 {
        t = run(&mut r, t, 1, Some(up), 1);
        max_tilt = max_tilt.max(r.pose()[TILT]);
    }
    assert!(max_tilt <= 8.0, "{max_tilt}");
    assert_eq!(r.status().tilt_mdeg, 8_000);
}

#[test]
fn watchdog_stands_still_within_100_ms_of_silence() {
    let mut r = RobotEmulator::new(RobotConfig::default());
    r.receive(0, &frame(Command::SetLimit(limits()), 0));
    let fwd = Command::Move {
        direction: Direction::Forward,
        speed: 1000,
    };
    let mut t = run(&mut r, 0, 500, Some(fwd), 33);
    // Last frame at 495 ms (k = 495); keep stepping silently.
    assert!(!r.is_still());
    let last_frame = 495_000;
    let mut still_at = None;
    while t < 1_000_000 {
        t = run(&mut r, t, 1, None, 0);
        if r.is_still() && still_at.is_none() {
            still_at = Some(t);
        }
    }
    let still_at = still_at.expect("stopped");
    assert!(still_at - last_frame <= 100_000, "{still_at}");
    assert!(still_at - last_frame >= 80_000, "{still_at}");
    assert!(r.faults().contains(RobotFaults::WATCHDOG));
    // A new move does not clear it: the controller must take note with a STOP.
    r.receive(t, &frame(fwd, 999));
    assert!(r.faults().contains(RobotFaults::WATCHDOG));
    r.receive(t, &frame(Command::Stop, 1000));
    assert!(!r.faults().contains(RobotFaults::WATCHDOG));
}

#[test]
fn stop_uses_the_stop_deceleration_and_replies_after_latency() {
    let cfg = RobotConfig {
        reply_latency_us: 5_000,
        ..RobotConfig::default()
    };
    let mut r = RobotEmulator::new(cfg);
    r.receive(0, &frame(Command::SetLimit(limits()), 0));
    let t = run(
        &mut r,
        0,
        400,
        Some(Command::Move {
            direction: Direction::Left,
            speed: 1000,
        }),
        30,
    );
    let v = r.velocity()[PAN].abs();
    assert!(v > 19.0);
    let mut out = Vec::new();
    r.poll_tx(t + 10_000, &mut out);
    r.receive(t, &frame(Command::Stop, 7));
    let mut out = Vec::new();
    r.poll_tx(t + 4_999, &mut out);
    assert!(out.is_empty(), "reply before its latency");
    r.poll_tx(t + 5_000, &mut out);
    let rep = replies(&out);
    assert!(matches!(
        rep[0],
        Reply::Ack {
            seq: 7,
            acked: MessageType::StopManipulation
        }
    ));
    assert!(matches!(rep[1], Reply::Status(_)));
    // 20 deg/s at 1500 deg/s^2: still within 14 ms.
    let t2 = run(&mut r, t, 14, None, 0);
    assert!(r.is_still(), "{:?} at {t2}", r.velocity());
}

#[test]
fn corrupted_bytes_raise_link_fault_and_status_request_answers() {
    let mut r = RobotEmulator::new(RobotConfig::default());
    let mut f = frame(Command::Heartbeat, 3);
    f[2] ^= 0x40;
    r.receive(0, &f);
    assert_eq!(r.decode_errors(), 1);
    r.receive(0, &frame(Command::StatusRequest, 4));
    let mut out = Vec::new();
    r.poll_tx(1_000_000, &mut out);
    let rep = replies(&out);
    assert_eq!(rep.len(), 1);
    match rep[0] {
        Reply::Status(s) => {
            assert!(s.faults.contains(RobotFaults::LINK));
            assert_eq!(s.insertion_um, 70_000);
        }
        _ => panic!(),
    }
}
