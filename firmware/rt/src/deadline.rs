//! Deadline misses of the fixed-period loop, each counted once.
//!
//! A cycle misses its deadline when its compute time exceeds the period, or when the loop
//! finds the next start already past (a slow poll, the recording's disk sync). A cycle that
//! overran also makes the next start late; that is the same miss, so it is not counted again.

/// Counts the loop's deadline misses.
#[derive(Debug, Clone)]
pub struct DeadlineMeter {
    period_us: u64,
    misses: u32,
    last_overran: bool,
}

impl DeadlineMeter {
    /// A meter for a loop of period `period_us`.
    pub fn new(period_us: u64) -> Self {
        Self {
            period_us,
            misses: 0,
            last_overran: false,
        }
    }

    /// A cycle computed for `compute_us`; returns whether it overran the period.
    pub fn computed(&mut self, compute_us: u64) -> bool {
        self.last_overran = compute_us > self.period_us;
        if self.last_overran {
            self.misses = self.misses.saturating_add(1);
        }
        self.last_overran
    }

    /// The loop found the next cycle's start already past. A miss, unless the cycle before
    /// overran: its overrun made this start late and was counted.
    pub fn started_late(&mut self) {
        if !self.last_overran {
            self.misses = self.misses.saturating_add(1);
        }
        self.last_overran = false;
    }

    /// Misses since start.
    pub fn misses(&self) -> u32 {
        self.misses
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_overrun_and_the_late_start_it_causes_are_one_miss() {
        let mut m = DeadlineMeter::new(33_333);
        assert!(!m.computed(20_000));
        assert_eq!(m.misses(), 0);
        // Overran: the next start is late because of it.
        assert!(m.computed(40_000));
        m.started_late();
        assert_eq!(m.misses(), 1);
        // On time again, then a late start of its own (a slow poll): a second miss.
        assert!(!m.computed(10_000));
        m.started_late();
        assert_eq!(m.misses(), 2);
        // Two late starts in a row after one overrun: the second is a miss of its own.
        assert!(m.computed(50_000));
        m.started_late();
        m.started_late();
        assert_eq!(m.misses(), 4);
        // Exactly the period is on time.
        assert!(!m.computed(33_333));
        assert_eq!(m.misses(), 4);
    }
}
