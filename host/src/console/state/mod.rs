//! What the console knows about the controller, and how it prints it.

use std::collections::{BTreeMap, VecDeque};
use std::time::{Duration, Instant};

use autoscope_protocol::console::{
    ACTIVITY_SCALE, ConsoleCommand, ControllerMessage, Event, EventCode, LinkHealth,
    POSITION_SCALE, RefuseReason, RobotHealth, StatusReport, SupervisorState, Telemetry,
    TelemetryFlags,
};
use autoscope_protocol::decision::DecisionRecord;
use autoscope_protocol::params;
use autoscope_protocol::robot::Status;
use autoscope_protocol::{MessageType, SeqEvent, SeqTracker};
use serde_json::json;

mod input;
mod text;
pub use input::*;
pub use text::*;

/// One point of the live plots.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Sample {
    /// Controller cycle.
    pub cycle: u32,
    /// Tip x* in pixels, when valid.
    pub tip_x: Option<f64>,
    /// Desired x in pixels, when valid.
    pub desired_x: Option<f64>,
    /// Activity, 0..1.
    pub activity: f64,
    /// The error dx, dy, dz the controller's selector saw, px (from its decision record).
    pub error: Option<[f64; 3]>,
}

/// Counters of the console link.
#[derive(Debug, Clone, Default)]
pub struct LinkStats {
    /// Frames decoded and parsed.
    pub frames: u64,
    /// Candidates the decoder rejected (bad CRC, COBS, ...).
    pub decode_errors: u64,
    /// Frames with a good CRC that did not parse (or belong to another link).
    pub parse_errors: u64,
    /// Bytes received.
    pub bytes_rx: u64,
    /// Commands sent.
    pub commands_tx: u64,
    /// Sequence numbers of the controller's frames (lost, duplicated, reordered).
    pub seq: SeqTracker,
    /// Times the port was (re)opened.
    pub connects: u64,
    /// Times the port vanished.
    pub disconnects: u64,
    /// Whether the port is open now.
    pub connected: bool,
    /// The last decode or parse error.
    pub last_error: Option<String>,
}

/// The console's model of the controller.
#[derive(Debug, Clone)]
pub struct ConsoleState {
    /// Latest telemetry.
    pub telemetry: Option<Telemetry>,
    /// Latest status report.
    pub status: Option<StatusReport>,
    /// Recent samples for the plots, oldest first.
    pub history: VecDeque<Sample>,
    /// Recent events, oldest first.
    pub events: VecDeque<Event>,
    /// Parameter values reported by the controller.
    pub params: BTreeMap<u16, i32>,
    /// The controller's answer to the last parameter request.
    pub last_reply: Option<String>,
    /// Link counters.
    pub stats: LinkStats,
    /// The controller's own report on each of its links (robot, sensor, console).
    pub links: [Option<LinkHealth>; 3],
    /// The controller's last reports on the robot and camera, oldest first (about one second:
    /// rates are taken over them).
    pub robot: VecDeque<RobotHealth>,
    /// Recent decision records whose command differs from the one before, oldest first.
    pub decisions: VecDeque<DecisionRecord>,
    /// The newest decision record.
    pub decision: Option<DecisionRecord>,
    /// When the newest telemetry arrived (the console's clock).
    pub telemetry_at: Option<Instant>,
    /// When the link was last opened (the console's clock): silence is measured from it until
    /// the first telemetry.
    pub connected_at: Option<Instant>,
    /// An EMERGENCY_STOP this console sent that the controller has not yet confirmed (its
    /// telemetry shows the state E-STOPPED), and when it was sent.
    pub estop_unconfirmed: Option<Instant>,
    capacity: usize,
}

/// Telemetry older than this is shown as stale (the controller sends it every cycle).
pub const TELEMETRY_STALE_AFTER: Duration = Duration::from_millis(500);
/// An emergency stop unconfirmed for longer than this is flagged.
pub const ESTOP_CONFIRM_WITHIN: Duration = Duration::from_millis(300);

/// Capacity of the decision log.
pub const DECISION_LOG: usize = 200;

