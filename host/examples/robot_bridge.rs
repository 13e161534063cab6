//! A robot bridge skeleton: the robot link of docs/protocol.md on a serial port on one side,
//! a [`RobotBackend`] on the other. A lab connects its own holder by writing only the backend
//! (move, hold, stop, set limits, status): [`RobotBridge`] keeps every obligation of the
//! protocol (answers, ACK numbering, the range, the self-stop on silence, garbage).
//!
//! ```text
//! cargo run --release -p autoscope-host --example robot_bridge -- --pty
//!     prints the pseudo-terminal to give autoscope-rt (`[ports] robot`) or the tester:
//! autoscope-hil conformance --robot-port /dev/pts/N
//! cargo run --release -p autoscope-host --example robot_bridge -- --port /dev/ttyUSB0
//! ```
//!
//! The backend here is the HIL's emulated holder (its physics, stepped every millisecond);
//! docs/integration.md shows what to replace for a real one. Exit codes: 0 stopped, 2 bad
//! arguments, 3 the port could not be opened or failed.

use std::io;
use std::process::ExitCode;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use autoscope_hil::robot::{RobotConfig, RobotEmulator};
use autoscope_hil::serve::ServeArgs;
use autoscope_protocol::bridge::{BridgeConfig, RobotBackend, RobotBridge};
use autoscope_rt::Port;
use clap::Parser;

/// A robot bridge serving the emulated holder.
#[derive(Parser)]
#[command(name = "robot_bridge")]
struct Args {
    #[command(flatten)]
    link: ServeArgs,
}

/// The emulated holder as the backend: the bridge, not the emulator, runs the protocol and the
/// watchdog.
pub fn emulated_holder() -> RobotEmulator {
    RobotEmulator::new(RobotConfig {
        watchdog: false,
        ..RobotConfig::default()
    })
}

/// The bridge loop: every millisecond the bytes that arrived go through the bridge (its
/// answers go straight back), then the self-stop check; `each_ms` steps a simulated holder
/// (a real one moves by itself: pass `|_, _| {}`). Ends when `stop` is set or the port fails.
pub fn serve<B: RobotBackend>(
    port: &mut dyn Port,
    bridge: &mut RobotBridge<B>,
    stop: &AtomicBool,
    mut each_ms: impl FnMut(&mut B, u64),
) -> io::Result<()> {
    let t0 = Instant::now();
    let mut rx = [0u8; 1024];
    let mut stepped_us = 0u64;
    while !stop.load(Ordering::Relaxed) {
        let now_us = t0.elapsed().as_micros() as u64;
        let mut failed = None;
        loop {
            let n = port.read_available(&mut rx)?;
            if n == 0 {
                break;
            }
            bridge.receive(now_us, &rx[..n], &mut |answer| {
                if let Err(e) = port.write_bytes(answer) {
                    failed = Some(e);
                }
            });
        }
        if let Some(e) = failed {
            return Err(e);
        }
        bridge.tick(now_us);
        while stepped_us + 1_000 <= now_us {
            stepped_us += 1_000;
            each_ms(bridge.backend_mut(), stepped_us);
        }
        std::thread::sleep(Duration::from_micros(500));
    }
    Ok(())
}

fn main() -> ExitCode {
    let args = match Args::try_parse() {
        Ok(a) => a,
        Err(e) => {
            let _ = e.print();
            return if e.use_stderr() {
                ExitCode::from(2)
            } else {
                ExitCode::SUCCESS
            };
        }
    };
    let mut link = match args.link.open() {
        Ok(l) => l,
        Err(e) => {
            eprintln!("robot_bridge: {e}");
            return ExitCode::from(3);
        }
    };
    let mut bridge = RobotBridge::new(emulated_holder(), BridgeConfig::default());
    let stop = AtomicBool::new(false);
    let result = serve(&mut link.port, &mut bridge, &stop, |holder, now_us| {
        holder.step(now_us, 1_000)
    });
    eprintln!("robot_bridge: {:?}", bridge.stats);
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("robot_bridge: the port failed: {e}");
            ExitCode::from(3)
        }
    }
}
