//! `autoscope console`: live telemetry and control of the controller over its console port.
//!
//! On a terminal it is a TUI ([`tui`]); with stdout piped (or `--lines`) it prints one line
//! per message (text, or JSON with `--json`) and reads commands from stdin, one per line
//! (`arm`, `disarm`, `estop`, `set ID=VALUE`, `get ID`, `status`, `quit`). When the port
//! vanishes it says so and reopens it with a backoff until it comes back.

pub mod state;
pub mod tui;

use autoscope_rt::OpenSerialError;
use std::io::{self, BufRead, IsTerminal, Write};
use std::path::PathBuf;
use std::sync::mpsc;
use std::time::{Duration, Instant};

use autoscope_protocol::console::{ConsoleCommand, ControllerMessage};
use autoscope_protocol::{
    CONTROL_LINK_ENCODED_LEN, FeedResult, FrameDecoder, MAX_WIRE_LEN, Message, encode,
};
use clap::Args;
use serialport::SerialPort;

use crate::Failure;
use crate::record::{RecordKind, RecordWriter, Role};
use state::{ConsoleState, Input, answers, is_periodic, message_json, message_line, parse_line};

/// Arguments of `autoscope console`.
#[derive(Args, Debug, Clone)]
#[command(after_help = "Examples:\n  autoscope console --port /dev/ttyUSB0\n  \
    autoscope console --port /dev/ttyUSB0 --baud 921600 --record session.aslog\n  \
    autoscope console --port /dev/ttyUSB0 --json | tee telemetry.jsonl\n\n\
TUI keys: a arm (after an e-stop or fault: type arm), d disarm, SPACE emergency stop,\n\
p set parameter (NAME=VALUE), g get parameter, s status request, f filter the event log,\n\
arrows / PgUp / PgDn / End scroll it, q quit. Line mode (stdout not a terminal) reads the same commands from stdin,\n\
one per line: arm, disarm, estop, set NAME=VALUE, get NAME, status, quit. `quit` waits up to\n\
2 s for the replies still due (status, parameter values, the state asked for) and exits with\n\
an error naming any that did not come. --quiet leaves out telemetry, decisions and link reports.")]
pub struct ConsoleArgs {
    /// Serial port of the controller's console link (e.g. /dev/ttyUSB0).
    #[arg(long)]
    pub port: String,
    /// Baud rate.
    #[arg(long, default_value_t = 115_200)]
    pub baud: u32,
    /// Record every byte received and every frame sent to this file (docs/recording.md).
    #[arg(long)]
    pub record: Option<PathBuf>,
    /// In line mode, print JSON objects instead of text.
    #[arg(long)]
    pub json: bool,
    /// Line mode even on a terminal.
    #[arg(long)]
    pub lines: bool,
    /// In line mode, leave out the periodic stream (telemetry, decisions, link counters):
    /// print only events and the replies to commands.
    #[arg(long)]
    pub quiet: bool,
    /// Keep running (and retrying) when the port cannot be opened at start.
    #[arg(long)]
    pub wait: bool,
    /// Plot history, in telemetry samples.
    #[arg(long, default_value_t = 600)]
    pub history: usize,
}

/// How long one read waits for bytes.
const READ_TIMEOUT: Duration = Duration::from_millis(20);
/// First and longest pause between reopening attempts.
const BACKOFF_MIN: Duration = Duration::from_millis(100);
const BACKOFF_MAX: Duration = Duration::from_secs(2);

/// The open console port: a frame decoder and the sequence numbers of what we send.
pub struct Link {
    port: Box<dyn SerialPort>,
    decoder: FrameDecoder<CONTROL_LINK_ENCODED_LEN>,
    tx_seq: u16,
    buf: Vec<u8>,
}

/// What one poll of the link produced.
#[derive(Debug, Clone)]
pub enum Update {
    /// A message from the controller with its sequence number.
    Message(u16, ControllerMessage),
    /// Something the operator should know (link up/down, decode errors, sent commands).
    Notice(String),
}