/// Capacity of the event log.
pub const EVENT_LOG: usize = 200;

/// Robot reports kept for rates (the controller sends one every fourth cycle: about a second
/// at 30 Hz).
pub const ROBOT_REPORTS: usize = 8;

impl ConsoleState {
    /// Empty state keeping `history` plot samples.
    pub fn new(history: usize) -> Self {
        Self {
            telemetry: None,
            status: None,
            history: VecDeque::with_capacity(history),
            events: VecDeque::with_capacity(EVENT_LOG),
            params: BTreeMap::new(),
            last_reply: None,
            stats: LinkStats::default(),
            links: [None; 3],
            robot: VecDeque::with_capacity(ROBOT_REPORTS),
            decisions: VecDeque::with_capacity(DECISION_LOG),
            decision: None,
            telemetry_at: None,
            connected_at: None,
            estop_unconfirmed: None,
            capacity: history.max(1),
        }
    }

    /// Takes in one message from the controller with its sequence number.
    pub fn apply(&mut self, seq: u16, msg: &ControllerMessage) -> SeqEvent {
        self.stats.frames += 1;
        let ev = self.stats.seq.observe(seq);
        match msg {
            ControllerMessage::Telemetry(t) => {
                self.telemetry = Some(*t);
                self.telemetry_at = Some(Instant::now());
                if t.state == SupervisorState::EmergencyStopped {
                    self.estop_unconfirmed = None;
                }
                if self.history.len() == self.capacity {
                    self.history.pop_front();
                }
                self.history.push_back(Sample {
                    cycle: t.cycle,
                    tip_x: t
                        .flags
                        .contains(TelemetryFlags::TIP_VALID)
                        .then(|| px(t.tip[0])),
                    desired_x: t
                        .flags
                        .contains(TelemetryFlags::DESIRED_VALID)
                        .then(|| px(t.desired[0])),
                    activity: f64::from(t.activity) / f64::from(ACTIVITY_SCALE),
                    error: None,
                });
            }
            ControllerMessage::Event(e) => {
                if self.events.len() == EVENT_LOG {
                    self.events.pop_front();
                }
                self.events.push_back(*e);
            }
            ControllerMessage::ParamValue { param, value } => {
                self.params.insert(*param, *value);
                self.last_reply = Some(format!("{} = {value}", param_label(*param)));
            }
            ControllerMessage::ParamRefused {
                param,
                value,
                reason,
            } => {
                self.last_reply = Some(refusal_text(*param, *value, *reason));
            }
            ControllerMessage::Status(s) => self.status = Some(*s),
            ControllerMessage::LinkHealth(h) => {
                self.links[usize::from(h.link.code()) % 3] = Some(*h);
            }
            ControllerMessage::RobotHealth(h) => {
                // A restarted controller starts its counters again: so do the rates.
                if self
                    .robot
                    .back()
                    .is_some_and(|last| h.time_us < last.time_us)
                {
                    self.robot.clear();
                }
                if self.robot.len() == ROBOT_REPORTS {
                    self.robot.pop_front();
                }
                self.robot.push_back(*h);
            }
            ControllerMessage::Decision(d) => {
                let changed = self
                    .decision
                    .is_none_or(|last| (last.command, last.verdict) != (d.command, d.verdict));
                if changed {
                    if self.decisions.len() == DECISION_LOG {
                        self.decisions.pop_front();
                    }
                    self.decisions.push_back(*d);
                }
                self.decision = Some(*d);
                if let Some(s) = self.history.back_mut().filter(|s| s.cycle == d.cycle) {
                    s.error = Some(crate::decision::error_px(d));
                }
            }
        }
        ev
    }
}

impl ConsoleState {
    /// How long the newest telemetry is overdue at `now`: `Some` once it is older than
    /// [`TELEMETRY_STALE_AFTER`], or once the link has been open that long without any.
    pub fn telemetry_stale(&self, now: Instant) -> Option<Duration> {
        let since = self.telemetry_at.or(self.connected_at)?;
        let age = now.saturating_duration_since(since);
        (age > TELEMETRY_STALE_AFTER).then_some(age)
    }

