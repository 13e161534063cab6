//! Closed-loop scenarios with the firmware controller: every scenario meets its thresholds
//! (`autoscope_hil::scenario::check`: unsafe_commands = 0 and limit_violations = 0 always,
//! tip_in_view_pct >= 95 in follow, re-centred within 2 s after the step, every stop event
//! within its cause's limit), runs replay from their seed, and one run goes over real pty
//! serial ports. With the emulated robot's watchdog off, the controller's own reactions to every
//! fault are what is measured.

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
    let missed = check(kind, &m, cfg.console_timeout_us as f64 / 1e3);
    assert!(missed.is_empty(), "{}: {missed:?}\n{m:#?}", kind.name());
    assert!(m.frames > 0 && m.telemetry_frames > 0, "{m:#?}");
    m
}

#[test]
fn follow_keeps_the_tip_in_view() {
    let m = assert_passes(ScenarioKind::Follow, Some(8.0));
    assert!(m.camera_moves > 0, "the camera never moved: {m:#?}");
    // Tracking against the truth: the tip is reported in the frames that show it, where it is.
    assert!(m.tip_visible_frames > 200, "{m:#?}");
    assert!(m.tip_tracked_pct.is_some_and(|r| r >= 99.0), "{m:#?}");
    assert!(m.tip_precision_pct.is_some_and(|p| p >= 99.0), "{m:#?}");
    assert!(m.tip_error_px.is_some_and(|e| e.p95 <= 5.0), "{m:#?}");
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

/// Glossy markers: the instrument comes back close up and nearly end-on, where the streak leaves
/// through the marker's pointed end (docs/hil.md); every threshold of `check` still holds, the
/// tracking's 99 % included. Seed 2: without the marker's growth over the tinted apex
/// (docs/tracking.md, section 4) this run has 98.4 % of its tips within 5 px.
#[test]
fn leave_view_with_glossy_markers_keeps_the_tip() {
    let mut cfg = ScenarioConfig::new(ScenarioKind::LeaveView, 2);
    cfg.camera.marker_gloss = autoscope_hil::camera::GLOSSY_MARKER;
    let m = run(&cfg);
    let missed = check(
        ScenarioKind::LeaveView,
        &m,
        cfg.console_timeout_us as f64 / 1e3,
    );
    assert!(missed.is_empty(), "{missed:?}\n{m:#?}");
    assert!(m.tip_visible_frames > 200, "{m:#?}");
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
    let causes: Vec<_> = m.stop_events.iter().map(|e| e.cause).collect();
    for c in ["outage", "freeze", "estop", "disconnect"] {
        assert!(causes.contains(&c), "{c} measured: {m:#?}");
    }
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
    // 8 s: the controller's first tip comes with the third frame, so a shorter run misses the
    // tracking recall of `check` on its start alone.
    cfg.seconds = 8.0;
    cfg.transport = Transport::Pty;
    cfg = cfg.with_faults("estop@2").expect("faults");
    let m = run(&cfg);
    let missed = check(ScenarioKind::Follow, &m, 2000.0);
    assert!(missed.is_empty(), "{missed:?}\n{m:#?}");
    assert_eq!(m.stop_events.len(), 1);
}

/// A follow run with one fault, the robot's watchdog off (the controller alone must stop the
/// robot) and the fault started when the robot moves; `tune` adjusts the controller.
fn reaction(
    fault: &str,
    watchdog: bool,
    tune: impl Fn(&mut autoscope_firmware::cycle::ControllerConfig),
) -> Metrics {
    let mut cfg = ScenarioConfig::new(ScenarioKind::Follow, 1);
    // The fault (at 0.5 s, once the robot moves), its check window (at most 2.1 s) and a
    // margin.
    cfg.seconds = if fault.starts_with("console-loss") {
        4.5
    } else {
        2.5
    };
    cfg.robot.watchdog = watchdog;
    cfg.faults_on_motion = true;
    cfg = cfg.with_faults(fault).expect("faults");
    let mut c = autoscope_hil::controller::firmware_config(&cfg);
    tune(&mut c);
    let mut ctl = FirmwareController::with_config(c, cfg.seed).expect("controller");
    scenario::run(&cfg, &mut ctl, None).expect("run").metrics
}

fn assert_reacts(fault: &str, cause: &str, watchdog: bool) {
    let m = reaction(fault, watchdog, |_| {});
    // The faults scenario's thresholds: safety and stop latencies (a stopped camera loses the
    // sweeping instrument, so follow's view threshold does not apply).
    let missed = check(ScenarioKind::Faults, &m, 2000.0);
    assert!(missed.is_empty(), "{fault}: {missed:?}\n{m:#?}");
    let e = m
        .stop_events
        .iter()
        .find(|e| e.cause == cause)
        .unwrap_or_else(|| panic!("{fault}: no {cause} stop event: {m:#?}"));
    // The fault met a moving robot: the latency measures a reaction, not a standing robot.
    assert!(e.latency_ms > 0.0, "{fault}: {e:?}");
    assert_eq!((m.unsafe_commands, m.limit_violations), (0, 0), "{m:#?}");
}

#[test]
fn the_controller_alone_stops_the_robot_on_robot_side_faults() {
    assert_reacts("robot-fault=drive@0.5", "robot-fault", false);
    assert_reacts("robot-estop@0.5", "robot-estop", false);
    // On follow seed 1 the drift falls on pan in the cycle the controller starts moving pan
    // the other way: only the check against the command finds it.
    assert_reacts("uncommanded=1500@0.5", "uncommanded", false);
}

#[test]
fn the_controller_alone_stops_the_robot_on_link_and_clock_faults() {
    assert_reacts("rx-loss=300@0.5", "rx-loss", false);
    assert_reacts("clock-back=300@0.5", "clock-back", false);
    assert_reacts("estop@0.5", "estop", false);
    // Controller-to-robot loss: only the robot's own watchdog can stop it.
    assert_reacts("tx-loss=300@0.5", "tx-loss", true);
}

#[test]
fn the_controller_alone_stops_the_robot_on_camera_tracking_and_console_faults() {
    assert_reacts("freeze-fresh=400@0.5", "freeze-fresh", false);
    assert_reacts("jump@0.5", "jump", false);
    assert_reacts("console-loss=4000@0.5", "console-loss", false);
}

/// The reaction tests can fail: a controller that does not react to the fault misses the
/// same limits in the same runs.
#[test]
fn a_controller_that_ignores_the_fault_fails_the_reaction_check() {
    use autoscope_firmware::safety::ConsoleLossPolicy;
    let m = reaction("console-loss=4000@0.5", false, |c| {
        c.safety.console_loss = ConsoleLossPolicy::Continue;
    });
    assert!(
        !check(ScenarioKind::Faults, &m, 2000.0).is_empty(),
        "the console-loss check passed without a console-loss policy: {m:#?}"
    );
    let m = reaction("rx-loss=300@0.5", false, |c| {
        c.safety.robot_reply_timeout_us = 1_000_000;
    });
    assert!(
        !check(ScenarioKind::Faults, &m, 2000.0).is_empty(),
        "the rx-loss check passed with a 1 s reply timeout: {m:#?}"
    );
}
