//! Property tests: every message survives encode -> decode -> parse unchanged, at any
//! sequence number, and the encoder never writes past its worst-case length.

mod common;

use autoscope_protocol::console::*;
use autoscope_protocol::robot::*;
use autoscope_protocol::sensor::ErgoSample;
use autoscope_protocol::stream::*;
use autoscope_protocol::{
    FeedResult, FrameDecoder, MAX_ENCODED_LEN, MAX_WIRE_LEN, Message, MessageType, encode,
    wire_len_for_payload,
};
use proptest::prelude::*;

fn direction() -> impl Strategy<Value = Direction> {
    prop::sample::select(Direction::ALL.to_vec())
}

fn msg_type() -> impl Strategy<Value = MessageType> {
    prop::sample::select(MessageType::ALL.to_vec())
}

fn range() -> impl Strategy<Value = (i32, i32)> {
    (any::<i32>(), any::<i32>()).prop_map(|(a, b)| (a.min(b), a.max(b)))
}

fn robot_command() -> impl Strategy<Value = Command> {
    prop_oneof![
        (direction(), 1u16..=MAX_SPEED)
            .prop_map(|(direction, speed)| Command::Move { direction, speed }),
        Just(Command::Stop),
        Just(Command::Heartbeat),
        Just(Command::StatusRequest),
        (range(), range(), range()).prop_map(|(p, t, i)| Command::SetLimit(Limits {
            pan_mdeg: p,
            tilt_mdeg: t,
            insertion_um: i
        })),
    ]
}

fn nack_reason() -> impl Strategy<Value = NackReason> {
    prop::sample::select(vec![
        NackReason::InvalidParameter,
        NackReason::LimitReached,
        NackReason::Fault,
        NackReason::NoLimits,
        NackReason::Unsupported,
    ])
}

fn robot_reply() -> impl Strategy<Value = Reply> {
    prop_oneof![
        (any::<u16>(), msg_type()).prop_map(|(seq, acked)| Reply::Ack { seq, acked }),
        (any::<u16>(), msg_type(), nack_reason()).prop_map(|(seq, acked, reason)| Reply::Nack {
            seq,
            acked,
            reason
        }),
        (
            any::<i32>(),
            any::<i32>(),
            any::<i32>(),
            any::<bool>(),
            0u8..64,
            0u16..64
        )
            .prop_map(|(p, t, i, moving, l, f)| Reply::Status(Status {
                pan_mdeg: p,
                tilt_mdeg: t,
                insertion_um: i,
                moving,
                limits_reached: LimitFlags::from_bits_truncate(l),
                faults: RobotFaults::from_bits_truncate(f),
            })),
    ]
}

fn ergo() -> impl Strategy<Value = ErgoSample> {
    (
        any::<u8>(),
        0u8..64,
        any::<u64>(),
        prop::array::uniform6(-18_000i16..=18_000),
    )
        .prop_map(
            |(sensor_id, valid_mask, timestamp_us, angles_cdeg)| ErgoSample {
                sensor_id,
                valid_mask,
                timestamp_us,
                angles_cdeg,
            },
        )
}

fn console_command() -> impl Strategy<Value = ConsoleCommand> {
    prop_oneof![
        Just(ConsoleCommand::Arm),
        Just(ConsoleCommand::Disarm),
        Just(ConsoleCommand::EmergencyStop),
        Just(ConsoleCommand::StatusRequest),
        (any::<u16>(), any::<i32>())
            .prop_map(|(param, value)| ConsoleCommand::SetParam { param, value }),
        any::<u16>().prop_map(|param| ConsoleCommand::GetParam { param }),
    ]
}

fn state() -> impl Strategy<Value = SupervisorState> {
    prop::sample::select(SupervisorState::ALL.to_vec())
}

fn telemetry() -> impl Strategy<Value = Telemetry> {
    let robot_cmds: Vec<_> = MessageType::ALL
        .iter()
        .copied()
        .filter(|t| t.is_robot_command())
        .collect();
    (
        (any::<u32>(), any::<u64>(), state()),
        prop::option::of(prop::sample::select(robot_cmds)),
        (any::<u16>(), 0u16..0x800),
        (
            prop::array::uniform3(any::<i32>()),
            prop::array::uniform3(any::<i32>()),
        ),
        (0u16..=ACTIVITY_SCALE, any::<u8>()),
        (any::<u32>(), any::<u32>(), any::<u32>()),
    )
        .prop_map(
            |((cycle, time_us, state), command, (speed, f), (tip, desired), (activity, n), c)| {
                Telemetry {
                    cycle,
                    time_us,
                    state,
                    command,
                    speed,
                    flags: TelemetryFlags::from_bits_truncate(f),
                    tip,
                    desired,
                    activity,
                    instruments: n,
                    cycle_us: c.0,
                    deadline_misses: c.1,
                    frames_dropped: c.2,
                }
            },
        )
}