    /// The state a key press acts on: an emergency stop sent and not yet confirmed counts as
    /// E-STOPPED, so that `a` right after SPACE still asks for the typed `arm`.
    pub fn key_state(&self) -> Option<SupervisorState> {
        if self.estop_unconfirmed.is_some() {
            return Some(SupervisorState::EmergencyStopped);
        }
        self.telemetry.map(|t| t.state)
    }

    /// How long an emergency stop has gone unconfirmed at `now`, once past
    /// [`ESTOP_CONFIRM_WITHIN`].
    pub fn estop_overdue(&self, now: Instant) -> Option<Duration> {
        let age = now.saturating_duration_since(self.estop_unconfirmed?);
        (age > ESTOP_CONFIRM_WITHIN).then_some(age)
    }

    /// Camera frames per second the controller took, over the robot reports kept.
    pub fn camera_fps(&self) -> Option<f64> {
        let (a, b) = (self.robot.front()?, self.robot.back()?);
        let dt = b.time_us.checked_sub(a.time_us)? as f64 / 1e6;
        (dt > 0.2).then(|| f64::from(b.camera_frames.wrapping_sub(a.camera_frames)) / dt)
    }

    /// Notes a command this console sent (an emergency stop waits for its confirmation).
    pub fn note_sent(&mut self, cmd: ConsoleCommand) {
        if cmd == ConsoleCommand::EmergencyStop && self.estop_unconfirmed.is_none() {
            self.estop_unconfirmed = Some(Instant::now());
        }
    }
}

/// A robot STATUS's pose in the units people read: pan and tilt in degrees, insertion in mm.
pub fn pose_deg_mm(s: &Status) -> [f64; 3] {
    [s.pan_mdeg, s.tilt_mdeg, s.insertion_um].map(|v| f64::from(v) / 1000.0)
}

/// The robot's pose in words: `pan -12.50 deg tilt 4.20 deg insertion 85.0 mm moving`.
pub fn pose_text(h: &RobotHealth) -> String {
    match h.status {
        None => "pose unknown (no robot STATUS yet)".into(),
        Some(s) => {
            let [pan, tilt, ins] = pose_deg_mm(&s);
            format!(
                "pan {pan:.2} deg tilt {tilt:.2} deg insertion {ins:.1} mm {}",
                if s.moving { "moving" } else { "still" }
            )
        }
    }
}

/// The robot's faults in words (`none` when it reports none).
pub fn robot_fault_text(f: autoscope_protocol::robot::RobotFaults) -> String {
    use autoscope_protocol::robot::RobotFaults as F;
    let names: Vec<&str> = [
        (F::WATCHDOG, "watchdog"),
        (F::DRIVE, "drive"),
        (F::ESTOP, "e-stop"),
        (F::JOINT_LIMIT, "joint limit"),
        (F::LINK, "link"),
        (F::NO_LIMITS, "no limits"),
    ]
    .into_iter()
    .filter(|(b, _)| f.contains(*b))
    .map(|(_, n)| n)
    .collect();
    if names.is_empty() {
        "none".into()
    } else {
        names.join(", ")
    }
}

/// Whether `msg` is the controller's answer to `cmd`: what line mode waits for before it quits.
/// ARM, DISARM and E-STOP are answered by telemetry in the state they ask for (DISARM has no
/// effect on a latched e-stop, so E-STOPPED answers it too); the heartbeat needs no answer.
pub fn answers(cmd: &ConsoleCommand, msg: &ControllerMessage) -> bool {
    use SupervisorState as S;
    match (cmd, msg) {
        (ConsoleCommand::StatusRequest, ControllerMessage::Status(_)) => true,
        (
            ConsoleCommand::SetParam { param, .. } | ConsoleCommand::GetParam { param },
            ControllerMessage::ParamValue { param: p, .. }
            | ControllerMessage::ParamRefused { param: p, .. },
        ) => param == p,
        (ConsoleCommand::Arm, ControllerMessage::Telemetry(t)) => {
            matches!(t.state, S::ArmedIdle | S::Tracking | S::Holding)
        }
        (ConsoleCommand::Disarm, ControllerMessage::Telemetry(t)) => {
            matches!(t.state, S::Disarmed | S::EmergencyStopped)
        }
        (ConsoleCommand::EmergencyStop, ControllerMessage::Telemetry(t)) => {
            t.state == S::EmergencyStopped
        }
        _ => false,
    }
}

