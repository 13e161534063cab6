//! The byte links to the peers: serial ports (the `serialport` crate), pseudo-terminals and
//! in-memory pipes for tests and the HIL, behind one trait.

use std::boxed::Box;
use std::io::{self, Read, Write};
use std::string::String;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;

/// A byte link to a peer (a serial port, a pseudo-terminal, an in-memory pipe).
pub trait Port: Send {
    /// Reads what is available now, without waiting; `Ok(0)` if nothing.
    fn read_available(&mut self, buf: &mut [u8]) -> io::Result<usize>;
    /// Writes all bytes.
    fn write_bytes(&mut self, bytes: &[u8]) -> io::Result<()>;
}

impl Port for Box<dyn serialport::SerialPort> {
    fn read_available(&mut self, buf: &mut [u8]) -> io::Result<usize> {
        let n = self.bytes_to_read().map_err(io::Error::other)? as usize;
        if n == 0 {
            return Ok(0);
        }
        let n = n.min(buf.len());
        match self.read(&mut buf[..n]) {
            Ok(n) => Ok(n),
            Err(e) if e.kind() == io::ErrorKind::TimedOut => Ok(0),
            Err(e) => Err(e),
        }
    }

    fn write_bytes(&mut self, bytes: &[u8]) -> io::Result<()> {
        self.write_all(bytes)?;
        self.flush()
    }
}

/// Opens a serial port for the controller with a clear error: missing, busy or not a serial
/// device. Bytes that waited in the line before the controller opened it are not for this
/// session (an ARM typed while no controller ran must not arm the next one): both directions
/// start empty.
pub fn open_serial(
    path: &str,
    baud: u32,
) -> Result<Box<dyn serialport::SerialPort>, OpenSerialError> {
    open_serial_with(
        path,
        baud,
        Duration::from_millis(1),
        serialport::ClearBuffer::All,
    )
}

/// Opens a serial port with reads that wait up to `timeout`, discarding what waited in the
/// buffers `discard` names.
pub fn open_serial_with(
    path: &str,
    baud: u32,
    timeout: Duration,
    discard: serialport::ClearBuffer,
) -> Result<Box<dyn serialport::SerialPort>, OpenSerialError> {
    let port = serialport::new(path, baud)
        .timeout(timeout)
        .open()
        .map_err(|source| OpenSerialError {
            path: path.into(),
            source,
        })?;
    let _ = port.clear(discard);
    Ok(port)
}

/// A serial port that could not be opened: its path and the driver's reason (missing, busy,
/// not a serial device).
#[derive(Debug)]
pub struct OpenSerialError {
    /// The port's path.
    pub path: String,
    /// The driver's error.
    pub source: serialport::Error,
}

impl OpenSerialError {
    /// Why the port could not be opened, in words a user can act on.
    pub fn reason(&self) -> String {
        let e = &self.source;
        match e.kind() {
            serialport::ErrorKind::Io(io::ErrorKind::NotFound) => "no such device".into(),
            serialport::ErrorKind::Io(io::ErrorKind::PermissionDenied) => {
                "permission denied (is the user in the dialout group?)".into()
            }
            serialport::ErrorKind::NoDevice => std::format!(
                "busy or unavailable ({}): another program may hold it",
                e.description
            ),
            _ if e.description.contains("lock") => {
                std::format!("busy ({}): another program holds it", e.description)
            }
            _ => e.description.clone(),
        }
    }
}

impl std::fmt::Display for OpenSerialError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "cannot open serial port {}: {}",
            self.path,
            self.reason()
        )
    }
}

impl std::error::Error for OpenSerialError {
    fn source(&self) -> Option<&(dyn std::error::Error + 'static)> {
        Some(&self.source)
    }
}

/// An in-memory byte pipe end, for tests and the HIL emulator.
pub struct MemPort {
    rx: Arc<Mutex<std::collections::VecDeque<u8>>>,
    tx: Arc<Mutex<std::collections::VecDeque<u8>>>,
    closed: Arc<AtomicBool>,
}

impl MemPort {
    /// Two connected ends, each with `capacity` bytes preallocated per direction.
    pub fn pair(capacity: usize) -> (MemPort, MemPort) {
        let a = Arc::new(Mutex::new(std::collections::VecDeque::with_capacity(
            capacity,
        )));
        let b = Arc::new(Mutex::new(std::collections::VecDeque::with_capacity(
            capacity,
        )));
        let closed = Arc::new(AtomicBool::new(false));
        (
            MemPort {
                rx: a.clone(),
                tx: b.clone(),
                closed: closed.clone(),
            },
            MemPort {
                rx: b,
                tx: a,
                closed,
            },
        )
    }

    /// Closes both ends: later reads and writes fail as an unplugged port does.
    pub fn close(&self) {
        self.closed.store(true, Ordering::Relaxed);
    }
}

impl Port for MemPort {
    fn read_available(&mut self, buf: &mut [u8]) -> io::Result<usize> {
        if self.closed.load(Ordering::Relaxed) {
            return Err(io::Error::new(io::ErrorKind::BrokenPipe, "port closed"));
        }
        let mut q = self.rx.lock().map_err(|_| io::Error::other("poisoned"))?;
        let n = q.len().min(buf.len());
        for (d, s) in buf.iter_mut().zip(q.drain(..n)) {
            *d = s;
        }
        Ok(n)
    }

    fn write_bytes(&mut self, bytes: &[u8]) -> io::Result<()> {
        if self.closed.load(Ordering::Relaxed) {
            return Err(io::Error::new(io::ErrorKind::BrokenPipe, "port closed"));
        }
        let mut q = self.tx.lock().map_err(|_| io::Error::other("poisoned"))?;
        q.extend(bytes.iter().copied());
        Ok(())
    }
}
