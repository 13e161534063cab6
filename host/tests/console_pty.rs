//! `autoscope console` end to end over a real pseudo-terminal pair: a fake controller on the
//! master side sends telemetry and answers commands; the console (line mode, commands on
//! stdin) must show the telemetry and put ARM / EMERGENCY_STOP / SET_PARAM on the wire.

use std::io::{BufRead, BufReader, Read, Write};
use std::path::Path;
use std::process::{Child, ChildStdin, Command, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, mpsc};
use std::thread::JoinHandle;
use std::time::Duration;

use autoscope_host::record::{RecordKind, RecordReader};
use autoscope_protocol::console::{
    ConsoleCommand, ControllerMessage, RefuseReason, RobotHealth, SupervisorState, Telemetry,
    TelemetryFlags,
};
use autoscope_protocol::{
    FeedResult, FrameDecoder, MAX_ENCODED_LEN, MAX_WIRE_LEN, Message, encode,
};
use serialport::{SerialPort, TTYPort};

const WAIT: Duration = Duration::from_secs(20);

/// `TTYPort::pair` opens its fds without close-on-exec, so a console spawned while another
/// test holds a pty master would inherit it (and that master would never hang up): the tests
/// of this file run one at a time, and a test spawns its console before opening its ptys when
/// it needs the hang-up.
static SERIAL: std::sync::Mutex<()> = std::sync::Mutex::new(());

fn serial() -> std::sync::MutexGuard<'static, ()> {
    SERIAL.lock().unwrap_or_else(|e| e.into_inner())
}

fn telemetry(cycle: u32, state: SupervisorState) -> Telemetry {
    Telemetry {
        cycle,
        time_us: u64::from(cycle) * 16_667,
        state,
        command: None,
        speed: 0,
        flags: TelemetryFlags::TIP_VALID,
        tip: [cycle as i32 * 16, 32, 48],
        desired: [0; 3],
        activity: 2500,
        instruments: 1,
        cycle_us: 700,
        deadline_misses: 0,
        frames_dropped: 0,
    }
}

fn wire(msg: &ControllerMessage, seq: u16) -> Vec<u8> {
    let mut buf = [0u8; MAX_WIRE_LEN];
    let n = encode(&Message::Controller(*msg), seq, &mut buf).unwrap();
    buf[..n].to_vec()
}

/// A fake controller: telemetry every few ms, applies ARM / DISARM / E-STOP to its state,
/// refuses every SET_PARAM, reports each command it received.
/// A fake controller on a new pty pair, from cycle 0: the pair's far end (keep it open), the
/// path the console opens, the stop flag, the controller's thread and its commands.
fn controller_on_pty() -> (
    TTYPort,
    String,
    Arc<AtomicBool>,
    JoinHandle<()>,
    mpsc::Receiver<ConsoleCommand>,
) {
    let (master, slave) = TTYPort::pair().unwrap();
    let port = slave.name().unwrap();
    let stop = Arc::new(AtomicBool::new(false));
    let (peer, cmds) = fake_controller(master, 0, stop.clone());
    (slave, port, stop, peer, cmds)
}

fn fake_controller(
    mut master: TTYPort,
    first_cycle: u32,
    stop: Arc<AtomicBool>,
) -> (JoinHandle<()>, mpsc::Receiver<ConsoleCommand>) {
    let (tx, rx) = mpsc::channel();
    let h = std::thread::spawn(move || {
        master.set_timeout(Duration::from_millis(5)).unwrap();
        let mut dec = FrameDecoder::<MAX_ENCODED_LEN>::new();
        let mut state = SupervisorState::Disarmed;
        let mut seq = 0u16;
        let mut cycle = first_cycle;
        let mut buf = [0u8; 512];
        while !stop.load(Ordering::Relaxed) {
            let t = ControllerMessage::Telemetry(telemetry(cycle, state));
            if master.write_all(&wire(&t, seq)).is_err() {
                return;
            }
            seq = seq.wrapping_add(1);
            // The robot report, every fourth cycle as the controller sends it.
            if cycle.is_multiple_of(4) {
                let h = ControllerMessage::RobotHealth(RobotHealth {
                    time_us: u64::from(cycle) * 16_667,
                    status: None,
                    status_age_ms: u32::MAX,
                    acks: cycle,
                    nacks: 0,
                    timeouts: 0,
                    ack_latency_us: u32::MAX,
                    ack_latency_max_us: 0,
                    camera_frames: cycle,
                });
                let _ = master.write_all(&wire(&h, seq));
                seq = seq.wrapping_add(1);
            }
            cycle += 1;
            let n = match master.read(&mut buf) {
                Ok(n) => n,
                Err(e) if e.kind() == std::io::ErrorKind::TimedOut => continue,
                Err(_) => return,
            };
            let mut input = &buf[..n];
            loop {
                let (cmd, rest) = match dec.feed(input) {
                    FeedResult::Consumed => break,
                    FeedResult::Frame { frame, remaining } => match Message::parse(&frame) {
                        Ok(Message::Console(c)) => (Some(c), remaining),
                        _ => (None, remaining),
                    },
                    FeedResult::Error { remaining, .. } => (None, remaining),
                };
                input = rest;
                let Some(cmd) = cmd else { continue };
                match cmd {
                    ConsoleCommand::Arm => state = SupervisorState::ArmedIdle,
                    ConsoleCommand::Disarm => state = SupervisorState::Disarmed,
                    ConsoleCommand::EmergencyStop => state = SupervisorState::EmergencyStopped,
                    ConsoleCommand::SetParam { param, value } => {
                        let r = ControllerMessage::ParamRefused {
                            param,
                            value,
                            reason: RefuseReason::OutOfRange,
                        };
                        let _ = master.write_all(&wire(&r, seq));
                        seq = seq.wrapping_add(1);
                    }
                    _ => {}
                }
                let _ = tx.send(cmd);
            }
        }
    });
    (h, rx)
}

