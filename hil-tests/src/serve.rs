//! The emulated robot on a real serial port, in real time (`autoscope-hil robot`): what a lab
//! runs the controller or the conformance tester against before its own holder is connected.

use std::io::{self, Write};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use autoscope_firmware::rt::Port;
use serialport::{SerialPort, TTYPort};

use crate::robot::{RobotConfig, RobotEmulator};

/// A serial link to serve a robot on: an existing port, or a new pseudo-terminal pair whose
/// far end's path is printed on stdout for the peer to open. That far end stays open here, so
/// the link survives the peer closing and reopening it.
pub struct ServedLink {
    /// The end this process reads and writes.
    pub port: Box<dyn SerialPort>,
    /// What the peer opens.
    pub name: String,
    _far_end: Option<TTYPort>,
}

impl ServedLink {
    /// Opens `path` at `baud`, or with `None` a new pseudo-terminal pair (printing its path).
    pub fn open(path: Option<&str>, baud: u32) -> Result<Self, String> {
        let Some(path) = path else {
            let (near, far) =
                TTYPort::pair().map_err(|e| format!("cannot open a pseudo-terminal pair: {e}"))?;
            let name = far.name().unwrap_or_default();
            println!("{name}");
            let _ = io::stdout().flush();
            return Ok(Self {
                port: Box::new(near),
                name,
                _far_end: Some(far),
            });
        };
        Ok(Self {
            port: autoscope_firmware::rt::open_serial(path, baud)?,
            name: path.to_string(),
            _far_end: None,
        })
    }
}

/// Physics step, us (as in the closed-loop scenarios).
pub const STEP_US: u64 = 1_000;

/// Serves a [`RobotEmulator`] on `port` until `stop` is set or the port fails: every
/// millisecond it takes the received bytes, steps the physics in 1 ms steps up to the wall
/// clock, and writes the replies that are due.
pub fn serve_robot(port: &mut dyn Port, cfg: RobotConfig, stop: &AtomicBool) -> io::Result<()> {
    let mut robot = RobotEmulator::new(cfg);
    let t0 = Instant::now();
    let mut stepped_us = 0u64;
    let mut rx = vec![0u8; 4096];
    let mut tx = Vec::new();
    while !stop.load(Ordering::Relaxed) {
        let now_us = t0.elapsed().as_micros() as u64;
        loop {
            let n = port.read_available(&mut rx)?;
            if n == 0 {
                break;
            }
            robot.receive(now_us, &rx[..n]);
        }
        while stepped_us + STEP_US <= now_us {
            stepped_us += STEP_US;
            robot.step(stepped_us, STEP_US);
        }
        tx.clear();
        robot.poll_tx(now_us, &mut tx);
        if !tx.is_empty() {
            port.write_bytes(&tx)?;
        }
        let _ = robot.take_log();
        std::thread::sleep(Duration::from_micros(500));
    }
    Ok(())
}
