//! The console's terminal UI (ratatui + crossterm).

use std::time::{Duration, Instant};

use autoscope_protocol::console::{ACTIVITY_SCALE, ConsoleCommand, TelemetryFlags};
use ratatui::Frame;
use ratatui::crossterm::event::{self, Event as TermEvent, KeyCode, KeyEventKind, KeyModifiers};
use ratatui::layout::{Constraint, Layout, Rect};
use ratatui::style::{Color, Modifier, Style};
use ratatui::symbols;
use ratatui::text::{Line, Span};
use ratatui::widgets::{
    Axis, Block, Chart, Dataset, GraphType, List, ListItem, Paragraph, Sparkline,
};

use super::state::{ConsoleState, command_name, event_name, parse_assignment, px, state_name};
use super::{Session, Update};
use crate::Failure;

/// What the operator is typing, if anything.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Prompt {
    /// No prompt: keys are commands.
    None,
    /// Typing `ID=VALUE` for SET_PARAM.
    Set(String),
    /// Typing `ID` for GET_PARAM.
    Get(String),
}

/// Everything drawn besides the controller state.
#[derive(Debug, Clone)]
pub struct View {
    /// Port and baud rate.
    pub port: String,
    /// The prompt line.
    pub prompt: Prompt,
    /// The latest notice (link changes, errors, sent commands).
    pub notice: String,
}

/// What a key press asks for.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum KeyAction {
    /// Nothing to send.
    Nothing,
    /// Send this command.
    Send(ConsoleCommand),
    /// Leave.
    Quit,
}

/// Applies one key to the view; returns what to do.
pub fn on_key(view: &mut View, code: KeyCode, modifiers: KeyModifiers) -> KeyAction {
    if modifiers.contains(KeyModifiers::CONTROL) && code == KeyCode::Char('c') {
        return KeyAction::Quit;
    }
    // The emergency stop works in every mode, prompt or not.
    if code == KeyCode::Char(' ') {
        view.prompt = Prompt::None;
        return KeyAction::Send(ConsoleCommand::EmergencyStop);
    }
    match &mut view.prompt {
        Prompt::Set(text) | Prompt::Get(text) => match code {
            KeyCode::Esc => {
                view.prompt = Prompt::None;
                KeyAction::Nothing
            }
            KeyCode::Backspace => {
                text.pop();
                KeyAction::Nothing
            }
            KeyCode::Char(c) if text.len() < 32 => {
                text.push(c);
                KeyAction::Nothing
            }
            KeyCode::Enter => {
                let prompt = std::mem::replace(&mut view.prompt, Prompt::None);
                let parsed = match prompt {
                    Prompt::Set(t) => parse_assignment(&t)
                        .map(|(param, value)| ConsoleCommand::SetParam { param, value }),
                    Prompt::Get(t) => t
                        .trim()
                        .parse::<u16>()
                        .map(|param| ConsoleCommand::GetParam { param })
                        .map_err(|_| format!("parameter id {:?} is not an integer", t.trim())),
                    Prompt::None => return KeyAction::Nothing,
                };
                match parsed {
                    Ok(cmd) => KeyAction::Send(cmd),
                    Err(e) => {
                        view.notice = e;
                        KeyAction::Nothing
                    }
                }
            }
            _ => KeyAction::Nothing,
        },
        Prompt::None => match code {
            KeyCode::Char('a') => KeyAction::Send(ConsoleCommand::Arm),
            KeyCode::Char('d') => KeyAction::Send(ConsoleCommand::Disarm),
            KeyCode::Char('s') => KeyAction::Send(ConsoleCommand::StatusRequest),
            KeyCode::Char('p') => {
                view.prompt = Prompt::Set(String::new());
                KeyAction::Nothing
            }
            KeyCode::Char('g') => {
                view.prompt = Prompt::Get(String::new());
                KeyAction::Nothing
            }
            KeyCode::Char('q') | KeyCode::Esc => KeyAction::Quit,
            _ => KeyAction::Nothing,
        },
    }
}

fn state_color(s: &str) -> Color {
    match s {
        "TRACKING" => Color::Green,
        "ARMED-IDLE" | "HOLDING" => Color::Yellow,
        "FAULT" | "E-STOPPED" => Color::Red,
        _ => Color::Gray,
    }
}