/// `autoscope console --port PORT EXTRA...` with its standard streams piped.
fn console_child(port: impl AsRef<std::ffi::OsStr>, extra: &[&str]) -> Child {
    Command::new(env!("CARGO_BIN_EXE_autoscope"))
        .arg("console")
        .arg("--port")
        .arg(port)
        .args(extra)
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap()
}

fn spawn_console(port: &Path, extra: &[&str]) -> (Child, ChildStdin, mpsc::Receiver<String>) {
    let mut child = console_child(port, extra);
    let stdin = child.stdin.take().unwrap();
    let (tx, rx) = mpsc::channel();
    let out = child.stdout.take().unwrap();
    let tx2 = tx.clone();
    std::thread::spawn(move || {
        for l in BufReader::new(out).lines().map_while(Result::ok) {
            let _ = tx.send(l);
        }
    });
    let err = child.stderr.take().unwrap();
    std::thread::spawn(move || {
        for l in BufReader::new(err).lines().map_while(Result::ok) {
            let _ = tx2.send(format!("stderr: {l}"));
        }
    });
    (child, stdin, rx)
}

fn wait_line(rx: &mpsc::Receiver<String>, what: &str, pred: impl Fn(&str) -> bool) -> String {
    loop {
        match rx.recv_timeout(WAIT) {
            Ok(l) if pred(&l) => return l,
            Ok(_) => {}
            Err(_) => panic!("console never printed {what}"),
        }
    }
}

fn wait_cmd(rx: &mpsc::Receiver<ConsoleCommand>, want: ConsoleCommand) {
    loop {
        match rx.recv_timeout(WAIT) {
            Ok(c) if c == want => return,
            Ok(_) => {}
            Err(_) => panic!("the controller never received {want:?}"),
        }
    }
}

fn recorded_commands(path: &Path) -> (Vec<ConsoleCommand>, usize) {
    let mut r = RecordReader::open(path).unwrap();
    let mut cmds = Vec::new();
    let mut rx_bytes = Vec::new();
    while let Some(rec) = r.next_record().unwrap() {
        match rec.kind() {
            Some(RecordKind::ConsoleTx) => {
                let mut dec = FrameDecoder::<MAX_ENCODED_LEN>::new();
                match dec.feed(&rec.payload) {
                    FeedResult::Frame { frame, remaining } => {
                        assert!(remaining.is_empty(), "one frame per TX record");
                        match Message::parse(&frame).unwrap() {
                            Message::Console(c) => cmds.push(c),
                            m => panic!("unexpected {m:?}"),
                        }
                    }
                    other => panic!("TX record is not a frame: {other:?}"),
                }
            }
            Some(RecordKind::ConsoleRx) => rx_bytes.extend_from_slice(&rec.payload),
            _ => {}
        }
    }
    assert!(r.damage().is_empty());
    let mut dec = FrameDecoder::<MAX_ENCODED_LEN>::new();
    let mut telemetry = 0;
    dec.for_each_frame(&rx_bytes, |r| {
        if let Ok(frame) = r
            && let Ok(Message::Controller(ControllerMessage::Telemetry(_))) = Message::parse(&frame)
        {
            telemetry += 1;
        }
    });
    (cmds, telemetry)
}

