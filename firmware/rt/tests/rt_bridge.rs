//! `autoscope-rt`, the real binary, against robots that keep the obligations of
//! docs/protocol.md over pseudo-terminals, armed from a console pty: it arms, stays armed,
//! reports clean link health, faults when the robot goes silent, and shuts down with the STOP
//! acknowledged. The robots: `protocol::bridge` around a toy holder, and
//! `hil-tests/spec-robot/robot.py`, written in Python by someone who read only
//! docs/protocol.md (standard library only; it needs `python3`).

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use autoscope_protocol::bridge::{BridgeConfig, RobotBridge, VelocityHolder};
use autoscope_protocol::console::{
    ConsoleCommand, ControllerMessage, EventCode, LinkId, SupervisorState,
};
use autoscope_protocol::{FrameDecoder, MAX_WIRE_LEN, Message, encode};
use autoscope_rt::Port;
use serialport::{SerialPort, TTYPort};

/// Serves the bridge every millisecond while `serving`; silent (but the port open) otherwise.
fn robot_thread(master: TTYPort, serving: Arc<AtomicBool>, done: Arc<AtomicBool>) {
    let mut port: Box<dyn SerialPort> = Box::new(master);
    // One step a millisecond: one mdeg or um per ms for every 10 per mille.
    let mut bridge = RobotBridge::new(VelocityHolder::at([0, 0, 80_000]), BridgeConfig::default());
    let t0 = Instant::now();
    let mut rx = [0u8; 1024];
    while !done.load(Ordering::Relaxed) {
        let now = t0.elapsed().as_micros() as u64;
        let n = port.read_available(&mut rx).unwrap_or(0);
        if serving.load(Ordering::Relaxed) {
            bridge.receive(now, &rx[..n], &mut |a| {
                let _ = port.write_bytes(a);
            });
        }
        bridge.tick(now);
        bridge.backend_mut().step();
        std::thread::sleep(Duration::from_millis(1));
    }
}

/// What the console heard.
#[derive(Default)]
struct Heard {
    states: Vec<(Instant, SupervisorState)>,
    events: Vec<EventCode>,
    robot_link: Option<autoscope_protocol::console::LinkHealth>,
}

fn console_thread(
    master: TTYPort,
    heard: Arc<Mutex<Heard>>,
    arm: Arc<AtomicBool>,
    done: Arc<AtomicBool>,
) {
    let mut port: Box<dyn SerialPort> = Box::new(master);
    let mut dec = FrameDecoder::<128>::new();
    let mut rx = [0u8; 4096];
    let mut seq = 0u16;
    let mut last_tx = Instant::now() - Duration::from_secs(1);
    while !done.load(Ordering::Relaxed) {
        if last_tx.elapsed() >= Duration::from_millis(250) {
            let cmd = if arm.swap(false, Ordering::Relaxed) {
                ConsoleCommand::Arm
            } else {
                ConsoleCommand::Heartbeat
            };
            let mut b = [0u8; MAX_WIRE_LEN];
            let n = encode(&Message::Console(cmd), seq, &mut b).unwrap();
            seq = seq.wrapping_add(1);
            let _ = port.write_bytes(&b[..n]);
            last_tx = Instant::now();
        }
        let n = port.read_available(&mut rx).unwrap_or(0);
        dec.for_each_frame(&rx[..n], |f| {
            let Ok(frame) = f else { return };
            let mut h = heard.lock().unwrap();
            match Message::parse(&frame) {
                Ok(Message::Controller(ControllerMessage::Telemetry(t))) => {
                    h.states.push((Instant::now(), t.state));
                }
                Ok(Message::Controller(ControllerMessage::Event(e))) => h.events.push(e.code),
                Ok(Message::Controller(ControllerMessage::LinkHealth(l)))
                    if l.link == LinkId::Robot =>
                {
                    h.robot_link = Some(l);
                }
                _ => {}
            }
        });
        std::thread::sleep(Duration::from_millis(2));
    }
}

