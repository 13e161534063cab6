//! Golden byte vectors: docs/protocol.md lists the exact wire bytes of one sample of every
//! message type; this test checks the code against the document, both ways.

mod common;

use autoscope_protocol::{FeedResult, FrameDecoder, MAX_ENCODED_LEN, Message, MessageType};
use common::{encode_vec, hex, samples};

const SPEC: &str = include_str!("../../docs/protocol.md");

/// The `name: hex` lines of the spec's ```golden block.
fn spec_vectors() -> Vec<(String, Vec<u8>)> {
    let block = SPEC
        .split("```golden")
        .nth(1)
        .expect("docs/protocol.md has a ```golden block")
        .split("```")
        .next()
        .unwrap();
    block
        .lines()
        .filter(|l| !l.trim().is_empty())
        .map(|l| {
            let (name, bytes) = l.split_once(':').expect("name: hex");
            let bytes = bytes
                .split_whitespace()
                .map(|b| u8::from_str_radix(b, 16).expect("hex byte"))
                .collect();
            (name.trim().to_string(), bytes)
        })
        .collect()
}

#[test]
fn every_message_type_has_a_sample() {
    let s = samples();
    for t in MessageType::ALL {
        assert!(
            s.iter().any(|(_, m, _)| m.msg_type() == *t),
            "no golden sample for {t:?}"
        );
    }
}

#[test]
fn code_matches_the_spec_golden_vectors() {
    if std::env::var_os("AUTOSCOPE_PRINT_GOLDEN").is_some() {
        for (name, msg, seq) in samples() {
            println!("{name}: {}", hex(&encode_vec(&msg, seq)));
        }
    }
    let spec = spec_vectors();
    let code = samples();
    assert_eq!(
        spec.len(),
        code.len(),
        "spec and code list different samples"
    );
    for ((spec_name, spec_bytes), (name, msg, seq)) in spec.iter().zip(&code) {
        assert_eq!(spec_name, name);
        let bytes = encode_vec(msg, *seq);
        assert_eq!(
            hex(&bytes),
            hex(spec_bytes),
            "{name}: the code's encoding differs from docs/protocol.md"
        );
        // And the spec's bytes decode to the sample.
        let mut dec = FrameDecoder::<MAX_ENCODED_LEN>::new();
        match dec.feed(spec_bytes) {
            FeedResult::Frame { frame, remaining } => {
                assert!(remaining.is_empty());
                assert_eq!(frame.seq, *seq);
                assert_eq!(Message::parse(&frame).unwrap(), *msg, "{name}");
            }
            other => panic!("{name}: spec bytes do not decode: {other:?}"),
        }
    }
}

#[test]
fn crc_is_crc32c() {
    // The standard check value of CRC-32C.
    assert_eq!(
        autoscope_protocol::CRC32C.checksum(b"123456789"),
        0xE306_9283
    );
}
