//! `autoscope explain FILE.aslog [--from S --to S]`: why a recorded run moved (or did not),
//! one line each time the command sent to the robot changes, or the check behind it does.
//!
//! It reads the decision records (protocol DECISION) the controller sent on its console link
//! every cycle: the time, the command, and why (the selector's rule and the error it saw when
//! the selector decided; the supervisor's check when it overruled or held).

use std::path::{Path, PathBuf};

use autoscope_protocol::MessageType;
use autoscope_protocol::console::{ControllerMessage, Event, EventCode};
use autoscope_protocol::decision::{DecisionRecord, Verdict};
use autoscope_protocol::robot::Command;
use clap::Args;

use crate::Failure;
use crate::console::state::event_name;
use crate::decision::{command_text, verdict_text, why};
use crate::recording_messages::{self, Item};

/// Arguments of `autoscope explain`.
#[derive(Args, Debug)]
#[command(
    after_help = "Example:\n  autoscope-hil run --scenario faults --record run.aslog\n  \
                        autoscope explain run.aslog --from 2 --to 6\n\n\
                        Exit codes: 0 explained; 2 not a recording, or it holds no decision \
                        records, or a bad time range."
)]
pub struct ExplainArgs {
    /// A recording of `autoscope-rt --record`, `autoscope-hil run --record` or
    /// `autoscope console --record`.
    #[arg(value_name = "FILE.aslog")]
    pub file: PathBuf,
    /// First controller time to explain, seconds.
    #[arg(long, value_name = "S")]
    pub from: Option<f64>,
    /// Last controller time to explain, seconds.
    #[arg(long, value_name = "S")]
    pub to: Option<f64>,
}

/// One explained change.
#[derive(Debug, Clone, PartialEq)]
pub struct Line {
    /// Controller time, seconds.
    pub time_s: f64,
    /// The command sent (`MOVE_LEFT 420`, `STOP`, `HEARTBEAT`).
    pub command: String,
    /// The supervisor's check.
    pub verdict: Verdict,
    /// Why.
    pub why: String,
}

impl std::fmt::Display for Line {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "{:>9.3} s  {:<16} {}",
            self.time_s, self.command, self.why
        )
    }
}

/// What explain reads from a recording, in recording order.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Entry {
    /// A cycle's decision record.
    Decision(DecisionRecord),
    /// A STOP a poll sent between cycles, at this time (us).
    PollStop(u64),
    /// An event the controller reported.
    Event(Event),
}

/// The decision records, the STOPs polls sent and the events of a recording, in order.
pub fn entries_of(path: &Path) -> Result<Vec<Entry>, Failure> {
    let mut out = Vec::new();
    let mut decisions = 0;
    recording_messages::read(path, |item| match item {
        Item::Controller(_, _, ControllerMessage::Decision(d)) => {
            decisions += 1;
            out.push(Entry::Decision(d));
        }
        Item::Controller(_, _, ControllerMessage::Event(e)) => out.push(Entry::Event(e)),
        Item::RobotCommand(t, Command::Stop, true) => out.push(Entry::PollStop(t)),
        _ => {}
    })?;
    if decisions == 0 {
        return Err(Failure::BadInput(format!(
            "{}: holds no decision records (recorded before DECISION existed, or without \
             the console link)",
            path.display()
        )));
    }
    Ok(out)
}

/// Why a poll sent STOP at `t_us`: the check of the next cycle (the poll changed the state the
/// cycle reports) and the events the controller reported from the poll to that cycle.
fn poll_stop_why(t_us: u64, next: &DecisionRecord, events: &[Event]) -> String {
    // The events that can stop a motion (not their answers: acknowledgements, restorations).
    let stops = |c: EventCode| {
        !matches!(
            c,
            EventCode::Armed
                | EventCode::TrackRegained
                | EventCode::ParamChanged
                | EventCode::StopAcknowledged
                | EventCode::SensorRestored
                | EventCode::ConsoleRestored
                | EventCode::FrameRejected
                | EventCode::FrameRepeated
                | EventCode::SensorStale
        )
    };
    let names: Vec<String> = events
        .iter()
        .filter(|e| (t_us..=next.time_us).contains(&e.time_us) && stops(e.code))
        .map(|e| format!("{}={}", event_name(e.code), e.value))
        .collect();
    let check = match next.verdict {
        // The cycle tracks again: the events say what stopped the motion.
        Verdict::Passed | Verdict::NoMoveAsked => None,
        _ => Some(verdict_text(next)),
    };
    let events = (!names.is_empty()).then(|| format!("events {}", names.join(", ")));
    let mut why = [check, events]
        .into_iter()
        .flatten()
        .collect::<Vec<_>>()
        .join("; ");
    if why.is_empty() {
        why = "stop between cycles".into();
    }
    format!("{why} (sent between cycles)")
}

/// The lines of `entries` between `from_s` and `to_s`: one each time the command type or the
/// verdict changes (the first record in range always gives one), and one for each STOP a poll
/// sent between cycles.
pub fn explain(entries: &[Entry], from_s: f64, to_s: f64) -> Vec<Line> {
    let in_range = |t_us: u64| {
        let t = t_us as f64 / 1e6;
        t >= from_s && t <= to_s
    };
    let events: Vec<Event> = entries
        .iter()
        .filter_map(|e| match e {
            Entry::Event(e) => Some(*e),
            _ => None,
        })
        .collect();
    let mut last: Option<(MessageType, Verdict)> = None;
    let mut lines = Vec::new();
    for (i, entry) in entries.iter().enumerate() {
        match *entry {
            Entry::PollStop(t) if in_range(t) => {
                let Some(next) = entries[i..].iter().find_map(|e| match e {
                    Entry::Decision(d) => Some(d),
                    _ => None,
                }) else {
                    continue;
                };
                // One line per stop episode: polls repeat an unacknowledged STOP.
                if last.is_some_and(|(c, _)| c == MessageType::StopManipulation) {
                    continue;
                }
                last = Some((MessageType::StopManipulation, next.verdict));
                lines.push(Line {
                    time_s: t as f64 / 1e6,
                    command: "STOP".into(),
                    verdict: next.verdict,
                    why: poll_stop_why(t, next, &events),
                });
            }
            Entry::Decision(d) if in_range(d.time_us) => {
                let key = (d.command, d.verdict);
                if last == Some(key) {
                    continue;
                }
                last = Some(key);
                lines.push(Line {
                    time_s: d.time_us as f64 / 1e6,
                    command: command_text(&d),
                    verdict: d.verdict,
                    why: why(&d),
                });
            }
            _ => {}
        }
    }
    lines
}

/// `autoscope explain`.
pub fn run(args: &ExplainArgs) -> Result<(), Failure> {
    let from = args.from.unwrap_or(f64::NEG_INFINITY);
    let to = args.to.unwrap_or(f64::INFINITY);
    if from.is_nan() || to.is_nan() || from > to {
        return Err(Failure::BadInput(format!(
            "--from {from} --to {to}: not a time range"
        )));
    }
    let entries = entries_of(&args.file)?;
    for line in explain(&entries, from, to) {
        println!("{line}");
    }
    Ok(())
}
