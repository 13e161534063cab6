//! The incremental decoder on recorded, split, corrupted, truncated and oversized streams.

mod common;

use autoscope_protocol::robot::{Command, Direction};
use autoscope_protocol::stream::*;
use autoscope_protocol::*;
use autoscope_testkit::{Draw, seeded};
use common::{encode_vec, samples};

/// Every outcome of feeding `stream` in chunks of `chunk` bytes.
#[derive(Debug, PartialEq)]
enum Outcome {
    Frame(MessageType, u16, Vec<u8>),
    Error(FrameError),
}

fn decode_all<const N: usize>(stream: &[u8], chunk: usize) -> Vec<Outcome> {
    let mut dec = FrameDecoder::<N>::new();
    let mut out = Vec::new();
    for piece in stream.chunks(chunk.max(1)) {
        dec.for_each_frame(piece, |r| match r {
            Ok(frame) => {
                // Never a frame whose CRC does not match its contents.
                let mut bytes = vec![VERSION, frame.msg_type as u8];
                bytes.extend_from_slice(&frame.seq.to_le_bytes());
                bytes.extend_from_slice(frame.payload);
                assert_eq!(CRC32C.checksum(&bytes), frame.crc, "frame with a bad CRC");
                out.push(Outcome::Frame(
                    frame.msg_type,
                    frame.seq,
                    frame.payload.to_vec(),
                ));
            }
            Err(error) => out.push(Outcome::Error(error)),
        });
    }
    out
}

fn recorded_stream() -> (Vec<u8>, Vec<Outcome>) {
    let mut stream = Vec::new();
    let mut want = Vec::new();
    for (_, msg, seq) in samples() {
        let wire = encode_vec(&msg, seq);
        stream.extend_from_slice(&wire);
        let mut payload = vec![0u8; msg.payload_len()];
        // Payload bytes = the decoded frame minus header and CRC.
        let mut dec = FrameDecoder::<MAX_ENCODED_LEN>::new();
        if let FeedResult::Frame { frame, .. } = dec.feed(&wire) {
            payload.copy_from_slice(frame.payload);
        }
        want.push(Outcome::Frame(msg.msg_type(), seq, payload));
    }
    (stream, want)
}

#[test]
fn recorded_stream_decodes_at_every_chunk_size() {
    let (stream, want) = recorded_stream();
    for chunk in 1..=stream.len() {
        assert_eq!(
            decode_all::<MAX_ENCODED_LEN>(&stream, chunk),
            want,
            "chunk size {chunk}"
        );
    }
}

#[test]
fn garbage_in_front_of_a_frame_is_skipped_byte_by_byte() {
    let (stream, want) = recorded_stream();
    let mut rng = seeded(7, 1);
    for garbage_len in [1usize, 2, 5, 17, 64, 300] {
        let mut s: Vec<u8> = (0..garbage_len).map(|_| rng.byte() | 1).collect();
        s.extend_from_slice(&stream);
        let got = decode_all::<MAX_ENCODED_LEN>(&s, 7);
        // The first frame is recovered despite the glued garbage; nothing else changes.
        assert_eq!(got, want, "garbage of {garbage_len} bytes");
    }
}

#[test]
fn random_streams_never_panic_nor_yield_bad_frames() {
    let mut rng = seeded(0x5EED, 1);
    let mut frames = 0;
    for case in 0..60_000 {
        let len = rng.below(200) as usize;
        let zero_every = 1 + rng.below(40);
        let s: Vec<u8> = (0..len)
            .map(|_| {
                if rng.below(zero_every) == 0 {
                    0
                } else {
                    rng.byte()
                }
            })
            .collect();
        let chunk = 1 + (case % 13);
        frames += decode_all::<64>(&s, chunk)
            .iter()
            .filter(|o| matches!(o, Outcome::Frame(..)))
            .count();
    }
    // Random bytes essentially never carry a valid CRC-32C.
    assert_eq!(frames, 0);
}

#[test]
fn mutated_streams_only_yield_original_frames() {
    let (stream, want) = recorded_stream();
    let originals: Vec<_> = want.iter().collect();
    let mut rng = seeded(0xC0FFEE, 1);
    for case in 0..50_000 {
        let mut s = stream.clone();
        let edits = 1 + rng.below(4);
        for _ in 0..edits {
            let at = rng.below(s.len() as u64) as usize;
            match rng.below(4) {
                0 => s[at] ^= 1 << rng.below(8),
                1 => {
                    s.remove(at);
                }
                2 => s.insert(at, rng.byte()),
                _ => s[at] = 0,
            }
        }
        let chunk = 1 + (case % 97);
        for o in decode_all::<MAX_ENCODED_LEN>(&s, chunk) {
            if let Outcome::Frame(..) = o {
                assert!(originals.contains(&&o), "a mutated stream produced {o:?}");
            }
        }
    }
}

