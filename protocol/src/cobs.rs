//! Consistent Overhead Byte Stuffing (Cheshire and Baker, 1999).
//!
//! COBS removes every 0x00 from a frame so that 0x00 can delimit frames on the wire. Each block
//! starts with a code byte `c` (1..=255): `c - 1` data bytes follow, then an implied 0x00 unless
//! `c == 255` or the block ends the frame. Overhead is at most one byte per 254 bytes.

/// Largest encoded size of `len` bytes, without the delimiter.
pub const fn max_encoded_len(len: usize) -> usize {
    len + len / 254 + 1
}

/// Encodes `src` into `dst`, returns the encoded length or `None` if `dst` is too small.
pub fn encode(src: &[u8], dst: &mut [u8]) -> Option<usize> {
    let mut code_pos = 0usize;
    let mut out = 1usize;
    let mut code: u8 = 1;
    // Reserve the first code byte.
    *dst.get_mut(0)? = 0;
    for &byte in src {
        if byte == 0 {
            *dst.get_mut(code_pos)? = code;
            code_pos = out;
            *dst.get_mut(out)? = 0;
            out += 1;
            code = 1;
        } else {
            *dst.get_mut(out)? = byte;
            out += 1;
            code += 1;
            if code == 0xFF {
                *dst.get_mut(code_pos)? = code;
                code_pos = out;
                *dst.get_mut(out)? = 0;
                out += 1;
                code = 1;
            }
        }
    }
    *dst.get_mut(code_pos)? = code;
    Some(out)
}

/// Checks that `src` is one well-formed COBS block chain (its code bytes land exactly on its
/// end and it holds no 0x00), without decoding. Cheap: one step per block.
pub fn is_well_formed(src: &[u8]) -> bool {
    chain_lands_on_end(src) && !src.contains(&0)
}

/// Whether the code bytes of `src` chain exactly to its end (the cheap half of
/// [`is_well_formed`], for input known to hold no 0x00).
pub(crate) fn chain_lands_on_end(src: &[u8]) -> bool {
    let mut i = 0usize;
    while let Some(&code) = src.get(i) {
        if code == 0 {
            return false;
        }
        i += code as usize;
    }
    i == src.len() && !src.is_empty()
}

/// Decodes `src` (no delimiter) into `dst`; returns the decoded length, or `None` if `src` is
/// malformed or `dst` too small.
pub fn decode(src: &[u8], dst: &mut [u8]) -> Option<usize> {
    let mut i = 0usize;
    let mut out = 0usize;
    while i < src.len() {
        let code = src[i] as usize;
        if code == 0 {
            return None;
        }
        let block = src.get(i + 1..i + code)?;
        if block.contains(&0) {
            return None;
        }
        dst.get_mut(out..out + block.len())?.copy_from_slice(block);
        out += block.len();
        i += code;
        if code != 0xFF && i < src.len() {
            *dst.get_mut(out)? = 0;
            out += 1;
        }
    }
    Some(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn round_trip(src: &[u8]) {
        let mut enc = [0u8; 1200];
        let n = encode(src, &mut enc).unwrap();
        assert!(n <= max_encoded_len(src.len()));
        assert!(!enc[..n].contains(&0));
        assert!(is_well_formed(&enc[..n]));
        let mut dec = [0u8; 1200];
        let m = decode(&enc[..n], &mut dec).unwrap();
        assert_eq!(&dec[..m], src);
    }

    #[test]
    fn known_vectors() {
        // Examples from the COBS paper / Wikipedia.
        let cases: &[(&[u8], &[u8])] = &[
            (&[0x00], &[0x01, 0x01]),
            (&[0x00, 0x00], &[0x01, 0x01, 0x01]),
            (&[0x11, 0x22, 0x00, 0x33], &[0x03, 0x11, 0x22, 0x02, 0x33]),
            (&[0x11, 0x22, 0x33, 0x44], &[0x05, 0x11, 0x22, 0x33, 0x44]),
            (&[0x11, 0x00, 0x00, 0x00], &[0x02, 0x11, 0x01, 0x01, 0x01]),
        ];
        for (src, want) in cases {
            let mut enc = [0u8; 16];
            let n = encode(src, &mut enc).unwrap();
            assert_eq!(&enc[..n], *want);
        }
    }

    #[test]
    fn long_runs_and_edges() {
        let mut v = [0u8; 1000];
        for (i, b) in v.iter_mut().enumerate() {
            *b = (i % 255 + 1) as u8;
        }
        for len in [0, 1, 253, 254, 255, 256, 508, 509, 1000] {
            round_trip(&v[..len]);
        }
        v[254] = 0;
        v[500] = 0;
        round_trip(&v);
    }

    #[test]
    fn malformed_input_is_rejected() {
        let mut dst = [0u8; 8];
        assert_eq!(decode(&[0x05, 0x11], &mut dst), None);
        assert_eq!(decode(&[0x00], &mut dst), None);
        assert_eq!(decode(&[0x03, 0x00, 0x01], &mut dst), None);
        let mut small = [0u8; 4];
        assert_eq!(decode(&[0x09, 1, 2, 3, 4, 5, 6, 7, 8], &mut small), None);
        assert!(!is_well_formed(&[0x05, 0x11]));
        assert!(!is_well_formed(&[]));
    }
}
