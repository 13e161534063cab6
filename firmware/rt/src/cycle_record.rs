//! The runtime's own records in a recording: one per cycle and one per poll, and the note
//! that names the configuration's base directory (docs/recording.md).

/// Bytes of a `Cycle` record written by the runtime: cycle: u32, now_us: u64, then the timing
/// the node reports in this cycle's telemetry (cycle_us: u32, deadline_misses: u32,
/// frames_dropped: u32), then the capture time of this cycle's frame on the controller clock
/// (frame_us: u64, `u64::MAX` when there is none), then the check horizon passed to the cycle
/// (horizon_us: u64). All little-endian. Records of [`CYCLE_RECORD_LEN_V1`] bytes (no horizon)
/// are read with a horizon of 0.
pub const CYCLE_RECORD_LEN: usize = 4 + 8 + 4 + 4 + 4 + 8 + 8;
/// Length of a `Cycle` record before the horizon was recorded.
pub const CYCLE_RECORD_LEN_V1: usize = 4 + 8 + 4 + 4 + 4 + 8;
/// Bytes of a `Poll` record: now_us: u64, horizon_us: u64, little-endian.
pub const POLL_RECORD_LEN: usize = 16;

/// A `Cycle` record's fields (see [`CYCLE_RECORD_LEN`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct CycleRecord {
    /// Cycle number, from 0.
    pub cycle: u32,
    /// The time passed to the cycle.
    pub now_us: u64,
    /// Timing in force for this cycle's telemetry: compute time of the previous cycle, us.
    pub cycle_us: u32,
    /// Deadline misses so far.
    pub deadline_misses: u32,
    /// Frames dropped so far.
    pub frames_dropped: u32,
    /// Capture time of this cycle's frame (controller clock), if one was taken.
    pub frame_us: Option<u64>,
    /// The check horizon passed to the cycle, us.
    pub horizon_us: u64,
}

impl CycleRecord {
    /// The record payload.
    pub fn to_bytes(&self) -> [u8; CYCLE_RECORD_LEN] {
        let mut b = [0u8; CYCLE_RECORD_LEN];
        b[0..4].copy_from_slice(&self.cycle.to_le_bytes());
        b[4..12].copy_from_slice(&self.now_us.to_le_bytes());
        b[12..16].copy_from_slice(&self.cycle_us.to_le_bytes());
        b[16..20].copy_from_slice(&self.deadline_misses.to_le_bytes());
        b[20..24].copy_from_slice(&self.frames_dropped.to_le_bytes());
        b[24..32].copy_from_slice(&self.frame_us.unwrap_or(u64::MAX).to_le_bytes());
        b[32..40].copy_from_slice(&self.horizon_us.to_le_bytes());
        b
    }

    /// Parses a record payload (`None` if its length is wrong).
    pub fn from_bytes(b: &[u8]) -> Option<Self> {
        let mut full = [0u8; CYCLE_RECORD_LEN];
        match b.len() {
            CYCLE_RECORD_LEN | CYCLE_RECORD_LEN_V1 => full[..b.len()].copy_from_slice(b),
            _ => return None,
        }
        let b = &full;
        let u32_at = |i: usize| u32::from_le_bytes([b[i], b[i + 1], b[i + 2], b[i + 3]]);
        let u64_at = |i: usize| {
            let mut a = [0u8; 8];
            a.copy_from_slice(&b[i..i + 8]);
            u64::from_le_bytes(a)
        };
        let frame_us = u64_at(24);
        Some(Self {
            cycle: u32_at(0),
            now_us: u64_at(4),
            cycle_us: u32_at(12),
            deadline_misses: u32_at(16),
            frames_dropped: u32_at(20),
            frame_us: (frame_us != u64::MAX).then_some(frame_us),
            horizon_us: u64_at(32),
        })
    }
}

/// A `Poll` record's fields (see [`POLL_RECORD_LEN`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct PollRecord {
    /// The time passed to the poll.
    pub now_us: u64,
    /// The check horizon passed to it.
    pub horizon_us: u64,
}

impl PollRecord {
    /// The record payload.
    pub fn to_bytes(&self) -> [u8; POLL_RECORD_LEN] {
        let mut b = [0u8; POLL_RECORD_LEN];
        b[..8].copy_from_slice(&self.now_us.to_le_bytes());
        b[8..].copy_from_slice(&self.horizon_us.to_le_bytes());
        b
    }

    /// Parses a record payload (`None` if its length is wrong).
    pub fn from_bytes(b: &[u8]) -> Option<Self> {
        let b: &[u8; POLL_RECORD_LEN] = b.try_into().ok()?;
        let mut a = [0u8; 8];
        a.copy_from_slice(&b[..8]);
        let now_us = u64::from_le_bytes(a);
        a.copy_from_slice(&b[8..]);
        Some(Self {
            now_us,
            horizon_us: u64::from_le_bytes(a),
        })
    }
}

/// The prefix of the `Note` record that names the directory the configuration's relative
/// paths (the potential file) were resolved against.
pub const CONFIG_BASE_NOTE: &str = "config-base=";
