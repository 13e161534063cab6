//! The decision record: one per control cycle, saying why the controller sent what it sent.
//!
//! It holds the measured tip and where its depth came from, the desired view and the well it
//! sits in, the activity and its factors, the error, the command selector's choice and the rule
//! that made it, and the safety supervisor's verdict with the check that decided it. The
//! controller sends it on the console link after each cycle's telemetry (so recordings hold it
//! and replay compares it), and `autoscope explain` and `autoscope export-mcap` read it.
//! Layout: docs/protocol.md, "DECISION".

use crate::InvalidField;
use crate::MessageType;
use crate::code_enum;
use crate::console::{ControllerFaults, SupervisorState};
use crate::error::ParseError;
use crate::robot::{bad_len, finish};
use crate::wire::{Reader, Writer};

/// Scale of the activity factors (posture, depth, tracking score) in a record: 200 = 1.0.
pub const SCORE_SCALE: u8 = 200;
/// `well` when the desired view lies in no well (or the view mode has none).
pub const NO_WELL: u8 = 0xFF;

code_enum! {
    /// Where the tip's disparity came from.
    TipSource: u8 {
        /// No tip this cycle.
        None = 0,
        /// The window search at the tip (census), agreeing with the marker's outline or alone.
        TipSearch = 1,
        /// The marker's outline in both views (the census disagreed or found nothing).
        Outline = 2,
        /// The dense half-resolution map at the tip.
        DenseMap = 3,
        /// The window search at the marker's proximal end (nothing at the tip).
        ProximalEnd = 4,
        /// An external depth image (a depth unit's frame).
        ExternalDepth = 5,
        /// No new frame this cycle: the last measurement stands.
        LastFrame = 6,
    }
}

impl TipSource {
    /// Short name (explain, MCAP).
    pub const fn name(self) -> &'static str {
        match self {
            Self::None => "none",
            Self::TipSearch => "tip search",
            Self::Outline => "marker outline",
            Self::DenseMap => "dense map",
            Self::ProximalEnd => "proximal end",
            Self::ExternalDepth => "external depth",
            Self::LastFrame => "last frame",
        }
    }
}

bitflags::bitflags! {
    /// Conditions of the tip measurement in a [`DecisionRecord`].
    #[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default)]
    pub struct TipFlags: u8 {
        /// A new frame was measured this cycle.
        const NEW_FRAME = 0x01;
        /// The tip is consistent with the previous frame's (same instrument, small jump).
        const CONSISTENT = 0x02;
        /// The disparity is fresh: it may drive motion in depth (`dz`); otherwise `dz` is 0.
        const DEPTH_FRESH = 0x04;
        /// The disparity jumped and the outlier gate kept the last accepted one.
        const DEPTH_GATED = 0x08;
        /// The frame was rejected (wrong size, unrectifiable) or repeats an earlier one.
        const FRAME_UNUSED = 0x10;
    }
}

code_enum! {
    /// The command selector's rule behind its choice (control.rs, rules 1 to 5).
    SelectReason: u8 {
        /// No tip to aim at.
        NoTip = 0,
        /// The error was not finite.
        NotFinite = 1,
        /// Every axis inside its dead band.
        DeadBand = 2,
        /// An axis outside its dead band but not past the start margin (hysteresis).
        Hysteresis = 3,
        /// The moving axis came back inside its stop fraction.
        Settled = 4,
        /// A reversal waits for the dwell time after the last move.
        ReverseDwell = 5,
        /// A new move on the axis with the largest normalised error.
        Start = 6,
        /// The move in progress goes on.
        Continue = 7,
        /// A larger error on another axis, but not by the switch ratio: the moving axis keeps
        /// its turn.
        AxisKept = 8,
        /// Another axis took over the move (larger by the switch ratio).
        AxisSwitch = 9,
    }
}

