//! The console's terminal interface tests, on a test backend.

use super::*;
use autoscope_protocol::MessageType;
use autoscope_protocol::console::{
    ControllerFaults, Event, EventCode, RefuseReason, RobotHealth, Telemetry,
};
use autoscope_protocol::decision::{DecisionRecord, SelectReason, TipFlags, TipSource, Verdict};
use ratatui::Terminal;
use ratatui::backend::TestBackend;

fn view() -> View {
    let mut v = View::new("/dev/ttyTEST @ 115200 baud".into());
    v.notice = "connected".into();
    v
}

fn screen_of(state: &ConsoleState, view: &View, w: u16, h: u16) -> String {
    let mut term = Terminal::new(TestBackend::new(w, h)).unwrap();
    term.draw(|f| draw(f, state, view)).unwrap();
    let buf = term.backend().buffer().clone();
    let mut s = String::new();
    for y in 0..buf.area.height {
        for x in 0..buf.area.width {
            s.push_str(buf[(x, y)].symbol());
        }
        s.push('\n');
    }
    s
}

/// The smallest terminal the console is made for.
fn screen(state: &ConsoleState, view: &View) -> String {
    screen_of(state, view, 80, 24)
}

fn telemetry(c: u32, state: SupervisorState) -> Telemetry {
    Telemetry {
        cycle: c,
        time_us: u64::from(c) * 16_667,
        state,
        command: Some(MessageType::MoveRight),
        speed: 250,
        flags: TelemetryFlags::TIP_VALID | TelemetryFlags::DESIRED_VALID,
        tip: [(100 + c as i32) * 16, 50 * 16, 10 * 16],
        desired: [120 * 16, 50 * 16, 10 * 16],
        activity: 7500,
        instruments: 1,
        cycle_us: 900,
        deadline_misses: 2,
        frames_dropped: 0,
    }
}

fn decision(c: u32, command: MessageType, verdict: Verdict) -> DecisionRecord {
    DecisionRecord {
        cycle: c,
        time_us: u64::from(c) * 16_667,
        state: SupervisorState::Tracking,
        tip: [(100 + c as i32) * 16, 50 * 16, 10 * 16],
        tip_source: TipSource::TipSearch,
        tip_flags: TipFlags::NEW_FRAME | TipFlags::CONSISTENT | TipFlags::DEPTH_FRESH,
        desired: [120 * 16, 50 * 16, 10 * 16],
        well: 0,
        activity: 7500,
        factors: [200, 200, 200],
        activity_flags: 0,
        error: [(c as i16 - 20) * 16, 0, 0],
        choice: Some(MessageType::MoveRight),
        reason: SelectReason::Start,
        verdict,
        faults: ControllerFaults::empty(),
        command,
        speed: 250,
    }
}

/// Every row fits the width: nothing is cut at 80 columns.
fn fits(s: &str) {
    for l in s.lines() {
        assert!(l.chars().count() <= 80, "{l}");
    }
}

#[test]
fn screen_shows_each_controller_link_with_its_losses_and_age() {
    use autoscope_protocol::console::{LinkHealth, LinkId};
    let mut st = ConsoleState::new(10);
    let s = screen(&st, &view());
    assert!(s.contains("robot (no report yet)"), "{s}");
    let health = |link, frames, last_rx_age_ms| LinkHealth {
        link,
        frames,
        last_rx_age_ms,
        ..autoscope_protocol::examples::link_health()
    };
    st.apply(
        1,
        &ControllerMessage::LinkHealth(health(LinkId::Robot, 1800, 12)),
    );
    st.apply(
        2,
        &ControllerMessage::LinkHealth(health(LinkId::Sensor, 0, u32::MAX)),
    );
    let s = screen(&st, &view());
    let robot = s.lines().find(|l| l.contains("robot rx")).expect(&s);
    for part in ["rx 1800", "bad 6", "unm 4", "12ms"] {
        assert!(robot.contains(part), "{part}: {robot}");
    }
    let sensor = s.lines().find(|l| l.contains("sensor rx")).expect(&s);
    assert!(sensor.contains("never"), "{sensor}");
    assert!(s.contains("console (no report yet)"), "{s}");
}

