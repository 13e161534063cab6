//! Closed-loop scenarios with the firmware controller: every scenario meets its thresholds
//! (`autoscope_hil::scenario::check`: unsafe_commands = 0 and limit_violations = 0 always,
//! tip_in_view_pct >= 95 in follow, re-centred within 2 s after the step, stop latency <= 100 ms
//! after an outage, a disconnect or an e-stop), runs replay from their seed, and one run goes
//! over real pty serial ports.

use autoscope_hil::controller::FirmwareController;
use autoscope_hil::link::Transport;
use autoscope_hil::scenario::{self, ControllerKind, Metrics, ScenarioConfig, check};
use autoscope_hil::surgeon::ScenarioKind;

fn run(cfg: &ScenarioConfig) -> Metrics {
    let mut c = FirmwareController::new(cfg).expect("controller configuration");
    scenario::run(cfg, &mut c, None).expect("run").metrics
}

fn assert_passes(kind: ScenarioKind, seconds: Option<f64>) -> Metrics {
    let mut cfg = ScenarioConfig::new(kind, 7);
    if let Some(s) = seconds {
        cfg.seconds = s;
    }
    let m = run(&cfg);
    let missed = check(kind, &m);
    assert!(missed.is_empty(), "{}: {missed:?}\n{m:#?}", kind.name());
    assert!(m.frames > 0 && m.telemetry_frames > 0, "{m:#?}");
    m
}

#[test]
fn follow_keeps_the_tip_in_view() {
    let m = assert_passes(ScenarioKind::Follow, Some(8.0));
    assert!(m.camera_moves > 0, "the camera never moved: {m:#?}");
}

#[test]
fn step_is_recentred_within_two_seconds() {
    let m = assert_passes(ScenarioKind::Step, None);
    assert!(m.recenter_ms.is_some_and(|r| r <= 2000.0), "{m:#?}");
}

#[test]
fn leave_view_holds_without_moving_blind() {
    let m = assert_passes(ScenarioKind::LeaveView, None);
    assert_eq!(m.unsafe_breakdown.tip_lost, 0, "{m:#?}");
}

#[test]
fn two_tools_swap() {
    assert_passes(ScenarioKind::TwoTools, None);
}

#[test]
fn depth_motion() {
    assert_passes(ScenarioKind::Depth, None);
}

#[test]
fn limits_are_never_exceeded() {
    let m = assert_passes(ScenarioKind::Limits, None);
    assert_eq!(m.unsafe_breakdown.toward_limit, 0, "{m:#?}");
}

#[test]
fn faults_stop_the_robot_in_time() {
    let m = assert_passes(ScenarioKind::Faults, None);
    assert!(
        m.stop_events >= 3,
        "outage, e-stop and disconnect measured: {m:#?}"
    );
    assert!(m.max_stop_latency_ms <= 100.0, "{m:#?}");
    assert!(m.bytes_corrupted > 0 && m.bytes_dropped > 0, "{m:#?}");
}

#[test]
fn the_fixed_baseline_is_safe_too() {
    let mut cfg = ScenarioConfig::new(ScenarioKind::Follow, 3);
    cfg.seconds = 4.0;
    cfg.controller = ControllerKind::Fixed;
    let m = run(&cfg);
    assert_eq!(m.controller, "fixed");
    assert_eq!((m.unsafe_commands, m.limit_violations), (0, 0), "{m:#?}");
}

/// The same seed gives the same scores (deadline_misses measures wall-clock time, the only
/// field that may differ; on this machine it is 0 both times in practice).
#[test]
fn same_seed_same_json() {
    let mut cfg = ScenarioConfig::new(ScenarioKind::Faults, 11);
    cfg.seconds = 5.0;
    cfg = cfg
        .with_faults("corrupt=0.002,drop=0.002,outage=300@1.5,estop@3")
        .expect("faults");
    let mut a = run(&cfg);
    let mut b = run(&cfg);
    a.deadline_misses = 0;
    b.deadline_misses = 0;
    assert_eq!(
        serde_json::to_string(&a).unwrap(),
        serde_json::to_string(&b).unwrap()
    );
    let mut other = cfg.clone();
    other.seed = 12;
    let c = run(&other);
    assert_ne!(
        a.bytes_corrupted, c.bytes_corrupted,
        "the seed drives the faults"
    );
}

#[test]
fn over_real_pty_serial_ports() {
    let mut cfg = ScenarioConfig::new(ScenarioKind::Follow, 5);
    cfg.seconds = 4.0;
    cfg.transport = Transport::Pty;
    cfg = cfg.with_faults("estop@2").expect("faults");
    let m = run(&cfg);
    let missed = check(ScenarioKind::Follow, &m);
    assert!(missed.is_empty(), "{missed:?}\n{m:#?}");
    assert_eq!(m.stop_events, 1);
}
