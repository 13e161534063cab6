//! The robot bridge kit's tests.

use super::*;
use crate::robot::Direction::*;

type Toy = VelocityHolder;

fn bridge() -> RobotBridge<Toy> {
    RobotBridge::new(VelocityHolder::at([0, 0, 50_000]), BridgeConfig::default())
}

fn step(b: &mut RobotBridge<Toy>) {
    b.backend_mut().step();
}

#[test]
fn the_velocity_holder_moves_each_axis_its_way_and_records_limits_and_stops() {
    let mut h = VelocityHolder::at([0, 0, 50_000]);
    for (d, delta) in [
        (Left, [-30, 0, 0]),
        (Right, [30, 0, 0]),
        (Up, [0, 30, 0]),
        (Down, [0, -30, 0]),
        (Forward, [0, 0, 30]),
        (Back, [0, 0, -30]),
    ] {
        let before = h.pose;
        h.drive(d, 300);
        assert!(h.status().moving);
        h.step();
        let moved: [i32; 3] = core::array::from_fn(|i| h.pose[i] - before[i]);
        assert_eq!(moved, delta, "{d:?}");
    }
    h.hold();
    assert!(!h.status().moving);
    h.stop();
    assert_eq!(h.stops, 1);
    let l = Limits {
        pan_mdeg: (-1, 1),
        tilt_mdeg: (-2, 2),
        insertion_um: (3, 4),
    };
    h.set_limits(l);
    assert_eq!(h.limits, Some(l));
}

fn send(b: &mut RobotBridge<Toy>, now: u64, cmd: Command, seq: u16) -> [Option<Reply>; 2] {
    let mut wire = [0u8; 64];
    let n = encode(&Message::RobotCommand(cmd), seq, &mut wire).unwrap();
    let mut out = [None; 2];
    let mut k = 0;
    b.receive(now, &wire[..n], &mut |bytes| {
        FrameDecoder::<CONTROL_LINK_ENCODED_LEN>::new().for_each_frame(bytes, |f| {
            if let Ok(f) = f
                && let Ok(Message::RobotReply(r)) = Message::parse(&f)
            {
                out[k] = Some(r);
                k += 1;
            }
        });
    });
    out
}

fn range() -> Limits {
    Limits {
        pan_mdeg: (-1000, 100),
        tilt_mdeg: (-1000, 1000),
        insertion_um: (0, 100_000),
    }
}

#[test]
fn every_frame_is_answered_with_its_seq_and_a_status() {
    let mut b = bridge();
    let [a, s] = send(&mut b, 0, Command::Heartbeat, 7);
    assert_eq!(
        a,
        Some(Reply::Ack {
            seq: 7,
            acked: MessageType::Heartbeat
        })
    );
    let Some(Reply::Status(s)) = s else {
        panic!("no status: {s:?}")
    };
    assert!(s.faults.contains(RobotFaults::NO_LIMITS));
    let [a, b2] = send(&mut b, 1, Command::StatusRequest, 8);
    assert!(matches!(a, Some(Reply::Status(_))) && b2.is_none());
}

#[test]
fn moves_need_limits_and_stop_at_a_reached_end() {
    let mut b = bridge();
    let mv = Command::Move {
        direction: Right,
        speed: 500,
    };
    let [a, _] = send(&mut b, 0, mv, 1);
    assert!(matches!(
        a,
        Some(Reply::Nack {
            reason: NackReason::NoLimits,
            ..
        })
    ));
    send(&mut b, 1, Command::SetLimit(range()), 2);
    let [a, _] = send(&mut b, 1, mv, 3);
    assert!(matches!(a, Some(Reply::Ack { .. })), "{a:?}");
    let mut refused = false;
    for i in 0..10u16 {
        let [a, _] = send(&mut b, 2 + u64::from(i), mv, 3 + i);
        for _ in 0..10 {
            step(&mut b);
            b.tick(2 + u64::from(i));
        }
        refused |= matches!(
            a,
            Some(Reply::Nack {
                reason: NackReason::LimitReached,
                ..
            })
        );
    }
    assert!(refused, "never refused the move into the reached end");
    let pan = b.backend().pose[0];
    assert!((100..=150).contains(&pan), "stopped at the end: {pan}");
}

fn status_of(r: [Option<Reply>; 2]) -> Status {
    match r {
        [_, Some(Reply::Status(s))] | [Some(Reply::Status(s)), None] => s,
        other => panic!("no status: {other:?}"),
    }
}

fn mv(direction: Direction) -> Command {
    Command::Move {
        direction,
        speed: 500,
    }
}

