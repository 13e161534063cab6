//! TEST TOOLING, NOT THE PRODUCT: a ground-truth "oracle" controller. It reads the true tip
//! from the runner's [`GroundTruthTap`] instead of the images, and speaks the real protocol
//! on every link (SET_LIMIT until acknowledged, ARM/E-STOP from the console, moves with proof
//! of life, STOP on loss, telemetry every cycle). It checks the runner and its metrics; the
//! firmware controller replaces it everywhere else.

use autoscope_protocol::console::{
    ConsoleCommand, ControllerMessage, SupervisorState, Telemetry, TelemetryFlags,
};
use autoscope_protocol::robot::{Command, Direction, Limits, Reply, Status};
use autoscope_protocol::{
    CONTROL_LINK_ENCODED_LEN, FeedResult, FrameDecoder, MAX_WIRE_LEN, Message, MessageType, encode,
};

use crate::camera::CameraConfig;
use crate::scenario::{ControllerUnderTest, GroundTruthTap, ScenarioConfig, StereoFrame};

/// The oracle controller (test tooling).
pub struct OracleController {
    cam: CameraConfig,
    limits: Limits,
    tap: GroundTruthTap,
    robot_dec: FrameDecoder<CONTROL_LINK_ENCODED_LEN>,
    console_dec: FrameDecoder<CONTROL_LINK_ENCODED_LEN>,
    robot_seq: u16,
    console_seq: u16,
    limits_acked: bool,
    armed: bool,
    estopped: bool,
    last_status: Option<Status>,
    last_reply_us: Option<u64>,
    last_frame_id: Option<u32>,
    moving: Option<Direction>,
    cycle: u32,
}

/// Dead band: the oracle moves when the tip is farther than this from the centre, px.
pub const DEAD_BAND_PX: f64 = 40.0;
/// It stops moving an axis once the error is below this, px.
pub const SETTLE_PX: f64 = 12.0;
/// The robot is considered lost when no reply arrived for this long, us.
pub const ROBOT_TIMEOUT_US: u64 = 60_000;

impl OracleController {
    /// An oracle for the scenario `cfg` (it uses `cfg.tap`, `cfg.limits` and the camera).
    pub fn new(cfg: &ScenarioConfig) -> Self {
        Self {
            cam: cfg.camera.clone(),
            limits: cfg.limits,
            tap: cfg.tap.clone(),
            robot_dec: FrameDecoder::new(),
            console_dec: FrameDecoder::new(),
            robot_seq: 0,
            console_seq: 0,
            limits_acked: false,
            armed: false,
            estopped: false,
            last_status: None,
            last_reply_us: None,
            last_frame_id: None,
            moving: None,
            cycle: 0,
        }
    }

    fn send(out: &mut Vec<u8>, seq: &mut u16, m: Message<'_>) {
        let mut b = [0u8; MAX_WIRE_LEN];
        if let Ok(n) = encode(&m, *seq, &mut b) {
            *seq = seq.wrapping_add(1);
            out.extend_from_slice(&b[..n]);
        }
    }

    fn choose(&mut self, x: f64, y: f64, depth: f64) -> Option<(Direction, u16)> {
        let ex = x - self.cam.cx();
        let ey = y - self.cam.cy();
        let keep = |d: Option<Direction>, axis: &[Direction]| d.is_some_and(|d| axis.contains(&d));
        let horiz = [Direction::Left, Direction::Right];
        let vert = [Direction::Up, Direction::Down];
        let th_x = if keep(self.moving, &horiz) {
            SETTLE_PX
        } else {
            DEAD_BAND_PX
        };
        let th_y = if keep(self.moving, &vert) {
            SETTLE_PX
        } else {
            DEAD_BAND_PX
        };
        let speed = |e: f64| (e.abs() * 4.0).clamp(80.0, 1000.0) as u16;
        if ex.abs() > th_x && ex.abs() >= ey.abs() {
            let d = if ex > 0.0 {
                Direction::Right
            } else {
                Direction::Left
            };
            return Some((d, speed(ex)));
        }
        if ey.abs() > th_y {
            let d = if ey > 0.0 {
                Direction::Down
            } else {
                Direction::Up
            };
            return Some((d, speed(ey)));
        }
        if ex.abs() > th_x {
            let d = if ex > 0.0 {
                Direction::Right
            } else {
                Direction::Left
            };
            return Some((d, speed(ex)));
        }
        if depth < 32.0 {
            return Some((Direction::Back, 500));
        }
        if depth > 75.0 {
            return Some((Direction::Forward, 500));
        }
        None
    }
}

