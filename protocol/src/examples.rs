//! One example of every message, every field set: the golden vectors of `docs/protocol.md`
//! (`protocol/tests/golden.rs` checks the code against them), for tests here and in the
//! tools that show or check messages, and for a robot bridge's own tests.

use crate::console::*;
use crate::decision::*;
use crate::robot::*;
use crate::sensor::ErgoSample;
use crate::stream::*;
use crate::{Message, MessageType};

/// The example frame chunk's bytes: both COBS edge values (0x00, 0xFF) and an 0xFE.
pub const CHUNK_DATA: &[u8] = &[0x00, 0x01, 0x02, 0xFE, 0xFF, 0x00];

/// How many examples [`all`] gives: one a message type.
pub const COUNT: usize = 32;

/// The example decision record: the controller moving right on a new, consistent tip.
pub fn decision() -> DecisionRecord {
    DecisionRecord {
        cycle: 1234,
        time_us: 41_133_000,
        state: SupervisorState::Tracking,
        tip: [5120, 3856, 480],
        tip_source: TipSource::TipSearch,
        tip_flags: TipFlags::NEW_FRAME | TipFlags::CONSISTENT | TipFlags::DEPTH_FRESH,
        desired: [4400, 3800, 512],
        well: 1,
        activity: 8125,
        factors: [180, 200, 150],
        activity_flags: 0,
        error: [736, 56, -32],
        choice: Some(MessageType::MoveRight),
        reason: SelectReason::Start,
        verdict: Verdict::Passed,
        faults: ControllerFaults::empty(),
        command: MessageType::MoveRight,
        speed: 310,
    }
}

/// The example link health report: the robot link with a few of each loss.
pub fn link_health() -> LinkHealth {
    LinkHealth {
        link: LinkId::Robot,
        frames: 1800,
        decode_errors: 3,
        rejected: 1,
        seq_gaps: 2,
        overflow: 0,
        unmatched: 4,
        tx_dropped: 0,
        last_rx_age_ms: 12,
    }
}

/// The example robot health report: the robot moving, 2460 acknowledged commands.
pub fn robot_health() -> RobotHealth {
    RobotHealth {
        time_us: 41_150_000,
        status: Some(Status {
            pan_mdeg: -12_500,
            tilt_mdeg: 4_200,
            insertion_um: 85_000,
            moving: true,
            limits_reached: LimitFlags::empty(),
            faults: RobotFaults::empty(),
        }),
        status_age_ms: 18,
        acks: 2460,
        nacks: 3,
        timeouts: 0,
        ack_latency_us: 2_150,
        ack_latency_max_us: 9_800,
        camera_frames: 1234,
    }
}

