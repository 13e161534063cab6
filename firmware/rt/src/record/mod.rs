//! Crash-safe recordings: the length-prefixed, CRC-checked log of docs/recording.md.
//!
//! ```text
//! file   = header record*
//! header = magic "\x89ASLOG\r\n" | version: u16 | role: u8 | flags: u8 (0)
//!          | created_unix_us: u64 | crc32c: u32 (of the 20 bytes before it)
//! record = len: u32 | kind: u8 | time_us: u64 | payload (len bytes) | crc32c: u32
//!          (the CRC covers len, kind, time_us and payload; all integers little-endian)
//! ```
//!
//! [`RecordWriter`] builds every record completely in memory and hands it to the kernel in one
//! `write`, unbuffered, so a `kill -9` of the writer loses at most the record being written
//! (the page cache keeps everything else). A partially written record can never look valid: its
//! length points past the end of the file, or its CRC does not match. [`RecordReader`] yields
//! every complete record, skips a corrupt region in the middle (resynchronising on the next
//! record whose CRC matches) and reports a torn tail; [`recover`] truncates that tail in place.

use std::fmt;
use std::fs::{File, OpenOptions};
use std::io::{self, BufReader, Read, Seek, SeekFrom, Write};
use std::path::{Path, PathBuf};

mod reader;
pub use reader::*;

#[allow(unused_imports)]
use std::prelude::rust_2024::*;
use std::time::{SystemTime, UNIX_EPOCH};
#[allow(unused_imports)]
use std::{format, vec};

use autoscope_protocol::CRC32C;

/// First 8 bytes of every recording (PNG-style: a high byte, a name, CR LF).
pub const MAGIC: [u8; 8] = *b"\x89ASLOG\r\n";
/// Version of the recording format described here.
pub const FORMAT_VERSION: u16 = 1;
/// Bytes of the file header.
pub const FILE_HEADER_LEN: usize = 24;
/// Bytes of a record around its payload: len, kind, time_us before; crc after.
pub const RECORD_OVERHEAD: usize = 4 + 1 + 8 + 4;
/// Largest payload of one record: a whole 4096 x 4096 stereo RGB frame fits.
pub const MAX_RECORD_PAYLOAD: usize = 1 << 27;
const RECORD_PREFIX: usize = 4 + 1 + 8;

autoscope_protocol::code_enum! {
    /// What a record holds. RX/TX are seen from the process that wrote the recording; a
    /// kind's name is what `autoscope record dump` prints.
    RecordKind: u8 {
        /// Bytes read from the console link, exactly as read (concatenated in order they are the
        /// link's byte stream; decode them with `FrameDecoder`).
        ConsoleRx = 0x01 => "console-rx",
        /// One wire frame written to the console link (delimiter included).
        ConsoleTx = 0x02 => "console-tx",
        /// Bytes read from the robot link, as read.
        RobotRx = 0x03 => "robot-rx",
        /// One wire frame written to the robot link.
        RobotTx = 0x04 => "robot-tx",
        /// Bytes read from the ergonomic sensor link, as read.
        SensorRx = 0x05 => "sensor-rx",
        /// One frame-stream wire frame (FRAME_HEADER or FRAME_END; chunks are carried by `Frame`).
        StreamRx = 0x06 => "stream-rx",
        /// A complete, verified stereo frame: the 22-byte FRAME_HEADER payload, then the pixels.
        Frame = 0x07 => "frame",
        /// Start of a controller cycle: cycle: u32, now_us: u64 (the time passed to `step`).
        Cycle = 0x08 => "cycle",
        /// The controller configuration in force (UTF-8 TOML).
        Config = 0x09 => "config",
        /// The seed of the controller's random number generator: u64.
        Seed = 0x0A => "seed",
        /// A poll of the links between cycles: now_us: u64, horizon_us: u64; the bytes read
        /// follow as RX records, then one RobotTx record (empty unless the poll sent STOP).
        Poll = 0x0B => "poll",
        /// An aim of the view from outside the links (a person or program calling
        /// `Controller::set_fixed_target`, as the HIL's emulated camera assistant does): x, y, d as
        /// three f32, little-endian. It was applied after the poll or cycle recorded before it.
        Aim = 0x0C => "aim",
        /// Free text (UTF-8): what the recorder noticed, e.g. a reconnect.
        Note = 0x20 => "note",
        /// A link went up or down: link: u8 (kind code of its RX records), up: u8, then UTF-8 text.
        Link = 0x21 => "link",
    }
}