impl SelectReason {
    /// What the rule means, for a person reading a run.
    pub const fn describe(self) -> &'static str {
        match self {
            Self::NoTip => "no tip measured",
            Self::NotFinite => "error not finite",
            Self::DeadBand => "inside the dead band",
            Self::Hysteresis => "outside the dead band, within the start margin",
            Self::Settled => "moving axis back inside its stop fraction",
            Self::ReverseDwell => "reversal waits for the dwell time",
            Self::Start => "started on the largest error",
            Self::Continue => "move goes on",
            Self::AxisKept => "moving axis keeps its turn",
            Self::AxisSwitch => "another axis took over",
        }
    }
}

code_enum! {
    /// The safety supervisor's check that decided the cycle's robot frame.
    Verdict: u8 {
        /// The requested move passed every check and was sent.
        Passed = 0,
        /// Tracking, and the selector asked for no move.
        NoMoveAsked = 1,
        /// Disarmed: no motion is ever sent.
        Disarmed = 2,
        /// An emergency stop is latched.
        EmergencyStop = 3,
        /// A fault is latched (see `faults`).
        Fault = 4,
        /// Armed: SET_LIMIT sent, waiting for its acknowledgement.
        SettingLimits = 5,
        /// Counting consistent frames before tracking resumes.
        Resuming = 6,
        /// Waiting for the robot to acknowledge the last STOP.
        AwaitingStopAck = 7,
        /// The console is silent (console-loss policy hold).
        ConsoleLost = 8,
        /// The frame is older than allowed (this cycle).
        FrameStale = 9,
        /// The instrument was lost (this cycle).
        TrackLost = 10,
        /// The tip jumped or changed instrument (this cycle).
        TipInconsistent = 11,
        /// The move points into a limit the robot reports reached.
        LimitReached = 12,
        /// The move episode reached the maximum continuous move time.
        MaxMoveTime = 13,
        /// The robot's pose is older than the reply timeout.
        RobotStale = 14,
        /// The move's speed was 0 after the supervisor's cap.
        ZeroSpeed = 15,
    }
}

impl Verdict {
    /// What the check means, for a person reading a run.
    pub const fn describe(self) -> &'static str {
        match self {
            Self::Passed => "move passed every check",
            Self::NoMoveAsked => "no move asked",
            Self::Disarmed => "disarmed",
            Self::EmergencyStop => "emergency stop latched",
            Self::Fault => "fault latched",
            Self::SettingLimits => "setting the limits (SET_LIMIT not yet acknowledged)",
            Self::Resuming => "counting consistent frames to resume",
            Self::AwaitingStopAck => "waiting for the robot to acknowledge STOP",
            Self::ConsoleLost => "console silent",
            Self::FrameStale => "frame stale",
            Self::TrackLost => "track lost",
            Self::TipInconsistent => "tip jumped or changed instrument",
            Self::LimitReached => "limit reached in that direction",
            Self::MaxMoveTime => "maximum continuous move time",
            Self::RobotStale => "robot pose stale",
            Self::ZeroSpeed => "speed capped to 0",
        }
    }
}

/// Names of the latched faults in `faults`, for a person reading a run.
pub fn fault_names(faults: ControllerFaults) -> impl Iterator<Item = &'static str> {
    [
        (ControllerFaults::ROBOT_TIMEOUT, "robot link silent"),
        (ControllerFaults::ROBOT_FAULT, "robot reported a fault"),
        (ControllerFaults::LIMIT_MISMATCH, "pose outside the limits"),
        (
            ControllerFaults::LIMIT_NOT_ACKED,
            "SET_LIMIT not acknowledged",
        ),
        (ControllerFaults::CONFIG, "configuration rejected"),
        (ControllerFaults::STOP_NOT_ACKED, "STOP not acknowledged"),
        (ControllerFaults::CLOCK, "clock stepped back"),
        (ControllerFaults::UNCOMMANDED_MOTION, "uncommanded motion"),
    ]
    .into_iter()
    .filter(move |(f, _)| faults.contains(*f))
    .map(|(_, name)| name)
}

