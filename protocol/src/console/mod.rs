//! Console link: per-cycle telemetry and events to the console, operator commands back.

use crate::InvalidField;
use crate::MessageType;
use crate::error::ParseError;
use crate::robot::{bad_len, finish};
use crate::wire::{Reader, Writer};

mod message;
pub use message::*;

/// Fixed-point scale of positions and disparities in telemetry: 1/16 pixel.
pub const POSITION_SCALE: i32 = 16;
/// Scale of `activity` in telemetry: 10 000 = 1.0.
pub const ACTIVITY_SCALE: u16 = 10_000;

use crate::code_enum;

code_enum! {
    /// State of the controller's safety supervisor.
    SupervisorState: u8 {
        /// Not armed: no motion command is ever sent.
        Disarmed = 0,
        /// Armed, limits set, waiting for a consistent track.
        ArmedIdle = 1,
        /// Following the instrument.
        Tracking = 2,
        /// Track lost or data stale: STOP sent, waiting for consistent frames.
        Holding = 3,
        /// A watchdog or robot fault: STOP sent; needs disarm and re-arm.
        Fault = 4,
        /// Emergency stop latched until an explicit re-arm.
        EmergencyStopped = 5,
    }
}

code_enum! {
    /// What happened, in an [`Event`].
    EventCode: u16 {
        /// The supervisor was armed.
        Armed = 1,
        /// The supervisor was disarmed.
        Disarmed = 2,
        /// Emergency stop from the console (value 0).
        EmergencyStop = 3,
        /// The instrument of interest was lost (value 0) or jumped / changed (value 1).
        TrackLost = 4,
        /// The instrument is tracked consistently again.
        TrackRegained = 5,
        /// No valid robot frame within the timeout (value: ms since the last).
        RobotTimeout = 6,
        /// The frame was too old (value: age in ms).
        FrameStale = 7,
        /// Ergonomic sensor data missing or stale (value -1).
        SensorStale = 8,
        /// A move was refused because the robot reports the limit reached (value: direction).
        LimitReached = 9,
        /// The robot reported faults (value: its STATUS fault bits; 0 when SET_LIMIT was not
        /// acknowledged in time).
        RobotFault = 10,
        /// A parameter changed (value: parameter id).
        ParamChanged = 11,
        /// A move lasted the maximum continuous time and was stopped (value: ms).
        MaxMoveTime = 12,
        /// The robot acknowledged STOP.
        StopAcknowledged = 13,
        /// The robot refused a command (value: reason code).
        RobotNack = 14,
        /// The robot's pose is outside the limits sent with SET_LIMIT.
        LimitMismatch = 15,
        /// Reserved: deadline misses are counted in telemetry, not sent as events.
        DeadlineMiss = 16,
        /// A frame was rejected: wrong size or an invalid depth image (value: its frame id).
        FrameRejected = 17,
        /// Sensor data came back fresh.
        SensorRestored = 18,
        /// The robot moved while it should stand (value: axis 0 pan, 1 tilt, 2 insertion;
        /// -1 the robot reported motion with every axis held).
        UncommandedMotion = 19,
        /// STOP was not acknowledged within the stop timeout (value: ms waited).
        StopNotAcknowledged = 20,
        /// The controller's clock stepped backwards (value: ms).
        ClockBackwards = 21,
        /// No console frame within the console timeout (value: ms of silence).
        ConsoleLost = 22,
        /// The console is heard again.
        ConsoleRestored = 23,
        /// A frame was not used because it repeats an earlier one (value: 1 frame id not
        /// increasing, 2 capture time not increasing or in the future, 3 same content).
        FrameRepeated = 24,
    }
}

code_enum! {
    /// Why the controller refused a parameter change.
    RefuseReason: u8 {
        /// No parameter has this id.
        UnknownParam = 1,
        /// The value is outside the parameter's range.
        OutOfRange = 2,
        /// The parameter can only change while disarmed.
        NotWhileArmed = 3,
    }
}