impl ControllerUnderTest for OracleController {
    fn cycle(
        &mut self,
        now_us: u64,
        frame: Option<&StereoFrame>,
        robot_rx: &[u8],
        _sensor_rx: &[u8],
        console_rx: &[u8],
        robot_tx: &mut Vec<u8>,
        console_tx: &mut Vec<u8>,
    ) {
        self.cycle = self.cycle.wrapping_add(1);
        let mut rest = console_rx;
        loop {
            match self.console_dec.feed(rest) {
                FeedResult::Consumed => break,
                FeedResult::Frame { frame, remaining } => {
                    match Message::parse(&frame) {
                        Ok(Message::Console(ConsoleCommand::Arm)) => {
                            self.armed = true;
                            self.estopped = false;
                        }
                        Ok(Message::Console(ConsoleCommand::Disarm)) => self.armed = false,
                        Ok(Message::Console(ConsoleCommand::EmergencyStop)) => {
                            self.armed = false;
                            self.estopped = true;
                        }
                        _ => {}
                    }
                    rest = remaining;
                }
                FeedResult::Error { remaining, .. } => rest = remaining,
            }
        }
        let mut rest = robot_rx;
        loop {
            match self.robot_dec.feed(rest) {
                FeedResult::Consumed => break,
                FeedResult::Frame { frame, remaining } => {
                    match Message::parse(&frame) {
                        Ok(Message::RobotReply(Reply::Ack {
                            acked: MessageType::SetLimit,
                            ..
                        })) => self.limits_acked = true,
                        Ok(Message::RobotReply(Reply::Status(s))) => {
                            self.last_status = Some(s);
                            self.last_reply_us = Some(now_us);
                        }
                        Ok(Message::RobotReply(_)) => self.last_reply_us = Some(now_us),
                        _ => {}
                    }
                    rest = remaining;
                }
                FeedResult::Error { remaining, .. } => rest = remaining,
            }
        }
        let fresh = frame.is_some_and(|f| Some(f.frame_id) != self.last_frame_id);
        self.last_frame_id = frame.map(|f| f.frame_id);
        let robot_ok = self
            .last_reply_us
            .is_some_and(|t| now_us.saturating_sub(t) <= ROBOT_TIMEOUT_US);
        let tip = {
            let tap = self.tap.borrow();
            tap.truths.get(tap.of_interest).copied().flatten()
        }
        .filter(|g| g.in_view && fresh);
        let mut state = if self.estopped {
            SupervisorState::EmergencyStopped
        } else if !self.armed {
            SupervisorState::Disarmed
        } else if !robot_ok && self.limits_acked {
            SupervisorState::Fault
        } else {
            SupervisorState::Holding
        };
        let cmd = if !self.limits_acked {
            Command::SetLimit(self.limits)
        } else if state != SupervisorState::Holding {
            if self.moving.take().is_some() || self.estopped {
                Command::Stop
            } else {
                Command::Heartbeat
            }
        } else {
            match tip {
                None => {
                    if self.moving.take().is_some() {
                        Command::Stop
                    } else {
                        Command::Heartbeat
                    }
                }
                Some(g) => match self.choose(g.x, g.y, g.depth_mm) {
                    Some((d, speed))
                        if !self
                            .last_status
                            .is_some_and(|s| s.limits_reached.contains(d.limit_flag())) =>
                    {
                        state = SupervisorState::Tracking;
                        self.moving = Some(d);
                        Command::Move {
                            direction: d,
                            speed,
                        }
                    }
                    _ => {
                        if self.moving.take().is_some() {
                            Command::Stop
                        } else {
                            Command::Heartbeat
                        }
                    }
                },
            }
        };
        Self::send(robot_tx, &mut self.robot_seq, Message::RobotCommand(cmd));
        let q = |v: f64| (v * 16.0).round() as i32;
        let mut flags = TelemetryFlags::empty();
        let mut tip_q = [0; 3];
        if let Some(g) = tip {
            flags |= TelemetryFlags::TIP_VALID | TelemetryFlags::DESIRED_VALID;
            tip_q = [q(g.x), q(g.y), q(g.disparity)];
        }
        if !fresh {
            flags |= TelemetryFlags::FRAME_STALE;
        }
        if !robot_ok {
            flags |= TelemetryFlags::ROBOT_STALE;
        }
        let speed = match cmd {
            Command::Move { speed, .. } => speed,
            _ => 0,
        };
        let tele = Telemetry {
            cycle: self.cycle,
            time_us: now_us,
            state,
            command: Some(cmd.msg_type()),
            speed,
            flags,
            tip: tip_q,
            desired: [q(self.cam.cx()), q(self.cam.cy()), tip_q[2]],
            activity: 0,
            instruments: u8::from(tip.is_some()),
            cycle_us: 0,
            deadline_misses: 0,
            frames_dropped: 0,
        };
        Self::send(
            console_tx,
            &mut self.console_seq,
            Message::Controller(ControllerMessage::Telemetry(tele)),
        );
    }
}
