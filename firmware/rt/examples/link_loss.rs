//! How long after the robot's last reply the real runtime sends STOP: `Runtime::run` (the
//! fixed-period loop with its 1 ms link polls) on its own thread, in wall-clock time, against a
//! robot written from docs/protocol.md alone (it answers every command frame with ACK and
//! STATUS, then falls silent). Armed from a console thread that sends ARM and heartbeats.
//!
//! `cargo run --release -p autoscope-rt --example link_loss [TRIALS]`
//! prints the latency of each trial and the minimum, median and maximum.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use autoscope_protocol::Message;
use autoscope_protocol::console::ConsoleCommand;
use autoscope_protocol::robot::Command;
use autoscope_rt::Port;
use autoscope_rt::config::parse_rt_config;
use autoscope_testkit::rig::MEM_CONFIG;
use autoscope_testkit::{AckRobot, MemRig, STILL, wire};

/// One trial: the robot answers for `answer_for`, then stops; returns the time from its last
/// reply to the first STOP it receives after that.
fn trial(answer_for: Duration) -> Option<Duration> {
    let cfg = parse_rt_config(MEM_CONFIG, std::path::Path::new(".")).ok()?;
    let MemRig {
        mut runtime,
        mut robot,
        mut console,
        ..
    } = MemRig::new(&cfg.controller, rand_pcg::Pcg32::new(1, 1), cfg.period_us);
    let stop = Arc::new(AtomicBool::new(false));
    let rt_stop = stop.clone();
    let loop_thread = std::thread::spawn(move || {
        let _ = runtime.run(&rt_stop);
    });
    let console_stop = stop.clone();
    let console_thread = std::thread::spawn(move || {
        let _ = console.write_bytes(&wire(&Message::Console(ConsoleCommand::Arm), 0));
        let mut seq = 1u16;
        let mut sink = vec![0u8; 1 << 16];
        while !console_stop.load(Ordering::Relaxed) {
            std::thread::sleep(Duration::from_millis(250));
            let _ = console.write_bytes(&wire(&Message::Console(ConsoleCommand::Heartbeat), seq));
            let _ = console.read_available(&mut sink);
            seq = seq.wrapping_add(1);
        }
    });
    // The robot: it answers every command standing still, then falls silent.
    let mut peer = AckRobot::new();
    let t0 = Instant::now();
    let mut last_reply: Option<Instant> = None;
    let mut answering = true;
    let mut result = None;
    while t0.elapsed() < answer_for + Duration::from_secs(1) {
        std::thread::sleep(Duration::from_micros(200));
        if answering && t0.elapsed() >= answer_for {
            answering = false;
        }
        for (seq, c) in peer.commands(&mut robot) {
            if answering {
                peer.reply(&mut robot, seq, &c, STILL);
                last_reply = Some(Instant::now());
            } else if c == Command::Stop
                && let Some(l) = last_reply
            {
                result = Some(l.elapsed());
                break;
            }
        }
        if result.is_some() {
            break;
        }
    }
    stop.store(true, Ordering::Relaxed);
    let _ = loop_thread.join();
    let _ = console_thread.join();
    result
}

fn main() {
    let trials: usize = std::env::args()
        .nth(1)
        .and_then(|s| s.parse().ok())
        .unwrap_or(20);
    let mut ms: Vec<f64> = Vec::new();
    for i in 0..trials {
        // Vary the moment of silence against the cycle phase.
        let answer_for = Duration::from_millis(700 + 7 * i as u64);
        match trial(answer_for) {
            Some(d) => {
                let v = d.as_secs_f64() * 1e3;
                println!("trial {i}: STOP {v:.1} ms after the last reply");
                ms.push(v);
            }
            None => println!("trial {i}: no STOP within 1 s"),
        }
    }
    ms.sort_by(f64::total_cmp);
    if let (Some(min), Some(max)) = (ms.first(), ms.last()) {
        println!(
            "{} trials: min {min:.1} ms, median {:.1} ms, max {max:.1} ms (timeout 100 ms)",
            ms.len(),
            ms[ms.len() / 2]
        );
    }
}
