//! The console's terminal UI (ratatui + crossterm). It fits 80 x 24 and grows with the
//! terminal: the state (loudly stale when telemetry stops), the error and activity plot, the
//! last decisions with their reasons, a scrollable and filterable event log, the controller's
//! link counters, parameters with their names, and a footer that says what was sent.

use std::time::{Duration, Instant};

use autoscope_protocol::console::{
    ConsoleCommand, ControllerMessage, SupervisorState, TelemetryFlags,
};
use ratatui::Frame;
use ratatui::crossterm::event::{self, Event as TermEvent, KeyCode, KeyEventKind, KeyModifiers};
use ratatui::layout::{Constraint, Layout, Rect};
use ratatui::style::{Color, Modifier, Style};
use ratatui::symbols;
use ratatui::text::{Line, Span};
use ratatui::widgets::{
    Axis, Block, Chart, Dataset, GraphType, List, ListItem, Paragraph, Sparkline,
};

use super::state::{
    ConsoleState, command_name, event_text, parse_assignment, parse_param, px, state_name,
};
use super::{Session, Update};
use crate::Failure;

mod panels;
use panels::*;

/// What the operator is typing, if anything.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Prompt {
    /// No prompt: keys are commands.
    None,
    /// Typing `NAME=VALUE` (or `ID=VALUE`) for SET_PARAM.
    Set(String),
    /// Typing `NAME` (or `ID`) for GET_PARAM.
    Get(String),
    /// Typing `arm` to re-arm after an emergency stop or a fault: a deliberate step.
    ConfirmArm(String),
    /// Typing a filter for the event log.
    Filter(String),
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
    /// Events scrolled back from the newest.
    pub event_scroll: usize,
    /// The farthest back the event log can scroll, as the last draw found it (scrolling
    /// stops there instead of piling up an overshoot that Down must work off).
    pub event_scroll_max: std::cell::Cell<usize>,
    /// Only events whose text contains this are shown (empty: all).
    pub event_filter: String,
    /// The state the controller was in when the keys were read (re-arming from E-STOPPED or
    /// FAULT asks for confirmation).
    pub state: Option<SupervisorState>,
    /// The time to draw at (`None`: now); tests pin it.
    pub now: Option<Instant>,
}

impl View {
    /// A view of `port` with nothing typed.
    pub fn new(port: String) -> Self {
        Self {
            port,
            prompt: Prompt::None,
            notice: String::new(),
            event_scroll: 0,
            event_scroll_max: std::cell::Cell::new(usize::MAX),
            event_filter: String::new(),
            state: None,
            now: None,
        }
    }

