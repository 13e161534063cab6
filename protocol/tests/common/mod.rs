//! Shared test fixtures: one sample of every message type (the golden vectors), encoded.
#![allow(dead_code)]

use autoscope_protocol::{Message, encode};

/// One named sample of every message type, with its sequence number (the protocol's examples).
pub fn samples() -> Vec<(&'static str, Message<'static>, u16)> {
    autoscope_protocol::examples::all().to_vec()
}

pub fn encode_vec(msg: &Message<'_>, seq: u16) -> Vec<u8> {
    let mut buf = vec![0u8; autoscope_protocol::MAX_WIRE_LEN];
    let n = encode(msg, seq, &mut buf).expect("sample encodes");
    buf.truncate(n);
    buf
}

pub fn hex(bytes: &[u8]) -> String {
    bytes
        .iter()
        .map(|b| format!("{b:02x}"))
        .collect::<Vec<_>>()
        .join(" ")
}