fn controller_message() -> impl Strategy<Value = ControllerMessage> {
    prop_oneof![
        telemetry().prop_map(ControllerMessage::Telemetry),
        (
            any::<u64>(),
            prop::sample::select(EventCode::ALL.to_vec()),
            any::<i32>()
        )
            .prop_map(|(time_us, code, value)| ControllerMessage::Event(Event {
                time_us,
                code,
                value
            })),
        (any::<u16>(), any::<i32>())
            .prop_map(|(param, value)| ControllerMessage::ParamValue { param, value }),
        (
            any::<u16>(),
            any::<i32>(),
            prop::sample::select(RefuseReason::ALL.to_vec())
        )
            .prop_map(|(param, value, reason)| ControllerMessage::ParamRefused {
                param,
                value,
                reason
            }),
        (
            state(),
            0u16..32,
            any::<u64>(),
            any::<u32>(),
            any::<u32>(),
            any::<u32>()
        )
            .prop_map(
                |(state, f, uptime_us, frames, deadline_misses, events_dropped)| {
                    ControllerMessage::Status(StatusReport {
                        state,
                        faults: ControllerFaults::from_bits_truncate(f),
                        uptime_us,
                        frames,
                        deadline_misses,
                        events_dropped,
                    })
                }
            ),
    ]
}

fn header() -> impl Strategy<Value = FrameHeader> {
    (
        any::<u32>(),
        1u16..=2048,
        1u16..=MAX_DIMENSION,
        prop::sample::select(vec![
            Layout::SideBySide,
            Layout::Separate,
            Layout::LeftPlusDepth,
        ]),
        prop::sample::select(vec![PixelFormat::Rgb8, PixelFormat::Gray8]),
        any::<u64>(),
    )
        .prop_map(
            |(frame_id, w, height, layout, pixel_format, timestamp_us)| {
                let width = if layout == Layout::SideBySide {
                    w * 2
                } else {
                    w
                };
                FrameHeader {
                    frame_id,
                    width,
                    height,
                    layout,
                    pixel_format,
                    timestamp_us,
                }
            },
        )
}

/// Round-trips `msg` and checks the encoded length bound.
fn round_trip(msg: Message<'_>, seq: u16) -> Result<(), TestCaseError> {
    let mut wire = [0u8; MAX_WIRE_LEN];
    let n = encode(&msg, seq, &mut wire).map_err(|e| TestCaseError::fail(e.to_string()))?;
    prop_assert!(n <= wire_len_for_payload(msg.payload_len()));
    prop_assert_eq!(wire[n - 1], 0);
    prop_assert!(!wire[..n - 1].contains(&0));
    let mut dec = FrameDecoder::<MAX_ENCODED_LEN>::new();
    match dec.feed(&wire[..n]) {
        FeedResult::Frame { frame, remaining } => {
            prop_assert!(remaining.is_empty());
            prop_assert_eq!(frame.seq, seq);
            prop_assert_eq!(frame.msg_type, msg.msg_type());
            prop_assert_eq!(Message::parse(&frame), Ok(msg));
        }
        other => return Err(TestCaseError::fail(format!("{other:?}"))),
    }
    Ok(())
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 512, ..ProptestConfig::default() })]

    #[test]
    fn robot_commands(m in robot_command(), seq in any::<u16>()) {
        round_trip(Message::RobotCommand(m), seq)?;
    }

    #[test]
    fn robot_replies(m in robot_reply(), seq in any::<u16>()) {
        round_trip(Message::RobotReply(m), seq)?;
    }

    #[test]
    fn ergo_samples(m in ergo(), seq in any::<u16>()) {
        round_trip(Message::Sensor(m), seq)?;
    }

    #[test]
    fn console_commands(m in console_command(), seq in any::<u16>()) {
        round_trip(Message::Console(m), seq)?;
    }

    #[test]
    fn controller_messages(m in controller_message(), seq in any::<u16>()) {
        round_trip(Message::Controller(m), seq)?;
    }

    #[test]
    fn frame_headers(h in header(), seq in any::<u16>()) {
        round_trip(Message::Stream(StreamMessage::Header(h)), seq)?;
    }

    #[test]
    fn frame_chunks(
        frame_id in any::<u32>(),
        offset in any::<u32>(),
        data in prop::collection::vec(any::<u8>(), 1..=MAX_CHUNK_DATA),
        seq in any::<u16>(),
    ) {
        let chunk = FrameChunk { frame_id, offset, data: &data };
        round_trip(Message::Stream(StreamMessage::Chunk(chunk)), seq)?;
    }

    #[test]
    fn frame_ends(frame_id in any::<u32>(), checksum in any::<u32>(), seq in any::<u16>()) {
        round_trip(Message::Stream(StreamMessage::End(FrameEnd { frame_id, checksum })), seq)?;
    }

    /// The header's bare payload (as recordings store it) round-trips; a short one is refused.
    #[test]
    fn frame_header_payload_bytes(h in header()) {
        let b = h.to_bytes();
        prop_assert_eq!(FrameHeader::from_bytes(&b).ok(), Some(h));
        prop_assert!(FrameHeader::from_bytes(&b[..FrameHeader::LEN - 1]).is_err());
    }
}
