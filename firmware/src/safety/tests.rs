//! The supervisor against a scripted robot and console.

use super::*;
use autoscope_protocol::MessageType;
use autoscope_protocol::robot::Direction::*;
use autoscope_protocol::robot::{NackReason, Reply, RobotFaults};

/// A fake clock, a supervisor and a well-behaved robot that answers every frame with an
/// ACK and a STATUS, and a console that sends a heartbeat every cycle.
struct Rig {
    now: u64,
    sup: Supervisor,
    replies: heapless::Vec<Reply, 4>,
    status: Status,
    robot_online: bool,
    /// The robot acknowledges STOP (a broken one does not).
    acks_stop: bool,
    /// Added to the sequence number an ACK names (a broken robot's is not 0).
    ack_seq_offset: u16,
    /// The type every ACK names, instead of the acknowledged frame's (a broken robot).
    ack_type: Option<MessageType>,
    /// The robot sends STATUS with its replies (a broken one does not).
    sends_status: bool,
    console_online: bool,
    sent: heapless::Vec<Command, 1024>,
}

const PERIOD: u64 = 33_333;

impl Rig {
    fn new() -> Self {
        Self::with(SafetyConfig::default())
    }

    /// A rig with the default configuration, armed and tracking.
    fn tracking() -> Self {
        let mut r = Self::new();
        r.armed_and_tracking();
        r
    }

    /// Asserts that `cycles` cycles asking to move toward `direction` (with the tip valid or
    /// not) move nothing.
    #[track_caller]
    fn stays_still(&mut self, cycles: usize, tip_valid: bool, direction: Direction) {
        for i in 0..cycles {
            let out = self.cycle(&[], tip_valid, mv(direction));
            assert!(!moving(&out), "moved at cycle {i}: {:?}", cmd(&out));
        }
    }

    fn with(config: SafetyConfig) -> Self {
        Self {
            now: 0,
            sup: Supervisor::new(config),
            replies: heapless::Vec::new(),
            status: Status::standing(80_000),
            robot_online: true,
            acks_stop: true,
            ack_seq_offset: 0,
            ack_type: None,
            sends_status: true,
            console_online: true,
            sent: heapless::Vec::new(),
        }
    }

    fn cycle(
        &mut self,
        console: &[ConsoleCommand],
        tip_valid: bool,
        request: Decision,
    ) -> SupervisorOutput {
        self.cycle_full(console, tip_valid, tip_valid, request, Some(5_000))
    }

    fn cycle_with_age(
        &mut self,
        console: &[ConsoleCommand],
        tip_valid: bool,
        request: Decision,
        frame_age_us: Option<u64>,
    ) -> SupervisorOutput {
        self.cycle_full(console, tip_valid, tip_valid, request, frame_age_us)
    }

    fn cycle_full(
        &mut self,
        console: &[ConsoleCommand],
        tip_valid: bool,
        tip_consistent: bool,
        request: Decision,
        frame_age_us: Option<u64>,
    ) -> SupervisorOutput {
        self.now += PERIOD;
        let replies = core::mem::take(&mut self.replies);
        let mut cmds = heapless::Vec::<ConsoleCommand, 8>::new();
        let _ = cmds.extend_from_slice(console);
        if self.console_online && cmds.is_empty() {
            let _ = cmds.push(ConsoleCommand::Heartbeat);
        }
        let out = self.sup.step(&SupervisorInputs {
            poll: PollInputs {
                now_us: self.now,
                console: &cmds,
                robot: &replies,
                horizon_us: PERIOD,
            },
            frame_age_us,
            new_frame: true,
            tip_valid,
            tip_consistent,
            request,
        });
        self.answer(out.robot);
        out
    }

    fn answer(&mut self, sent: SupervisedCommand) {
        let cmd = sent.command();
        let _ = self.sent.push(cmd);
        if self.robot_online {
            if cmd != Command::Stop || self.acks_stop {
                let _ = self.replies.push(Reply::Ack {
                    seq: sent.seq().wrapping_add(self.ack_seq_offset),
                    acked: self.ack_type.unwrap_or(cmd.msg_type()),
                });
            }
            if self.sends_status {
                let _ = self.replies.push(Reply::Status(self.status));
            }
        }
    }

    /// Arms and tracks until the supervisor reaches Tracking.
    fn armed_and_tracking(&mut self) {
        self.cycle(&[ConsoleCommand::Arm], true, Decision::Stop);
        for _ in 0..10 {
            self.cycle(&[], true, Decision::Stop);
        }
        assert_eq!(self.sup.state(), SupervisorState::Tracking);
    }

    /// The robot's next answer is a NACK of `acked` for `reason` (queued replies dropped).
    fn nack_next(&mut self, acked: MessageType, reason: NackReason) {
        self.replies.clear();
        let _ = self.replies.push(Reply::Nack {
            seq: 0,
            acked,
            reason,
        });
    }

    /// Whether a move toward `direction` gets through within three cycles of asking for it.
    fn moves_within_three(&mut self, direction: Direction) -> bool {
        (0..3).any(|_| moves_toward(&self.cycle(&[], true, mv(direction)), direction))
    }
}

fn mv(direction: Direction) -> Decision {
    Decision::Move {
        direction,
        speed: 300,
    }
}

fn has(out: &SupervisorOutput, code: EventCode) -> bool {
    out.events.iter().any(|e| e.code == code)
}

fn cmd(out: &SupervisorOutput) -> Command {
    out.robot.command()
}

/// Whether the supervisor let a move in `direction` through.
fn moves_toward(out: &SupervisorOutput, direction: Direction) -> bool {
    matches!(cmd(out), Command::Move { direction: d, .. } if d == direction)
}

fn moving(out: &SupervisorOutput) -> bool {
    out.robot.command().is_motion()
}

