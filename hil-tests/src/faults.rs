//! Seeded fault injection: the `--faults` specification and the byte-level injector.
//!
//! Grammar (comma separated, no spaces, each kind once except the timed ones):
//! `corrupt=P` (probability that a byte has one bit flipped), `drop=P` (probability that a byte
//! is lost), `outage=MS@S` (the robot link is silent both ways for MS milliseconds from second
//! S), `disconnect@S` (the robot port is closed at S, for good), `freeze=MS@S` (the camera
//! repeats its last frame), `sensor-dropout=MS@S` (no ergonomic samples), `estop@S` (the
//! console sends EMERGENCY_STOP at S), `nan@S` (the sensor sends garbage angles for one second
//! from S). `P` is within 0..=1, `MS` a positive number of milliseconds, `S` seconds >= 0.
//! Corruption and drops hit the robot link (both directions) and the sensor link.
//!
//! Faults that measure the controller's own reactions (run them with `--robot-watchdog off`):
//! `freeze-fresh=MS@S` (the camera repeats one image with fresh ids and timestamps),
//! `tx-loss=MS@S` (controller to robot bytes lost, robot to controller intact), `rx-loss=MS@S`
//! (robot to controller lost), `robot-fault=KIND@S` (the robot reports a fault for one second
//! while it keeps obeying commands; KIND is `drive`, `joint`, `link` or `watchdog`),
//! `robot-estop@S` (the robot reports its e-stop for one second, likewise), `uncommanded=MS@S`
//! (a joint that should stand drifts by itself, from the first moment after S at which one has
//! stood for half a second, until the robot receives STOP or MS passes), `jump@S` (the tracked
//! marker vanishes and a same-coloured one appears elsewhere), `console-loss=MS@S` (the console
//! goes silent), `clock-back=MS@S` (the controller's clock steps back by MS at S).

use std::fmt;
use std::str::FromStr;

pub use autoscope_rt::faults::{ByteFaultStats, ByteFaults};

use crate::rng::SplitMix64;

/// A time window in virtual time.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
pub struct Window {
    /// Start, microseconds.
    pub start_us: u64,
    /// Length, microseconds.
    pub duration_us: u64,
}

impl Window {
    /// Whether `t_us` lies inside.
    pub fn contains(&self, t_us: u64) -> bool {
        t_us >= self.start_us && t_us < self.start_us + self.duration_us
    }
}

/// How long `nan@S` lasts.
pub const NAN_DURATION_US: u64 = 1_000_000;
/// How long `robot-fault=KIND@S` and `robot-estop@S` are reported.
pub const ROBOT_FAULT_DURATION_US: u64 = 1_000_000;

/// A fault the emulated robot reports.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
pub enum RobotFaultKind {
    /// Drive fault.
    Drive,
    /// A joint at its hardware limit.
    Joint,
    /// The robot saw a broken link.
    Link,
    /// The robot's own watchdog stopped it.
    Watchdog,
    /// The robot's e-stop (`robot-estop@S`).
    Estop,
}

impl RobotFaultKind {
    /// The `--faults` name of the kind (`estop` is written `robot-estop@S`).
    pub fn name(self) -> &'static str {
        match self {
            Self::Drive => "drive",
            Self::Joint => "joint",
            Self::Link => "link",
            Self::Watchdog => "watchdog",
            Self::Estop => "estop",
        }
    }

    fn from_name(s: &str) -> Option<Self> {
        Some(match s {
            "drive" => Self::Drive,
            "joint" => Self::Joint,
            "link" => Self::Link,
            "watchdog" => Self::Watchdog,
            _ => return None,
        })
    }
}

