//! Seeded byte faults over any [`Port`]: the one injector behind the HIL emulator's links and
//! the runtime's own fault tests.
//!
//! [`ByteFaults`] flips one bit of a byte or loses it, with fixed probabilities, drawing from a
//! generator the caller passes in, so a faulty run replays exactly from its seed.
//! [`FaultyPort`] puts one injector on each direction of a [`Port`] and can pull the cable
//! after a given number of written bytes, mid-frame, as an unplugged serial port does.

use std::io;
use std::vec::Vec;

use rand_core::RngCore;

use crate::Port;

/// Counters of one injector.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize)]
pub struct ByteFaultStats {
    /// Bytes offered to the injector.
    pub bytes: u64,
    /// Bytes passed on with one bit flipped.
    pub corrupted: u64,
    /// Bytes lost.
    pub dropped: u64,
}

/// Flips and drops bytes with fixed probabilities, from a seeded generator.
///
/// A probability of 0 (or not a number) draws nothing from the generator, so a clean
/// injector leaves the generator's sequence untouched; 1 or more always fires.
#[derive(Debug, Clone)]
pub struct ByteFaults<R> {
    corrupt: f64,
    drop: f64,
    rng: R,
    /// Counters.
    pub stats: ByteFaultStats,
}

impl<R: RngCore> ByteFaults<R> {
    /// Flips a bit of a byte with probability `corrupt` and loses a byte with probability
    /// `drop` (tested first), drawing from `rng`.
    pub fn new(corrupt: f64, drop: f64, rng: R) -> Self {
        Self {
            corrupt,
            drop,
            rng,
            stats: ByteFaultStats::default(),
        }
    }

    /// Passes every byte unchanged.
    pub fn clean() -> Self
    where
        R: Default,
    {
        Self::new(0.0, 0.0, R::default())
    }

    /// Uniform in `[0, 1)` from the top 53 bits of a draw.
    fn unit(&mut self) -> f64 {
        (self.rng.next_u64() >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
    }

    fn chance(&mut self, p: f64) -> bool {
        p > 0.0 && self.unit() < p
    }

    /// Appends `bytes` to `out` after the faults.
    pub fn apply(&mut self, bytes: &[u8], out: &mut Vec<u8>) {
        for &b in bytes {
            self.stats.bytes += 1;
            if self.chance(self.drop) {
                self.stats.dropped += 1;
                continue;
            }
            if self.chance(self.corrupt) {
                self.stats.corrupted += 1;
                out.push(b ^ (1u8 << (self.rng.next_u64() % 8)));
            } else {
                out.push(b);
            }
        }
    }
}

/// A [`Port`] whose bytes pass through a [`ByteFaults`] each way, and whose cable can be
/// pulled after a number of written bytes.
pub struct FaultyPort<P, R> {
    inner: P,
    tx: ByteFaults<R>,
    rx: ByteFaults<R>,
    unplug_after: Option<u64>,
    written: u64,
    unplugged: bool,
    scratch: Vec<u8>,
}

impl<P: Port, R: RngCore + Send> FaultyPort<P, R> {
    /// `inner` with `tx` on the bytes written and `rx` on the bytes read.
    pub fn new(inner: P, tx: ByteFaults<R>, rx: ByteFaults<R>) -> Self {
        Self {
            inner,
            tx,
            rx,
            unplug_after: None,
            written: 0,
            unplugged: false,
            scratch: Vec::new(),
        }
    }

    /// Pulls the cable once `bytes` bytes have been written: the write that crosses the mark
    /// delivers only the bytes before it and fails, as does every read and write after it.
    pub fn unplug_after(mut self, bytes: u64) -> Self {
        self.unplug_after = Some(bytes);
        self
    }

    /// The counters of the written and the read direction.
    pub fn stats(&self) -> (ByteFaultStats, ByteFaultStats) {
        (self.tx.stats, self.rx.stats)
    }

    /// Whether the cable has been pulled.
    pub fn is_unplugged(&self) -> bool {
        self.unplugged
    }

    fn unplugged_error() -> io::Error {
        io::Error::new(io::ErrorKind::BrokenPipe, "the cable was pulled")
    }
}

impl<P: Port, R: RngCore + Send> Port for FaultyPort<P, R> {
    fn read_available(&mut self, buf: &mut [u8]) -> io::Result<usize> {
        if self.unplugged {
            return Err(Self::unplugged_error());
        }
        let n = self.inner.read_available(buf)?;
        self.scratch.clear();
        self.rx.apply(&buf[..n], &mut self.scratch);
        // Faults only lose bytes: what is left fits where it came from.
        let kept = self.scratch.len();
        buf[..kept].copy_from_slice(&self.scratch);
        Ok(kept)
    }