#[test]
fn both_ends_of_every_axis_are_reported_and_refused() {
    let mut b = bridge();
    send(&mut b, 0, Command::SetLimit(range()), 1);
    assert_eq!(b.limits(), Some(range()));
    // In the middle: every direction accepted, no end reached.
    let s = status_of(send(&mut b, 1, Command::StatusRequest, 2));
    assert!(s.limits_reached.is_empty(), "{s:?}");
    for (i, (pose, d, flag)) in [
        ([-1000, 0, 50_000], Left, LimitFlags::PAN_MIN),
        ([100, 0, 50_000], Right, LimitFlags::PAN_MAX),
        ([0, -1000, 50_000], Down, LimitFlags::TILT_MIN),
        ([0, 1000, 50_000], Up, LimitFlags::TILT_MAX),
        ([0, 0, 0], Back, LimitFlags::INSERTION_MIN),
        ([0, 0, 100_000], Forward, LimitFlags::INSERTION_MAX),
    ]
    .into_iter()
    .enumerate()
    {
        let seq = 10 + 2 * i as u16;
        b.backend_mut().pose = pose;
        b.backend_mut().velocity = [0; 3];
        // Driving the opposite way first: the refusal must bring it to rest.
        let [a, _] = send(&mut b, 2, mv(d.opposite()), seq);
        assert!(matches!(a, Some(Reply::Ack { .. })), "{d:?}: {a:?}");
        assert_ne!(b.backend().velocity, [0; 3]);
        let [a, s] = send(&mut b, 2, mv(d), seq + 1);
        assert!(
            matches!(
                a,
                Some(Reply::Nack {
                    reason: NackReason::LimitReached,
                    ..
                })
            ),
            "{d:?}: {a:?}"
        );
        assert_eq!(b.backend().velocity, [0; 3], "{d:?}: a refused move holds");
        let Some(Reply::Status(s)) = s else { panic!() };
        assert_eq!(s.limits_reached, flag, "{d:?}");
    }
    assert_eq!(b.stats.refused, 6);
}

#[test]
fn the_holders_own_faults_pass_and_only_those() {
    let mut b = bridge();
    send(&mut b, 0, Command::SetLimit(range()), 1);
    let s = status_of(send(&mut b, 1, Command::StatusRequest, 2));
    assert_eq!(s.faults, RobotFaults::empty());
    // A backend reporting link-level bits of its own does not set them: the bridge owns
    // WATCHDOG, NO_LIMITS and LINK.
    b.backend_mut().faults = RobotFaults::DRIVE | RobotFaults::WATCHDOG | RobotFaults::LINK;
    let s = status_of(send(&mut b, 2, Command::StatusRequest, 3));
    assert_eq!(s.faults, RobotFaults::DRIVE);
    b.backend_mut().faults = RobotFaults::ESTOP | RobotFaults::JOINT_LIMIT;
    let s = status_of(send(&mut b, 3, Command::StatusRequest, 4));
    assert_eq!(s.faults, RobotFaults::ESTOP | RobotFaults::JOINT_LIMIT);
}

#[test]
fn a_holder_moving_by_itself_is_stopped_on_silence_too() {
    let mut b = bridge();
    send(&mut b, 0, Command::SetLimit(range()), 1);
    send(&mut b, 0, Command::Heartbeat, 2);
    // Not commanded, but moving (still braking, or drifting).
    b.backend_mut().velocity = [0, 5, 0];
    b.tick(79_000);
    assert_eq!(b.backend().stops, 0);
    b.tick(80_000);
    assert_eq!(b.backend().stops, 1);
    // Once per silence.
    b.tick(90_000);
    assert_eq!(b.backend().stops, 1);
}

#[test]
fn silence_stops_the_holder_and_reports_watchdog() {
    let mut b = bridge();
    send(&mut b, 0, Command::SetLimit(range()), 1);
    send(
        &mut b,
        0,
        Command::Move {
            direction: Left,
            speed: 100,
        },
        2,
    );
    b.tick(79_000);
    assert_eq!(b.backend().stops, 0);
    b.tick(80_000);
    assert_eq!(b.backend().stops, 1);
    let [s, _] = send(&mut b, 90_000, Command::StatusRequest, 3);
    let Some(Reply::Status(s)) = s else { panic!() };
    assert!(s.faults.contains(RobotFaults::WATCHDOG) && !s.moving);
    // STOP clears it.
    let [_, s] = send(&mut b, 91_000, Command::Stop, 4);
    let Some(Reply::Status(s)) = s else { panic!() };
    assert!(!s.faults.contains(RobotFaults::WATCHDOG));
}

#[test]
fn garbage_is_counted_reported_once_and_survived() {
    let mut b = bridge();
    let mut answered = 0;
    b.receive(0, &[0x55; 40], &mut |_| answered += 1);
    b.receive(0, &[0x00, 0x13, 0x37, 0x00], &mut |_| answered += 1);
    assert_eq!(answered, 0);
    assert!(b.stats.decode_errors > 0);
    let [_, s] = send(&mut b, 1, Command::Heartbeat, 1);
    let Some(Reply::Status(s)) = s else { panic!() };
    assert!(s.faults.contains(RobotFaults::LINK));
    let [_, s] = send(&mut b, 2, Command::Heartbeat, 2);
    let Some(Reply::Status(s)) = s else { panic!() };
    assert!(!s.faults.contains(RobotFaults::LINK));
}