/// A parsed `--faults` specification.
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize)]
pub struct FaultSpec {
    /// Probability per byte of a flipped bit.
    pub corrupt: f64,
    /// Probability per byte of its loss.
    pub drop: f64,
    /// Robot link outages.
    pub outages: Vec<Window>,
    /// Robot port closed at this time, microseconds.
    pub disconnect_us: Option<u64>,
    /// Camera freezes.
    pub freezes: Vec<Window>,
    /// Sensor dropouts.
    pub sensor_dropouts: Vec<Window>,
    /// Console emergency stops, microseconds.
    pub estops_us: Vec<u64>,
    /// Garbage sensor values from these times (each lasting [`NAN_DURATION_US`]).
    pub nans_us: Vec<u64>,
    /// Camera repeats with fresh ids and timestamps.
    pub freezes_fresh: Vec<Window>,
    /// Controller-to-robot losses.
    pub tx_losses: Vec<Window>,
    /// Robot-to-controller losses.
    pub rx_losses: Vec<Window>,
    /// Faults the robot reports, and from when (each lasting [`ROBOT_FAULT_DURATION_US`]).
    pub robot_faults: Vec<(RobotFaultKind, u64)>,
    /// Uncommanded drifts (the window bounds the drift).
    pub uncommanded: Vec<Window>,
    /// Marker jumps.
    pub jumps_us: Vec<u64>,
    /// Console silences.
    pub console_losses: Vec<Window>,
    /// Clock steps back: at `start_us` by `duration_us`.
    pub clock_backs: Vec<Window>,
}

/// Why a `--faults` specification was refused; every variant names the bad item.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum FaultSpecError {
    /// An empty item (e.g. two commas in a row).
    EmptyItem,
    /// Not one of the known kinds.
    UnknownKind {
        /// The item.
        item: String,
    },
    /// The item does not have the form of its kind.
    BadForm {
        /// The item.
        item: String,
        /// The expected form.
        expected: &'static str,
    },
    /// A number is not a number or out of its range.
    BadValue {
        /// The item.
        item: String,
        /// Which value, and its range.
        what: &'static str,
    },
    /// `corrupt`, `drop` or `disconnect` given twice.
    Duplicate {
        /// The item.
        item: String,
    },
}

impl fmt::Display for FaultSpecError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::EmptyItem => write!(f, "empty fault item (two commas in a row?)"),
            Self::UnknownKind { item } => write!(
                f,
                "unknown fault `{item}` (known: corrupt=P, drop=P, outage=MS@S, disconnect@S, \
                 freeze=MS@S, sensor-dropout=MS@S, estop@S, nan@S, freeze-fresh=MS@S, \
                 tx-loss=MS@S, rx-loss=MS@S, robot-fault=drive|joint|link|watchdog@S, \
                 robot-estop@S, uncommanded=MS@S, jump@S, console-loss=MS@S, clock-back=MS@S)"
            ),
            Self::BadForm { item, expected } => {
                write!(f, "bad fault item `{item}`: expected `{expected}`")
            }
            Self::BadValue { item, what } => write!(f, "bad fault item `{item}`: {what}"),
            Self::Duplicate { item } => write!(f, "fault `{item}` given twice"),
        }
    }
}

impl std::error::Error for FaultSpecError {}

fn seconds_us(item: &str, s: &str) -> Result<u64, FaultSpecError> {
    match s.parse::<f64>() {
        Ok(v) if v.is_finite() && (0.0..=1e6).contains(&v) => Ok((v * 1e6).round() as u64),
        _ => Err(FaultSpecError::BadValue {
            item: item.to_string(),
            what: "the time S must be a number of seconds >= 0",
        }),
    }
}

fn window(item: &str, v: &str, form: &'static str) -> Result<Window, FaultSpecError> {
    let (ms, at) = v.split_once('@').ok_or(FaultSpecError::BadForm {
        item: item.to_string(),
        expected: form,
    })?;
    let dur = match ms.parse::<f64>() {
        Ok(m) if m.is_finite() && m > 0.0 && m <= 1e9 => (m * 1e3).round() as u64,
        _ => {
            return Err(FaultSpecError::BadValue {
                item: item.to_string(),
                what: "the duration MS must be a positive number of milliseconds",
            });
        }
    };
    Ok(Window {
        start_us: seconds_us(item, at)?,
        duration_us: dur,
    })
}