#[test]
fn starts_disarmed_and_stops_the_robot_first() {
    let mut r = Rig::new();
    let out = r.cycle(&[], true, mv(Left));
    assert_eq!(out.state, SupervisorState::Disarmed);
    assert_eq!(cmd(&out), Command::Stop);
    // Acked: heartbeats from then on, never a move while disarmed.
    for _ in 0..20 {
        let out = r.cycle(&[], true, mv(Left));
        assert_eq!(cmd(&out), Command::Heartbeat);
    }
}

#[test]
fn arming_sends_set_limit_until_acked_then_tracks_after_n_frames() {
    let mut r = Rig::new();
    // The start-up STOP is acknowledged first.
    assert_eq!(cmd(&r.cycle(&[], true, mv(Left))), Command::Stop);
    let out = r.cycle(&[ConsoleCommand::Arm], true, mv(Left));
    assert!(has(&out, EventCode::Armed));
    assert_eq!(out.state, SupervisorState::ArmedIdle);
    assert_eq!(cmd(&out), Command::SetLimit(SafetyConfig::default().limits));
    // The arm cycle is the first of N = 5 consistent frames before tracking; a move
    // goes out exactly in the cycles that are Tracking.
    let mut tracking_cycles = 0;
    for i in 0..7 {
        let out = r.cycle(&[], true, mv(Left));
        let tracking = out.state == SupervisorState::Tracking;
        assert_eq!(moving(&out), tracking, "cycle {i}");
        assert_eq!(tracking, i >= 3, "cycle {i}: {:?}", out.state);
        tracking_cycles += usize::from(tracking);
    }
    assert_eq!(tracking_cycles, 4);
}

#[test]
fn set_limit_not_acked_is_a_fault() {
    let mut r = Rig::new();
    r.robot_online = false;
    r.cycle(&[ConsoleCommand::Arm], true, Decision::Stop);
    let mut out = r.cycle(&[], true, Decision::Stop);
    for _ in 0..20 {
        out = r.cycle(&[], true, mv(Up));
    }
    assert_eq!(out.state, SupervisorState::Fault);
    assert!(
        r.sup.faults().contains(ControllerFaults::ROBOT_TIMEOUT)
            || r.sup.faults().contains(ControllerFaults::LIMIT_NOT_ACKED)
    );
    assert!(!r.sent.iter().any(|c| c.is_motion()));
}

#[test]
fn track_loss_stops_holds_and_resumes_after_n_consistent_frames() {
    let mut r = Rig::tracking();
    r.cycle(&[], true, mv(Right));
    let out = r.cycle(&[], false, mv(Right));
    assert!(has(&out, EventCode::TrackLost));
    assert_eq!(out.state, SupervisorState::Holding);
    assert_eq!(cmd(&out), Command::Stop);
    assert!(out.halted);
    // Four good frames are not enough...
    for _ in 0..4 {
        let out = r.cycle(&[], true, mv(Right));
        assert_eq!(out.state, SupervisorState::Holding);
        assert!(!moving(&out));
    }
    // ...the fifth resumes.
    let out = r.cycle(&[], true, mv(Right));
    assert_eq!(out.state, SupervisorState::Tracking);
    assert!(has(&out, EventCode::TrackRegained));
    assert!(moving(&out));
}

#[test]
fn an_inconsistent_tip_holds_until_n_consistent_frames() {
    let mut r = Rig::tracking();
    r.cycle(&[], true, mv(Left));
    let out = r.cycle_full(&[], true, false, mv(Left), Some(5_000));
    assert_eq!(out.state, SupervisorState::Holding);
    assert!(!moving(&out));
    assert!(
        out.events
            .iter()
            .any(|e| e.code == EventCode::TrackLost && e.value == 1)
    );
    // The jump itself does not count; N = 5 fresh consistent frames after it do.
    for i in 0..4 {
        let out = r.cycle(&[], true, mv(Left));
        assert_eq!(out.state, SupervisorState::Holding, "frame {i}");
        assert!(!moving(&out), "frame {i}");
    }
    // Another jump in the middle of the count starts it again.
    let out = r.cycle_full(&[], true, false, mv(Left), Some(5_000));
    assert!(!moving(&out));
    for i in 0..4 {
        assert!(!moving(&r.cycle(&[], true, mv(Left))), "frame {i}");
    }
    let out = r.cycle(&[], true, mv(Left));
    assert_eq!(out.state, SupervisorState::Tracking);
    assert!(moving(&out));
}

#[test]
fn stop_is_repeated_until_acknowledged() {
    let mut r = Rig::tracking();
    r.cycle(&[], true, mv(Right));
    r.robot_online = false;
    r.cycle(&[], true, Decision::Stop);
    let out = r.cycle(&[], true, Decision::Stop);
    assert_eq!(cmd(&out), Command::Stop);
    let out = r.cycle(&[], true, Decision::Stop);
    assert_eq!(cmd(&out), Command::Stop);
    r.robot_online = true;
    r.cycle(&[], true, Decision::Stop);
    let out = r.cycle(&[], true, Decision::Stop);
    assert_eq!(cmd(&out), Command::Heartbeat);
}

#[test]
fn stale_frame_stops() {
    let mut r = Rig::tracking();
    r.cycle(&[], true, mv(Down));
    // Two periods old is still fine, three is not.
    let out = r.cycle_with_age(&[], true, mv(Down), Some(2 * PERIOD));
    assert!(moving(&out));
    let out = r.cycle_with_age(&[], true, mv(Down), Some(2 * PERIOD + 1));
    assert!(out.frame_stale);
    assert!(has(&out, EventCode::FrameStale));
    assert_eq!(cmd(&out), Command::Stop);
    let out = r.cycle_with_age(&[], true, mv(Down), None);
    assert!(!moving(&out));
}