/// One cycle's decision, fixed size (see the module doc).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct DecisionRecord {
    /// Cycle counter (the telemetry's).
    pub cycle: u32,
    /// Controller time of the cycle, microseconds.
    pub time_us: u64,
    /// Supervisor state after the cycle.
    pub state: SupervisorState,
    /// Measured tip x*, y*, d*, 1/16 px (valid unless `tip_source` is `None`).
    pub tip: [i32; 3],
    /// Where the tip's disparity came from.
    pub tip_source: TipSource,
    /// Conditions of the measurement.
    pub tip_flags: TipFlags,
    /// Desired view x, y, d, 1/16 px.
    pub desired: [i32; 3],
    /// The well the desired view sits in (strongest membership), or [`NO_WELL`].
    pub well: u8,
    /// Activity, 0..=10 000 for 0..1 (as in telemetry).
    pub activity: u16,
    /// Posture, depth and tracking scores, 0..=[`SCORE_SCALE`].
    pub factors: [u8; 3],
    /// The activity's fallback flags (`ActivityFlags` bits).
    pub activity_flags: u8,
    /// The error dx, dy, dz the selector saw, 1/16 px, saturated to i16 (0 without a tip).
    pub error: [i16; 3],
    /// What the selector asked for: a move's type, or `None` for no move.
    pub choice: Option<MessageType>,
    /// The selector's rule.
    pub reason: SelectReason,
    /// The supervisor's check.
    pub verdict: Verdict,
    /// Faults latched after the cycle.
    pub faults: ControllerFaults,
    /// The robot frame sent this cycle.
    pub command: MessageType,
    /// Its speed, per mille (0 unless a move).
    pub speed: u16,
}

impl DecisionRecord {
    /// Payload length.
    pub const LEN: usize = 4 + 8 + 1 + 12 + 1 + 1 + 12 + 1 + 2 + 3 + 1 + 6 + 1 + 1 + 1 + 2 + 1 + 2;

    pub(crate) fn check(&self) -> Result<(), InvalidField> {
        if self.activity > crate::console::ACTIVITY_SCALE {
            return Err(InvalidField::new("activity", i64::from(self.activity)));
        }
        if let Some(&f) = self.factors.iter().find(|&&f| f > SCORE_SCALE) {
            return Err(InvalidField::new("factors", i64::from(f)));
        }
        if self.choice.is_some_and(|c| !c.is_move()) {
            return Err(InvalidField::new(
                "choice",
                self.choice.map_or(0, |c| i64::from(c as u8)),
            ));
        }
        if !self.command.is_robot_command() {
            return Err(InvalidField::new("command", i64::from(self.command as u8)));
        }
        Ok(())
    }

    pub(crate) fn emit(&self, w: &mut Writer<'_>) {
        w.u32(self.cycle);
        w.u64(self.time_us);
        w.u8(self.state.code());
        for v in self.tip {
            w.i32(v);
        }
        w.u8(self.tip_source.code());
        w.u8(self.tip_flags.bits());
        for v in self.desired {
            w.i32(v);
        }
        w.u8(self.well);
        w.u16(self.activity);
        for v in self.factors {
            w.u8(v);
        }
        w.u8(self.activity_flags);
        for v in self.error {
            w.i16(v);
        }
        w.u8(self.choice.map_or(0, |c| c as u8));
        w.u8(self.reason.code());
        w.u8(self.verdict.code());
        w.u16(self.faults.bits());
        w.u8(self.command as u8);
        w.u16(self.speed);
    }