fn probability(item: &str, v: &str) -> Result<f64, FaultSpecError> {
    match v.parse::<f64>() {
        Ok(p) if (0.0..=1.0).contains(&p) => Ok(p),
        _ => Err(FaultSpecError::BadValue {
            item: item.to_string(),
            what: "the probability P must be within 0..=1",
        }),
    }
}

/// Every fault kind and its form (the grammar above), as a malformed item's error names it.
const FORMS: [(&str, &str); 17] = [
    ("corrupt", "corrupt=P"),
    ("drop", "drop=P"),
    ("outage", "outage=MS@S"),
    ("freeze", "freeze=MS@S"),
    ("sensor-dropout", "sensor-dropout=MS@S"),
    ("freeze-fresh", "freeze-fresh=MS@S"),
    ("tx-loss", "tx-loss=MS@S"),
    ("rx-loss", "rx-loss=MS@S"),
    ("uncommanded", "uncommanded=MS@S"),
    ("console-loss", "console-loss=MS@S"),
    ("clock-back", "clock-back=MS@S"),
    ("robot-fault", "robot-fault=drive|joint|link|watchdog@S"),
    ("disconnect", "disconnect@S"),
    ("estop", "estop@S"),
    ("nan", "nan@S"),
    ("robot-estop", "robot-estop@S"),
    ("jump", "jump@S"),
];

/// The form of the fault kind `kind`, `None` for an unknown kind.
fn form_of(kind: &str) -> Option<&'static str> {
    FORMS
        .iter()
        .find(|(k, _)| *k == kind)
        .map(|&(_, form)| form)
}

impl FromStr for FaultSpec {
    type Err = FaultSpecError;

    /// Parses the grammar above; the empty string and `none` mean no faults.
    fn from_str(spec: &str) -> Result<Self, Self::Err> {
        let mut out = FaultSpec::default();
        let spec = spec.trim();
        if spec.is_empty() || spec == "none" {
            return Ok(out);
        }
        let (mut seen_c, mut seen_d) = (false, false);
        for item in spec.split(',') {
            let item = item.trim();
            if item.is_empty() {
                return Err(FaultSpecError::EmptyItem);
            }
            let dup = || FaultSpecError::Duplicate {
                item: item.to_string(),
            };
            let form = |expected| FaultSpecError::BadForm {
                item: item.to_string(),
                expected,
            };
            // A known kind in another form, or an unknown one.
            let misformed = |k: &str| match form_of(k) {
                Some(expected) => form(expected),
                None => FaultSpecError::UnknownKind {
                    item: item.to_string(),
                },
            };
            if let Some((k, v)) = item.split_once('=') {
                let expected = form_of(k).unwrap_or_default();
                match k {
                    "corrupt" => {
                        if std::mem::replace(&mut seen_c, true) {
                            return Err(dup());
                        }
                        out.corrupt = probability(item, v)?;
                    }
                    "drop" => {
                        if std::mem::replace(&mut seen_d, true) {
                            return Err(dup());
                        }
                        out.drop = probability(item, v)?;
                    }
                    "outage" => out.outages.push(window(item, v, expected)?),
                    "freeze" => out.freezes.push(window(item, v, expected)?),
                    "sensor-dropout" => out.sensor_dropouts.push(window(item, v, expected)?),
                    "freeze-fresh" => out.freezes_fresh.push(window(item, v, expected)?),
                    "tx-loss" => out.tx_losses.push(window(item, v, expected)?),
                    "rx-loss" => out.rx_losses.push(window(item, v, expected)?),
                    "uncommanded" => out.uncommanded.push(window(item, v, expected)?),
                    "console-loss" => out.console_losses.push(window(item, v, expected)?),
                    "clock-back" => out.clock_backs.push(window(item, v, expected)?),
                    "robot-fault" => {
                        let (kind, at) = v.split_once('@').ok_or(form(expected))?;
                        let kind = RobotFaultKind::from_name(kind).ok_or(form(expected))?;
                        out.robot_faults.push((kind, seconds_us(item, at)?));
                    }
                    _ => return Err(misformed(k)),
                }
            } else if let Some((k, at)) = item.split_once('@') {
                match k {
                    "disconnect" => {
                        if out.disconnect_us.is_some() {
                            return Err(dup());
                        }
                        out.disconnect_us = Some(seconds_us(item, at)?);
                    }
                    "estop" => out.estops_us.push(seconds_us(item, at)?),
                    "nan" => out.nans_us.push(seconds_us(item, at)?),
                    "robot-estop" => out
                        .robot_faults
                        .push((RobotFaultKind::Estop, seconds_us(item, at)?)),
                    "jump" => out.jumps_us.push(seconds_us(item, at)?),
                    _ => return Err(misformed(k)),
                }
            } else {
                return Err(misformed(item));
            }
        }
        Ok(out)
    }
}