#[test]
fn screen_shows_state_tip_decisions_events_and_refusals_at_80_by_24() {
    let mut st = ConsoleState::new(100);
    for c in 0..50u32 {
        st.apply(
            c as u16,
            &ControllerMessage::Telemetry(telemetry(c, SupervisorState::Tracking)),
        );
        let command = if c < 30 {
            MessageType::Heartbeat
        } else {
            MessageType::MoveRight
        };
        st.apply(
            c as u16,
            &ControllerMessage::Decision(decision(c, command, Verdict::Passed)),
        );
    }
    st.apply(
        50,
        &ControllerMessage::Event(Event {
            time_us: 900_000,
            code: EventCode::RobotTimeout,
            value: 120,
        }),
    );
    let refusal = ControllerMessage::ParamRefused {
        param: 1,
        value: 900,
        reason: RefuseReason::OutOfRange,
    };
    st.apply(52, &refusal);
    // Two robot reports 0.5 s apart: 15 camera frames came in between.
    for (k, t) in [(0u32, 0u64), (1, 500_000)] {
        st.apply(
            53 + k as u16,
            &ControllerMessage::RobotHealth(RobotHealth {
                time_us: t,
                timeouts: 1,
                camera_frames: 1204 + 15 * k,
                ..autoscope_protocol::examples::robot_health()
            }),
        );
    }
    st.stats.connected = true;
    let mut v = view();
    v.notice = reply_notice(&st, &refusal).expect("a refusal is a notice");
    let s = screen(&st, &v);
    fits(&s);
    for want in [
        "TRACKING",
        "tip 149.0 50.0 10.0",
        "desired 120.0 50.0 10.0",
        "act 0.75",
        "MOVE_RIGHT 250",
        "misses 2",
        "why started on the largest error",
        "0.500 MOVE_RIGHT 250 started",
        // Long rows wrap: the value is on the next row, not lost.
        "robot_timeout: no robot reply for 120",
        "q quit",
        "> REFUSED: dead_band_px (1) = 900: out of range 1..=500 px",
        "error dx dy dz",
        "/ activity",
        "act ",
        "SPACE e-stop",
        "pan -12.5 tilt 4.2 ins 85.0",
        "moving faults none 18ms",
        "ack 2.1/9.8ms nack 3 t/o 1",
        "cam 30.0 fps 1219 in 0 rej",
    ] {
        assert!(s.contains(want), "missing {want:?} in\n{s}");
    }
    assert_eq!(
        st.history.back().and_then(|h| h.error),
        Some([29.0, 0.0, 0.0])
    );
}

#[test]
fn a_larger_terminal_gives_the_event_log_more_rows() {
    let mut st = ConsoleState::new(10);
    for k in 0..40u64 {
        st.apply(
            k as u16,
            &ControllerMessage::Event(Event {
                time_us: k * 100_000,
                code: EventCode::TrackRegained,
                value: 0,
            }),
        );
    }
    let rows = |s: &str| s.lines().filter(|l| l.contains("track_regained")).count();
    let small = rows(&screen(&st, &view()));
    let large = rows(&screen_of(&st, &view(), 120, 48));
    assert!(
        small >= 6 && large >= 2 * small,
        "{small} rows at 24, {large} at 48"
    );
}

#[test]
fn silence_and_an_unconfirmed_e_stop_are_shown_loudly() {
    let mut st = ConsoleState::new(10);
    st.stats.connected = true;
    // A link open for a second with no telemetry at all: wrong port, baud or no controller.
    let opened = Instant::now();
    st.connected_at = Some(opened);
    let mut v = view();
    v.now = Some(opened + Duration::from_millis(1000));
    let s = screen(&st, &v);
    assert!(s.contains("NO TELEMETRY IN 1.0 s"), "{s}");
    // SPACE then `a` before the controller confirmed: still the typed re-arm.
    st.note_sent(ConsoleCommand::EmergencyStop);
    v.state = st.key_state();
    assert_eq!(
        on_key(&mut v, KeyCode::Char('a'), KeyModifiers::NONE),
        KeyAction::Nothing
    );
    assert!(matches!(v.prompt, Prompt::ConfirmArm(_)));
    st.estop_unconfirmed = None;
    st.apply(
        1,
        &ControllerMessage::Telemetry(telemetry(1, SupervisorState::Tracking)),
    );
    let mut v = view();
    let arrived = st.telemetry_at.expect("stamped");
    v.now = Some(arrived + Duration::from_millis(100));
    let s = screen(&st, &v);
    assert!(
        !s.contains("NO TELEMETRY") && s.contains("TRACKING "),
        "{s}"
    );
    // One second of silence: the state is old, and says so before anything else.
    v.now = Some(arrived + Duration::from_millis(1000));
    let s = screen(&st, &v);
    assert!(s.contains("NO TELEMETRY FOR 1.0 s"), "{s}");
    assert!(s.contains("TRACKING (old)"), "{s}");
    // An e-stop nobody confirmed.
    st.note_sent(ConsoleCommand::EmergencyStop);
    let sent = st.estop_unconfirmed.expect("pending");
    v.now = Some(sent + Duration::from_millis(800));
    let s = screen(&st, &v);
    assert!(s.contains("E-STOP SENT 0.8 s AGO, NOT CONFIRMED"), "{s}");
    fits(&s);
    // The controller's telemetry in E-STOPPED confirms it.
    st.apply(
        2,
        &ControllerMessage::Telemetry(telemetry(2, SupervisorState::EmergencyStopped)),
    );
    assert!(st.estop_unconfirmed.is_none());
    // A link that went down is never shown as live.
    st.stats.connected = false;
    let s = screen(&st, &v);
    assert!(s.contains("CONSOLE LINK DOWN"), "{s}");
}