impl Link {
    /// Opens `port` at `baud`.
    pub fn open(port: &str, baud: u32) -> Result<Self, OpenSerialError> {
        // Bytes that waited in the link before the console opened are history, not the
        // controller's state now: drop them (the next telemetry is current).
        let p = autoscope_rt::open_serial_with(
            port,
            baud,
            READ_TIMEOUT,
            serialport::ClearBuffer::Input,
        )?;
        Ok(Self {
            port: p,
            decoder: FrameDecoder::new(),
            tx_seq: 0,
            buf: vec![0; 4096],
        })
    }

    /// Sends one command; returns the wire frame sent.
    pub fn send(&mut self, cmd: ConsoleCommand) -> io::Result<Vec<u8>> {
        let mut wire = [0u8; MAX_WIRE_LEN];
        let n = encode(&Message::Console(cmd), self.tx_seq, &mut wire)
            .map_err(|e| io::Error::new(io::ErrorKind::InvalidInput, e.to_string()))?;
        self.tx_seq = self.tx_seq.wrapping_add(1);
        self.port.write_all(&wire[..n])?;
        self.port.flush()?;
        Ok(wire[..n].to_vec())
    }

    /// Reads what arrived (waiting up to the read timeout); decodes it into `out`. Returns the
    /// bytes read, or the error that means the port is gone.
    pub fn poll(&mut self, state: &mut ConsoleState, out: &mut Vec<Update>) -> io::Result<Vec<u8>> {
        let n = match self.port.read(&mut self.buf) {
            Ok(0) => {
                return Err(io::Error::new(
                    io::ErrorKind::UnexpectedEof,
                    "end of file on the port",
                ));
            }
            Ok(n) => n,
            Err(e)
                if matches!(
                    e.kind(),
                    io::ErrorKind::TimedOut
                        | io::ErrorKind::WouldBlock
                        | io::ErrorKind::Interrupted
                ) =>
            {
                return Ok(Vec::new());
            }
            Err(e) => return Err(e),
        };
        let bytes = self.buf[..n].to_vec();
        state.stats.bytes_rx += n as u64;
        let mut input = &bytes[..];
        loop {
            match self.decoder.feed(input) {
                FeedResult::Consumed => break,
                FeedResult::Frame { frame, remaining } => {
                    input = remaining;
                    match Message::parse(&frame) {
                        Ok(Message::Controller(m)) => {
                            state.apply(frame.seq, &m);
                            out.push(Update::Message(frame.seq, m));
                        }
                        Ok(other) => {
                            state.stats.parse_errors += 1;
                            let text = format!(
                                "frame of another link on the console port: {:?}",
                                other.msg_type()
                            );
                            state.stats.last_error = Some(text.clone());
                            out.push(Update::Notice(text));
                        }
                        Err(e) => {
                            state.stats.parse_errors += 1;
                            let text = format!("unparsable frame: {e}");
                            state.stats.last_error = Some(text.clone());
                            out.push(Update::Notice(text));
                        }
                    }
                }
                FeedResult::Error { error, remaining } => {
                    input = remaining;
                    state.stats.decode_errors += 1;
                    let text = format!("rejected frame: {error}");
                    state.stats.last_error = Some(text.clone());
                    out.push(Update::Notice(text));
                }
            }
        }
        Ok(bytes)
    }
}

/// The console's connection, recording and state, shared by the TUI and line mode.
pub struct Session {
    port: String,
    baud: u32,
    link: Option<Link>,
    /// What the console knows.
    pub state: ConsoleState,
    recorder: Option<RecordWriter>,
    backoff: Duration,
    next_attempt: Instant,
    last_heartbeat: Option<Instant>,
}

/// How often the console tells the controller it is alive (the controller holds the robot
/// when it hears no console frame for its console timeout, 2 s by default).
pub const HEARTBEAT_EVERY: Duration = Duration::from_millis(250);