#[test]
fn robot_silence_stops_and_faults_within_the_timeout() {
    let mut r = Rig::tracking();
    r.cycle(&[], true, mv(Down));
    // The replies to this cycle's move are the last ones the robot sends.
    let out = r.cycle(&[], true, mv(Down));
    assert!(moving(&out));
    let last_reply_at = r.now + PERIOD; // read at the next cycle
    r.robot_online = false;
    let mut stop_at = None;
    for _ in 0..10 {
        let out = r.cycle(&[], true, mv(Down));
        if out.state == SupervisorState::Fault && stop_at.is_none() {
            stop_at = Some(r.now);
            assert_eq!(cmd(&out), Command::Stop);
        }
        if stop_at.is_none() {
            assert!(moving(&out));
        }
    }
    // The check looks one period ahead: STOP goes out no later than the 100 ms timeout
    // after the last reply, and not earlier than a period before it.
    let after = stop_at.unwrap() - last_reply_at;
    assert!(after > 100_000 - PERIOD && after <= 100_000, "{after}");
    assert!(r.sup.faults().contains(ControllerFaults::ROBOT_TIMEOUT));
    // Latched: the robot coming back does not resume motion.
    r.robot_online = true;
    r.stays_still(10, true, Down);
    assert_eq!(r.sup.state(), SupervisorState::Fault);
}

#[test]
fn a_poll_sends_stop_at_once_when_motion_must_end() {
    let mut r = Rig::tracking();
    assert!(moving(&r.cycle(&[], true, mv(Left))));
    // Nothing new: no STOP.
    let poll = |sup: &mut Supervisor, now, console: &[ConsoleCommand]| {
        sup.poll(&PollInputs {
            now_us: now,
            console,
            robot: &[],
            horizon_us: 1_000,
        })
    };
    assert_eq!(poll(&mut r.sup, r.now + 1_000, &[]), None);
    // An e-stop between cycles: STOP right away, once, with a fresh sequence number.
    let stop = poll(&mut r.sup, r.now + 2_000, &[ConsoleCommand::EmergencyStop]).unwrap();
    assert_eq!(stop.command(), Command::Stop);
    assert_eq!(poll(&mut r.sup, r.now + 3_000, &[]), None);
    let out = r.cycle(&[], true, mv(Left));
    assert_eq!(cmd(&out), Command::Stop);
    assert_eq!(out.robot.seq(), stop.seq().wrapping_add(1));
    assert!(has(&out, EventCode::EmergencyStop));

    // Robot silence found by a poll between cycles.
    let mut r = Rig::tracking();
    assert!(moving(&r.cycle(&[], true, mv(Left))));
    let t0 = r.now;
    r.replies.clear();
    let mut stop_at = None;
    for k in 1..200u64 {
        if let Some(s) = poll(&mut r.sup, t0 + k * 1_000, &[]) {
            assert_eq!(s.command(), Command::Stop);
            stop_at = Some(k * 1_000);
            break;
        }
    }
    // The last reply was read at t0 (the cycle before): STOP 99..100 ms after it.
    let t = stop_at.expect("a poll sends STOP");
    assert!((99_000..=100_000).contains(&t), "{t}");
}

#[test]
fn emergency_stop_latches_until_rearmed() {
    let mut r = Rig::tracking();
    r.cycle(&[], true, mv(Left));
    let out = r.cycle(&[ConsoleCommand::EmergencyStop], true, mv(Left));
    assert_eq!(out.state, SupervisorState::EmergencyStopped);
    assert_eq!(cmd(&out), Command::Stop);
    assert!(has(&out, EventCode::EmergencyStop));
    for _ in 0..30 {
        let out = r.cycle(&[], true, mv(Left));
        assert!(!moving(&out));
        assert_eq!(out.state, SupervisorState::EmergencyStopped);
    }
    // DISARM does not clear it.
    let out = r.cycle(&[ConsoleCommand::Disarm], true, mv(Left));
    assert_eq!(out.state, SupervisorState::EmergencyStopped);
    assert!(!has(&out, EventCode::Disarmed));
    // Only ARM does.
    r.cycle(&[ConsoleCommand::Arm], true, mv(Left));
    for _ in 0..8 {
        r.cycle(&[], true, mv(Left));
    }
    assert_eq!(r.sup.state(), SupervisorState::Tracking);
}

#[test]
fn an_arm_with_an_emergency_stop_in_the_same_batch_does_not_cancel_it() {
    for batch in [
        [ConsoleCommand::EmergencyStop, ConsoleCommand::Arm],
        [ConsoleCommand::Arm, ConsoleCommand::EmergencyStop],
    ] {
        let mut r = Rig::tracking();
        r.cycle(&[], true, mv(Left));
        let out = r.cycle(&batch, true, mv(Left));
        assert_eq!(out.state, SupervisorState::EmergencyStopped, "{batch:?}");
        assert_eq!(cmd(&out), Command::Stop);
        r.stays_still(10, true, Left);
    }
}

#[test]
fn a_stop_never_acknowledged_is_a_fault() {
    let mut r = Rig::tracking();
    r.cycle(&[], true, mv(Left));
    r.acks_stop = false;
    let out = r.cycle(&[], false, mv(Left));
    assert_eq!(cmd(&out), Command::Stop);
    let start = r.now;
    let mut fault_at = None;
    for _ in 0..30 {
        // Good frames: only the missing acknowledgement keeps it from resuming.
        let out = r.cycle(&[], true, mv(Left));
        assert!(!moving(&out));
        if has(&out, EventCode::StopNotAcknowledged) {
            fault_at.get_or_insert(r.now - start);
        }
    }
    let t = fault_at.expect("a fault");
    assert!((500_000..500_000 + 2 * PERIOD).contains(&t), "{t}");
    assert_eq!(r.sup.state(), SupervisorState::Fault);
    assert!(r.sup.faults().contains(ControllerFaults::STOP_NOT_ACKED));
    // ARM gives the stop a fresh timeout; it faults again, explicitly, never moving.
    r.cycle(&[ConsoleCommand::Arm], true, mv(Left));
    let mut again = false;
    for _ in 0..30 {
        let out = r.cycle(&[], true, mv(Left));
        assert!(!moving(&out));
        again |= has(&out, EventCode::StopNotAcknowledged);
    }
    assert!(again);
    assert_eq!(r.sup.state(), SupervisorState::Fault);
}