#[test]
fn re_arming_after_an_e_stop_takes_a_typed_confirmation() {
    let none = KeyModifiers::NONE;
    let mut v = view();
    v.state = Some(SupervisorState::EmergencyStopped);
    assert_eq!(on_key(&mut v, KeyCode::Char('a'), none), KeyAction::Nothing);
    assert!(screen(&ConsoleState::new(1), &v).contains("RE-ARM after an e-stop"));
    for c in "yes".chars() {
        on_key(&mut v, KeyCode::Char(c), none);
    }
    assert_eq!(on_key(&mut v, KeyCode::Enter, none), KeyAction::Nothing);
    assert!(v.notice.contains("not re-armed"), "{}", v.notice);
    on_key(&mut v, KeyCode::Char('a'), none);
    for c in "arm".chars() {
        on_key(&mut v, KeyCode::Char(c), none);
    }
    assert_eq!(
        on_key(&mut v, KeyCode::Enter, none),
        KeyAction::Send(ConsoleCommand::Arm)
    );
    // Disarmed, one key arms.
    v.state = Some(SupervisorState::Disarmed);
    assert_eq!(
        on_key(&mut v, KeyCode::Char('a'), none),
        KeyAction::Send(ConsoleCommand::Arm)
    );
}

#[test]
fn the_event_log_scrolls_and_filters() {
    let mut st = ConsoleState::new(10);
    for k in 0..40u64 {
        let code = if k % 2 == 0 {
            EventCode::TrackLost
        } else {
            EventCode::TrackRegained
        };
        st.apply(
            k as u16,
            &ControllerMessage::Event(Event {
                time_us: k * 100_000,
                code,
                value: 0,
            }),
        );
    }
    st.apply(
        40,
        &ControllerMessage::Event(Event {
            time_us: 4_000_000,
            code: EventCode::Armed,
            value: 0,
        }),
    );
    let mut v = view();
    let s = screen(&st, &v);
    assert!(s.contains("4.000 armed") && s.contains("of 41"), "{s}");
    // Scrolled back, the oldest are reachable.
    for _ in 0..10 {
        on_key(&mut v, KeyCode::PageUp, KeyModifiers::NONE);
    }
    let s = screen(&st, &v);
    assert!(
        s.contains("0.000 track_lost") && !s.contains("4.000 armed"),
        "{s}"
    );
    // At the oldest, one Down shows newer events at once (no hidden overshoot).
    let top = v.event_scroll;
    on_key(&mut v, KeyCode::Down, KeyModifiers::NONE);
    assert_eq!(v.event_scroll, top - 1);
    assert!(!screen(&st, &v).contains("0.000 track_lost"));
    // Filtered.
    on_key(&mut v, KeyCode::Char('f'), KeyModifiers::NONE);
    for c in "armed".chars() {
        on_key(&mut v, KeyCode::Char(c), KeyModifiers::NONE);
    }
    on_key(&mut v, KeyCode::Enter, KeyModifiers::NONE);
    let s = screen(&st, &v);
    assert!(
        s.contains("\"armed\" 1-1 of 1") && s.contains("4.000 armed"),
        "{s}"
    );
}

#[test]
fn keys_arm_disarm_estop_and_set_parameters_by_name() {
    let mut v = view();
    let none = KeyModifiers::NONE;
    assert_eq!(
        on_key(&mut v, KeyCode::Char('a'), none),
        KeyAction::Send(ConsoleCommand::Arm)
    );
    assert_eq!(
        on_key(&mut v, KeyCode::Char('d'), none),
        KeyAction::Send(ConsoleCommand::Disarm)
    );
    assert_eq!(on_key(&mut v, KeyCode::Char('p'), none), KeyAction::Nothing);
    for c in "max_speed=400".chars() {
        on_key(&mut v, KeyCode::Char(c), none);
    }
    assert_eq!(v.prompt, Prompt::Set("max_speed=400".into()));
    let s = screen(&ConsoleState::new(10), &v);
    assert!(
        s.contains("set NAME=VALUE (e.g. dead_band_px=30): max_speed=400_"),
        "{s}"
    );
    assert_eq!(
        on_key(&mut v, KeyCode::Enter, none),
        KeyAction::Send(ConsoleCommand::SetParam {
            param: 4,
            value: 400
        })
    );
    // Space is an emergency stop even while typing.
    on_key(&mut v, KeyCode::Char('p'), none);
    on_key(&mut v, KeyCode::Char('1'), none);
    assert_eq!(
        on_key(&mut v, KeyCode::Char(' '), none),
        KeyAction::Send(ConsoleCommand::EmergencyStop)
    );
    assert_eq!(v.prompt, Prompt::None);
    // A bad entry is refused locally with a reason.
    on_key(&mut v, KeyCode::Char('p'), none);
    on_key(&mut v, KeyCode::Char('x'), none);
    assert_eq!(on_key(&mut v, KeyCode::Enter, none), KeyAction::Nothing);
    assert!(v.notice.contains("NAME=VALUE"), "{}", v.notice);
    assert_eq!(
        on_key(&mut v, KeyCode::Char('c'), KeyModifiers::CONTROL),
        KeyAction::Quit
    );
    assert_eq!(on_key(&mut v, KeyCode::Char('q'), none), KeyAction::Quit);
}