#[test]
fn truncated_frames_are_errors() {
    let wire = encode_vec(
        &Message::RobotCommand(Command::Move {
            direction: Direction::Up,
            speed: 400,
        }),
        9,
    );
    let body = &wire[..wire.len() - 1];
    for keep in 1..body.len() {
        let mut s = body[..keep].to_vec();
        s.push(0);
        let got = decode_all::<64>(&s, 3);
        assert_eq!(got.len(), 1, "keep {keep}");
        assert!(
            matches!(
                got[0],
                Outcome::Error(
                    FrameError::BadCobs | FrameError::BadCrc { .. } | FrameError::TooShort { .. }
                )
            ),
            "keep {keep}: {:?}",
            got[0]
        );
    }
    // A frame too short to hold a header and CRC.
    assert_eq!(
        decode_all::<64>(&[0x04, 1, 2, 3, 0], 1),
        vec![Outcome::Error(FrameError::TooShort { len: 3 })]
    );
}

#[test]
fn oversized_frames_are_reported_and_the_next_frame_survives() {
    let chunk = FrameChunk {
        frame_id: 1,
        offset: 0,
        data: &[0xAB; 100],
    };
    let big = encode_vec(&Message::Stream(StreamMessage::Chunk(chunk)), 1);
    let small_msg = Message::RobotCommand(Command::Stop);
    let small = encode_vec(&small_msg, 2);
    let mut s = big.clone();
    s.extend_from_slice(&small);
    let got = decode_all::<64>(&s, 5);
    assert_eq!(got[0], Outcome::Error(FrameError::Overlong { limit: 64 }));
    assert_eq!(got.len(), 2, "{got:?}");
    assert_eq!(
        got[1],
        Outcome::Frame(MessageType::StopManipulation, 2, vec![])
    );
    // The encoder refuses payloads beyond the maximum, and short buffers.
    let too_big = FrameChunk {
        frame_id: 1,
        offset: 0,
        data: &[1u8; MAX_CHUNK_DATA + 1],
    };
    let mut buf = [0u8; MAX_WIRE_LEN + 16];
    assert!(matches!(
        encode(&Message::Stream(StreamMessage::Chunk(too_big)), 0, &mut buf),
        Err(EncodeError::InvalidField { field: "data", .. })
    ));
    assert!(matches!(
        encode(&small_msg, 0, &mut buf[..5]),
        Err(EncodeError::BufferTooSmall { .. })
    ));
}

/// A hand-built frame with a good CRC.
fn raw_frame(version: u8, msg_type: u8, payload: &[u8]) -> Vec<u8> {
    let mut f = vec![version, msg_type, 1, 0];
    f.extend_from_slice(payload);
    let crc = CRC32C.checksum(&f);
    f.extend_from_slice(&crc.to_le_bytes());
    let mut out = vec![0u8; cobs::max_encoded_len(f.len()) + 1];
    let n = cobs::encode(&f, &mut out).unwrap();
    out.truncate(n);
    out.push(0);
    out
}

#[test]
fn version_type_and_payload_errors_are_named() {
    assert_eq!(
        decode_all::<64>(&raw_frame(2, 0x16, &[]), 1),
        vec![Outcome::Error(FrameError::BadVersion { version: 2 })]
    );
    assert_eq!(
        decode_all::<64>(&raw_frame(VERSION, 0x7F, &[]), 1),
        vec![Outcome::Error(FrameError::UnknownType { msg_type: 0x7F })]
    );
    let parse = |t: u8, p: &[u8]| {
        let wire = raw_frame(VERSION, t, p);
        let mut dec = FrameDecoder::<64>::new();
        match dec.feed(&wire) {
            FeedResult::Frame { frame, .. } => Message::parse(&frame).map(|_| ()),
            other => panic!("{other:?}"),
        }
    };
    assert_eq!(
        parse(0x10, &[1]),
        Err(ParseError::BadLength {
            msg_type: MessageType::MoveLeft,
            expected: 2,
            got: 1
        })
    );
    assert_eq!(
        parse(0x10, &[0xE9, 0x03]),
        Err(ParseError::InvalidField {
            msg_type: MessageType::MoveLeft,
            field: "speed",
            value: 1001
        })
    );
    assert!(matches!(
        parse(0x16, &[0]),
        Err(ParseError::BadLength { .. })
    ));
    assert!(matches!(
        parse(0x30, &[0; 22].map(|_| 0x7F)),
        Err(ParseError::InvalidField { .. })
    ));
    // SET_LIMIT with min > max is refused.
    let mut lim = [0u8; 24];
    lim[0..4].copy_from_slice(&10i32.to_le_bytes());
    assert!(matches!(
        parse(0x17, &lim),
        Err(ParseError::InvalidField { field: "pan", .. })
    ));
}

