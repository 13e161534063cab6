//! `autoscope-hil conformance`: plays the controller against a robot (or a bridge) on a serial
//! port and checks, step by step, the robot's obligations of docs/protocol.md, with the
//! measured timing of each.
//!
//! Every step sends real frames at the controller's pace (one every 33 ms) and judges only
//! what comes back on the wire: ACK and NACK sequence numbers and types, STATUS poses, the
//! `limits_reached` bits, timing. The steps run in order and leave the robot standing; the
//! robot is moved by at most a few degrees and millimetres around where it starts, inside a
//! range the tester sets with SET_LIMIT.

use std::collections::VecDeque;
use std::fmt::Write as _;
use std::io;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use autoscope_protocol::robot::{Command, Direction, Limits, Reply, Status};
use autoscope_protocol::{CONTROL_LINK_ENCODED_LEN, FrameDecoder, MAX_WIRE_LEN, Message, encode};
use autoscope_rt::Port;
use serde::Serialize;

mod steps;
use steps::{
    acks_set_limit, answers_every_frame, limits, moves_as_commanded, refuses_without_limits,
    self_stops, stops, survives_garbage,
};

/// The budgets the robot is held to (docs/protocol.md, "The robot's obligations").
#[derive(Debug, Clone, Copy)]
pub struct Budgets {
    /// A frame's answer (ACK/NACK and STATUS) arrives within this, ms.
    pub reply_ms: f64,
    /// After STOP the robot stands still within this, ms (the controller's settle time).
    pub stop_ms: f64,
    /// Without frames the robot stands still within this, ms.
    pub watchdog_ms: f64,
    /// Slack for the serial link and the two operating systems' scheduling, ms.
    pub slack_ms: f64,
    /// Pose tolerance against the SET_LIMIT range, mdeg / um (the controller's).
    pub limit_tolerance: i32,
    /// How far a joint that should stand may move, mdeg / um (the controller's).
    pub drift_tolerance: i32,
}

impl Budgets {
    /// Budgets with room for a loaded machine (150 ms answers, 60 ms slack), for automated
    /// tests that judge which obligation a robot breaks rather than the machine's scheduling.
    /// The command line keeps [`Budgets::default`].
    pub fn loaded_machine() -> Self {
        Self {
            reply_ms: 150.0,
            slack_ms: 60.0,
            ..Self::default()
        }
    }
}

impl Default for Budgets {
    fn default() -> Self {
        Self {
            reply_ms: 50.0,
            stop_ms: 400.0,
            watchdog_ms: 100.0,
            slack_ms: 15.0,
            limit_tolerance: 500,
            drift_tolerance: 200,
        }
    }
}

/// One checked obligation.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct Obligation {
    /// Its name (docs/protocol.md lists them).
    pub name: &'static str,
    /// Whether the robot met it.
    pub pass: bool,
    /// What was seen.
    pub detail: String,
    /// The measured time the obligation bounds, ms (`None` if nothing was measured).
    pub ms: Option<f64>,
}

/// Every obligation, in the order checked.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct Report {
    /// The obligations.
    pub obligations: Vec<Obligation>,
}

impl Report {
    /// Whether every obligation passed.
    pub fn all_pass(&self) -> bool {
        self.obligations.iter().all(|o| o.pass)
    }

    /// The obligation called `name`.
    pub fn get(&self, name: &str) -> Option<&Obligation> {
        self.obligations.iter().find(|o| o.name == name)
    }

    /// One line per obligation.
    pub fn text(&self) -> String {
        let mut s = String::new();
        for o in &self.obligations {
            let ms = o.ms.map_or("-".to_string(), |m| format!("{m:.1} ms"));
            let _ = writeln!(
                s,
                "{} {:<32} {:>10}  {}",
                if o.pass { "PASS" } else { "FAIL" },
                o.name,
                ms,
                o.detail
            );
        }
        let failed = self.obligations.iter().filter(|o| !o.pass).count();
        let _ = writeln!(
            s,
            "{} of {} obligations met",
            self.obligations.len() - failed,
            self.obligations.len()
        );
        s
    }
}