/// The payload of an [`RecordKind::Aim`] record: x, y, d as f32, little-endian.
pub fn aim_payload(target: [f32; 3]) -> [u8; 12] {
    let mut b = [0u8; 12];
    for (chunk, v) in b.chunks_exact_mut(4).zip(target) {
        chunk.copy_from_slice(&v.to_le_bytes());
    }
    b
}

/// Parses an [`RecordKind::Aim`] payload (`None` unless it is exactly 12 bytes).
pub fn parse_aim(payload: &[u8]) -> Option<[f32; 3]> {
    let b: &[u8; 12] = payload.try_into().ok()?;
    let at = |i: usize| f32::from_le_bytes([b[i], b[i + 1], b[i + 2], b[i + 3]]);
    Some([at(0), at(4), at(8)])
}

autoscope_protocol::code_enum! {
    /// Which program wrote a recording (byte 10 of the header).
    Role: u8 {
        /// Unknown or another tool.
        Other = 0,
        /// `autoscope console` on the host.
        Console = 1,
        /// The controller runtime `autoscope-rt`.
        Controller = 2,
        /// `autoscope stream`.
        Stream = 3,
        /// A test.
        Test = 4,
    }
}

/// The decoded file header.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct FileHeader {
    /// Format version.
    pub version: u16,
    /// The program that wrote it.
    pub role: Role,
    /// Wall-clock time of creation, microseconds since the Unix epoch.
    pub created_unix_us: u64,
}

impl FileHeader {
    /// The 24 header bytes.
    pub fn to_bytes(&self) -> [u8; FILE_HEADER_LEN] {
        let mut b = [0u8; FILE_HEADER_LEN];
        b[..8].copy_from_slice(&MAGIC);
        b[8..10].copy_from_slice(&self.version.to_le_bytes());
        b[10] = self.role as u8;
        b[11] = 0;
        b[12..20].copy_from_slice(&self.created_unix_us.to_le_bytes());
        let crc = CRC32C.checksum(&b[..20]);
        b[20..24].copy_from_slice(&crc.to_le_bytes());
        b
    }

    /// Parses and verifies a header.
    pub fn parse(b: &[u8]) -> Result<Self, RecordError> {
        if b.len() < FILE_HEADER_LEN {
            return Err(RecordError::ShortHeader { len: b.len() });
        }
        if b[..8] != MAGIC {
            return Err(RecordError::NotARecording);
        }
        let crc = u32::from_le_bytes([b[20], b[21], b[22], b[23]]);
        if CRC32C.checksum(&b[..20]) != crc {
            return Err(RecordError::BadHeaderCrc);
        }
        let version = u16::from_le_bytes([b[8], b[9]]);
        if version != FORMAT_VERSION {
            return Err(RecordError::UnsupportedVersion { version });
        }
        let mut t = [0u8; 8];
        t.copy_from_slice(&b[12..20]);
        Ok(Self {
            version,
            role: Role::from_code(b[10]).unwrap_or(Role::Other),
            created_unix_us: u64::from_le_bytes(t),
        })
    }
}

/// Why a recording could not be read or written.
#[derive(Debug)]
pub enum RecordError {
    /// An I/O error on the file.
    Io {
        /// The file.
        path: PathBuf,
        /// What the OS said.
        error: io::Error,
    },
    /// The file does not start with the recording magic.
    NotARecording,
    /// The file is shorter than its header.
    ShortHeader {
        /// Bytes present.
        len: usize,
    },
    /// The header's CRC does not match.
    BadHeaderCrc,
    /// The format version is not one this build reads.
    UnsupportedVersion {
        /// The version found.
        version: u16,
    },
    /// The recording's writer thread fell behind (no free buffer) or ended: the recording
    /// stopped there; the control was never delayed.
    Backlog,
    /// A payload larger than [`MAX_RECORD_PAYLOAD`] was offered to the writer.
    PayloadTooLarge {
        /// Its length.
        len: usize,
    },
}