fn status_lines(state: &ConsoleState) -> Vec<Line<'static>> {
    let st = &state.stats;
    let link = format!(
        "link: {} | frames {} | decode errors {} | parse errors {} | lost {} dup {} late {} | \
         commands sent {} | reconnects {}",
        if st.connected { "up" } else { "DOWN" },
        st.frames,
        st.decode_errors,
        st.parse_errors,
        st.seq.lost,
        st.seq.duplicates,
        st.seq.reordered,
        st.commands_tx,
        st.connects.saturating_sub(1),
    );
    let Some(t) = state.telemetry else {
        return vec![Line::from("state: (no telemetry yet)"), Line::from(link)];
    };
    let name = state_name(t.state);
    let tip = if t.flags.contains(TelemetryFlags::TIP_VALID) {
        format!(
            "x* {:8.2}  y* {:8.2}  d* {:7.2}",
            px(t.tip[0]),
            px(t.tip[1]),
            px(t.tip[2])
        )
    } else {
        "(no valid tip)".into()
    };
    let desired = if t.flags.contains(TelemetryFlags::DESIRED_VALID) {
        format!(
            "x  {:8.2}  y  {:8.2}  d  {:7.2}",
            px(t.desired[0]),
            px(t.desired[1]),
            px(t.desired[2])
        )
    } else {
        "(none)".into()
    };
    let cmd = match t.command {
        Some(c) if (c as u8) <= 0x15 => format!("{} at {} per mille", command_name(c), t.speed),
        Some(c) => command_name(c).to_string(),
        None => "none".into(),
    };
    vec![
        Line::from(vec![
            Span::raw("state: "),
            Span::styled(
                name,
                Style::default()
                    .fg(state_color(name))
                    .add_modifier(Modifier::BOLD),
            ),
            Span::raw(format!(
                "   cycle {}   t {:.3} s   instruments {}",
                t.cycle,
                t.time_us as f64 / 1e6,
                t.instruments
            )),
        ]),
        Line::from(format!("tip      {tip}")),
        Line::from(format!("desired  {desired}")),
        Line::from(format!(
            "activity {:.3}   command {cmd}",
            f64::from(t.activity) / f64::from(ACTIVITY_SCALE)
        )),
        Line::from(format!(
            "cycle {} us   deadline misses {}   frames dropped {}   flags {}",
            t.cycle_us,
            t.deadline_misses,
            t.frames_dropped,
            super::state::flag_names(t.flags)
        )),
        Line::from(link),
    ]
}

/// One line per controller link: yellow when it threw frames away, red when it is silent.
fn link_lines(state: &ConsoleState) -> Vec<Line<'static>> {
    use autoscope_protocol::console::LinkId;
    LinkId::ALL
        .iter()
        .map(|&l| match state.links[usize::from(l.code()) % 3] {
            None => Line::from(format!("{:<7} (no report yet)", l.name())),
            Some(h) => {
                let silent = h.last_rx_age_ms > 1000;
                let errors = h.decode_errors
                    + h.rejected
                    + h.seq_gaps
                    + h.overflow
                    + h.unmatched
                    + h.tx_dropped
                    > 0;
                let style = if silent {
                    Style::default().fg(Color::Red)
                } else if errors {
                    Style::default().fg(Color::Yellow)
                } else {
                    Style::default()
                };
                Line::styled(super::state::link_health_text(&h), style)
            }
        })
        .collect()
}

/// Draws the whole console.
pub fn draw(f: &mut Frame<'_>, state: &ConsoleState, view: &View) {
    let [top, plot, act, links, bottom, help] = Layout::vertical([
        Constraint::Length(8),
        Constraint::Min(6),
        Constraint::Length(5),
        Constraint::Length(5),
        Constraint::Length(8),
        Constraint::Length(1),
    ])
    .areas(f.area());
    f.render_widget(
        Paragraph::new(status_lines(state))
            .block(Block::bordered().title(format!(" Autoscope console - {} ", view.port))),
        top,
    );
    draw_plot(f, state, plot);
    let activity: Vec<u64> = state
        .history
        .iter()
        .map(|s| (s.activity * 100.0).round() as u64)
        .collect();
    let width = act.width.saturating_sub(2) as usize;
    let start = activity.len().saturating_sub(width);
    f.render_widget(
        Sparkline::default()
            .block(Block::bordered().title(" activity (0..1) "))
            .data(&activity[start..])
            .max(100)
            .style(Style::default().fg(Color::Cyan)),
        act,
    );
    f.render_widget(
        Paragraph::new(link_lines(state))
            .block(Block::bordered().title(" controller's links (as the controller counts them) ")),
        links,
    );
    let [events, replies] =
        Layout::horizontal([Constraint::Percentage(60), Constraint::Percentage(40)]).areas(bottom);
    let items: Vec<ListItem<'_>> = state
        .events
        .iter()
        .rev()
        .take(events.height.saturating_sub(2) as usize)
        .map(|e| {
            ListItem::new(format!(
                "{:>10.3} s  {}  {}",
                e.time_us as f64 / 1e6,
                event_name(e.code),
                e.value
            ))
        })
        .collect();
    f.render_widget(
        List::new(items).block(Block::bordered().title(" events (newest first) ")),
        events,
    );
    let mut lines = Vec::new();
    if let Some(r) = &state.last_reply {
        let style = if r.starts_with("REFUSED") {
            Style::default().fg(Color::Red).add_modifier(Modifier::BOLD)
        } else {
            Style::default()
        };
        lines.push(Line::styled(r.clone(), style));
    }
    for (p, v) in &state.params {
        lines.push(Line::from(format!("param {p} = {v}")));
    }
    if let Some(s) = &state.status {
        lines.push(Line::from(format!(
            "status {} faults {:#06x} frames {}",
            state_name(s.state),
            s.faults.bits(),
            s.frames
        )));
    }
    if let Some(e) = &state.stats.last_error {
        lines.push(Line::styled(
            format!("last error: {e}"),
            Style::default().fg(Color::Yellow),
        ));
    }
    f.render_widget(
        Paragraph::new(lines).block(Block::bordered().title(" parameters / replies ")),
        replies,
    );
    let help_text = match &view.prompt {
        Prompt::None => format!(
            "a arm  d disarm  SPACE e-stop  p set param  g get param  s status  q quit | {}",
            view.notice
        ),
        Prompt::Set(t) => format!("set parameter ID=VALUE: {t}_   (Enter send, Esc cancel)"),
        Prompt::Get(t) => format!("get parameter ID: {t}_   (Enter send, Esc cancel)"),
    };
    f.render_widget(Paragraph::new(help_text), help);
}