#[test]
fn console_shows_telemetry_and_arm_estop_set_param_reach_the_controller() {
    let _serial = serial();
    let (slave, port, stop, peer, cmds) = controller_on_pty();
    let dir = tempfile::tempdir().unwrap();
    let rec = dir.path().join("console.aslog");
    let (mut child, mut stdin, lines) = spawn_console(
        Path::new(&port),
        &["--json", "--record", rec.to_str().unwrap()],
    );

    let first = wait_line(&lines, "telemetry", |l| l.contains("\"telemetry\""));
    let v: serde_json::Value = serde_json::from_str(&first).unwrap();
    assert_eq!(v["state"], "disarmed");
    assert_eq!(v["tip_valid"], true);
    assert_eq!(v["activity"], 0.25);

    writeln!(stdin, "arm").unwrap();
    wait_cmd(&cmds, ConsoleCommand::Arm);
    wait_line(&lines, "armed telemetry", |l| l.contains("\"armed-idle\""));

    writeln!(stdin, "estop").unwrap();
    wait_cmd(&cmds, ConsoleCommand::EmergencyStop);
    wait_line(&lines, "e-stopped telemetry", |l| {
        l.contains("\"e-stopped\"")
    });

    writeln!(stdin, "set 7=99").unwrap();
    wait_cmd(
        &cmds,
        ConsoleCommand::SetParam {
            param: 7,
            value: 99,
        },
    );
    let refused = wait_line(&lines, "the refusal", |l| l.contains("param_refused"));
    let v: serde_json::Value = serde_json::from_str(&refused).unwrap();
    assert_eq!(v["reason"], "out_of_range");

    writeln!(stdin, "bogus").unwrap();
    wait_line(&lines, "an error for a bad command", |l| {
        l.starts_with("stderr:") && l.contains("unknown command")
    });

    writeln!(stdin, "quit").unwrap();
    let status = child.wait().unwrap();
    assert!(status.success(), "console exited with {status}");
    stop.store(true, Ordering::Relaxed);
    peer.join().unwrap();
    drop(slave);

    let (sent, telemetry) = recorded_commands(&rec);
    // The console's heartbeats (liveness) are sent, and besides them exactly the operator's
    // commands.
    assert!(sent.contains(&ConsoleCommand::Heartbeat), "{sent:?}");
    let sent: Vec<_> = sent
        .into_iter()
        .filter(|c| *c != ConsoleCommand::Heartbeat)
        .collect();
    assert_eq!(
        sent,
        vec![
            ConsoleCommand::Arm,
            ConsoleCommand::EmergencyStop,
            ConsoleCommand::SetParam {
                param: 7,
                value: 99
            }
        ]
    );
    assert!(
        telemetry >= 3,
        "recording holds {telemetry} telemetry frames"
    );
}

#[test]
fn console_reconnects_when_the_port_comes_back() {
    let _serial = serial();
    let dir = tempfile::tempdir().unwrap();
    let link = dir.path().join("ttyCONSOLE");
    // Not there yet: --wait keeps trying.
    let (mut child, mut stdin, lines) = spawn_console(&link, &["--wait"]);
    wait_line(&lines, "the waiting notice", |l| {
        l.starts_with("stderr:") && l.contains("no such device") && l.contains("waiting")
    });
    let (master, slave) = TTYPort::pair().unwrap();
    std::os::unix::fs::symlink(slave.name().unwrap(), &link).unwrap();
    let stop = Arc::new(AtomicBool::new(false));
    let (peer, _cmds) = fake_controller(master, 0, stop.clone());
    wait_line(&lines, "text telemetry", |l| {
        l.starts_with("telemetry cycle=") && l.contains("state=DISARMED")
    });

    // The port vanishes: the controller side closes.
    stop.store(true, Ordering::Relaxed);
    peer.join().unwrap();
    drop(slave);
    wait_line(&lines, "the vanish notice", |l| {
        l.starts_with("stderr:") && l.contains("vanished") && l.contains("reconnecting")
    });

    // It comes back (as another pty behind the same name).
    let (master, slave) = TTYPort::pair().unwrap();
    std::fs::remove_file(&link).unwrap();
    std::os::unix::fs::symlink(slave.name().unwrap(), &link).unwrap();
    let stop = Arc::new(AtomicBool::new(false));
    let (peer, _cmds) = fake_controller(master, 1000, stop.clone());
    wait_line(&lines, "telemetry after the reconnect", |l| {
        l.starts_with("telemetry cycle=1")
            && l["telemetry cycle=".len()..]
                .split(' ')
                .next()
                .and_then(|c| c.parse::<u32>().ok())
                .is_some_and(|c| c >= 1000)
    });
    writeln!(stdin, "quit").unwrap();
    assert!(child.wait().unwrap().success());
    stop.store(true, Ordering::Relaxed);
    peer.join().unwrap();
    drop(slave);
}