impl fmt::Display for RecordError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::Io { path, error } => write!(f, "{}: {error}", path.display()),
            Self::NotARecording => write!(f, "not an autoscope recording (bad magic)"),
            Self::ShortHeader { len } => write!(
                f,
                "file of {len} bytes is shorter than the {FILE_HEADER_LEN}-byte header"
            ),
            Self::BadHeaderCrc => write!(f, "the file header's CRC does not match"),
            Self::UnsupportedVersion { version } => write!(
                f,
                "recording format version {version} (this build reads {FORMAT_VERSION})"
            ),
            Self::PayloadTooLarge { len } => write!(
                f,
                "record payload of {len} bytes exceeds the maximum {MAX_RECORD_PAYLOAD}"
            ),
            Self::Backlog => write!(
                f,
                "the recording writer fell behind the control loop; the recording stopped there"
            ),
        }
    }
}

impl std::error::Error for RecordError {}

fn io_err(path: &Path) -> impl FnOnce(io::Error) -> RecordError + '_ {
    move |error| RecordError::Io {
        path: path.to_path_buf(),
        error,
    }
}

/// Microseconds since the Unix epoch now.
pub fn unix_now_us() -> u64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0, |d| d.as_micros() as u64)
}

/// The bytes of one complete record.
pub fn encode_record(kind: u8, time_us: u64, payload: &[u8], out: &mut Vec<u8>) {
    encode_record_parts(kind, time_us, &[payload], out);
}

/// [`encode_record`] of the concatenation of `parts` (a header and a frame's pixels, without
/// first copying them together).
pub fn encode_record_parts(kind: u8, time_us: u64, parts: &[&[u8]], out: &mut Vec<u8>) {
    let len: usize = parts.iter().map(|p| p.len()).sum();
    out.clear();
    out.reserve(RECORD_OVERHEAD + len);
    out.extend_from_slice(&(len as u32).to_le_bytes());
    out.push(kind);
    out.extend_from_slice(&time_us.to_le_bytes());
    for p in parts {
        out.extend_from_slice(p);
    }
    let crc = CRC32C.checksum(out);
    out.extend_from_slice(&crc.to_le_bytes());
}

/// Appends records to a recording, one unbuffered `write` per record.
///
/// Record times never decrease: a time older than the previous record's is raised to it.
pub struct RecordWriter {
    file: File,
    path: PathBuf,
    end: u64,
    last_time: u64,
    buf: Vec<u8>,
    records: u64,
    sync_every: bool,
    split: usize,
    split_pause: std::time::Duration,
}

impl RecordWriter {
    /// Creates (or truncates) `path` and writes the header.
    pub fn create(path: &Path, role: Role) -> Result<Self, RecordError> {
        let mut file = File::create(path).map_err(io_err(path))?;
        let header = FileHeader {
            version: FORMAT_VERSION,
            role,
            created_unix_us: unix_now_us(),
        };
        file.write_all(&header.to_bytes()).map_err(io_err(path))?;
        Ok(Self {
            file,
            path: path.to_path_buf(),
            end: FILE_HEADER_LEN as u64,
            last_time: 0,
            buf: Vec::new(),
            records: 0,
            sync_every: false,
            split: 1,
            split_pause: std::time::Duration::ZERO,
        })
    }

    /// Opens `path` to add records at its end, after recovering it (a torn tail is truncated,
    /// see [`recover`]); creates it when it does not exist or holds only a torn header.
    /// Returns the writer and what recovery found.
    pub fn append(path: &Path, role: Role) -> Result<(Self, Recovery), RecordError> {
        match std::fs::metadata(path) {
            Err(e) if e.kind() == io::ErrorKind::NotFound => {
                return Ok((Self::create(path, role)?, Recovery::default()));
            }
            Err(e) => return Err(io_err(path)(e)),
            Ok(m) if (m.len() as usize) < FILE_HEADER_LEN => {
                // A header torn by a crash right after creation: nothing to keep, if it is ours.
                let bytes = std::fs::read(path).map_err(io_err(path))?;
                if MAGIC.starts_with(&bytes[..bytes.len().min(MAGIC.len())]) {
                    return Ok((Self::create(path, role)?, Recovery::default()));
                }
                return Err(RecordError::ShortHeader { len: bytes.len() });
            }
            Ok(_) => {}
        }
        let recovery = recover(path, true)?;
        let mut file = OpenOptions::new()
            .read(true)
            .write(true)
            .open(path)
            .map_err(io_err(path))?;
        let end = file.seek(SeekFrom::End(0)).map_err(io_err(path))?;
        Ok((
            Self {
                file,
                path: path.to_path_buf(),
                end,
                last_time: recovery.last_time_us,
                buf: Vec::new(),
                records: 0,
                sync_every: false,
                split: 1,
                split_pause: std::time::Duration::ZERO,
            },
            recovery,
        ))
    }

