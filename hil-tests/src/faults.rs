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

use std::fmt;
use std::str::FromStr;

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
                 freeze=MS@S, sensor-dropout=MS@S, estop@S, nan@S)"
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
            if let Some((k, v)) = item.split_once('=') {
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
                    "outage" => out.outages.push(window(item, v, "outage=MS@S")?),
                    "freeze" => out.freezes.push(window(item, v, "freeze=MS@S")?),
                    "sensor-dropout" => {
                        out.sensor_dropouts
                            .push(window(item, v, "sensor-dropout=MS@S")?)
                    }
                    "disconnect" => return Err(form("disconnect@S")),
                    "estop" => return Err(form("estop@S")),
                    "nan" => return Err(form("nan@S")),
                    _ => {
                        return Err(FaultSpecError::UnknownKind {
                            item: item.to_string(),
                        });
                    }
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
                    "corrupt" => return Err(form("corrupt=P")),
                    "drop" => return Err(form("drop=P")),
                    "outage" => return Err(form("outage=MS@S")),
                    "freeze" => return Err(form("freeze=MS@S")),
                    "sensor-dropout" => return Err(form("sensor-dropout=MS@S")),
                    _ => {
                        return Err(FaultSpecError::UnknownKind {
                            item: item.to_string(),
                        });
                    }
                }
            } else {
                return Err(match item {
                    "corrupt" => form("corrupt=P"),
                    "drop" => form("drop=P"),
                    "outage" => form("outage=MS@S"),
                    "freeze" => form("freeze=MS@S"),
                    "sensor-dropout" => form("sensor-dropout=MS@S"),
                    "disconnect" => form("disconnect@S"),
                    "estop" => form("estop@S"),
                    "nan" => form("nan@S"),
                    _ => FaultSpecError::UnknownKind {
                        item: item.to_string(),
                    },
                });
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
        if items.is_empty() {
            write!(f, "none")
        } else {
            write!(f, "{}", items.join(","))
        }
    }
}

impl FaultSpec {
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

    /// Whether the sensor sends garbage at `t_us`.
    pub fn sensor_garbage(&self, t_us: u64) -> bool {
        self.nans_us
            .iter()
            .any(|&s| t_us >= s && t_us < s + NAN_DURATION_US)
    }
}

/// Counters of one injector.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize)]
pub struct ByteFaultStats {
    /// Bytes that passed through.
    pub bytes: u64,
    /// Bytes with a flipped bit.
    pub corrupted: u64,
    /// Bytes lost.
    pub dropped: u64,
}

/// Flips and drops bytes with fixed probabilities, from a seeded generator.
#[derive(Debug, Clone)]
pub struct ByteInjector {
    corrupt: f64,
    drop: f64,
    rng: SplitMix64,
    /// Counters.
    pub stats: ByteFaultStats,
}

impl ByteInjector {
    /// An injector with these probabilities, seeded.
    pub fn new(corrupt: f64, drop: f64, rng: SplitMix64) -> Self {
        Self {
            corrupt,
            drop,
            rng,
            stats: ByteFaultStats::default(),
        }
    }

    /// An injector that passes everything.
    pub fn clean() -> Self {
        Self::new(0.0, 0.0, SplitMix64::new(0))
    }

    /// Appends `bytes` to `out` after faults.
    pub fn apply(&mut self, bytes: &[u8], out: &mut Vec<u8>) {
        for &b in bytes {
            self.stats.bytes += 1;
            if self.rng.chance(self.drop) {
                self.stats.dropped += 1;
                continue;
            }
            if self.rng.chance(self.corrupt) {
                self.stats.corrupted += 1;
                out.push(b ^ (1u8 << (self.rng.next_raw() % 8)));
            } else {
                out.push(b);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_every_kind_and_round_trips() {
        let s = "corrupt=0.001,drop=0.002,outage=300@4,disconnect@13.5,freeze=500@6,\
                 sensor-dropout=1000@7,estop@11,nan@9";
        let f: FaultSpec = s.parse().unwrap();
        assert_eq!(f.corrupt, 0.001);
        assert_eq!(f.drop, 0.002);
        assert_eq!(
            f.outages,
            vec![Window {
                start_us: 4_000_000,
                duration_us: 300_000
            }]
        );
        assert_eq!(f.disconnect_us, Some(13_500_000));
        assert_eq!(f.freezes[0].duration_us, 500_000);
        assert_eq!(f.sensor_dropouts[0].start_us, 7_000_000);
        assert_eq!(f.estops_us, vec![11_000_000]);
        assert_eq!(f.nans_us, vec![9_000_000]);
        let again: FaultSpec = f.to_string().parse().unwrap();
        assert_eq!(again, f);
        assert_eq!("".parse::<FaultSpec>().unwrap(), FaultSpec::default());
        assert!(f.robot_link_down(4_100_000) && !f.robot_link_down(4_300_000));
        assert!(f.robot_link_down(20_000_000));
        assert!(f.sensor_garbage(9_500_000) && !f.sensor_garbage(10_000_000));
    }

    #[test]
    fn malformed_specs_name_the_bad_item() {
        for (spec, needle) in [
            ("corrupt=2", "corrupt=2"),
            ("drop=x", "drop=x"),
            ("outage=300", "outage=300"),
            ("outage=-1@2", "outage=-1@2"),
            ("freeze=10@-3", "freeze=10@-3"),
            ("disconnect", "disconnect@S"),
            ("estop=1", "estop@S"),
            ("bogus@3", "bogus@3"),
            ("corrupt=0.1,corrupt=0.2", "corrupt=0.2"),
            ("nan@1,,estop@2", "empty"),
        ] {
            let e = spec.parse::<FaultSpec>().unwrap_err().to_string();
            assert!(e.contains(needle), "{spec}: {e}");
        }
    }

    #[test]
    fn injector_is_seeded_and_counts() {
        let data: Vec<u8> = (0..10_000u32).map(|i| (i % 251) as u8).collect();
        let run = |seed| {
            let mut inj = ByteInjector::new(0.01, 0.02, SplitMix64::new(seed));
            let mut out = Vec::new();
            inj.apply(&data, &mut out);
            (out, inj.stats)
        };
        let (a, sa) = run(1);
        let (b, sb) = run(1);
        let (c, _) = run(2);
        assert_eq!(a, b);
        assert_eq!(sa, sb);
        assert_ne!(a, c);
        assert_eq!(a.len() as u64, 10_000 - sa.dropped);
        assert!((100..300).contains(&sa.dropped), "{sa:?}");
        assert!((40..170).contains(&sa.corrupted), "{sa:?}");
        assert!(ByteInjector::clean().stats.bytes == 0);
    }
}