/// One named example of every message type, with its sequence number: the golden vectors.
pub fn all() -> [(&'static str, Message<'static>, u16); COUNT] {
    use Message::*;
    let mv = |direction, speed| RobotCommand(Command::Move { direction, speed });
    let telemetry = Telemetry {
        cycle: 1234,
        time_us: 41_133_000,
        state: SupervisorState::Tracking,
        command: Some(MessageType::MoveLeft),
        speed: 350,
        flags: TelemetryFlags::TIP_VALID | TelemetryFlags::DESIRED_VALID,
        tip: [7680, 8640, 512],
        desired: [7600, 8700, 520],
        activity: 8125,
        instruments: 2,
        cycle_us: 9_870,
        deadline_misses: 0,
        frames_dropped: 3,
    };
    [
        ("MOVE_LEFT", mv(Direction::Left, 500), 1),
        ("MOVE_RIGHT", mv(Direction::Right, 1000), 2),
        ("MOVE_UP", mv(Direction::Up, 1), 3),
        ("MOVE_DOWN", mv(Direction::Down, 250), 4),
        ("MOVE_FORWARD", mv(Direction::Forward, 100), 5),
        ("MOVE_BACK", mv(Direction::Back, 999), 6),
        ("STOP_MANIPULATION", RobotCommand(Command::Stop), 7),
        (
            "SET_LIMIT",
            RobotCommand(Command::SetLimit(Limits {
                pan_mdeg: (-30_000, 30_000),
                tilt_mdeg: (-20_000, 25_000),
                insertion_um: (40_000, 160_000),
            })),
            8,
        ),
        ("HEARTBEAT", RobotCommand(Command::Heartbeat), 9),
        (
            "ROBOT_STATUS_REQUEST",
            RobotCommand(Command::StatusRequest),
            0xFFFF,
        ),
        (
            "ACK",
            RobotReply(Reply::Ack {
                seq: 7,
                acked: MessageType::StopManipulation,
            }),
            100,
        ),
        (
            "NACK",
            RobotReply(Reply::Nack {
                seq: 2,
                acked: MessageType::MoveRight,
                reason: NackReason::LimitReached,
            }),
            101,
        ),
        (
            "ROBOT_STATUS",
            RobotReply(Reply::Status(Status {
                pan_mdeg: 30_000,
                tilt_mdeg: -1_250,
                insertion_um: 95_500,
                moving: true,
                limits_reached: LimitFlags::PAN_MAX,
                faults: RobotFaults::empty(),
            })),
            102,
        ),
        (
            "ERGO_SAMPLE",
            Sensor(ErgoSample {
                sensor_id: 3,
                valid_mask: 0x3F,
                timestamp_us: 1_000_000,
                angles_cdeg: [2_500, -1_000, 1_500, 4_500, 9_000, -500],
            }),
            55,
        ),
        ("ARM", Console(ConsoleCommand::Arm), 1),
        ("DISARM", Console(ConsoleCommand::Disarm), 2),
        ("EMERGENCY_STOP", Console(ConsoleCommand::EmergencyStop), 3),
        (
            "SET_PARAM",
            Console(ConsoleCommand::SetParam {
                param: 3,
                value: -42,
            }),
            4,
        ),
        (
            "GET_PARAM",
            Console(ConsoleCommand::GetParam { param: 3 }),
            5,
        ),
        (
            "CONSOLE_STATUS_REQUEST",
            Console(ConsoleCommand::StatusRequest),
            6,
        ),
        ("CONSOLE_HEARTBEAT", Console(ConsoleCommand::Heartbeat), 7),
        (
            "TELEMETRY",
            Controller(ControllerMessage::Telemetry(telemetry)),
            1234,
        ),
        (
            "EVENT",
            Controller(ControllerMessage::Event(Event {
                time_us: 5_000_000,
                code: EventCode::TrackLost,
                value: 0,
            })),
            1235,
        ),
        (
            "PARAM_VALUE",
            Controller(ControllerMessage::ParamValue {
                param: 3,
                value: 12,
            }),
            1236,
        ),
        (
            "PARAM_REFUSED",
            Controller(ControllerMessage::ParamRefused {
                param: 3,
                value: -42,
                reason: RefuseReason::OutOfRange,
            }),
            1237,
        ),
        (
            "CONTROLLER_STATUS",
            Controller(ControllerMessage::Status(StatusReport {
                state: SupervisorState::ArmedIdle,
                faults: ControllerFaults::empty(),
                uptime_us: 60_000_000,
                frames: 1800,
                deadline_misses: 1,
                events_dropped: 0,
            })),
            1238,
        ),
        (
            "LINK_HEALTH",
            Controller(ControllerMessage::LinkHealth(link_health())),
            1239,
        ),
        (
            "DECISION",
            Controller(ControllerMessage::Decision(decision())),
            1240,
        ),
        (
            "ROBOT_HEALTH",
            Controller(ControllerMessage::RobotHealth(robot_health())),
            1241,
        ),
        (
            "FRAME_HEADER",
            Stream(StreamMessage::Header(FrameHeader {
                frame_id: 17,
                width: 1920,
                height: 1080,
                layout: Layout::SideBySide,
                pixel_format: PixelFormat::Rgb8,
                timestamp_us: 566_666,
            })),
            40,
        ),
        (
            "FRAME_CHUNK",
            Stream(StreamMessage::Chunk(FrameChunk {
                frame_id: 17,
                offset: 4096,
                data: CHUNK_DATA,
            })),
            41,
        ),
        (
            "FRAME_END",
            Stream(StreamMessage::End(FrameEnd {
                frame_id: 17,
                checksum: 0xDEAD_BEEF,
            })),
            42,
        ),
    ]
}