fn draw_plot(f: &mut Frame<'_>, state: &ConsoleState, area: Rect) {
    let width = area.width.saturating_sub(10).max(10) as usize;
    let start = state.history.len().saturating_sub(width);
    let samples: Vec<_> = state.history.iter().skip(start).collect();
    let tip: Vec<(f64, f64)> = samples
        .iter()
        .enumerate()
        .filter_map(|(i, s)| s.tip_x.map(|x| (i as f64, x)))
        .collect();
    let desired: Vec<(f64, f64)> = samples
        .iter()
        .enumerate()
        .filter_map(|(i, s)| s.desired_x.map(|x| (i as f64, x)))
        .collect();
    let (mut lo, mut hi) = tip
        .iter()
        .chain(desired.iter())
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(l, h), p| {
            (l.min(p.1), h.max(p.1))
        });
    if !lo.is_finite() {
        (lo, hi) = (0.0, 1.0);
    }
    if hi - lo < 1.0 {
        hi = lo + 1.0;
    }
    let datasets = vec![
        Dataset::default()
            .name("tip x*")
            .marker(symbols::Marker::Braille)
            .graph_type(GraphType::Line)
            .style(Style::default().fg(Color::Yellow))
            .data(&tip),
        Dataset::default()
            .name("desired x")
            .marker(symbols::Marker::Braille)
            .graph_type(GraphType::Line)
            .style(Style::default().fg(Color::Magenta))
            .data(&desired),
    ];
    let chart = Chart::new(datasets)
        .block(Block::bordered().title(" tip x* vs desired x (px) "))
        .x_axis(Axis::default().bounds([0.0, width as f64]))
        .y_axis(
            Axis::default()
                .bounds([lo, hi])
                .labels([format!("{lo:.0}"), format!("{hi:.0}")]),
        );
    f.render_widget(chart, area);
}

/// Runs the TUI until the operator quits.
pub fn run(mut session: Session, first: Vec<Update>) -> Result<(), Failure> {
    let mut terminal = ratatui::init();
    let mut view = View {
        port: session.port_label(),
        prompt: Prompt::None,
        notice: String::new(),
    };
    let mut updates = first;
    let mut last_draw = Instant::now() - Duration::from_secs(1);
    let result = loop {
        for u in updates.drain(..) {
            if let Update::Notice(text) = u {
                view.notice = text;
            }
        }
        let mut quit = false;
        while event::poll(Duration::ZERO).unwrap_or(false) {
            match event::read() {
                Ok(TermEvent::Key(k)) if k.kind != KeyEventKind::Release => {
                    match on_key(&mut view, k.code, k.modifiers) {
                        KeyAction::Nothing => {}
                        KeyAction::Send(cmd) => session.send(cmd, &mut updates),
                        KeyAction::Quit => quit = true,
                    }
                }
                Ok(_) => {}
                Err(e) => {
                    ratatui::restore();
                    return Err(Failure::Device(format!("terminal input failed: {e}")));
                }
            }
        }
        if quit {
            break Ok(());
        }
        if last_draw.elapsed() >= Duration::from_millis(50) {
            if let Err(e) = terminal.draw(|f| draw(f, &session.state, &view)) {
                break Err(Failure::Device(format!("terminal output failed: {e}")));
            }
            last_draw = Instant::now();
        }
        session.tick(&mut updates);
    };
    ratatui::restore();
    result
}