bitflags::bitflags! {
    /// Per-cycle condition flags in [`Telemetry`].
    #[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default)]
    pub struct TelemetryFlags: u16 {
        /// `tip` holds a valid measurement this cycle.
        const TIP_VALID = 0x0001;
        /// `desired` holds the attractor state.
        const DESIRED_VALID = 0x0002;
        /// Ergonomic sensor data is missing: activity uses its fallback.
        const SENSOR_MISSING = 0x0004;
        /// Ergonomic sensor data is stale: activity uses its fallback.
        const SENSOR_STALE = 0x0008;
        /// Ergonomic sensor data was invalid (NaN or out of range) and ignored.
        const SENSOR_INVALID = 0x0010;
        /// The robot has not replied within its timeout.
        const ROBOT_STALE = 0x0020;
        /// The frame was older than the allowed age.
        const FRAME_STALE = 0x0040;
        /// The robot reports a limit reached.
        const LIMIT_REACHED = 0x0080;
        /// Depth came from an external reconstruction unit, not the stereo engine.
        const EXTERNAL_DEPTH = 0x0100;
        /// The fixed-target baseline controller is selected.
        const BASELINE = 0x0200;
        /// The tracker hit a capacity (runs or labels); the result may be partial.
        const TRACK_CAPACITY = 0x0400;
    }
}

bitflags::bitflags! {
    /// Faults latched in the controller.
    #[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default)]
    pub struct ControllerFaults: u16 {
        /// The robot stopped replying.
        const ROBOT_TIMEOUT = 0x0001;
        /// The robot reported a fault.
        const ROBOT_FAULT = 0x0002;
        /// The robot's pose left the limits that were set.
        const LIMIT_MISMATCH = 0x0004;
        /// The robot never acknowledged SET_LIMIT.
        const LIMIT_NOT_ACKED = 0x0008;
        /// A configuration value was rejected.
        const CONFIG = 0x0010;
        /// The robot never acknowledged STOP within the stop timeout.
        const STOP_NOT_ACKED = 0x0020;
        /// The controller's clock stepped backwards.
        const CLOCK = 0x0040;
        /// The robot moved while it should stand.
        const UNCOMMANDED_MOTION = 0x0080;
    }
}

/// Per-cycle telemetry.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct Telemetry {
    /// Cycle counter.
    pub cycle: u32,
    /// Controller time at the start of the cycle, microseconds.
    pub time_us: u64,
    /// Supervisor state after the cycle.
    pub state: SupervisorState,
    /// Robot command sent this cycle, if any.
    pub command: Option<MessageType>,
    /// Speed of a move command, per mille (0 otherwise).
    pub speed: u16,
    /// Condition flags.
    pub flags: TelemetryFlags,
    /// Measured tip x*, y*, d* in 1/16 px (valid with `TIP_VALID`).
    pub tip: [i32; 3],
    /// Desired x, y, d in 1/16 px (valid with `DESIRED_VALID`).
    pub desired: [i32; 3],
    /// Activity, 0..=10 000 for 0..1.
    pub activity: u16,
    /// Number of instruments tracked.
    pub instruments: u8,
    /// Compute time of the cycle before, microseconds, as the runtime measured it (0 where
    /// nothing measures it).
    pub cycle_us: u32,
    /// Deadline misses since start.
    pub deadline_misses: u32,
    /// Frames dropped since start (malformed, oversized or late).
    pub frames_dropped: u32,
}

impl Telemetry {
    /// Payload length.
    pub const LEN: usize = 4 + 8 + 1 + 1 + 2 + 2 + 12 + 12 + 2 + 1 + 4 + 4 + 4;
}

/// Something that happened, with a context value.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct Event {
    /// Controller time, microseconds.
    pub time_us: u64,
    /// What happened.
    pub code: EventCode,
    /// Context (see [`EventCode`]).
    pub value: i32,
}

impl Event {
    /// Payload length.
    pub const LEN: usize = 14;
}

/// Answer to a status request.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct StatusReport {
    /// Supervisor state.
    pub state: SupervisorState,
    /// Latched faults.
    pub faults: ControllerFaults,
    /// Controller time, microseconds.
    pub uptime_us: u64,
    /// Frames processed.
    pub frames: u32,
    /// Deadline misses.
    pub deadline_misses: u32,
    /// Events since start that did not fit a cycle's event list (the supervisor's and the
    /// controller's together; the supervisor's are kept first), and console requests beyond
    /// those a cycle holds for its answers (they go unanswered). Not 0: the log has gaps.
    pub events_dropped: u32,
}

impl StatusReport {
    /// Payload length.
    pub const LEN: usize = 1 + 2 + 8 + 4 + 4 + 4;
}