#[test]
fn stale_frames_never_count_towards_resuming() {
    let mut r = Rig::tracking();
    r.cycle(&[], false, mv(Left));
    for _ in 0..10 {
        let out = r.cycle_with_age(&[], true, mv(Left), Some(3 * PERIOD));
        assert!(!moving(&out));
    }
    r.stays_still(4, true, Left);
    assert!(moving(&r.cycle(&[], true, mv(Left))));
}

#[test]
fn maximum_continuous_move_time_is_a_latched_hold() {
    let mut r = Rig::tracking();
    // Changing direction every cycle does not restart the clock.
    let mut stopped_at = None;
    for i in 0..200u64 {
        let d = if i % 2 == 0 { Up } else { Left };
        let out = r.cycle(&[], true, mv(d));
        if !moving(&out) {
            stopped_at = Some(i * PERIOD);
            assert!(has(&out, EventCode::MaxMoveTime));
            assert_eq!(out.state, SupervisorState::Holding);
            break;
        }
    }
    let t = stopped_at.expect("forced stop");
    assert!((4_000_000..4_000_000 + 2 * PERIOD).contains(&t), "{t}");
    // The same request on the next cycles is not a new move: N fresh frames first.
    for i in 0..4 {
        let out = r.cycle(&[], true, mv(Up));
        assert!(!moving(&out), "cycle {i} after the trip");
    }
    let out = r.cycle(&[], true, mv(Up));
    assert!(moving(&out));
    // A pause shorter than the rest time does not restart the clock either.
    let mut r = Rig::tracking();
    let mut moved_us = 0;
    for i in 0..300u64 {
        let req = if i % 6 == 5 { Decision::Stop } else { mv(Up) };
        let out = r.cycle(&[], true, req);
        if moving(&out) {
            moved_us = i * PERIOD;
        }
        if has(&out, EventCode::MaxMoveTime) {
            break;
        }
    }
    assert!(moved_us <= 4_000_000 + 2 * PERIOD, "{moved_us}");
    assert!(moved_us >= 4_000_000 - 2 * PERIOD, "{moved_us}");
}

#[test]
fn a_rest_ends_the_motion_episode() {
    let mut r = Rig::tracking();
    // 3 s of motion, a rest longer than move_rest_us, 3 s again: no forced stop.
    for _ in 0..90 {
        assert!(moving(&r.cycle(&[], true, mv(Up))));
    }
    for _ in 0..20 {
        r.cycle(&[], true, Decision::Stop);
    }
    for i in 0..90 {
        let out = r.cycle(&[], true, mv(Up));
        assert!(moving(&out), "cycle {i}: {:?}", out.events);
    }
}

#[test]
fn reply_counters_give_ack_latency_nacks_and_each_timeout_once() {
    let mut r = Rig::new();
    assert_eq!(r.sup.reply_counters(), ReplyCounters::default());
    r.armed_and_tracking();
    let c = r.sup.reply_counters();
    assert!(c.acks > 3, "{c:?}");
    // The rig answers each frame at the next cycle: one period later.
    assert_eq!(c.last_ack_latency_us, Some(PERIOD));
    assert_eq!(c.max_ack_latency_us, PERIOD);
    assert_eq!((c.nacks, c.timeouts), (0, 0));
    let _ = r.replies.push(Reply::Nack {
        seq: 0,
        acked: MessageType::MoveLeft,
        reason: NackReason::InvalidParameter,
    });
    r.cycle(&[], true, mv(Up));
    assert_eq!(r.sup.reply_counters().nacks, 1);
    r.robot_online = false;
    r.cycle(&[], true, mv(Up)); // the last answers, sent before the robot went away
    let acks = r.sup.reply_counters().acks;
    for _ in 0..100 {
        r.cycle(&[], true, mv(Up));
    }
    assert_eq!(r.sup.state(), SupervisorState::Fault);
    assert_eq!(r.sup.reply_counters().timeouts, 1);
    assert_eq!(r.sup.reply_counters().acks, acks);
}

#[test]
fn the_supervisor_caps_the_speed() {
    let mut r = Rig::with(SafetyConfig {
        max_speed: 250,
        ..SafetyConfig::default()
    });
    r.armed_and_tracking();
    let out = r.cycle(
        &[],
        true,
        Decision::Move {
            direction: Left,
            speed: 1000,
        },
    );
    assert_eq!(
        cmd(&out),
        Command::Move {
            direction: Left,
            speed: 250
        }
    );
}

#[test]
fn never_moves_toward_a_reached_limit() {
    let mut r = Rig::tracking();
    r.status.limits_reached = LimitFlags::PAN_MIN;
    r.cycle(&[], true, mv(Right));
    for _ in 0..5 {
        let out = r.cycle(&[], true, mv(Left));
        assert!(!moves_toward(&out, Left));
        assert!(out.limit_reached);
    }
    // The other way is allowed.
    let out = r.cycle(&[], true, mv(Right));
    assert!(moves_toward(&out, Right));
}

#[test]
fn nack_limit_reached_blocks_that_direction() {
    let mut r = Rig::tracking();
    r.cycle(&[], true, mv(Forward));
    r.nack_next(MessageType::MoveForward, NackReason::LimitReached);
    r.status.limits_reached = LimitFlags::INSERTION_MAX;
    let _ = r.replies.push(Reply::Status(r.status));
    let out = r.cycle(&[], true, mv(Forward));
    assert!(!moving(&out));
    assert!(has(&out, EventCode::LimitReached));
}

