//! Reading a recording: records one by one, the damage found on the way, and the recovery
//! of a torn file.

use super::*;

/// One record read back.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Record {
    /// Byte offset of the record in the file.
    pub offset: u64,
    /// Kind code (see [`RecordKind`]; unknown codes from newer writers are kept).
    pub kind: u8,
    /// Recorder time, microseconds since the Unix epoch.
    pub time_us: u64,
    /// The payload.
    pub payload: Vec<u8>,
}

impl Record {
    /// The kind, if this build knows it.
    pub fn kind(&self) -> Option<RecordKind> {
        RecordKind::from_code(self.kind)
    }

    /// Bytes the record takes in the file.
    pub fn file_len(&self) -> u64 {
        (RECORD_OVERHEAD + self.payload.len()) as u64
    }
}

/// Damage found while reading.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Damage {
    /// The file ends inside a record (or in bytes that are not a record): a writer was killed
    /// mid-record. Everything before `offset` is intact.
    TornTail {
        /// Where the torn record starts.
        offset: u64,
        /// Bytes from there to the end of the file.
        bytes: u64,
    },
    /// Bytes in the middle that are not a valid record; reading resumed at the next one.
    Corrupt {
        /// Where the bad bytes start.
        offset: u64,
        /// How many bytes were skipped.
        bytes: u64,
    },
}

impl fmt::Display for Damage {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::TornTail { offset, bytes } => write!(
                f,
                "truncated {bytes} bytes of a torn record at offset {offset}"
            ),
            Self::Corrupt { offset, bytes } => write!(
                f,
                "skipped {bytes} corrupt bytes at offset {offset} (resynchronised on the next valid record)"
            ),
        }
    }
}

/// Reads the records of a recording in order.
pub struct RecordReader<R: Read + Seek> {
    inner: BufReader<R>,
    /// Position of `inner` (so seeks within its buffer stay in the buffer).
    pos: u64,
    header: FileHeader,
    offset: u64,
    file_len: u64,
    last_time: u64,
    damage: Vec<Damage>,
    done: bool,
}

impl RecordReader<File> {
    /// Opens a recording file.
    pub fn open(path: &Path) -> Result<Self, RecordError> {
        let file = File::open(path).map_err(io_err(path))?;
        Self::new(file).map_err(|e| match e {
            RecordError::Io { error, .. } => io_err(path)(error),
            e => e,
        })
    }
}

/// Outcome of reading one candidate record at an offset.
pub(crate) enum Candidate {
    Valid(Record),
    /// Not enough bytes left for the record it announces.
    Short,
    /// Complete but invalid (bad CRC, unknown kind, impossible length).
    Invalid,
}

impl<R: Read + Seek> RecordReader<R> {
    /// Reads and checks the header of `inner`.
    pub fn new(mut inner: R) -> Result<Self, RecordError> {
        let path = PathBuf::from("<recording>");
        let file_len = inner.seek(SeekFrom::End(0)).map_err(io_err(&path))?;
        inner.seek(SeekFrom::Start(0)).map_err(io_err(&path))?;
        let mut head = Vec::with_capacity(FILE_HEADER_LEN);
        (&mut inner)
            .take(FILE_HEADER_LEN as u64)
            .read_to_end(&mut head)
            .map_err(io_err(&path))?;
        let header = FileHeader::parse(&head)?;
        Ok(Self {
            inner: BufReader::with_capacity(1 << 16, inner),
            pos: FILE_HEADER_LEN as u64,
            header,
            offset: FILE_HEADER_LEN as u64,
            file_len,
            last_time: 0,
            damage: Vec::new(),
            done: false,
        })
    }

    /// The file header.
    pub fn header(&self) -> &FileHeader {
        &self.header
    }

    /// Damage found so far (complete after the last record was read).
    pub fn damage(&self) -> &[Damage] {
        &self.damage
    }

    /// Offset just past the last valid record read.
    pub fn valid_end(&self) -> u64 {
        self.offset
    }

    fn goto(&mut self, at: u64) -> io::Result<()> {
        if at != self.pos {
            self.inner.seek_relative(at as i64 - self.pos as i64)?;
            self.pos = at;
        }
        Ok(())
    }