/// The controller's frame period.
const PERIOD: Duration = Duration::from_millis(33);
/// How long the robot may take to report standing between steps.
const SETTLE: Duration = Duration::from_millis(1500);
/// Speed of the test moves, per mille.
const SPEED: u16 = 300;
/// The range the tester sets around the starting pose: mdeg for pan and tilt, um insertion.
const RANGE_MDEG: i32 = 15_000;
const RANGE_UM: i32 = 20_000;
/// How far beyond the pan pose the narrow range of the limit step ends, mdeg.
const NARROW_MDEG: i32 = 1_000;

fn ms(d: Duration) -> f64 {
    d.as_secs_f64() * 1e3
}

fn pose(s: &Status) -> [i32; 3] {
    [s.pan_mdeg, s.tilt_mdeg, s.insertion_um]
}

fn axis(d: Direction) -> (usize, i32) {
    match d {
        Direction::Left => (0, -1),
        Direction::Right => (0, 1),
        Direction::Up => (1, 1),
        Direction::Down => (1, -1),
        Direction::Forward => (2, 1),
        Direction::Back => (2, -1),
    }
}

fn dir_name(d: Direction) -> &'static str {
    d.msg_type().name()
}

const AXES: [&str; 3] = ["pan", "tilt", "insertion"];

fn reply_text(r: &Reply) -> String {
    match r {
        Reply::Ack { seq, acked } => format!("ACK seq {seq} {acked:?}"),
        Reply::Nack { seq, acked, reason } => format!("NACK seq {seq} {acked:?} {reason:?}"),
        Reply::Status(_) => "STATUS".into(),
    }
}

/// The answer to one frame.
#[derive(Debug, Clone, Copy)]
struct Answer {
    /// When the frame went out.
    sent: Instant,
    /// ACK or NACK naming the frame, and when it arrived after the send.
    verdict: Option<(Reply, Duration)>,
    /// The first STATUS after the verdict (after the send for STATUS_REQUEST), or without a
    /// verdict the newest STATUS within the reply budget.
    status: Option<(Status, Duration)>,
}

/// The controller's side of the link.
struct Tester<'p> {
    port: &'p mut dyn Port,
    decoder: FrameDecoder<CONTROL_LINK_ENCODED_LEN>,
    seq: u16,
    inbox: VecDeque<(Instant, Reply)>,
    /// Every reply seen that named no frame we wait for (for the failure details).
    strays: Vec<Reply>,
    budgets: Budgets,
}

impl<'p> Tester<'p> {
    fn pump(&mut self) -> io::Result<()> {
        let mut buf = [0u8; 1024];
        loop {
            let n = self.port.read_available(&mut buf)?;
            if n == 0 {
                return Ok(());
            }
            let now = Instant::now();
            let inbox = &mut self.inbox;
            self.decoder.for_each_frame(&buf[..n], |f| {
                if let Ok(f) = f
                    && let Ok(Message::RobotReply(r)) = Message::parse(&f)
                {
                    inbox.push_back((now, r));
                }
            });
        }
    }

    fn send_raw(&mut self, bytes: &[u8]) -> io::Result<Instant> {
        self.port.write_bytes(bytes)?;
        Ok(Instant::now())
    }

    fn send(&mut self, cmd: Command) -> io::Result<(u16, Instant)> {
        let mut buf = [0u8; MAX_WIRE_LEN];
        let seq = self.seq;
        self.seq = self.seq.wrapping_add(1);
        let n = encode(&Message::RobotCommand(cmd), seq, &mut buf)
            .map_err(|e| io::Error::other(format!("cannot encode {cmd:?}: {e:?}")))?;
        let t = self.send_raw(&buf[..n])?;
        Ok((seq, t))
    }

    /// Takes replies until `until`, giving each to `on`; stops early when `on` says so.
    fn take_until(
        &mut self,
        until: Instant,
        mut on: impl FnMut(Instant, &Reply) -> bool,
    ) -> io::Result<bool> {
        loop {
            self.pump()?;
            while let Some((t, r)) = self.inbox.pop_front() {
                if on(t, &r) {
                    return Ok(true);
                }
            }
            if Instant::now() >= until {
                return Ok(false);
            }
            std::thread::sleep(Duration::from_micros(300));
        }
    }