#[test]
fn robot_fault_and_pose_outside_limits_are_faults() {
    for fault in [
        RobotFaults::DRIVE,
        RobotFaults::ESTOP,
        RobotFaults::JOINT_LIMIT,
        RobotFaults::WATCHDOG,
        RobotFaults::LINK,
    ] {
        let mut r = Rig::tracking();
        r.status.faults = fault;
        r.cycle(&[], true, mv(Up));
        let out = r.cycle(&[], true, mv(Up));
        assert_eq!(out.state, SupervisorState::Fault, "{fault:?}");
        assert!(!moving(&out));
        assert!(
            r.sup.faults().contains(ControllerFaults::ROBOT_FAULT),
            "{fault:?}"
        );
        r.status.faults = RobotFaults::empty();
        for _ in 0..10 {
            assert!(!moving(&r.cycle(&[], true, mv(Up))), "{fault:?} latched");
        }
    }

    let mut r = Rig::tracking();
    r.status.pan_mdeg = 41_000;
    r.cycle(&[], true, mv(Up));
    let out = r.cycle(&[], true, mv(Up));
    assert_eq!(out.state, SupervisorState::Fault);
    assert!(r.sup.faults().contains(ControllerFaults::LIMIT_MISMATCH));
}

#[test]
fn uncommanded_motion_is_a_fault() {
    // The robot reports motion while every joint should stand.
    let mut r = Rig::tracking();
    for _ in 0..20 {
        assert_eq!(
            r.cycle(&[], true, Decision::Stop).state,
            SupervisorState::Tracking
        );
    }
    r.status.moving = true;
    r.cycle(&[], true, Decision::Stop);
    let out = r.cycle(&[], true, mv(Up));
    assert!(has(&out, EventCode::UncommandedMotion));
    assert!(
        out.events
            .iter()
            .any(|e| e.code == EventCode::UncommandedMotion && e.value == -1),
        "{:?}",
        out.events
    );
    assert_eq!(out.state, SupervisorState::Fault);
    assert!(!moving(&out));

    // A joint that should stand drifts while another one is moved: pan is moved, tilt drifts
    // from cycle 20; with 200 mdeg tolerance the third drifted status trips it.
    let found = drift_found(
        Left,
        |s| s.pan_mdeg -= 300,
        |s| s.tilt_mdeg += 100,
        |i, out| {
            if i < 21 {
                assert!(moving(out), "cycle {i}");
            }
        },
    );
    assert_eq!(found, Some((23, 1)));
}

/// Drives a tracking rig toward `direction` for 30 cycles while the robot reports motion
/// (`moved` advances the commanded joint) and, from cycle 20 on, `drift` moves a joint that
/// should stand; `check` sees every cycle's output. The cycle and the axis (the event's value)
/// of the first UNCOMMANDED_MOTION, which must also stop the robot.
fn drift_found(
    direction: Direction,
    moved: fn(&mut Status),
    drift: fn(&mut Status),
    mut check: impl FnMut(usize, &SupervisorOutput),
) -> Option<(usize, i32)> {
    let mut r = Rig::tracking();
    for i in 0..30 {
        r.status.moving = true;
        moved(&mut r.status);
        if i >= 20 {
            drift(&mut r.status);
        }
        let out = r.cycle(&[], true, mv(direction));
        check(i, &out);
        if let Some(e) = out
            .events
            .iter()
            .find(|e| e.code == EventCode::UncommandedMotion)
        {
            assert!(!moving(&out));
            return Some((i, e.value));
        }
    }
    None
}

#[test]
fn a_commanded_joint_coming_back_against_its_command_is_uncommanded_motion() {
    // Pan is moved left (300 mdeg a cycle) and from cycle 20 drifts right by 400 more: it
    // comes back 100 mdeg a cycle while commanded left; the third such status, seen at
    // cycle 23 as in `uncommanded_motion_is_a_fault`, is 300 mdeg short of the farthest it
    // came (tolerance 200).
    // The same on insertion, commanded back.
    type Move = fn(&mut Status);
    let cases: [(Direction, Move, Move, i32); 2] = [
        (Left, |s| s.pan_mdeg -= 300, |s| s.pan_mdeg += 400, 0),
        (
            Back,
            |s| s.insertion_um -= 300,
            |s| s.insertion_um += 400,
            2,
        ),
    ];
    for (direction, moved, drift, axis) in cases {
        let found = drift_found(direction, moved, drift, |_, _| ());
        assert_eq!(found, Some((23, axis)), "{direction:?}");
    }
    // A joint that moves the commanded way, slower or faster, is not uncommanded motion.
    for drift in [
        |s: &mut Status| s.tilt_mdeg -= 250,
        |s: &mut Status| s.tilt_mdeg += 250,
    ] {
        assert_eq!(
            drift_found(Up, |s| s.tilt_mdeg += 300, drift, |_, _| ()),
            None
        );
    }
}

#[test]
fn a_reversed_joint_may_brake_before_it_turns() {
    let mut r = moved_left();
    // Commanded right: the joint goes on left for 300 ms (900 mdeg, braking), then turns.
    for i in 0..30 {
        r.status.moving = true;
        r.status.pan_mdeg += if i < 9 { -100 } else { 300 };
        let out = r.cycle(&[], true, mv(Right));
        assert!(!has(&out, EventCode::UncommandedMotion), "cycle {i}");
        assert!(moving(&out), "cycle {i}");
    }
    // Commanded left again, and the joint never turns: once it has had `settle_us` to brake,
    // coming back 200 mdeg more from the farthest it came is a fault.
    let mut found = None;
    for i in 0..30 {
        r.status.pan_mdeg += 100;
        let out = r.cycle(&[], true, mv(Left));
        if has(&out, EventCode::UncommandedMotion) {
            assert!(!moving(&out));
            found = Some(i);
            break;
        }
    }
    // settle_us (400 ms) is 12 cycles of 33.3 ms: the check begins at cycle 13, whose pose
    // is the farthest, and trips at the third status after it, 300 mdeg back.
    assert_eq!(found, Some(16));
}

#[test]
fn each_direction_is_watched_on_its_own_joint() {
    // Tilt is moved; pan, which should stand, drifts: found (axis 0).
    let pan = drift_found(Up, |s| s.tilt_mdeg += 300, |s| s.pan_mdeg += 100, |_, _| ());
    assert_eq!(pan.map(|(_, axis)| axis), Some(0), "the pan drift");
    // Insertion is moved, tilt drifts: found (axis 1).
    let tilt = drift_found(
        Forward,
        |s| s.insertion_um += 300,
        |s| s.tilt_mdeg -= 100,
        |_, _| (),
    );
    assert_eq!(tilt.map(|(_, axis)| axis), Some(1), "the tilt drift");
}

