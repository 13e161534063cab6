//! Messages as the bytes a link carries.

use autoscope_protocol::{MAX_WIRE_LEN, Message, encode};

/// `m` framed with sequence number `seq` (COBS, CRC, the terminating zero).
///
/// # Panics
/// If `m` does not encode: a test's own message is then malformed.
pub fn wire(m: &Message<'_>, seq: u16) -> Vec<u8> {
    let mut b = vec![0u8; MAX_WIRE_LEN];
    let n = encode(m, seq, &mut b).expect("the test's message encodes");
    b.truncate(n);
    b
}