    /// With `true`, every record is also flushed to the disk (`fdatasync`): survives a power
    /// loss, not only a killed process, at the cost of a disk round trip per record.
    pub fn set_sync_every_record(&mut self, on: bool) {
        self.sync_every = on;
    }

    /// Fault injection for crash tests: write each record in `pieces` separate `write` calls
    /// with `pause` between them, so that killing the process tears records (1, the default,
    /// is one call).
    pub fn set_split_writes(&mut self, pieces: usize, pause: std::time::Duration) {
        self.split = pieces.max(1);
        self.split_pause = pause;
    }

    /// Records written by this writer.
    pub fn records(&self) -> u64 {
        self.records
    }

    /// The file's path.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Writes one record stamped with the current wall-clock time.
    pub fn write(&mut self, kind: RecordKind, payload: &[u8]) -> Result<(), RecordError> {
        self.write_at(kind as u8, unix_now_us(), payload)
    }

    /// Writes one record with an explicit kind code and time (microseconds).
    ///
    /// On a failed or short write the file is cut back to the end of the last complete record,
    /// so no partial record stays in front of the next one.
    pub fn write_at(&mut self, kind: u8, time_us: u64, payload: &[u8]) -> Result<(), RecordError> {
        self.write_parts_at(kind, time_us, &[payload])
    }

    /// [`RecordWriter::write_at`] with the payload given as consecutive parts.
    pub fn write_parts_at(
        &mut self,
        kind: u8,
        time_us: u64,
        parts: &[&[u8]],
    ) -> Result<(), RecordError> {
        let len: usize = parts.iter().map(|p| p.len()).sum();
        if len > MAX_RECORD_PAYLOAD {
            return Err(RecordError::PayloadTooLarge { len });
        }
        let time_us = time_us.max(self.last_time);
        encode_record_parts(kind, time_us, parts, &mut self.buf);
        let piece = self.buf.len().div_ceil(self.split);
        let written = self
            .buf
            .chunks(piece.max(1))
            .enumerate()
            .try_for_each(|(i, p)| {
                if i > 0 && !self.split_pause.is_zero() {
                    std::thread::sleep(self.split_pause);
                }
                (&self.file).write_all(p)
            });
        if let Err(e) = written {
            let _ = self.file.set_len(self.end);
            let _ = self.file.seek(SeekFrom::Start(self.end));
            return Err(io_err(&self.path)(e));
        }
        if self.sync_every {
            self.file.sync_data().map_err(io_err(&self.path))?;
        }
        self.end += self.buf.len() as u64;
        self.last_time = time_us;
        self.records += 1;
        Ok(())
    }