    fn write_bytes(&mut self, bytes: &[u8]) -> io::Result<()> {
        if self.unplugged {
            return Err(Self::unplugged_error());
        }
        let room = self
            .unplug_after
            .map_or(u64::MAX, |limit| limit.saturating_sub(self.written));
        // Without a mark the room is u64::MAX, which no write reaches.
        let pulled = bytes.len() as u64 >= room;
        let sent = if pulled {
            &bytes[..room as usize]
        } else {
            bytes
        };
        self.written += sent.len() as u64;
        self.scratch.clear();
        self.tx.apply(sent, &mut self.scratch);
        self.inner.write_bytes(&self.scratch)?;
        if pulled {
            self.unplugged = true;
            return Err(Self::unplugged_error());
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::MemPort;
    use rand_pcg::Pcg32;

    fn faults(corrupt: f64, drop: f64, stream: u64) -> ByteFaults<Pcg32> {
        ByteFaults::new(corrupt, drop, Pcg32::new(5, stream))
    }

    fn read_all(port: &mut impl Port) -> Vec<u8> {
        let mut buf = vec![0u8; 1 << 16];
        let n = port.read_available(&mut buf).unwrap();
        buf.truncate(n);
        buf
    }

    #[test]
    fn faults_flip_one_bit_or_lose_a_byte_at_their_rates_and_replay_from_the_seed() {
        let data: Vec<u8> = (0..20_000u32).map(|i| (i % 251) as u8).collect();
        let run = || {
            let mut f = faults(0.05, 0.02, 1);
            let mut out = Vec::new();
            f.apply(&data, &mut out);
            (out, f.stats)
        };
        let (out, stats) = run();
        assert_eq!(run(), (out.clone(), stats), "same seed, same faults");
        assert_eq!(stats.bytes, 20_000);
        assert_eq!(out.len() as u64, 20_000 - stats.dropped);
        // 2 % lost, 5 % of the rest flipped: well inside 4 sigma of the binomials.
        assert!((300..500).contains(&stats.dropped), "{stats:?}");
        assert!((800..1160).contains(&stats.corrupted), "{stats:?}");
        // Without losses every byte is its original or differs from it in exactly one bit.
        let mut f = faults(0.05, 0.0, 3);
        let mut out = Vec::new();
        f.apply(&data, &mut out);
        let bits: Vec<u32> = data
            .iter()
            .zip(&out)
            .map(|(a, b)| (a ^ b).count_ones())
            .collect();
        assert!(bits.iter().all(|&n| n <= 1));
        assert_eq!(bits.iter().sum::<u32>() as u64, f.stats.corrupted);
    }

    #[test]
    fn a_clean_injector_passes_everything_and_draws_nothing() {
        let mut f = ByteFaults::new(0.0, 0.0, Pcg32::new(5, 1));
        let mut out = Vec::new();
        f.apply(b"abc", &mut out);
        assert_eq!(out, b"abc");
        let mut untouched = Pcg32::new(5, 1);
        assert_eq!(f.rng.next_u64(), untouched.next_u64());
    }

    #[test]
    fn a_faulty_port_corrupts_both_ways_and_its_cable_can_be_pulled_mid_write() {
        let (a, mut peer) = MemPort::pair(1 << 16);
        let mut port = FaultyPort::new(a, faults(1.0, 0.0, 1), faults(0.0, 1.0, 2));
        port.write_bytes(&[0u8; 64]).unwrap();
        let got = read_all(&mut peer);
        assert_eq!(got.len(), 64);
        assert!(
            got.iter().all(|b| b.count_ones() == 1),
            "one bit flipped in each"
        );
        peer.write_bytes(b"lost").unwrap();
        assert_eq!(read_all(&mut port), b"", "every read byte dropped");
        assert_eq!(port.stats().1.dropped, 4);

        let (a, mut peer) = MemPort::pair(1 << 16);
        let mut port =
            FaultyPort::new(a, faults(0.0, 0.0, 1), faults(0.0, 0.0, 2)).unplug_after(10);
        port.write_bytes(b"0123456").unwrap();
        assert!(!port.is_unplugged(), "7 of 10 bytes written");
        let err = port.write_bytes(b"789abc").unwrap_err();
        assert_eq!(err.kind(), io::ErrorKind::BrokenPipe);
        assert!(port.is_unplugged());
        assert_eq!(
            read_all(&mut peer),
            b"0123456789",
            "the bytes before the mark arrived"
        );
        assert!(port.write_bytes(b"x").is_err());
        let mut buf = [0u8; 4];
        assert!(port.read_available(&mut buf).is_err());
    }
}