    fn read_exact(&mut self, buf: &mut [u8]) -> io::Result<()> {
        self.inner.read_exact(buf)?;
        self.pos += buf.len() as u64;
        Ok(())
    }

    fn read_candidate(&mut self, at: u64) -> io::Result<Candidate> {
        let left = self.file_len.saturating_sub(at);
        if left < RECORD_OVERHEAD as u64 {
            return Ok(Candidate::Short);
        }
        self.goto(at)?;
        let mut prefix = [0u8; RECORD_PREFIX];
        self.read_exact(&mut prefix)?;
        let len = u32::from_le_bytes([prefix[0], prefix[1], prefix[2], prefix[3]]) as usize;
        let kind = prefix[4];
        let mut t = [0u8; 8];
        t.copy_from_slice(&prefix[5..13]);
        let time_us = u64::from_le_bytes(t);
        if len > MAX_RECORD_PAYLOAD || time_us < self.last_time {
            return Ok(Candidate::Invalid);
        }
        if (RECORD_OVERHEAD + len) as u64 > left {
            return Ok(Candidate::Short);
        }
        let mut payload = vec![0u8; len];
        self.read_exact(&mut payload)?;
        let mut crc = [0u8; 4];
        self.read_exact(&mut crc)?;
        let mut digest = CRC32C.digest();
        digest.update(&prefix);
        digest.update(&payload);
        if digest.finalize() != u32::from_le_bytes(crc) {
            return Ok(Candidate::Invalid);
        }
        Ok(Candidate::Valid(Record {
            offset: at,
            kind,
            time_us,
            payload,
        }))
    }

    /// Scans from `from` for the next offset holding a valid record of a known kind.
    fn resync(&mut self, from: u64) -> io::Result<Option<Record>> {
        let mut at = from;
        while at + RECORD_OVERHEAD as u64 <= self.file_len {
            self.goto(at + 4)?;
            let mut kind = [0u8; 1];
            self.read_exact(&mut kind)?;
            if RecordKind::from_code(kind[0]).is_some()
                && let Candidate::Valid(r) = self.read_candidate(at)?
            {
                return Ok(Some(r));
            }
            at += 1;
        }
        Ok(None)
    }

    /// The next complete record, or `None` at the end (then see [`Self::damage`]).
    pub fn next_record(&mut self) -> io::Result<Option<Record>> {
        if self.done {
            return Ok(None);
        }
        let at = self.offset;
        if at >= self.file_len {
            self.done = true;
            return Ok(None);
        }
        let found = match self.read_candidate(at)? {
            Candidate::Valid(r) => Some(r),
            Candidate::Short | Candidate::Invalid => match self.resync(at + 1)? {
                Some(r) => {
                    self.damage.push(Damage::Corrupt {
                        offset: at,
                        bytes: r.offset - at,
                    });
                    Some(r)
                }
                None => {
                    self.damage.push(Damage::TornTail {
                        offset: at,
                        bytes: self.file_len - at,
                    });
                    self.done = true;
                    None
                }
            },
        };
        if let Some(r) = &found {
            self.offset = r.offset + r.file_len();
            self.last_time = r.time_us;
        }
        Ok(found)
    }
}

/// What [`recover`] found.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct Recovery {
    /// Complete records in the file.
    pub records: u64,
    /// Damage found (a torn tail is last).
    pub damage: Vec<Damage>,
    /// Whether a torn tail was cut off.
    pub truncated: bool,
    /// Time of the last complete record.
    pub last_time_us: u64,
}

/// Checks a recording; with `truncate`, cuts a torn tail off in place (and syncs the file).
pub fn recover(path: &Path, truncate: bool) -> Result<Recovery, RecordError> {
    let mut reader = RecordReader::open(path)?;
    let mut out = Recovery::default();
    while let Some(r) = reader.next_record().map_err(io_err(path))? {
        out.records += 1;
        out.last_time_us = r.time_us;
    }
    out.damage = reader.damage().to_vec();
    if truncate && let Some(Damage::TornTail { offset, .. }) = out.damage.last().copied() {
        let file = OpenOptions::new()
            .write(true)
            .open(path)
            .map_err(io_err(path))?;
        file.set_len(offset).map_err(io_err(path))?;
        file.sync_all().map_err(io_err(path))?;
        out.truncated = true;
    }
    Ok(out)
}