#[test]
fn sequence_tracker_names_loss_duplicates_and_reordering() {
    let mut t = SeqTracker::new();
    assert_eq!(t.observe(65534), SeqEvent::First);
    assert_eq!(t.observe(65535), SeqEvent::InOrder);
    assert_eq!(t.observe(0), SeqEvent::InOrder);
    assert_eq!(t.observe(0), SeqEvent::Duplicate);
    assert_eq!(t.observe(3), SeqEvent::Gap { lost: 2 });
    assert_eq!(t.observe(2), SeqEvent::Reordered { behind: 1 });
    assert_eq!(t.observe(4), SeqEvent::InOrder);
    assert_eq!((t.lost, t.duplicates, t.reordered), (2, 1, 1));
}

fn frame_messages(id: u32, payload: &[u8], chunk: usize) -> Vec<Vec<u8>> {
    let header = FrameHeader {
        frame_id: id,
        width: 4,
        height: 2,
        layout: Layout::Separate,
        pixel_format: PixelFormat::Gray8,
        timestamp_us: 0,
    };
    assert_eq!(header.payload_len(), payload.len());
    let mut out = vec![encode_vec(
        &Message::Stream(StreamMessage::Header(header)),
        0,
    )];
    for (i, c) in payload.chunks(chunk).enumerate() {
        let m = StreamMessage::Chunk(FrameChunk {
            frame_id: id,
            offset: (i * chunk) as u32,
            data: c,
        });
        out.push(encode_vec(&Message::Stream(m), 0));
    }
    let end = StreamMessage::End(FrameEnd {
        frame_id: id,
        checksum: frame_checksum(payload),
    });
    out.push(encode_vec(&Message::Stream(end), 0));
    out
}

fn assemble(wires: &[Vec<u8>], buf: &mut [u8]) -> (Vec<Vec<u8>>, Vec<AssembleError>) {
    let mut asm = FrameAssembler::new(buf);
    let mut frames = Vec::new();
    let mut errors = Vec::new();
    let mut dec = FrameDecoder::<MAX_ENCODED_LEN>::new();
    for w in wires {
        let FeedResult::Frame { frame, .. } = dec.feed(w) else {
            panic!()
        };
        let Ok(Message::Stream(m)) = Message::parse(&frame) else {
            panic!()
        };
        match asm.push(&m) {
            Ok(Some((_, bytes))) => frames.push(bytes.to_vec()),
            Ok(None) => {}
            Err(e) => errors.push(e),
        }
    }
    (frames, errors)
}

#[test]
fn assembler_delivers_only_complete_verified_frames() {
    let payload: Vec<u8> = (0..16).collect();
    let msgs = frame_messages(5, &payload, 5);
    let mut buf = [0u8; 64];
    assert_eq!(assemble(&msgs, &mut buf), (vec![payload.clone()], vec![]));

    // A lost chunk drops the frame whole.
    let mut lossy = msgs.clone();
    lossy.remove(2);
    let (frames, errors) = assemble(&lossy, &mut buf);
    assert!(frames.is_empty());
    assert!(matches!(errors[0], AssembleError::OutOfOrderChunk { .. }));

    // A frame larger than the buffer is refused.
    let (frames, errors) = assemble(&msgs, &mut buf[..8]);
    assert!(frames.is_empty());
    assert_eq!(
        errors[0],
        AssembleError::FrameTooLarge {
            len: 16,
            capacity: 8
        }
    );

    // A wrong checksum is caught.
    let mut bad = msgs.clone();
    let last = bad.len() - 1;
    bad[last] = encode_vec(
        &Message::Stream(StreamMessage::End(FrameEnd {
            frame_id: 5,
            checksum: 1,
        })),
        0,
    );
    let (frames, errors) = assemble(&bad, &mut buf);
    assert!(frames.is_empty());
    assert!(matches!(errors[0], AssembleError::BadChecksum { .. }));
}