    pub(crate) fn parse(payload: &[u8]) -> Result<Self, ParseError> {
        let msg_type = MessageType::Decision;
        let mut r = Reader::new(payload);
        let short = || bad_len(msg_type, Self::LEN, payload);
        let invalid = |field, value: u16| ParseError::InvalidField {
            msg_type,
            field,
            value: i64::from(value),
        };
        let cycle = r.u32().ok_or_else(short)?;
        let time_us = r.u64().ok_or_else(short)?;
        let s = r.u8().ok_or_else(short)?;
        let state = SupervisorState::from_code(s).ok_or(invalid("state", s.into()))?;
        let mut tip = [0i32; 3];
        for v in &mut tip {
            *v = r.i32().ok_or_else(short)?;
        }
        let s = r.u8().ok_or_else(short)?;
        let tip_source = TipSource::from_code(s).ok_or(invalid("tip_source", s.into()))?;
        let f = r.u8().ok_or_else(short)?;
        let tip_flags = TipFlags::from_bits(f).ok_or(invalid("tip_flags", f.into()))?;
        let mut desired = [0i32; 3];
        for v in &mut desired {
            *v = r.i32().ok_or_else(short)?;
        }
        let well = r.u8().ok_or_else(short)?;
        let activity = r.u16().ok_or_else(short)?;
        let mut factors = [0u8; 3];
        for v in &mut factors {
            *v = r.u8().ok_or_else(short)?;
        }
        let activity_flags = r.u8().ok_or_else(short)?;
        let mut error = [0i16; 3];
        for v in &mut error {
            *v = r.i16().ok_or_else(short)?;
        }
        let c = r.u8().ok_or_else(short)?;
        let choice = match c {
            0 => None,
            c => Some(
                MessageType::from_code(c)
                    .filter(|t| t.is_move())
                    .ok_or(invalid("choice", c.into()))?,
            ),
        };
        let s = r.u8().ok_or_else(short)?;
        let reason = SelectReason::from_code(s).ok_or(invalid("reason", s.into()))?;
        let s = r.u8().ok_or_else(short)?;
        let verdict = Verdict::from_code(s).ok_or(invalid("verdict", s.into()))?;
        let f = r.u16().ok_or_else(short)?;
        let faults = ControllerFaults::from_bits(f).ok_or(invalid("faults", f))?;
        let c = r.u8().ok_or_else(short)?;
        let command = MessageType::from_code(c)
            .filter(|t| t.is_robot_command())
            .ok_or(invalid("command", c.into()))?;
        let speed = r.u16().ok_or_else(short)?;
        finish(msg_type, Self::LEN, payload, &r)?;
        let d = Self {
            cycle,
            time_us,
            state,
            tip,
            tip_source,
            tip_flags,
            desired,
            well,
            activity,
            factors,
            activity_flags,
            error,
            choice,
            reason,
            verdict,
            faults,
            command,
            speed,
        };
        d.check()
            .map_err(|InvalidField { field, value }| ParseError::InvalidField {
                msg_type,
                field,
                value,
            })?;
        Ok(d)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::console::ControllerMessage;
    use crate::{FrameDecoder, Message, encode};

    #[test]
    fn a_decision_record_round_trips_and_fits_the_control_links() {
        let d = crate::examples::decision();
        let mut buf = [0u8; crate::MAX_WIRE_LEN];
        let n = encode(
            &Message::Controller(ControllerMessage::Decision(d)),
            9,
            &mut buf,
        )
        .expect("encodes");
        // The console's decoder is sized for the control links.
        let mut dec = FrameDecoder::<{ crate::CONTROL_LINK_ENCODED_LEN }>::new();
        let mut got = None;
        dec.for_each_frame(&buf[..n], |f| {
            if let Ok(Message::Controller(m)) = Message::parse(&f.expect("a frame")) {
                got = Some(m);
            }
        });
        assert_eq!(got, Some(ControllerMessage::Decision(d)));
    }

    #[test]
    fn invalid_fields_are_refused_by_name() {
        let mut d = crate::examples::decision();
        d.choice = Some(MessageType::StopManipulation);
        let mut buf = [0u8; crate::MAX_WIRE_LEN];
        let e = encode(
            &Message::Controller(ControllerMessage::Decision(d)),
            0,
            &mut buf,
        );
        assert!(
            matches!(
                e,
                Err(crate::EncodeError::InvalidField {
                    field: "choice",
                    ..
                })
            ),
            "{e:?}"
        );
        let mut w = [0u8; DecisionRecord::LEN];
        let mut d = crate::examples::decision();
        d.verdict = Verdict::ZeroSpeed;
        d.emit(&mut Writer::new(&mut w));
        // Byte 54 is the verdict: an unknown code is named.
        w[54] = 99;
        assert!(matches!(
            DecisionRecord::parse(&w),
            Err(ParseError::InvalidField {
                field: "verdict",
                ..
            })
        ));
        assert!(matches!(
            DecisionRecord::parse(&w[..10]),
            Err(ParseError::BadLength { .. })
        ));
    }
}