    /// Sends `cmd` and collects its answer within the reply budget (plus slack).
    fn exchange(&mut self, cmd: Command) -> io::Result<Answer> {
        // Answers to earlier frames still in the link are not this frame's.
        self.pump()?;
        self.inbox.clear();
        let (seq, sent) = self.send(cmd)?;
        let t = cmd.msg_type();
        let wants_verdict = cmd != Command::StatusRequest;
        let until =
            sent + Duration::from_secs_f64((self.budgets.reply_ms + self.budgets.slack_ms) / 1e3);
        let mut ans = Answer {
            sent,
            verdict: None,
            status: None,
        };
        let mut strays = Vec::new();
        // Without a verdict naming the frame, the newest STATUS of the window stands.
        let mut newest = None;
        self.take_until(until, |at, r| {
            let dt = at.saturating_duration_since(sent);
            match *r {
                Reply::Ack { seq: s, acked } | Reply::Nack { seq: s, acked, .. }
                    if wants_verdict && s == seq && acked == t && ans.verdict.is_none() =>
                {
                    ans.verdict = Some((*r, dt));
                }
                Reply::Status(st) if ans.verdict.is_some() || !wants_verdict => {
                    ans.status = Some((st, dt));
                    return true;
                }
                Reply::Status(st) => newest = Some((st, dt)),
                _ => strays.push(*r),
            }
            false
        })?;
        if ans.status.is_none() {
            ans.status = newest;
        }
        self.strays.extend(strays);
        Ok(ans)
    }

    fn status(&mut self) -> io::Result<Option<Status>> {
        Ok(self.exchange(Command::StatusRequest)?.status.map(|s| s.0))
    }

    /// Sends `cmd` once a period for `dur`; returns the STATUS poses seen with their times, and
    /// when the last frame went out.
    fn stream_timed(
        &mut self,
        cmd: Command,
        dur: Duration,
    ) -> io::Result<(Vec<(Instant, Status)>, Instant)> {
        let t0 = Instant::now();
        let mut seen = Vec::new();
        let mut next = t0;
        let mut last_sent = t0;
        while t0.elapsed() < dur {
            last_sent = self.send(cmd)?.1;
            next += PERIOD;
            self.take_until(next, |t, r| {
                if let Reply::Status(s) = r {
                    seen.push((t, *s));
                }
                false
            })?;
        }
        Ok((seen, last_sent))
    }

    /// [`Tester::stream_timed`] without the time of the last frame.
    fn stream(&mut self, cmd: Command, dur: Duration) -> io::Result<Vec<(Instant, Status)>> {
        Ok(self.stream_timed(cmd, dur)?.0)
    }

    /// HEARTBEAT and STATUS_REQUEST once a period until the robot reports standing (or `dur`
    /// passes). Only the STATUS is awaited, so that a robot failing one obligation is still
    /// judged on the others.
    fn settle(&mut self, dur: Duration) -> io::Result<Option<Status>> {
        let t0 = Instant::now();
        let mut last = None;
        while t0.elapsed() < dur {
            self.send(Command::Heartbeat)?;
            let a = self.exchange(Command::StatusRequest)?;
            if let Some((s, _)) = a.status {
                if !s.moving && last.is_some_and(|l: Status| pose(&l) == pose(&s)) {
                    return Ok(Some(s));
                }
                last = Some(s);
            }
            std::thread::sleep(PERIOD);
        }
        Ok(last)
    }

    fn stray_text(&mut self) -> String {
        let s: Vec<String> = self.strays.iter().take(3).map(reply_text).collect();
        self.strays.clear();
        if s.is_empty() {
            "nothing".into()
        } else {
            s.join(", ")
        }
    }
}

fn ob(name: &'static str, pass: bool, detail: String, ms: Option<f64>) -> Obligation {
    Obligation {
        name,
        pass,
        detail,
        ms,
    }
}