impl Session {
    /// A session on `port`; opens it now. With `wait`, a port that cannot be opened is
    /// retried later instead of failing.
    pub fn start(args: &ConsoleArgs) -> Result<(Self, Vec<Update>), Failure> {
        if args.baud == 0 {
            return Err(Failure::BadInput("--baud must be positive".into()));
        }
        let recorder = match &args.record {
            Some(p) => Some(
                RecordWriter::create(p, Role::Console)
                    .map_err(|e| Failure::Device(format!("cannot create recording: {e}")))?,
            ),
            None => None,
        };
        let mut s = Self {
            port: args.port.clone(),
            baud: args.baud,
            link: None,
            state: ConsoleState::new(args.history),
            recorder,
            backoff: BACKOFF_MIN,
            next_attempt: Instant::now(),
            last_heartbeat: None,
        };
        let mut out = Vec::new();
        match Link::open(&s.port, s.baud) {
            Ok(link) => s.connected(link, &mut out),
            Err(e) if args.wait => {
                out.push(Update::Notice(format!("{e}; waiting for it")));
                s.next_attempt = Instant::now() + s.backoff;
            }
            Err(e) => return Err(Failure::Device(e.to_string())),
        }
        Ok((s, out))
    }

    /// The port name and baud rate.
    pub fn port_label(&self) -> String {
        format!("{} @ {} baud", self.port, self.baud)
    }

    fn note(&mut self, link_up: Option<bool>, text: &str) {
        if let Some(r) = &mut self.recorder {
            let res = match link_up {
                Some(up) => {
                    let mut p = vec![RecordKind::ConsoleRx as u8, u8::from(up)];
                    p.extend_from_slice(text.as_bytes());
                    r.write(RecordKind::Link, &p)
                }
                None => r.write(RecordKind::Note, text.as_bytes()),
            };
            if let Err(e) = res {
                eprintln!("autoscope: recording stopped: {e}");
                self.recorder = None;
            }
        }
    }

    fn record(&mut self, kind: RecordKind, bytes: &[u8]) {
        if let Some(r) = &mut self.recorder
            && let Err(e) = r.write(kind, bytes)
        {
            eprintln!("autoscope: recording stopped: {e}");
            self.recorder = None;
        }
    }

    fn connected(&mut self, link: Link, out: &mut Vec<Update>) {
        self.link = Some(link);
        self.state.stats.connects += 1;
        self.state.stats.connected = true;
        self.state.connected_at = Some(Instant::now());
        self.backoff = BACKOFF_MIN;
        let text = format!("connected to {}", self.port_label());
        self.note(Some(true), &text);
        out.push(Update::Notice(text));
    }

    fn vanished(&mut self, why: &str, out: &mut Vec<Update>) {
        self.link = None;
        self.state.stats.disconnects += 1;
        self.state.stats.connected = false;
        let text = format!(
            "serial port {} vanished ({why}); reconnecting (retrying every {} ms to {} s)",
            self.port,
            BACKOFF_MIN.as_millis(),
            BACKOFF_MAX.as_secs()
        );
        self.note(Some(false), &text);
        out.push(Update::Notice(text));
        self.next_attempt = Instant::now() + self.backoff;
    }

    /// Reads the port (or retries opening it); waits at most about the read timeout.
    pub fn tick(&mut self, out: &mut Vec<Update>) {
        let Some(link) = &mut self.link else {
            let now = Instant::now();
            if now < self.next_attempt {
                std::thread::sleep((self.next_attempt - now).min(READ_TIMEOUT));
                return;
            }
            match Link::open(&self.port, self.baud) {
                Ok(link) => self.connected(link, out),
                Err(_) => {
                    self.backoff = (self.backoff * 2).min(BACKOFF_MAX);
                    self.next_attempt = Instant::now() + self.backoff;
                }
            }
            return;
        };
        match link.poll(&mut self.state, out) {
            Ok(bytes) if !bytes.is_empty() => self.record(RecordKind::ConsoleRx, &bytes),
            Ok(_) => {}
            Err(e) => return self.vanished(&e.to_string(), out),
        }
        if self
            .last_heartbeat
            .is_none_or(|t| t.elapsed() >= HEARTBEAT_EVERY)
            && let Some(link) = &mut self.link
        {
            self.last_heartbeat = Some(Instant::now());
            match link.send(ConsoleCommand::Heartbeat) {
                Ok(wire) => self.record(RecordKind::ConsoleTx, &wire),
                Err(e) => self.vanished(&format!("write failed: {e}"), out),
            }
        }
    }

