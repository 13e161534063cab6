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

use autoscope_firmware::cycle::Controller;
use autoscope_firmware::heap::leak_memory;
use autoscope_firmware::node::Node;
use autoscope_protocol::console::ConsoleCommand;
use autoscope_protocol::robot::{Command, LimitFlags, Reply, RobotFaults, Status};
use autoscope_protocol::{FrameDecoder, MAX_WIRE_LEN, Message, encode};
use autoscope_rt::config::parse_rt_config;
use autoscope_rt::{FrameSlot, MemPort, Port, Runtime};

const CONFIG: &str = r#"
[ports]
robot = "mem"
console = "mem"
[view]
eye_width = 64
eye_height = 48
pixel_aspect = 1
max_disp = 32
working_disp = 16
[cycle]
realtime = false
"#;

fn wire(m: &Message<'_>, seq: u16) -> Vec<u8> {
    let mut b = vec![0u8; MAX_WIRE_LEN];
    let n = encode(m, seq, &mut b).expect("encodable");
    b.truncate(n);
    b
}

/// One trial: the robot answers for `answer_for`, then stops; returns the time from its last
/// reply to the first STOP it receives after that.
fn trial(answer_for: Duration) -> Option<Duration> {
    let cfg = parse_rt_config(CONFIG, std::path::Path::new(".")).ok()?;
    let mem = leak_memory(&cfg.controller);
    let ctl = Controller::new(cfg.controller.clone(), mem, rand_pcg::Pcg32::new(1, 1)).ok()?;
    let (robot_ctl, mut robot) = MemPort::pair(1 << 16);
    let (console_ctl, mut console) = MemPort::pair(1 << 16);
    let stop = Arc::new(AtomicBool::new(false));
    let rt_stop = stop.clone();
    let period = cfg.period_us;
    let loop_thread = std::thread::spawn(move || {
        let mut rt = Runtime::new(
            Node::new(ctl),
            Box::new(robot_ctl),
            Box::new(console_ctl),
            None,
            FrameSlot::new(64 * 48 * 6),
            period,
        );
        let _ = rt.run(&rt_stop);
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
    // The robot.
    let status = Status {
        pan_mdeg: 0,
        tilt_mdeg: 0,
        insertion_um: 80_000,
        moving: false,
        limits_reached: LimitFlags::empty(),
        faults: RobotFaults::empty(),
    };
    let mut dec = FrameDecoder::<128>::new();
    let mut rx = vec![0u8; 1 << 16];
    let t0 = Instant::now();
    let mut last_reply: Option<Instant> = None;
    let mut answering = true;
    let mut result = None;
    let mut tx_seq = 0u16;
    while t0.elapsed() < answer_for + Duration::from_secs(1) {
        std::thread::sleep(Duration::from_micros(200));
        if answering && t0.elapsed() >= answer_for {
            answering = false;
        }
        let n = robot.read_available(&mut rx).unwrap_or(0);
        let mut commands = Vec::new();
        dec.for_each_frame(&rx[..n], |r| {
            if let Ok(frame) = r
                && let Ok(Message::RobotCommand(c)) = Message::parse(&frame)
            {
                commands.push((frame.seq, c));
            }
        });
        for (seq, c) in commands {
            if answering {
                for r in [
                    Reply::Ack {
                        seq,
                        acked: c.msg_type(),
                    },
                    Reply::Status(status),
                ] {
                    let _ = robot.write_bytes(&wire(&Message::RobotReply(r), tx_seq));
                    tx_seq = tx_seq.wrapping_add(1);
                }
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