fn range_around(p: [i32; 3]) -> Limits {
    Limits {
        pan_mdeg: (
            p[0].saturating_sub(RANGE_MDEG),
            p[0].saturating_add(RANGE_MDEG),
        ),
        tilt_mdeg: (
            p[1].saturating_sub(RANGE_MDEG),
            p[1].saturating_add(RANGE_MDEG),
        ),
        insertion_um: (p[2].saturating_sub(RANGE_UM), p[2].saturating_add(RANGE_UM)),
    }
}

/// Runs the tester over a pseudo-terminal pair against a robot (or bridge) that `serve` runs
/// on the pair's far end, in a thread, until the flag it is given is set: a robot's check
/// without a serial cable. The first error is the tester's, then the server's.
pub fn run_on_pty<S>(budgets: Budgets, serve: S) -> io::Result<Report>
where
    S: FnOnce(&mut dyn Port, &AtomicBool) -> io::Result<()> + Send + 'static,
{
    let (far, near) = serialport::TTYPort::pair().map_err(io::Error::other)?;
    let stop = Arc::new(AtomicBool::new(false));
    let server = {
        let stop = stop.clone();
        std::thread::spawn(move || {
            let mut far: Box<dyn serialport::SerialPort> = Box::new(far);
            serve(&mut far, &stop)
        })
    };
    let mut near: Box<dyn serialport::SerialPort> = Box::new(near);
    let report = run(&mut near, budgets);
    stop.store(true, Ordering::Relaxed);
    let served = server
        .join()
        .unwrap_or_else(|_| Err(io::Error::other("the robot's thread panicked")));
    let report = report?;
    served?;
    Ok(report)
}

/// Runs every step against the robot on `port` and reports each obligation. An I/O error
/// (the port vanished) ends the run with that error.
pub fn run(port: &mut dyn Port, budgets: Budgets) -> io::Result<Report> {
    let mut t = Tester {
        port,
        decoder: FrameDecoder::new(),
        seq: 0,
        inbox: VecDeque::new(),
        strays: Vec::new(),
        budgets,
    };
    let mut out = Vec::new();
    // Whatever was waiting in the link is not an answer to us; then start from rest.
    std::thread::sleep(Duration::from_millis(50));
    t.pump()?;
    t.inbox.clear();
    t.exchange(Command::Stop)?;
    std::thread::sleep(Duration::from_millis(100));

    // 1. STATUS on request.
    let a = t.exchange(Command::StatusRequest)?;
    let Some((s0, dt)) = a.status else {
        let detail = format!(
            "no STATUS within {} ms of STATUS_REQUEST (received: {})",
            budgets.reply_ms,
            t.stray_text()
        );
        out.push(ob("reports-status", false, detail, None));
        out.push(ob(
            "remaining-steps",
            false,
            "not run: the robot never reported its pose".into(),
            None,
        ));
        return Ok(Report { obligations: out });
    };
    out.push(ob(
        "reports-status",
        ms(dt) <= budgets.reply_ms,
        format!(
            "pan {} mdeg, tilt {} mdeg, insertion {} um, faults {:#06x}",
            s0.pan_mdeg,
            s0.tilt_mdeg,
            s0.insertion_um,
            s0.faults.bits()
        ),
        Some(ms(dt)),
    ));

    // 2. No motion before SET_LIMIT.
    out.push(refuses_without_limits(&mut t, &s0)?);
    // 3. Every frame answered.
    out.push(answers_every_frame(&mut t)?);
    // 4. SET_LIMIT acknowledged.
    let range = range_around(pose(&s0));
    out.push(acks_set_limit(&mut t, range)?);
    // 5. Each MOVE on its joint, with its sign.
    out.push(moves_as_commanded(&mut t)?);
    // 6, 7. STOP acknowledged and obeyed.
    out.extend(stops(&mut t)?);
    // 8, 9. The range's end.
    out.extend(limits(&mut t, range)?);
    // 10. Silence.
    out.push(self_stops(&mut t)?);
    // 11. Garbage.
    out.push(survives_garbage(&mut t)?);
    t.exchange(Command::Stop)?;
    Ok(Report { obligations: out })
}