    /// Scrolls the events `lines` back in time (forward if negative), within what there is.
    fn scroll_events(&mut self, lines: isize) -> KeyAction {
        self.event_scroll = self
            .event_scroll
            .saturating_add_signed(lines)
            .min(self.event_scroll_max.get());
        KeyAction::Nothing
    }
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

fn finish_prompt(view: &mut View) -> KeyAction {
    let prompt = std::mem::replace(&mut view.prompt, Prompt::None);
    let parsed = match prompt {
        Prompt::Set(t) => parse_assignment(&t)
            .map(|(param, value)| ConsoleCommand::SetParam { param, value })
            .map_err(|e| e.to_string()),
        Prompt::Get(t) => parse_param(&t)
            .map(|param| ConsoleCommand::GetParam { param })
            .map_err(|e| e.to_string()),
        Prompt::ConfirmArm(t) if t.trim().eq_ignore_ascii_case("arm") => Ok(ConsoleCommand::Arm),
        Prompt::ConfirmArm(_) => Err("not re-armed: type arm to confirm".to_string()),
        Prompt::Filter(t) => {
            view.event_filter = t.trim().to_string();
            view.event_scroll = 0;
            return KeyAction::Nothing;
        }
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
        Prompt::Set(text) | Prompt::Get(text) | Prompt::ConfirmArm(text) | Prompt::Filter(text) => {
            match code {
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
                KeyCode::Enter => finish_prompt(view),
                _ => KeyAction::Nothing,
            }
        }
        Prompt::None => match code {
            // After an emergency stop or a fault, re-arming is typed out, not one key.
            KeyCode::Char('a')
                if matches!(
                    view.state,
                    Some(SupervisorState::EmergencyStopped | SupervisorState::Fault)
                ) =>
            {
                view.prompt = Prompt::ConfirmArm(String::new());
                KeyAction::Nothing
            }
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
            KeyCode::Char('f') => {
                view.prompt = Prompt::Filter(view.event_filter.clone());
                KeyAction::Nothing
            }
            KeyCode::Up => view.scroll_events(1),
            KeyCode::Down => view.scroll_events(-1),
            KeyCode::PageUp => view.scroll_events(5),
            KeyCode::PageDown => view.scroll_events(-5),
            KeyCode::End => {
                view.event_scroll = 0;
                KeyAction::Nothing
            }
            // Esc only leaves a prompt: a second Esc must not drop the console (the controller
            // would hold for console loss).
            KeyCode::Char('q') => KeyAction::Quit,
            _ => KeyAction::Nothing,
        },
    }
}

/// Draws the whole console (fits 80 x 24).
pub fn draw(f: &mut Frame<'_>, state: &ConsoleState, view: &View) {
    let now = view.now.unwrap_or_else(Instant::now);
    let (status, link) = status_lines(state, now, &view.notice);
    // Long lines wrap rather than being cut, so the block is as tall as the wrapped text.
    let inner = usize::from(f.area().width.saturating_sub(2)).max(1);
    let status_rows: usize = status
        .iter()
        .map(|l| l.width().max(1).div_ceil(inner))
        .sum();
    // 9 rows for events and the robot panel at 80 x 24; on a taller terminal they share the
    // extra rows with the decisions and the plot.
    let rest = f.area().height.saturating_sub(status_rows as u16 + 3);
    let bottom_rows = (rest / 2).max(9);
    let [top, middle, bottom, help] = Layout::vertical([
        Constraint::Length(status_rows as u16 + 2),
        Constraint::Min(5),
        Constraint::Length(bottom_rows),
        Constraint::Length(1),
    ])
    .areas(f.area());
    f.render_widget(
        Paragraph::new(status)
            .wrap(ratatui::widgets::Wrap { trim: false })
            .block(
                Block::bordered()
                    .title(format!(" Autoscope console - {} ", view.port))
                    .title_bottom(link),
            ),
        top,
    );
    let [decisions, plot] =
        Layout::horizontal([Constraint::Percentage(58), Constraint::Percentage(42)]).areas(middle);
    draw_plot(f, state, plot);
    draw_decisions(f, state, decisions);
    let [events, side] =
        Layout::horizontal([Constraint::Percentage(60), Constraint::Percentage(40)]).areas(bottom);
    draw_events(f, state, view, events);
    let mut lines = robot_lines(state);
    lines.extend(link_lines(state));
    f.render_widget(
        Paragraph::new(lines)
            .wrap(ratatui::widgets::Wrap { trim: true })
            .block(Block::bordered().title(" robot / camera / links ")),
        side,
    );
    let help_text = match &view.prompt {
        Prompt::None => {
            "a arm  d disarm  SPACE e-stop  p set  g get  s status  f filter  \u{2191}\u{2193} log  q quit"
                .to_string()
        }
        Prompt::Set(t) => format!("set NAME=VALUE (e.g. dead_band_px=30): {t}_  Enter/Esc"),
        Prompt::Get(t) => format!("get NAME (e.g. max_speed): {t}_  Enter/Esc"),
        Prompt::ConfirmArm(t) => {
            format!("RE-ARM after an e-stop or fault: type arm and Enter: {t}_  (Esc cancels)")
        }
        Prompt::Filter(t) => format!("show events containing: {t}_  (Enter apply, empty = all)"),
    };
    f.render_widget(Paragraph::new(help_text), help);
}

/// The notice a controller message gives the operator: the answer to a parameter request
/// (with the range when refused) or to a status request; `None` for the periodic stream.
pub fn reply_notice(state: &ConsoleState, msg: &ControllerMessage) -> Option<String> {
    match msg {
        ControllerMessage::ParamValue { .. } | ControllerMessage::ParamRefused { .. } => {
            state.last_reply.clone()
        }
        ControllerMessage::Status(s) => Some(format!(
            "status: {} faults {:#06x} up {:.1} s frames {} deadline misses {} events dropped {}",
            state_name(s.state),
            s.faults.bits(),
            s.uptime_us as f64 / 1e6,
            s.frames,
            s.deadline_misses,
            s.events_dropped
        )),
        _ => None,
    }
}

/// Runs the TUI until the operator quits.
pub fn run(mut session: Session, first: Vec<Update>) -> Result<(), Failure> {
    let mut terminal = ratatui::init();
    let mut view = View::new(session.port_label());
    let mut updates = first;
    let mut last_draw = Instant::now() - Duration::from_secs(1);
    let result = loop {
        for u in updates.drain(..) {
            match u {
                Update::Notice(text) => view.notice = text,
                Update::Message(_, m) => {
                    if let Some(text) = reply_notice(&session.state, &m) {
                        view.notice = text;
                    }
                }
            }
        }
        let mut quit = false;
        while event::poll(Duration::ZERO).unwrap_or(false) {
            match event::read() {
                Ok(TermEvent::Key(k)) if k.kind != KeyEventKind::Release => {
                    view.state = session.state.key_state();
                    match on_key(&mut view, k.code, k.modifiers) {
                        KeyAction::Nothing => {}
                        KeyAction::Send(cmd) => {
                            session.send(cmd, &mut updates);
                        }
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
mod tests;
