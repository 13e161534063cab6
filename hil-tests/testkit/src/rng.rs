//! One seeded generator for every test: PCG-32 streams (`rand_pcg`, the generator the
//! controller itself takes), so that a seed and a stream name one sequence everywhere.

pub use rand_core::RngCore;
pub use rand_pcg::Pcg32;

/// The generator of `stream` from `seed`; different streams of one seed are independent.
pub fn seeded(seed: u64, stream: u64) -> Pcg32 {
    Pcg32::new(seed, stream)
}

/// Draws the tests need, on any generator.
pub trait Draw: RngCore {
    /// Uniform in `[0, 1)`, 53 bits.
    fn unit(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 / (1u64 << 53) as f64
    }

    /// Uniform in `0..n` (`0` when `n` is 0); the modulo bias is below 2^-32 for the small
    /// `n` tests use.
    fn below(&mut self, n: u64) -> u64 {
        self.next_u64() % n.max(1)
    }

    /// Uniform in `[lo, hi)`.
    fn range(&mut self, lo: f64, hi: f64) -> f64 {
        lo + (hi - lo) * self.unit()
    }

    /// One byte.
    fn byte(&mut self) -> u8 {
        self.next_u32() as u8
    }
}

impl<R: RngCore + ?Sized> Draw for R {}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_seed_and_a_stream_name_one_sequence() {
        let (mut a, mut b, mut c) = (seeded(7, 1), seeded(7, 1), seeded(7, 2));
        let (x, y, z): (Vec<u64>, Vec<u64>, Vec<u64>) = (0..8)
            .map(|_| (a.next_u64(), b.next_u64(), c.next_u64()))
            .fold((vec![], vec![], vec![]), |mut v, (p, q, r)| {
                v.0.push(p);
                v.1.push(q);
                v.2.push(r);
                v
            });
        assert_eq!(x, y);
        assert_ne!(x, z);
    }

    #[test]
    fn draws_stay_in_their_ranges() {
        let mut r = seeded(1, 1);
        for _ in 0..10_000 {
            let u = r.unit();
            assert!((0.0..1.0).contains(&u));
            assert!(r.below(7) < 7);
            let v = r.range(-2.0, 3.0);
            assert!((-2.0..3.0).contains(&v));
        }
        assert_eq!(r.below(0), 0);
    }
}
