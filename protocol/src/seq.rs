//! Sequence numbers: loss, duplication and reordering.

/// How a received sequence number relates to the ones before it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SeqEvent {
    /// The first frame seen.
    First,
    /// Exactly the next number.
    InOrder,
    /// Newer than expected: `lost` frames in between never arrived (yet).
    Gap {
        /// How many numbers were skipped.
        lost: u16,
    },
    /// The same number as the last frame.
    Duplicate,
    /// Older than the newest frame seen: it arrived late (or is a replay).
    Reordered {
        /// How far behind the newest it is.
        behind: u16,
    },
}

/// Tracks one sender's 16-bit sequence numbers with wrap-around (serial number arithmetic:
/// a number up to 32767 ahead is newer, otherwise older).
#[derive(Debug, Clone, Copy, Default)]
pub struct SeqTracker {
    newest: Option<u16>,
    /// Frames counted as lost.
    pub lost: u32,
    /// Duplicates seen.
    pub duplicates: u32,
    /// Late frames seen.
    pub reordered: u32,
}

impl SeqTracker {
    /// A tracker that has seen nothing.
    pub const fn new() -> Self {
        Self {
            newest: None,
            lost: 0,
            duplicates: 0,
            reordered: 0,
        }
    }

    /// Classifies `seq` and updates the counters.
    pub fn observe(&mut self, seq: u16) -> SeqEvent {
        let Some(newest) = self.newest else {
            self.newest = Some(seq);
            return SeqEvent::First;
        };
        let ahead = seq.wrapping_sub(newest);
        match ahead {
            0 => {
                self.duplicates = self.duplicates.saturating_add(1);
                SeqEvent::Duplicate
            }
            1 => {
                self.newest = Some(seq);
                SeqEvent::InOrder
            }
            2..=0x7FFF => {
                self.newest = Some(seq);
                self.lost = self.lost.saturating_add(u32::from(ahead - 1));
                SeqEvent::Gap { lost: ahead - 1 }
            }
            _ => {
                self.reordered = self.reordered.saturating_add(1);
                SeqEvent::Reordered {
                    behind: newest.wrapping_sub(seq),
                }
            }
        }
    }
}
