//! The conformance tester against the emulated robot and against robots that break one
//! obligation each, over real pseudo-terminals in real time: the good robot passes every
//! obligation, and each broken one fails the obligation it breaks.

use std::io::BufRead;
use std::process::{Command, Stdio};
use std::sync::{Mutex, MutexGuard};

use autoscope_hil::conformance::{Budgets, Report, run, run_on_pty};
use autoscope_hil::robot::{RobotConfig, RobotDefect};
use autoscope_hil::serve::serve_robot;

/// One real-time run at a time: the runs judge timing, and the test machine has two cores.
static SERIAL: Mutex<()> = Mutex::new(());

fn one_at_a_time() -> MutexGuard<'static, ()> {
    SERIAL.lock().unwrap_or_else(|e| e.into_inner())
}

/// Runs the tester against the emulated robot with `defect`, served on a pty in a thread.
fn check(defect: RobotDefect) -> Report {
    let _serial = one_at_a_time();
    let cfg = RobotConfig {
        defect,
        ..RobotConfig::default()
    };
    run_on_pty(Budgets::loaded_machine(), move |port, stop| {
        serve_robot(port, cfg, stop)
    })
    .expect("the pty works")
}

fn failed(r: &Report) -> Vec<&'static str> {
    r.obligations
        .iter()
        .filter(|o| !o.pass)
        .map(|o| o.name)
        .collect()
}

#[test]
fn the_emulated_robot_meets_every_obligation() {
    let r = check(RobotDefect::None);
    assert!(r.all_pass(), "{}", r.text());
    assert_eq!(r.obligations.len(), 11, "{}", r.text());
    // Every obligation measured a time.
    assert!(r.obligations.iter().all(|o| o.ms.is_some()), "{}", r.text());
}

#[test]
fn a_robot_that_ignores_heartbeat_fails_answering_every_frame_only() {
    let r = check(RobotDefect::NoHeartbeatAnswer);
    assert_eq!(failed(&r), ["answers-every-frame"], "{}", r.text());
}

#[test]
fn a_robot_with_its_own_ack_numbers_fails_the_ack_obligations() {
    let r = check(RobotDefect::WrongAckSeq);
    let f = failed(&r);
    for name in ["answers-every-frame", "acks-set-limit", "acks-stop"] {
        assert!(f.contains(&name), "{name} passed:\n{}", r.text());
    }
    // What does not depend on the numbering is still judged and met.
    for name in [
        "reports-status",
        "moves-as-commanded",
        "stops-on-stop",
        "self-stops-on-silence",
    ] {
        assert!(!f.contains(&name), "{name} failed:\n{}", r.text());
    }
}

#[test]
fn a_robot_without_a_watchdog_fails_the_self_stop_only() {
    let r = check(RobotDefect::NoSelfStop);
    assert_eq!(failed(&r), ["self-stops-on-silence"], "{}", r.text());
}

/// The command-line contract: `autoscope-hil robot --pty` prints the port, and
/// `autoscope-hil conformance --robot-port PORT --json` prints
/// `{"obligations": [{"name", "pass", "detail", "ms"}]}` and exits 0 when all pass.
#[test]
fn the_command_line_prints_the_json_contract() {
    let _serial = one_at_a_time();
    let bin = env!("CARGO_BIN_EXE_autoscope-hil");
    let mut robot = Command::new(bin)
        .args(["robot", "--pty", "--defect", "no-self-stop"])
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .expect("robot starts");
    let mut line = String::new();
    std::io::BufReader::new(robot.stdout.take().unwrap())
        .read_line(&mut line)
        .unwrap();
    let port = line.trim().to_string();
    assert!(port.starts_with("/dev/"), "{port:?}");
    let out = Command::new(bin)
        .args(["conformance", "--robot-port", &port, "--json"])
        .output()
        .expect("conformance runs");
    let _ = robot.kill();
    let _ = robot.wait();
    assert_eq!(out.status.code(), Some(1), "an obligation fails: exit 1");
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).expect("one JSON object");
    let obs = v["obligations"].as_array().expect("obligations");
    assert_eq!(obs.len(), 11);
    for o in obs {
        assert!(o["name"].is_string() && o["pass"].is_boolean() && o["detail"].is_string());
        assert!(o["ms"].is_number() || o["ms"].is_null());
    }
    let self_stop = obs
        .iter()
        .find(|o| o["name"] == "self-stops-on-silence")
        .unwrap();
    assert_eq!(self_stop["pass"], false);

    let missing = Command::new(bin)
        .args(["conformance", "--robot-port", "/dev/autoscope-no-such-port"])
        .output()
        .unwrap();
    assert_eq!(missing.status.code(), Some(3));
    assert!(String::from_utf8_lossy(&missing.stderr).contains("/dev/autoscope-no-such-port"));
}

/// `hil-tests/spec-robot/robot.py`, written by someone who read only docs/protocol.md, meets
/// every obligation: the spec alone is enough to build a robot.
#[test]
fn the_robot_written_from_the_spec_alone_meets_every_obligation() {
    let _serial = one_at_a_time();
    let script = concat!(env!("CARGO_MANIFEST_DIR"), "/spec-robot/robot.py");
    let mut robot = Command::new("python3")
        .args([script, "--pty"])
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .expect("python3 runs (CI installs it)");
    let mut line = String::new();
    std::io::BufReader::new(robot.stdout.take().unwrap())
        .read_line(&mut line)
        .unwrap();
    let mut port = autoscope_rt::open_serial(line.trim(), 115_200).expect("its pty");
    let report = run(&mut port, Budgets::loaded_machine()).expect("the pty works");
    let _ = robot.kill();
    let _ = robot.wait();
    assert!(report.all_pass(), "{}", report.text());
}