/// Whether line mode's `--quiet` leaves `msg` out: the per-cycle and periodic stream
/// (telemetry, decisions, link counters); events and replies are always printed.
pub fn is_periodic(msg: &ControllerMessage) -> bool {
    matches!(
        msg,
        ControllerMessage::Telemetry(_)
            | ControllerMessage::Decision(_)
            | ControllerMessage::LinkHealth(_)
            | ControllerMessage::RobotHealth(_)
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn only_an_emergency_stop_waits_for_its_confirmation() {
        let mut st = ConsoleState::new(1);
        st.note_sent(ConsoleCommand::Arm);
        st.note_sent(ConsoleCommand::StatusRequest);
        assert!(st.estop_unconfirmed.is_none());
        st.note_sent(ConsoleCommand::EmergencyStop);
        let first = st.estop_unconfirmed.expect("pending");
        // A second SPACE does not restart the clock of the first.
        std::thread::sleep(Duration::from_millis(2));
        st.note_sent(ConsoleCommand::EmergencyStop);
        assert_eq!(st.estop_unconfirmed, Some(first));
    }

    #[test]
    fn line_mode_knows_which_message_answers_which_command() {
        let status = ControllerMessage::Status(StatusReport {
            state: SupervisorState::Disarmed,
            faults: autoscope_protocol::console::ControllerFaults::empty(),
            uptime_us: 0,
            frames: 0,
            deadline_misses: 0,
            events_dropped: 0,
        });
        assert!(answers(&ConsoleCommand::StatusRequest, &status));
        assert!(!answers(&ConsoleCommand::GetParam { param: 1 }, &status));
        let value = ControllerMessage::ParamValue { param: 4, value: 9 };
        assert!(answers(&ConsoleCommand::GetParam { param: 4 }, &value));
        assert!(answers(
            &ConsoleCommand::SetParam { param: 4, value: 9 },
            &value
        ));
        assert!(!answers(&ConsoleCommand::GetParam { param: 5 }, &value));
        let mut t = telemetry(1);
        t.state = SupervisorState::Disarmed;
        let disarmed = ControllerMessage::Telemetry(t);
        assert!(!answers(&ConsoleCommand::Arm, &disarmed));
        assert!(answers(&ConsoleCommand::Disarm, &disarmed));
        assert!(!answers(&ConsoleCommand::EmergencyStop, &disarmed));
        t.state = SupervisorState::EmergencyStopped;
        assert!(answers(
            &ConsoleCommand::EmergencyStop,
            &ControllerMessage::Telemetry(t)
        ));
        t.state = SupervisorState::ArmedIdle;
        assert!(answers(
            &ConsoleCommand::Arm,
            &ControllerMessage::Telemetry(t)
        ));
        assert!(is_periodic(&disarmed) && !is_periodic(&status));
    }

    pub(crate) fn telemetry(cycle: u32) -> Telemetry {
        Telemetry {
            cycle,
            time_us: 1_500_000 + u64::from(cycle) * 16_667,
            state: SupervisorState::Tracking,
            command: Some(MessageType::MoveLeft),
            speed: 400,
            flags: TelemetryFlags::TIP_VALID | TelemetryFlags::DESIRED_VALID,
            tip: [160 * 16 + 8, 90 * 16, 20 * 16],
            desired: [150 * 16, 90 * 16, 18 * 16],
            activity: 5120,
            instruments: 2,
            cycle_us: 812,
            deadline_misses: 1,
            frames_dropped: 3,
        }
    }

    #[test]
    fn state_keeps_latest_history_events_and_replies() {
        let mut s = ConsoleState::new(3);
        for c in 0..5 {
            s.apply(c as u16, &ControllerMessage::Telemetry(telemetry(c)));
        }
        assert_eq!(s.history.len(), 3);
        assert_eq!(s.history[0].cycle, 2);
        assert_eq!(s.history[2].tip_x, Some(160.5));
        assert_eq!(s.history[2].desired_x, Some(150.0));
        assert_eq!(s.history[2].activity, 0.512);
        // A gap of 2 frames.
        let ev = s.apply(
            7,
            &ControllerMessage::ParamRefused {
                param: 3,
                value: 9,
                reason: RefuseReason::OutOfRange,
            },
        );
        assert_eq!(ev, SeqEvent::Gap { lost: 2 });
        assert_eq!(s.stats.seq.lost, 2);
        assert_eq!(
            s.last_reply.as_deref(),
            Some(
                "REFUSED: min_speed (3) = 9: out of range 1..=1000 per mille (speed at the start \
                 threshold (at most max_speed))"
            )
        );
        s.apply(8, &ControllerMessage::ParamValue { param: 3, value: 4 });
        assert_eq!(s.params.get(&3), Some(&4));
        assert_eq!(s.stats.frames, 7);
    }

    #[test]
    fn lines_and_json_name_every_field() {
        let t = ControllerMessage::Telemetry(telemetry(7));
        let line = message_line(1, &t);
        assert!(line.starts_with("telemetry cycle=7 t=1.616669s state=TRACKING"));
        assert!(line.contains("tip=(160.50, 90.00, 20.00)"));
        assert!(line.contains("command=MOVE_LEFT@400"));
        assert!(line.contains("flags=tip_valid|desired_valid"));
        let j = message_json(1, &t);
        assert_eq!(j["state"], "tracking");
        assert_eq!(j["tip_px"][0], 160.5);
        assert_eq!(j["command"], "MOVE_LEFT");
        assert_eq!(j["activity"], 0.512);
        let e = ControllerMessage::Event(Event {
            time_us: 2_000_001,
            code: EventCode::TrackLost,
            value: -1,
        });
        assert_eq!(message_json(2, &e)["code"], "track_lost");
        assert_eq!(
            message_line(2, &e),
            "event t=2.000001s track_lost value=-1 (seq 2)"
        );
    }

    #[test]
    fn commands_parse_and_bad_ones_say_why() {
        assert_eq!(
            parse_line("arm").unwrap(),
            Some(Input::Send(ConsoleCommand::Arm))
        );
        assert_eq!(
            parse_line(" ESTOP ").unwrap(),
            Some(Input::Send(ConsoleCommand::EmergencyStop))
        );
        assert_eq!(
            parse_line("set 12=-300").unwrap(),
            Some(Input::Send(ConsoleCommand::SetParam {
                param: 12,
                value: -300
            }))
        );
        assert_eq!(
            parse_line("set 12 5").unwrap(),
            Some(Input::Send(ConsoleCommand::SetParam {
                param: 12,
                value: 5
            }))
        );
        assert_eq!(
            parse_line("get 4").unwrap(),
            Some(Input::Send(ConsoleCommand::GetParam { param: 4 }))
        );
        assert_eq!(parse_line("").unwrap(), None);
        assert_eq!(parse_line("quit").unwrap(), Some(Input::Quit));
        assert!(
            parse_line("set 70000=1")
                .unwrap_err()
                .to_string()
                .contains("70000")
        );
        assert_eq!(
            parse_line("set dead_band_px=30").unwrap(),
            Some(Input::Send(ConsoleCommand::SetParam {
                param: 1,
                value: 30
            }))
        );
        assert!(
            parse_line("get speed")
                .unwrap_err()
                .to_string()
                .contains("max_speed")
        );
        assert!(
            parse_line("set 1=x")
                .unwrap_err()
                .to_string()
                .contains("\"x\"")
        );
        assert!(
            parse_line("launch")
                .unwrap_err()
                .to_string()
                .contains("unknown command")
        );
    }
}