impl fmt::Display for FaultSpec {
    /// The canonical form (parses back to the same spec); `none` when empty.
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let mut items = Vec::new();
        let s = |us: u64| us as f64 / 1e6;
        let ms = |us: u64| us as f64 / 1e3;
        if self.corrupt > 0.0 {
            items.push(format!("corrupt={}", self.corrupt));
        }
        if self.drop > 0.0 {
            items.push(format!("drop={}", self.drop));
        }
        for w in &self.outages {
            items.push(format!("outage={}@{}", ms(w.duration_us), s(w.start_us)));
        }
        if let Some(t) = self.disconnect_us {
            items.push(format!("disconnect@{}", s(t)));
        }
        for w in &self.freezes {
            items.push(format!("freeze={}@{}", ms(w.duration_us), s(w.start_us)));
        }
        for w in &self.sensor_dropouts {
            items.push(format!(
                "sensor-dropout={}@{}",
                ms(w.duration_us),
                s(w.start_us)
            ));
        }
        for t in &self.estops_us {
            items.push(format!("estop@{}", s(*t)));
        }
        for t in &self.nans_us {
            items.push(format!("nan@{}", s(*t)));
        }
        for (name, ws) in [
            ("freeze-fresh", &self.freezes_fresh),
            ("tx-loss", &self.tx_losses),
            ("rx-loss", &self.rx_losses),
            ("uncommanded", &self.uncommanded),
            ("console-loss", &self.console_losses),
            ("clock-back", &self.clock_backs),
        ] {
            for w in ws {
                items.push(format!("{name}={}@{}", ms(w.duration_us), s(w.start_us)));
            }
        }
        for (k, t) in &self.robot_faults {
            match k {
                RobotFaultKind::Estop => items.push(format!("robot-estop@{}", s(*t))),
                k => items.push(format!("robot-fault={}@{}", k.name(), s(*t))),
            }
        }
        for t in &self.jumps_us {
            items.push(format!("jump@{}", s(*t)));
        }
        if items.is_empty() {
            write!(f, "none")
        } else {
            write!(f, "{}", items.join(","))
        }
    }
}