code_enum! {
    /// The link a [`LinkHealth`] report describes.
    LinkId: u8 {
        /// The robot link.
        Robot = 0,
        /// The ergonomic-sensor link.
        Sensor = 1,
        /// The console link.
        Console = 2,
    }
}

/// Counters of one of the controller's serial links since start, so that whoever debugs a
/// robot bridge, a sensor or a console sees what the controller received and threw away.
/// The controller sends one link's report per cycle, in turn.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct LinkHealth {
    /// Which link.
    pub link: LinkId,
    /// Frames accepted (good CRC, parsed, of this link).
    pub frames: u32,
    /// Candidates the decoder rejected: bad COBS, bad CRC, too short, overlong, another
    /// protocol version, an unknown type.
    pub decode_errors: u32,
    /// Frames with a good CRC whose payload did not parse, or of another link's type.
    pub rejected: u32,
    /// Frames the sender numbered that never arrived (sequence gaps).
    pub seq_gaps: u32,
    /// Accepted frames dropped because one cycle's capacity was full.
    pub overflow: u32,
    /// Replies that answer nothing sent (robot ACKs naming a frame never sent, or sent with
    /// another type); 0 on the other links.
    pub unmatched: u32,
    /// Frames for this link that could not be sent (encoding failed or did not fit).
    pub tx_dropped: u32,
    /// Milliseconds since the last accepted frame, `u32::MAX` if none arrived yet.
    pub last_rx_age_ms: u32,
}

/// What the controller knows of the robot and the camera, for the console's robot panel: the
/// robot's last reported pose and faults, how its replies come (counts, latency, timeouts),
/// and how many camera frames the controller took. Sent in turn with the [`LinkHealth`]
/// reports.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct RobotHealth {
    /// Controller time of the report, us (rates are differences of two reports).
    pub time_us: u64,
    /// The robot's last STATUS, if one arrived.
    pub status: Option<crate::robot::Status>,
    /// Milliseconds since that STATUS, `u32::MAX` if none arrived yet.
    pub status_age_ms: u32,
    /// ACKs that matched a frame sent.
    pub acks: u32,
    /// NACKs.
    pub nacks: u32,
    /// Times the robot's replies stopped for longer than the reply timeout while armed.
    pub timeouts: u32,
    /// Time from sending a frame to its ACK, us, for the last ACK; `u32::MAX` if none yet.
    pub ack_latency_us: u32,
    /// The longest such time since start, us.
    pub ack_latency_max_us: u32,
    /// Camera frames the controller took (new frames handed to a cycle) since start.
    pub camera_frames: u32,
}

impl RobotHealth {
    /// Payload length.
    pub const LEN: usize = 8 + 1 + 12 + 1 + 2 + 7 * 4;
    const HAS_STATUS: u8 = 0x01;
    const MOVING: u8 = 0x02;

    /// Milliseconds since the robot's last STATUS, `None` if none arrived yet.
    pub fn status_age(&self) -> Option<u32> {
        (self.status_age_ms != u32::MAX).then_some(self.status_age_ms)
    }

    /// The last ACK's latency, us, `None` if no ACK matched yet.
    pub fn ack_latency(&self) -> Option<u32> {
        (self.ack_latency_us != u32::MAX).then_some(self.ack_latency_us)
    }
}

impl LinkId {
    /// The link's name in logs and on the console.
    pub const fn name(self) -> &'static str {
        match self {
            Self::Robot => "robot",
            Self::Sensor => "sensor",
            Self::Console => "console",
        }
    }
}

impl LinkHealth {
    /// Payload length.
    pub const LEN: usize = 1 + 8 * 4;

    /// Milliseconds since the last accepted frame, `None` if none arrived yet.
    pub fn last_frame_age_ms(&self) -> Option<u32> {
        (self.last_rx_age_ms != u32::MAX).then_some(self.last_rx_age_ms)
    }

    /// The counters in their wire order: `frames`, `decode_errors`, `rejected`, `seq_gaps`,
    /// `overflow`, `unmatched`, `tx_dropped`, `last_rx_age_ms`.
    pub const fn counters(&self) -> [u32; 8] {
        [
            self.frames,
            self.decode_errors,
            self.rejected,
            self.seq_gaps,
            self.overflow,
            self.unmatched,
            self.tx_dropped,
            self.last_rx_age_ms,
        ]
    }
}