    /// Sends a command to the controller (recorded); a failed write drops the link.
    /// Returns whether it was written.
    pub fn send(&mut self, cmd: ConsoleCommand, out: &mut Vec<Update>) -> bool {
        let Some(link) = &mut self.link else {
            out.push(Update::Notice(format!(
                "NOT SENT: {} (not connected to {})",
                state::command_text(&cmd),
                self.port
            )));
            return false;
        };
        match link.send(cmd) {
            Ok(wire) => {
                self.state.stats.commands_tx += 1;
                self.state.note_sent(cmd);
                self.record(RecordKind::ConsoleTx, &wire);
                let waiting = if cmd == ConsoleCommand::EmergencyStop {
                    " (waiting for the controller to confirm)"
                } else {
                    ""
                };
                out.push(Update::Notice(format!(
                    "sent {}{waiting}",
                    state::command_text(&cmd)
                )));
                true
            }
            Err(e) => {
                self.vanished(&format!("write failed: {e}"), out);
                false
            }
        }
    }
}

/// Runs `autoscope console`.
pub fn run(args: ConsoleArgs) -> Result<(), Failure> {
    let interactive = !args.lines && io::stdout().is_terminal() && io::stdin().is_terminal();
    let (session, notices) = Session::start(&args)?;
    if interactive {
        tui::run(session, notices)
    } else {
        run_lines(session, notices, args.json, args.quiet)
    }
}

/// How long `quit` in line mode waits for the replies still due.
pub const REPLY_WAIT: Duration = Duration::from_secs(2);

fn run_lines(
    mut session: Session,
    first: Vec<Update>,
    json: bool,
    quiet: bool,
) -> Result<(), Failure> {
    let (tx, rx) = mpsc::channel::<String>();
    std::thread::spawn(move || {
        for line in io::stdin().lock().lines() {
            let Ok(line) = line else { break };
            if tx.send(line).is_err() {
                break;
            }
        }
    });
    let stdout = io::stdout();
    let mut updates = first;
    // Commands sent and not yet answered, and when `quit` was read.
    let mut due: Vec<ConsoleCommand> = Vec::new();
    let mut quitting: Option<Instant> = None;
    loop {
        {
            let mut out = stdout.lock();
            for u in updates.drain(..) {
                let ok = match u {
                    Update::Message(seq, m) => {
                        if let Some(i) = due.iter().position(|c| answers(c, &m)) {
                            due.remove(i);
                        }
                        if quiet && is_periodic(&m) {
                            Ok(())
                        } else if json {
                            writeln!(out, "{}", message_json(seq, &m))
                        } else {
                            writeln!(out, "{}", message_line(seq, &m))
                        }
                    }
                    Update::Notice(text) => {
                        eprintln!("autoscope console: {text}");
                        Ok(())
                    }
                };
                if ok.and_then(|_| out.flush()).is_err() {
                    return Ok(()); // stdout closed: nobody is listening any more
                }
            }
        }
        if let Some(since) = quitting {
            if due.is_empty() {
                return Ok(());
            }
            if since.elapsed() >= REPLY_WAIT {
                let missing: Vec<String> = due.iter().map(state::command_text).collect();
                return Err(Failure::Device(format!(
                    "no reply within {:.1} s to: {}",
                    REPLY_WAIT.as_secs_f64(),
                    missing.join(", ")
                )));
            }
        }
        while quitting.is_none()
            && let Ok(line) = rx.try_recv()
        {
            match parse_line(&line) {
                Ok(None) => {}
                Ok(Some(Input::Quit)) => quitting = Some(Instant::now()),
                Ok(Some(Input::Send(cmd))) => {
                    if session.send(cmd, &mut updates) && cmd != ConsoleCommand::Heartbeat {
                        due.push(cmd);
                    }
                }
                Err(e) => eprintln!("autoscope console: {e}"),
            }
        }
        session.tick(&mut updates);
    }
}