#[test]
fn disarm_stops_and_never_moves_again() {
    let mut r = Rig::tracking();
    assert!(moving(&r.cycle(&[], true, mv(Left))));
    let out = r.cycle(&[ConsoleCommand::Disarm], true, mv(Left));
    assert_eq!(out.state, SupervisorState::Disarmed);
    assert!(has(&out, EventCode::Disarmed));
    assert_eq!(cmd(&out), Command::Stop);
    r.stays_still(20, true, Left);
}

#[test]
fn event_values_are_milliseconds() {
    let mut r = Rig::tracking();
    let mut value = None;
    for _ in 0..200 {
        let out = r.cycle(&[], true, mv(Up));
        if let Some(e) = out.events.iter().find(|e| e.code == EventCode::MaxMoveTime) {
            value = Some(e.value);
            break;
        }
    }
    assert_eq!(value, Some(4_000));
    r.robot_online = false;
    for _ in 0..10 {
        let out = r.cycle(&[], true, mv(Up));
        if let Some(e) = out
            .events
            .iter()
            .find(|e| e.code == EventCode::RobotTimeout)
        {
            // The reply age when the predictive check tripped: more than the timeout less
            // one period, at most the timeout.
            assert!((66..=100).contains(&e.value), "{}", e.value);
            return;
        }
    }
    panic!("no robot timeout");
}

#[test]
fn a_nack_limit_reached_is_remembered_until_the_robot_reports_it_cleared() {
    let mut r = Rig::tracking();
    r.cycle(&[], true, mv(Back));
    // The robot refuses MOVE_BACK as "limit reached" without setting its limit flag.
    r.nack_next(MessageType::MoveBack, NackReason::LimitReached);
    let _ = r.replies.push(Reply::Status(r.status));
    // From its next reply on, the robot reports the limit reached.
    r.status.limits_reached = LimitFlags::INSERTION_MIN;
    let out = r.cycle(&[], true, mv(Back));
    assert!(!moving(&out));
    assert!(
        out.events
            .iter()
            .any(|e| e.code == EventCode::LimitReached && e.value == Back as i32)
    );
    // Blocked while the robot still reports that limit reached...
    for _ in 0..3 {
        let out = r.cycle(&[], true, mv(Back));
        assert!(!moves_toward(&out, Back));
    }
    // ...other directions are not...
    assert!(moves_toward(&r.cycle(&[], true, mv(Forward)), Forward));
    // ...and it is released once the robot reports it cleared.
    r.status.limits_reached = LimitFlags::empty();
    r.cycle(&[], true, Decision::Stop);
    assert!(r.moves_within_three(Back));
    // A NACK for another reason blocks nothing.
    let mut r = Rig::tracking();
    r.cycle(&[], true, mv(Back));
    r.nack_next(MessageType::MoveBack, NackReason::InvalidParameter);
    let _ = r.replies.push(Reply::Status(r.status));
    r.cycle(&[], true, Decision::Stop);
    assert!(r.moves_within_three(Back));
}

#[test]
fn a_robot_that_never_acknowledges_set_limit_is_a_fault() {
    // It answers everything else, so the reply timeout never trips.
    let mut r = Rig::new();
    let mut start = None;
    let mut fault_at = None;
    for i in 0..40 {
        let console: &[ConsoleCommand] = if i == 1 { &[ConsoleCommand::Arm] } else { &[] };
        let out = r.cycle(console, true, mv(Up));
        if i == 1 {
            start = Some(r.now);
        }
        assert!(!moving(&out));
        if matches!(cmd(&out), Command::SetLimit(_)) {
            // Drop the ACK of SET_LIMIT; keep the STATUS.
            r.replies.retain(|x| !matches!(x, Reply::Ack { .. }));
        }
        if out.state == SupervisorState::Fault && fault_at.is_none() {
            fault_at = Some(r.now - start.unwrap());
        }
    }
    assert!(r.sup.faults().contains(ControllerFaults::LIMIT_NOT_ACKED));
    assert!(!r.sup.faults().contains(ControllerFaults::ROBOT_TIMEOUT));
    let t = fault_at.expect("fault");
    assert!((500_000..500_000 + 2 * PERIOD).contains(&t), "{t}");
}

#[test]
fn after_the_clock_steps_back_a_standing_joint_is_still_watched() {
    let mut r = Rig::new();
    r.now = 10_000_000;
    r.armed_and_tracking();
    for _ in 0..5 {
        r.cycle(&[], true, mv(Left));
    }
    // The clock steps back 5 s: pan's last move now lies "in the future".
    r.now -= 5_000_000;
    r.cycle(&[], true, Decision::Stop);
    assert!(r.sup.faults().contains(ControllerFaults::CLOCK));
    r.cycle(&[ConsoleCommand::Arm], true, Decision::Stop);
    for _ in 0..20 {
        r.cycle(&[], true, Decision::Stop);
    }
    // Pan stood for well over settle_us on the new clock; now it drifts.
    let mut found = false;
    for _ in 0..6 {
        r.status.pan_mdeg += 150;
        found |= has(
            &r.cycle(&[], true, Decision::Stop),
            EventCode::UncommandedMotion,
        );
    }
    assert!(found, "a drift after the clock step went unnoticed");
}

#[test]
fn a_poll_and_a_cycle_at_the_same_instant_are_not_a_clock_step() {
    let mut r = Rig::tracking();
    for _ in 0..10 {
        // The HIL polls and then cycles within one tick: the same controller time.
        let _ = r.sup.poll(&PollInputs {
            now_us: r.now + PERIOD,
            console: &[ConsoleCommand::Heartbeat],
            robot: &[],
            horizon_us: 1_000,
        });
        let out = r.cycle(&[], true, mv(Left));
        assert!(!has(&out, EventCode::ClockBackwards));
        assert!(moving(&out));
    }
}