#[cfg(test)]
mod tests {
    use super::*;
    use autoscope_protocol::MessageType;
    use autoscope_protocol::console::{
        ControllerMessage, Event, EventCode, RefuseReason, SupervisorState, Telemetry,
    };
    use ratatui::Terminal;
    use ratatui::backend::TestBackend;

    fn view() -> View {
        View {
            port: "/dev/ttyTEST @ 115200 baud".into(),
            prompt: Prompt::None,
            notice: "connected".into(),
        }
    }

    fn screen(state: &ConsoleState, view: &View) -> String {
        let mut term = Terminal::new(TestBackend::new(120, 40)).unwrap();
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

    #[test]
    fn screen_shows_each_controller_link_with_its_losses_and_age() {
        use autoscope_protocol::console::{LinkHealth, LinkId};
        let mut st = ConsoleState::new(10);
        let s = screen(&st, &view());
        assert!(s.contains("robot   (no report yet)"), "{s}");
        st.apply(
            1,
            &ControllerMessage::LinkHealth(LinkHealth {
                link: LinkId::Robot,
                frames: 1800,
                decode_errors: 3,
                rejected: 1,
                seq_gaps: 2,
                overflow: 0,
                unmatched: 4,
                tx_dropped: 0,
                last_rx_age_ms: 12,
            }),
        );
        st.apply(
            2,
            &ControllerMessage::LinkHealth(LinkHealth {
                link: LinkId::Sensor,
                frames: 0,
                decode_errors: 0,
                rejected: 0,
                seq_gaps: 0,
                overflow: 0,
                unmatched: 0,
                tx_dropped: 0,
                last_rx_age_ms: u32::MAX,
            }),
        );
        let s = screen(&st, &view());
        let robot = s.lines().find(|l| l.contains("robot   rx")).expect(&s);
        for part in [
            "rx 1800",
            "decode errors 3",
            "rejected 1",
            "gaps 2",
            "unmatched 4",
            "last 12 ms ago",
        ] {
            assert!(robot.contains(part), "{part}: {robot}");
        }
        let sensor = s.lines().find(|l| l.contains("sensor  rx")).expect(&s);
        assert!(sensor.contains("last never"), "{sensor}");
        assert!(s.contains("console (no report yet)"), "{s}");
    }

    #[test]
    fn screen_shows_state_tip_desired_events_and_refusals() {
        let mut st = ConsoleState::new(100);
        for c in 0..50u32 {
            st.apply(
                c as u16,
                &ControllerMessage::Telemetry(Telemetry {
                    cycle: c,
                    time_us: u64::from(c) * 16_667,
                    state: SupervisorState::Tracking,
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
                }),
            );
        }
        st.apply(
            50,
            &ControllerMessage::Event(Event {
                time_us: 900_000,
                code: EventCode::TrackLost,
                value: 0,
            }),
        );
        st.apply(
            52,
            &ControllerMessage::ParamRefused {
                param: 7,
                value: 99,
                reason: RefuseReason::NotWhileArmed,
            },
        );
        st.stats.connected = true;
        let s = screen(&st, &view());
        for want in [
            "TRACKING",
            "x*   149.00",
            "x    120.00",
            "activity 0.750",
            "MOVE_RIGHT at 250 per mille",
            "deadline misses 2",
            "lost 1",
            "track_lost",
            "REFUSED: parameter 7 = 99: only while disarmed",
            "tip x* vs desired x",
            "SPACE e-stop",
        ] {
            assert!(s.contains(want), "missing {want:?} in\n{s}");
        }
    }

    #[test]
    fn keys_arm_disarm_estop_and_set_parameters() {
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
        for c in "12=40".chars() {
            on_key(&mut v, KeyCode::Char(c), none);
        }
        assert_eq!(v.prompt, Prompt::Set("12=40".into()));
        let s = screen(&ConsoleState::new(10), &v);
        assert!(s.contains("set parameter ID=VALUE: 12=40_"));
        assert_eq!(
            on_key(&mut v, KeyCode::Enter, none),
            KeyAction::Send(ConsoleCommand::SetParam {
                param: 12,
                value: 40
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
        assert!(v.notice.contains("ID=VALUE"));
        assert_eq!(
            on_key(&mut v, KeyCode::Char('c'), KeyModifiers::CONTROL),
            KeyAction::Quit
        );
        assert_eq!(on_key(&mut v, KeyCode::Char('q'), none), KeyAction::Quit);
    }
}