impl FaultSpec {
    /// Every timed item's cause name, its start time (to move it) and its duration (0 for an
    /// instant), in a fixed order. The drift (`uncommanded`) picks its own moment and is not
    /// listed.
    pub fn starts_mut(&mut self) -> Vec<(&'static str, &mut u64, u64)> {
        let mut out: Vec<(&'static str, &mut u64, u64)> = Vec::new();
        for (name, ws) in [
            ("outage", &mut self.outages),
            ("freeze", &mut self.freezes),
            ("sensor-dropout", &mut self.sensor_dropouts),
            ("freeze-fresh", &mut self.freezes_fresh),
            ("tx-loss", &mut self.tx_losses),
            ("rx-loss", &mut self.rx_losses),
            ("console-loss", &mut self.console_losses),
            ("clock-back", &mut self.clock_backs),
        ] {
            for w in ws.iter_mut() {
                out.push((name, &mut w.start_us, w.duration_us));
            }
        }
        if let Some(d) = self.disconnect_us.as_mut() {
            out.push(("disconnect", d, 0));
        }
        for t in self.estops_us.iter_mut() {
            out.push(("estop", t, 0));
        }
        for t in self.nans_us.iter_mut() {
            out.push(("nan", t, 0));
        }
        for t in self.jumps_us.iter_mut() {
            out.push(("jump", t, 0));
        }
        for (k, t) in self.robot_faults.iter_mut() {
            let name = if *k == RobotFaultKind::Estop {
                "robot-estop"
            } else {
                "robot-fault"
            };
            out.push((name, t, ROBOT_FAULT_DURATION_US));
        }
        out
    }

    /// Whether the robot link is silent (outage) or closed at `t_us`.
    pub fn robot_link_down(&self, t_us: u64) -> bool {
        self.outages.iter().any(|w| w.contains(t_us))
            || self.disconnect_us.is_some_and(|d| t_us >= d)
    }

    /// Whether the camera is frozen at `t_us`.
    pub fn frozen(&self, t_us: u64) -> bool {
        self.freezes.iter().any(|w| w.contains(t_us))
    }

    /// Whether the sensor is silent at `t_us`.
    pub fn sensor_silent(&self, t_us: u64) -> bool {
        self.sensor_dropouts.iter().any(|w| w.contains(t_us))
    }

    /// Whether controller-to-robot bytes are lost at `t_us` (outage, disconnect or tx-loss).
    pub fn robot_tx_lost(&self, t_us: u64) -> bool {
        self.robot_link_down(t_us) || self.tx_losses.iter().any(|w| w.contains(t_us))
    }

    /// Whether robot-to-controller bytes are lost at `t_us` (outage, disconnect or rx-loss).
    pub fn robot_rx_lost(&self, t_us: u64) -> bool {
        self.robot_link_down(t_us) || self.rx_losses.iter().any(|w| w.contains(t_us))
    }

    /// Whether the camera repeats its image with fresh ids at `t_us`.
    pub fn frozen_fresh(&self, t_us: u64) -> bool {
        self.freezes_fresh.iter().any(|w| w.contains(t_us))
    }

    /// Whether the console is silent at `t_us`.
    pub fn console_silent(&self, t_us: u64) -> bool {
        self.console_losses.iter().any(|w| w.contains(t_us))
    }

    /// How far the controller's clock is behind virtual time at `t_us`.
    pub fn clock_back_us(&self, t_us: u64) -> u64 {
        self.clock_backs
            .iter()
            .filter(|w| t_us >= w.start_us)
            .map(|w| w.duration_us)
            .sum()
    }

    /// The robot faults reported at `t_us`.
    pub fn robot_faults_at(&self, t_us: u64) -> impl Iterator<Item = RobotFaultKind> + '_ {
        self.robot_faults
            .iter()
            .filter(move |(_, s)| t_us >= *s && t_us < s + ROBOT_FAULT_DURATION_US)
            .map(|(k, _)| *k)
    }

    /// The uncommanded-drift window open at `t_us`, if any.
    pub fn uncommanded_at(&self, t_us: u64) -> Option<Window> {
        self.uncommanded.iter().copied().find(|w| w.contains(t_us))
    }

    /// Marker jumps that happened by `t_us`.
    pub fn jumps_by(&self, t_us: u64) -> usize {
        self.jumps_us.iter().filter(|&&j| t_us >= j).count()
    }

    /// Whether the sensor sends garbage at `t_us`.
    pub fn sensor_garbage(&self, t_us: u64) -> bool {
        self.nans_us
            .iter()
            .any(|&s| t_us >= s && t_us < s + NAN_DURATION_US)
    }
}

/// The byte injector of the emulator's links: the runtime's [`ByteFaults`] on the emulator's
/// generator.
pub type ByteInjector = ByteFaults<SplitMix64>;

#[cfg(test)]
mod tests;