#[test]
fn cycles_without_a_new_frame_neither_count_nor_reset() {
    let mut r = Rig::tracking();
    r.cycle(&[], false, mv(Left));
    // Two fresh consistent frames, then cycles without a new frame (the last tip stands),
    // then three more frames: N = 5 reached only by the frames.
    let no_frame = |r: &mut Rig| {
        r.now += PERIOD;
        let replies = core::mem::take(&mut r.replies);
        let out = r.sup.step(&SupervisorInputs {
            poll: PollInputs {
                now_us: r.now,
                console: &[ConsoleCommand::Heartbeat],
                robot: &replies,
                horizon_us: PERIOD,
            },
            frame_age_us: Some(PERIOD),
            new_frame: false,
            tip_valid: true,
            tip_consistent: true,
            request: mv(Left),
        });
        r.answer(out.robot);
        out
    };
    r.stays_still(2, true, Left);
    for _ in 0..3 {
        assert!(!moving(&no_frame(&mut r)));
    }
    r.stays_still(2, true, Left);
    assert!(moving(&r.cycle(&[], true, mv(Left))));
}

/// A tracking rig whose pan was moved left for 10 cycles, 300 mdeg a cycle.
fn moved_left() -> Rig {
    let mut r = Rig::tracking();
    for _ in 0..10 {
        r.status.moving = true;
        r.status.pan_mdeg -= 300;
        r.cycle(&[], true, mv(Left));
    }
    r
}

#[test]
fn a_joint_braking_after_its_move_is_not_uncommanded_motion() {
    let mut r = moved_left();
    // The move ends; the joint brakes for 300 ms (within settle_us), then stands.
    for i in 0..30 {
        r.status.moving = i < 9;
        if i < 9 {
            r.status.pan_mdeg -= 100;
        }
        let out = r.cycle(&[], true, Decision::Stop);
        assert!(!has(&out, EventCode::UncommandedMotion), "cycle {i}");
        assert_eq!(out.state, SupervisorState::Tracking);
    }
}

#[test]
fn the_clock_stepping_back_is_a_fault() {
    let mut r = Rig::tracking();
    assert!(moving(&r.cycle(&[], true, mv(Left))));
    r.now -= 250_000;
    let out = r.cycle(&[], true, mv(Left));
    // 250 ms back, less the period the rig's clock then advanced.
    assert!(
        out.events
            .iter()
            .any(|e| e.code == EventCode::ClockBackwards
                && e.value == ((250_000 - PERIOD) / 1000) as i32),
        "{:?}",
        out.events
    );
    assert_eq!(out.state, SupervisorState::Fault);
    assert!(r.sup.faults().contains(ControllerFaults::CLOCK));
    assert!(!moving(&out));
    // The watchdogs are not masked afterwards: silence is still found in time.
    r.cycle(&[ConsoleCommand::Arm], true, Decision::Stop);
    for _ in 0..8 {
        r.cycle(&[], true, mv(Left));
    }
    assert_eq!(r.sup.state(), SupervisorState::Tracking);
    r.robot_online = false;
    let mut n = 0;
    while r.sup.state() == SupervisorState::Tracking && n < 10 {
        r.cycle(&[], true, mv(Left));
        n += 1;
    }
    assert!(n <= 4, "{n}");
}

#[test]
fn a_silent_console_holds_then_resumes_when_heard_again() {
    let mut r = Rig::tracking();
    r.console_online = false;
    let start = r.now;
    let mut held_at = None;
    for _ in 0..100 {
        let out = r.cycle(&[], true, mv(Left));
        if has(&out, EventCode::ConsoleLost) {
            held_at = Some(r.now - start);
            assert_eq!(out.state, SupervisorState::Holding);
            assert!(!moving(&out));
        }
        if held_at.is_some() {
            assert!(!moving(&out));
        }
    }
    let t = held_at.expect("held");
    assert!((2_000_000..2_000_000 + 2 * PERIOD).contains(&t), "{t}");
    r.console_online = true;
    let out = r.cycle(&[], true, mv(Left));
    assert!(has(&out, EventCode::ConsoleRestored));
    assert!(!moving(&out));
    r.stays_still(3, true, Left);
    assert!(moving(&r.cycle(&[], true, mv(Left))));

    // The policy can be turned off.
    let mut r = Rig::with(SafetyConfig {
        console_loss: ConsoleLossPolicy::Continue,
        ..SafetyConfig::default()
    });
    r.armed_and_tracking();
    r.console_online = false;
    for _ in 0..100 {
        assert!(moving(&r.cycle(&[], true, mv(Left))));
    }
}

#[test]
fn robot_losing_its_limits_is_re_sent_set_limit() {
    let mut r = Rig::tracking();
    r.status.faults = RobotFaults::NO_LIMITS;
    r.cycle(&[], true, mv(Up));
    let out = r.cycle(&[], true, mv(Up));
    assert_eq!(out.state, SupervisorState::ArmedIdle);
    assert!(!moving(&out));
    r.status.faults = RobotFaults::empty();
    let out = r.cycle(&[], true, mv(Up));
    assert!(matches!(cmd(&out), Command::SetLimit(_) | Command::Stop));
}

#[test]
fn a_command_that_cannot_be_encoded_goes_out_as_stop() {
    let set_limit = SupervisedCommand {
        command: Command::SetLimit(SafetyConfig::default().limits),
        seq: 7,
    };
    // Room for a STOP but not for SET_LIMIT.
    let mut small = [0u8; autoscope_protocol::wire_len_for_payload(0)];
    let n = set_limit.encode_or_stop(&mut small).unwrap();
    let mut dec = autoscope_protocol::FrameDecoder::<64>::new();
    let autoscope_protocol::FeedResult::Frame { frame, .. } = dec.feed(&small[..n]) else {
        panic!("no frame");
    };
    assert_eq!(
        Message::parse(&frame).unwrap(),
        Message::RobotCommand(Command::Stop)
    );
    assert_eq!(frame.seq, 7);
    // An invalid move (speed 0) is a STOP too.
    let bad = SupervisedCommand {
        command: Command::Move {
            direction: Left,
            speed: 0,
        },
        seq: 8,
    };
    let mut buf = [0u8; 64];
    let n = bad.encode_or_stop(&mut buf).unwrap();
    let autoscope_protocol::FeedResult::Frame { frame, .. } = dec.feed(&buf[..n]) else {
        panic!("no frame");
    };
    assert_eq!(
        Message::parse(&frame).unwrap(),
        Message::RobotCommand(Command::Stop)
    );
}

