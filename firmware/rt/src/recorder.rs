//! Recording off the real-time path: the loop copies each record into a buffer taken from a
//! pool preallocated at start and hands it to a writer thread, which writes it to the file and
//! returns the buffer. The loop never waits for the disk and allocates nothing; if the writer
//! falls so far behind that a pool is empty, the recording stops with
//! [`RecordError::Backlog`] and the control goes on.

use std::sync::mpsc::{Receiver, SyncSender, TrySendError, sync_channel};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::vec::Vec;

use crate::record::{RecordError, RecordWriter};

/// Capacity of a small record's buffer: link bytes of one poll, a cycle's console output.
pub const SMALL_RECORD: usize = 16 * 1024;
/// Small buffers in the pool (about 20 cycles of polls at 1 ms).
pub const SMALL_BUFFERS: usize = 512;
/// Memory given to frame buffers: as many frames as fit (6 to 64 of them; 10 at FHD
/// side-by-side), so that a writer held up by the disk for a third of a second loses nothing.
pub const LARGE_POOL_BYTES: usize = 64 << 20;

enum Job {
    Write {
        kind: u8,
        time_us: u64,
        buf: Vec<u8>,
        large: bool,
    },
    Sync,
}

/// The loop's end of the recording.
pub struct RecordQueue {
    jobs: Option<SyncSender<Job>>,
    small: Receiver<Vec<u8>>,
    large: Receiver<Vec<u8>>,
    error: Arc<Mutex<Option<RecordError>>>,
    thread: Option<JoinHandle<()>>,
}

impl RecordQueue {
    /// Starts the writer thread on `writer`, with buffer pools for records up to
    /// `max_record` bytes (a whole frame record).
    pub fn start(mut writer: RecordWriter, max_record: usize) -> std::io::Result<Self> {
        let large_buffers = (LARGE_POOL_BYTES / max_record.max(1)).clamp(6, 64);
        let (jobs, inbox) = sync_channel::<Job>(SMALL_BUFFERS + large_buffers);
        let (small_back, small) = sync_channel::<Vec<u8>>(SMALL_BUFFERS);
        let (large_back, large) = sync_channel::<Vec<u8>>(large_buffers);
        for _ in 0..SMALL_BUFFERS {
            let _ = small_back.send(Vec::with_capacity(SMALL_RECORD));
        }
        for _ in 0..large_buffers {
            let _ = large_back.send(Vec::with_capacity(max_record.max(SMALL_RECORD)));
        }
        let error: Arc<Mutex<Option<RecordError>>> = Arc::new(Mutex::new(None));
        let shared = error.clone();
        let thread = std::thread::Builder::new()
            .name("autoscope-recorder".into())
            .spawn(move || {
                let mut failed = false;
                for job in inbox {
                    let result = match job {
                        Job::Write {
                            kind,
                            time_us,
                            buf,
                            large,
                        } => {
                            let r = if failed {
                                Ok(())
                            } else {
                                writer.write_at(kind, time_us, &buf)
                            };
                            let back = if large { &large_back } else { &small_back };
                            let _ = back.send(buf);
                            r
                        }
                        Job::Sync if !failed => writer.sync(),
                        Job::Sync => Ok(()),
                    };
                    if let Err(e) = result {
                        failed = true;
                        if let Ok(mut slot) = shared.lock() {
                            slot.get_or_insert(e);
                        }
                    }
                }
                // The loop closed the queue: everything written; make it durable.
                if !failed
                    && let Err(e) = writer.sync()
                    && let Ok(mut slot) = shared.lock()
                {
                    slot.get_or_insert(e);
                }
            })?;
        Ok(Self {
            jobs: Some(jobs),
            small,
            large,
            error,
            thread: Some(thread),
        })
    }

    /// The writer's error, if it failed.
    pub fn error(&self) -> Option<RecordError> {
        self.error.lock().ok().and_then(|mut e| e.take())
    }

    /// Queues one record made of `parts`; never waits. `Err` when the writer failed or fell
    /// behind (the recording is then over).
    pub fn write(&mut self, kind: u8, time_us: u64, parts: &[&[u8]]) -> Result<(), RecordError> {
        if let Some(e) = self.error() {
            return Err(e);
        }
        let len: usize = parts.iter().map(|p| p.len()).sum();
        let large = len > SMALL_RECORD;
        let pool = if large { &self.large } else { &self.small };
        let mut buf = pool.try_recv().map_err(|_| RecordError::Backlog)?;
        if buf.capacity() < len {
            return Err(RecordError::PayloadTooLarge { len });
        }
        buf.clear();
        for p in parts {
            buf.extend_from_slice(p);
        }
        let job = Job::Write {
            kind,
            time_us,
            buf,
            large,
        };
        match self.jobs.as_ref().map(|j| j.try_send(job)) {
            Some(Ok(())) => Ok(()),
            Some(Err(TrySendError::Full(_))) | None => Err(RecordError::Backlog),
            Some(Err(TrySendError::Disconnected(_))) => Err(RecordError::Backlog),
        }
    }

    /// Asks the writer to sync the file to the disk (never waits).
    pub fn sync(&mut self) -> Result<(), RecordError> {
        if let Some(e) = self.error() {
            return Err(e);
        }
        match self.jobs.as_ref().map(|j| j.try_send(Job::Sync)) {
            Some(Ok(())) | Some(Err(TrySendError::Full(_))) => Ok(()),
            _ => Err(RecordError::Backlog),
        }
    }

    /// Closes the queue, waits until every record is written and synced, and returns the
    /// writer's error if any.
    pub fn finish(&mut self) -> Result<(), RecordError> {
        self.jobs = None;
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
        match self.error() {
            Some(e) => Err(e),
            None => Ok(()),
        }
    }
}

impl Drop for RecordQueue {
    fn drop(&mut self) {
        let _ = self.finish();
    }
}