fn run_console_expecting_failure(port: &str) -> (i32, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_autoscope"))
        .args(["console", "--port", port])
        .stdin(Stdio::null())
        .output()
        .unwrap();
    (
        out.status.code().unwrap_or(-1),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

#[test]
fn missing_and_busy_ports_exit_3_with_a_reason() {
    let _serial = serial();
    let (code, err) = run_console_expecting_failure("/dev/autoscope-no-such-port");
    assert_eq!(code, 3, "{err}");
    assert!(
        err.contains("/dev/autoscope-no-such-port") && err.contains("no such device"),
        "{err}"
    );

    let (_master, slave) = TTYPort::pair().unwrap();
    let name = slave.name().unwrap();
    let _holder = serialport::new(&name, 115_200).open().unwrap();
    let (code, err) = run_console_expecting_failure(&name);
    assert_eq!(code, 3, "{err}");
    assert!(err.contains(&name) && err.contains("busy"), "{err}");
}

/// Runs a line-mode console with `input` on stdin (all of it at once, so `quit` is read
/// before any reply can have arrived); returns its exit code, stdout and stderr.
fn run_console_with_input(port: &str, extra: &[&str], input: &str) -> (i32, String, String) {
    let mut child = console_child(port, extra);
    child
        .stdin
        .take()
        .unwrap()
        .write_all(input.as_bytes())
        .unwrap();
    let out = child.wait_with_output().unwrap();
    (
        out.status.code().unwrap_or(-1),
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

#[test]
fn quiet_line_mode_waits_for_the_replies_and_names_the_ones_that_never_came() {
    let _serial = serial();
    let (slave, port, stop, peer, _cmds) = controller_on_pty();

    // The refusal arrives after `quit` was read: it is printed, and no telemetry is.
    let (code, out, err) =
        run_console_with_input(&port, &["--json", "--quiet"], "set max_speed=9999\nquit\n");
    assert_eq!(code, 0, "{err}");
    let lines: Vec<&str> = out.lines().collect();
    assert_eq!(lines.len(), 1, "{out}");
    let v: serde_json::Value = serde_json::from_str(lines[0]).unwrap();
    assert_eq!(v["type"], "param_refused", "{out}");

    // The fake controller never answers a status request: quit says so, and fails.
    let (code, out, err) = run_console_with_input(&port, &["--quiet"], "status\nquit\n");
    assert_ne!(code, 0, "{out}");
    assert!(out.is_empty(), "quiet prints no telemetry: {out}");
    assert!(
        err.contains("no reply within 2.0 s to: STATUS REQUEST"),
        "{err}"
    );

    stop.store(true, Ordering::Relaxed);
    peer.join().unwrap();
    drop(slave);
}

#[test]
fn bytes_waiting_in_the_port_before_the_console_opens_are_not_shown_as_current() {
    let _serial = serial();
    let (mut master, slave) = TTYPort::pair().unwrap();
    let port = slave.name().unwrap();
    // A controller that died long ago left telemetry in the link: E-STOPPED, cycle 777.
    for k in 0..3 {
        let old = telemetry(777 + k, SupervisorState::EmergencyStopped);
        master
            .write_all(&wire(&ControllerMessage::Telemetry(old), k as u16))
            .unwrap();
    }
    master.flush().unwrap();
    std::thread::sleep(Duration::from_millis(100));
    let (mut child, mut stdin, lines) = spawn_console(Path::new(&port), &["--json"]);
    // Give the console time to open the port before the live controller starts.
    std::thread::sleep(Duration::from_millis(700));
    let stop = Arc::new(AtomicBool::new(false));
    let (peer, _cmds) = fake_controller(master, 5000, stop.clone());
    let first = wait_line(&lines, "telemetry", |l| l.contains("\"telemetry\""));
    let v: serde_json::Value = serde_json::from_str(&first).unwrap();
    assert!(
        v["cycle"].as_u64().is_some_and(|c| c >= 5000),
        "the first telemetry shown is the stale one: {first}"
    );
    writeln!(stdin, "quit").unwrap();
    assert!(child.wait().unwrap().success());
    stop.store(true, Ordering::Relaxed);
    peer.join().unwrap();
    drop(slave);
}