#[test]
fn the_configuration_changes_only_while_disarmed() {
    let mut r = Rig::new();
    let slower = SafetyConfig {
        max_speed: 100,
        ..SafetyConfig::default()
    };
    assert!(r.sup.set_config(slower));
    assert_eq!(r.sup.config().max_speed, 100);
    r.armed_and_tracking();
    assert!(!r.sup.set_config(SafetyConfig::default()));
    assert_eq!(r.sup.config().max_speed, 100);
}

#[test]
fn events_beyond_a_cycles_capacity_are_counted() {
    let mut r = Rig::tracking();
    // More NACKs (one event each) between two cycles than a cycle can report.
    let nacks: heapless::Vec<Reply, 32> = (0..(MAX_EVENTS as u16 + 3))
        .map(|i| Reply::Nack {
            seq: i,
            acked: MessageType::Heartbeat,
            reason: NackReason::InvalidParameter,
        })
        .collect();
    let _ = r.sup.poll(&PollInputs {
        now_us: r.now + 1_000,
        console: &[],
        robot: &nacks,
        horizon_us: 1_000,
    });
    let out = r.cycle(&[], true, Decision::Stop);
    assert_eq!(out.events.len(), MAX_EVENTS);
    assert!(r.sup.events_dropped() >= 3, "{}", r.sup.events_dropped());
    assert!(r.sup.robot_status().is_some());
}

#[test]
fn an_ack_naming_a_frame_never_sent_acknowledges_nothing() {
    // A robot that numbers its ACKs one ahead (e.g. with its own counter) names STOPs that
    // were never sent: the stop stays unacknowledged and faults. More cycles than the
    // history holds, so that the history's slot of the named number was a STOP too.
    let mut r = Rig::new();
    r.ack_seq_offset = 1;
    let mut faulted_at = None;
    for i in 0..(2 * SENT_HISTORY) {
        let out = r.cycle(&[], true, Decision::Stop);
        assert_ne!(
            cmd(&out),
            Command::Heartbeat,
            "cycle {i}: the stop counted as acked"
        );
        if faulted_at.is_none() && r.sup.faults().contains(ControllerFaults::STOP_NOT_ACKED) {
            faulted_at = Some(i);
        }
    }
    assert!(faulted_at.is_some(), "never faulted");
    assert!(r.sup.acks_unmatched() > 0);
    // The same robot with correct numbering: acknowledged in the first cycle.
    let mut r = Rig::new();
    r.cycle(&[], true, Decision::Stop);
    assert_eq!(cmd(&r.cycle(&[], true, Decision::Stop)), Command::Heartbeat);
    assert_eq!(r.sup.acks_unmatched(), 0);
}

#[test]
fn an_ack_naming_a_set_limit_never_sent_does_not_acknowledge_the_range() {
    let mut r = Rig::new();
    r.cycle(&[], true, Decision::Stop);
    // From here every ACK names the frame after the one it answers, which is not sent yet
    // when the ACK arrives: the range is never acknowledged and no move goes out.
    r.ack_seq_offset = 1;
    r.cycle(&[ConsoleCommand::Arm], true, Decision::Stop);
    for _ in 0..20 {
        let out = r.cycle(&[], true, mv(Left));
        assert!(!moving(&out));
    }
    assert!(r.sup.faults().contains(ControllerFaults::LIMIT_NOT_ACKED));
}

#[test]
fn a_robot_that_never_reports_its_pose_never_gets_a_move() {
    let mut r = Rig::new();
    r.sends_status = false;
    r.cycle(&[ConsoleCommand::Arm], true, Decision::Stop);
    for _ in 0..30 {
        let out = r.cycle(&[], true, mv(Left));
        assert!(!moving(&out));
        assert!(out.robot_stale);
    }
    // Alive all along (its ACKs come in time): not a fault, only no motion.
    assert!(r.sup.faults().is_empty(), "{:?}", r.sup.faults());
    // Once it reports its pose it moves.
    r.sends_status = true;
    let moved = (0..10).any(|_| moving(&r.cycle(&[], true, mv(Left))));
    assert!(moved);
}

#[test]
fn a_silent_robot_is_flagged_stale() {
    let mut r = Rig::tracking();
    assert!(!r.cycle(&[], true, mv(Left)).robot_stale);
    r.robot_online = false;
    let mut stale = false;
    for _ in 0..6 {
        stale |= r.cycle(&[], true, mv(Left)).robot_stale;
    }
    assert!(stale);
}

#[test]
fn config_validation_names_the_key() {
    let c = SafetyConfig {
        robot_reply_timeout_us: 5,
        ..SafetyConfig::default()
    };
    assert_eq!(
        c.validate().unwrap_err().key,
        "safety.robot_reply_timeout_us"
    );
    let c = SafetyConfig {
        max_speed: 0,
        ..SafetyConfig::default()
    };
    assert_eq!(c.validate().unwrap_err().key, "safety.max_speed");
    let mut c = SafetyConfig::default();
    c.limits.tilt_mdeg = (5_000, -5_000);
    assert_eq!(c.validate().unwrap_err().key, "safety.limits.tilt_mdeg");
    c.limits.tilt_mdeg = (5_000, 5_000);
    assert!(
        c.validate().is_ok(),
        "an empty range on one axis is allowed"
    );
    assert!(SafetyConfig::default().validate().is_ok());
}