    /// Flushes everything written so far to the disk.
    pub fn sync(&mut self) -> Result<(), RecordError> {
        self.file.sync_data().map_err(io_err(&self.path))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample_file(n: usize) -> (tempfile::TempDir, PathBuf, Vec<u64>) {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("rec.aslog");
        let mut w = RecordWriter::create(&path, Role::Test).unwrap();
        let mut ends = vec![FILE_HEADER_LEN as u64];
        for i in 0..n {
            let payload: Vec<u8> = (0..(i * 7 % 40)).map(|b| (b + i) as u8).collect();
            w.write_at(RecordKind::ConsoleRx as u8, 1000 + i as u64, &payload)
                .unwrap();
            ends.push(std::fs::metadata(&path).unwrap().len());
        }
        (dir, path, ends)
    }

    fn read_all(path: &Path) -> (Vec<Record>, Vec<Damage>) {
        let mut r = RecordReader::open(path).unwrap();
        let mut out = Vec::new();
        while let Some(rec) = r.next_record().unwrap() {
            out.push(rec);
        }
        (out, r.damage().to_vec())
    }

    #[test]
    fn header_round_trips_and_rejects_damage() {
        let h = FileHeader {
            version: FORMAT_VERSION,
            role: Role::Console,
            created_unix_us: 123_456,
        };
        let b = h.to_bytes();
        assert_eq!(FileHeader::parse(&b).unwrap(), h);
        let mut bad = b;
        bad[13] ^= 1;
        assert!(matches!(
            FileHeader::parse(&bad),
            Err(RecordError::BadHeaderCrc)
        ));
        bad = b;
        bad[0] = b'A';
        assert!(matches!(
            FileHeader::parse(&bad),
            Err(RecordError::NotARecording)
        ));
        assert!(matches!(
            FileHeader::parse(&b[..10]),
            Err(RecordError::ShortHeader { len: 10 })
        ));
    }

    #[test]
    fn every_truncation_point_keeps_every_complete_record() {
        let (_dir, path, ends) = sample_file(12);
        let full = std::fs::read(&path).unwrap();
        for cut in FILE_HEADER_LEN..=full.len() {
            std::fs::write(&path, &full[..cut]).unwrap();
            let (recs, damage) = read_all(&path);
            let complete = ends.iter().filter(|&&e| e <= cut as u64).count() - 1;
            assert_eq!(recs.len(), complete, "cut at {cut}");
            for (i, r) in recs.iter().enumerate() {
                assert_eq!(r.time_us, 1000 + i as u64);
                assert_eq!(r.payload.len(), i * 7 % 40);
            }
            let valid_end = ends[complete];
            if valid_end == cut as u64 {
                assert!(damage.is_empty(), "cut at {cut}: {damage:?}");
            } else {
                assert_eq!(
                    damage,
                    vec![Damage::TornTail {
                        offset: valid_end,
                        bytes: cut as u64 - valid_end
                    }]
                );
                let rec = recover(&path, true).unwrap();
                assert!(rec.truncated);
                assert_eq!(std::fs::metadata(&path).unwrap().len(), valid_end);
                assert!(read_all(&path).1.is_empty());
            }
        }
    }

    #[test]
    fn corrupt_record_in_the_middle_is_skipped_and_reported() {
        let (_dir, path, ends) = sample_file(10);
        let mut bytes = std::fs::read(&path).unwrap();
        // Flip a payload byte of record 4 (its CRC then fails).
        let at = ends[4] as usize + RECORD_PREFIX + 1;
        bytes[at] ^= 0x40;
        std::fs::write(&path, &bytes).unwrap();
        let (recs, damage) = read_all(&path);
        assert_eq!(recs.len(), 9);
        assert!(recs.iter().all(|r| r.time_us != 1004));
        assert_eq!(
            damage,
            vec![Damage::Corrupt {
                offset: ends[4],
                bytes: ends[5] - ends[4]
            }]
        );
        // A corrupt length field is also skipped.
        let mut bytes = std::fs::read(&path).unwrap();
        bytes[ends[7] as usize + 2] = 0x7f;
        std::fs::write(&path, &bytes).unwrap();
        let (recs, damage) = read_all(&path);
        assert_eq!(recs.len(), 8);
        assert_eq!(damage.len(), 2);
    }

    #[test]
    fn append_truncates_a_torn_tail_and_continues() {
        let (_dir, path, ends) = sample_file(5);
        let full = std::fs::read(&path).unwrap();
        std::fs::write(&path, &full[..ends[5] as usize - 3]).unwrap();
        let (mut w, rec) = RecordWriter::append(&path, Role::Test).unwrap();
        assert_eq!(rec.records, 4);
        assert!(rec.truncated);
        assert_eq!(
            rec.damage[0].to_string(),
            format!(
                "truncated {} bytes of a torn record at offset {}",
                ends[5] - 3 - ends[4],
                ends[4]
            )
        );
        // Times never go backwards.
        w.write_at(RecordKind::Note as u8, 5, b"after restart")
            .unwrap();
        let (recs, damage) = read_all(&path);
        assert!(damage.is_empty());
        assert_eq!(recs.len(), 5);
        assert_eq!(recs[4].payload, b"after restart");
        assert_eq!(recs[4].time_us, 1003);
    }

    #[test]
    fn append_creates_missing_file_and_replaces_torn_header() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("new.aslog");
        let (mut w, rec) = RecordWriter::append(&path, Role::Test).unwrap();
        assert_eq!(rec, Recovery::default());
        w.write(RecordKind::Note, b"x").unwrap();
        drop(w);
        std::fs::write(&path, &MAGIC[..5]).unwrap();
        let (mut w, _) = RecordWriter::append(&path, Role::Test).unwrap();
        w.write(RecordKind::Note, b"y").unwrap();
        let (recs, _) = read_all(&path);
        assert_eq!(recs.len(), 1);
        std::fs::write(&path, b"hello").unwrap();
        assert!(RecordWriter::append(&path, Role::Test).is_err());
    }
}