fn wait_until(what: &str, within: Duration, mut cond: impl FnMut() -> bool) {
    let t0 = Instant::now();
    while t0.elapsed() < within {
        if cond() {
            return;
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    panic!("{what} did not happen within {within:?}");
}

/// Arms `autoscope-rt` against the robot on `robot_path` and checks what the issue of an
/// integrator's robot needs: armed and staying armed, clean robot link health, a fault when
/// `silence` makes the robot go quiet, and a clean shutdown after `resume`.
fn arm_and_watch(robot_path: &str, silence: &dyn Fn(), resume: &dyn Fn()) {
    // One real-time run at a time (two cores).
    static SERIAL: Mutex<()> = Mutex::new(());
    let _serial = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let (console_master, console_slave) = TTYPort::pair().unwrap();
    let dir = tempfile::tempdir().unwrap();
    let cfg = dir.path().join("rt.toml");
    std::fs::write(
        &cfg,
        format!(
            "[ports]\nrobot = \"{robot_path}\"\nconsole = \"{}\"\n[view]\neye_width = 64\n\
             eye_height = 48\npixel_aspect = 1\nmax_disp = 32\nworking_disp = 16\n",
            console_slave.name().unwrap()
        ),
    )
    .unwrap();
    let done = Arc::new(AtomicBool::new(false));
    let arm = Arc::new(AtomicBool::new(false));
    let heard = Arc::new(Mutex::new(Heard::default()));
    let console = {
        let (h, a, d) = (heard.clone(), arm.clone(), done.clone());
        std::thread::spawn(move || console_thread(console_master, h, a, d))
    };
    let child = std::process::Command::new(env!("CARGO_BIN_EXE_autoscope-rt"))
        .args(["--config"])
        .arg(&cfg)
        .args(["--listen", "127.0.0.1:0"])
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let state = |h: &Heard| h.states.last().map(|s| s.1);
    wait_until("telemetry", Duration::from_secs(10), || {
        state(&heard.lock().unwrap()) == Some(SupervisorState::Disarmed)
    });
    arm.store(true, Ordering::Relaxed);
    wait_until("armed", Duration::from_secs(5), || {
        state(&heard.lock().unwrap()) == Some(SupervisorState::ArmedIdle)
    });
    let armed_at = Instant::now();
    std::thread::sleep(Duration::from_secs(3));
    {
        let h = heard.lock().unwrap();
        let after: Vec<SupervisorState> = h
            .states
            .iter()
            .filter(|(t, _)| *t >= armed_at)
            .map(|s| s.1)
            .collect();
        assert!(after.len() > 60, "telemetry every cycle: {}", after.len());
        assert!(
            after.iter().all(|s| *s == SupervisorState::ArmedIdle),
            "left armed idle: {:?} (events {:?})",
            after.iter().find(|s| **s != SupervisorState::ArmedIdle),
            h.events
        );
        assert!(
            !h.events.contains(&EventCode::RobotTimeout),
            "{:?}",
            h.events
        );
        let link = h.robot_link.expect("robot link health");
        assert!(link.frames > 100, "{link:?}");
        assert_eq!(
            (
                link.decode_errors,
                link.rejected,
                link.unmatched,
                link.seq_gaps
            ),
            (0, 0, 0, 0),
            "{link:?}"
        );
        assert!(link.last_rx_age_ms < 100, "{link:?}");
    }
    // The robot goes silent: robot timeout, fault.
    silence();
    wait_until("the fault on robot silence", Duration::from_secs(2), || {
        let h = heard.lock().unwrap();
        state(&h) == Some(SupervisorState::Fault) && h.events.contains(&EventCode::RobotTimeout)
    });
    // Back, then a clean shutdown: STOP acknowledged, exit 0, link counters on stderr.
    resume();
    std::thread::sleep(Duration::from_millis(200));
    unsafe { libc::kill(child.id() as i32, libc::SIGTERM) };
    let out = child.wait_with_output().unwrap();
    done.store(true, Ordering::Relaxed);
    console.join().unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(0), "{err}");
    assert!(err.contains("STOP acknowledged"), "{err}");
    assert!(err.contains("robot link: "), "{err}");
}

#[test]
fn a_bridge_robot_arms_and_stays_armed() {
    let (robot_master, robot_slave) = TTYPort::pair().unwrap();
    let serving = Arc::new(AtomicBool::new(true));
    let done = Arc::new(AtomicBool::new(false));
    let robot = {
        let (s, d) = (serving.clone(), done.clone());
        std::thread::spawn(move || robot_thread(robot_master, s, d))
    };
    arm_and_watch(
        &robot_slave.name().unwrap(),
        &|| serving.store(false, Ordering::Relaxed),
        &|| serving.store(true, Ordering::Relaxed),
    );
    done.store(true, Ordering::Relaxed);
    robot.join().unwrap();
}

#[test]
fn a_robot_written_from_the_spec_alone_arms_and_stays_armed() {
    let script = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../hil-tests/spec-robot/robot.py"
    );
    let mut robot = std::process::Command::new("python3")
        .args([script, "--pty"])
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::null())
        .spawn()
        .expect("python3 runs (CI installs it)");
    let mut line = String::new();
    std::io::BufRead::read_line(
        &mut std::io::BufReader::new(robot.stdout.take().unwrap()),
        &mut line,
    )
    .unwrap();
    let path = line.trim().to_string();
    assert!(path.starts_with("/dev/"), "{path:?}");
    let pid = robot.id() as i32;
    // SIGSTOP silences the process as a hung robot would; SIGCONT brings it back.
    arm_and_watch(
        &path,
        &|| unsafe {
            libc::kill(pid, libc::SIGSTOP);
        },
        &|| unsafe {
            libc::kill(pid, libc::SIGCONT);
        },
    );
    let _ = robot.kill();
    let _ = robot.wait();
}
