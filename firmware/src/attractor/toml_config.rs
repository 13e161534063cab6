//! The potential file (feature `std`): the TOML written by `autoscope fit-potential` and loaded
//! by the std contexts (real-time runtime, HIL).
//!
//! ```toml
//! [[well]]
//! center = [480.0, 540.0, 48.0]   # x, y (pixels), d (disparity)
//! depth = 1.0
//! width = [240.0, 270.0, 24.0]    # standard deviations along x, y, d
//! ```
//!
//! At least one `[[well]]`, each with exactly the keys `center`, `depth` and `width` (numbers
//! may be written as integers). Wells are numbered from 0 in errors, `well[1].width` being the
//! second table's `width`.
//!
//! An optional `[explorer]` table sets the integration the potential was derived for (its
//! depths are scaled to that noise, see `docs/attractor.md`), every key required but `margin`:
//!
//! ```toml
//! [explorer]
//! dt = 1.0                  # virtual time of one sub-step
//! steps_per_frame = 8
//! sigma = [3.2, 3.2, 0.4]   # noise per square root of virtual time: x, y (pixels), d
//! max_step = 24.0           # longest drift of one sub-step
//! margin = 0.1              # optional: the view kept a tenth of each axis from its edges
//! ```
//!
//! An optional `[habituation]` table (every key required but the last two, which files
//! written before them lack) makes a well that was shown and found poor hold the view less
//! for a while (`super::habituation`):
//!
//! ```toml
//! [habituation]
//! fatigue_s = 1.5       # growth of a shown, poor well's fatigue (time constant, s)
//! recover_s = 8.0       # its recovery (time constant, s)
//! good_activity = 0.6   # a view at this activity or above builds no fatigue
//! max_fatigue = 0.9     # a well keeps at least a tenth of its depth
//! unexpected_depth = 0.3                 # depth scale of the wells least expected next
//! next = [[0.0, 0.9, 0.1], [0.1, 0.0, 0.9], [0.9, 0.1, 0.0]]   # one row per well
//! lead_s = 1.0          # optional (0): lead of the explorer's activity, s, 0..=10
//! expected_depth = 2.0  # optional (1): depth scale of the well most expected next, 1..=2
//! ```
//!
//! No other top-level key.

extern crate std;

use std::fmt::Write as _;
use std::string::{String, ToString};

use core::fmt;

use super::{AttractorError, ExplorerConfig, HabituationConfig, MAX_WELLS, Potential, Well};

/// The integration parameters a potential file may carry (its `[explorer]` table); the
/// bounds come from the eye the controller runs.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ExplorerParams {
    /// Virtual time of one sub-step.
    pub dt: f32,
    /// Sub-steps per frame.
    pub steps_per_frame: u32,
    /// Noise intensity per axis.
    pub sigma: [f32; 3],
    /// Longest drift of one sub-step.
    pub max_step: f32,
    /// Fraction of each axis kept free at the box's edges (`margin`; 0 when the file omits it).
    pub margin: f32,
}

impl ExplorerParams {
    /// `base` with these parameters (its bounds kept), validated.
    pub fn apply(&self, base: &ExplorerConfig) -> Result<ExplorerConfig, AttractorError> {
        let c = ExplorerConfig {
            dt: self.dt,
            steps_per_frame: self.steps_per_frame,
            sigma: self.sigma,
            max_step: self.max_step,
            bounds: base.bounds,
            margin: self.margin,
        };
        c.validate()?;
        Ok(c)
    }
}

/// A whole potential file: the wells and, if given, the integration they were derived for.
#[derive(Debug, Clone, PartialEq)]
pub struct PotentialFile<const K: usize> {
    /// The wells.
    pub wells: heapless::Vec<Well, K>,
    /// The `[explorer]` table.
    pub explorer: Option<ExplorerParams>,
    /// The `[habituation]` table (`None`: the wells do not habituate).
    pub habituation: Option<HabituationConfig>,
}

/// Why a potential file was rejected.
#[derive(Debug, Clone, PartialEq)]
pub enum PotentialTomlError {
    /// Not valid TOML (the message names the line and column).
    Syntax {
        /// The parser's message.
        message: String,
    },
    /// The file has no `[[well]]` table.
    NoWells,
    /// `well` is not an array of tables.
    WellsNotTables,
    /// A top-level key other than `well`.
    UnknownTopLevelKey {
        /// The key.
        key: String,
    },
    /// A well lacks a key.
    MissingKey {
        /// Index of the well (0-based).
        well: usize,
        /// The key.
        key: &'static str,
    },
    /// A well has a key other than `center`, `depth` and `width`.
    UnknownKey {
        /// Index of the well (0-based).
        well: usize,
        /// The key.
        key: String,
    },
    /// A key has the wrong type or length.
    WrongType {
        /// Index of the well (0-based).
        well: usize,
        /// The key.
        key: &'static str,
        /// What was expected.
        expected: &'static str,
        /// What was found.
        found: String,
    },
    /// More wells than the capacity of the potential being loaded.
    TooManyWells {
        /// Wells in the file.
        count: usize,
        /// Capacity.
        capacity: usize,
    },
    /// A value is out of range (the inner error names the well, field, value and range).
    Invalid(AttractorError),
    /// The `[explorer]` table is malformed.
    Explorer {
        /// What is wrong, naming the key.
        message: String,
    },
    /// The `[habituation]` table is malformed.
    Habituation {
        /// What is wrong, naming the key.
        message: String,
    },
}

impl fmt::Display for PotentialTomlError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::Syntax { message } => write!(f, "potential file is not valid TOML: {message}"),
            Self::NoWells => write!(f, "potential file has no [[well]] table"),
            Self::WellsNotTables => write!(f, "`well` must be an array of tables ([[well]])"),
            Self::UnknownTopLevelKey { key } => {
                write!(
                    f,
                    "unknown top-level key `{key}` (only [[well]] tables, [explorer] and \
                     [habituation] are allowed)"
                )
            }
            Self::MissingKey { well, key } => write!(f, "well[{well}]: missing key `{key}`"),
            Self::UnknownKey { well, key } => write!(
                f,
                "well[{well}]: unknown key `{key}` (allowed: center, depth, width)"
            ),
            Self::WrongType {
                well,
                key,
                expected,
                found,
            } => write!(f, "well[{well}].{key}: expected {expected}, found {found}"),
            Self::TooManyWells { count, capacity } => write!(
                f,
                "potential file has {count} wells, the firmware holds at most {capacity}"
            ),
            Self::Invalid(e) => write!(f, "{e}"),
            Self::Explorer { message } => write!(f, "explorer: {message}"),
            Self::Habituation { message } => write!(f, "habituation: {message}"),
        }
    }
}

impl std::error::Error for PotentialTomlError {}

impl From<AttractorError> for PotentialTomlError {
    fn from(e: AttractorError) -> Self {
        Self::Invalid(e)
    }
}

fn describe(v: &toml::Value) -> String {
    match v {
        toml::Value::Array(a) => std::format!("an array of {} elements", a.len()),
        other => {
            let t = other.type_str();
            let article = if t.starts_with(['a', 'e', 'i', 'o', 'u']) {
                "an"
            } else {
                "a"
            };
            std::format!("{article} {t}")
        }
    }
}

fn number(v: &toml::Value) -> Option<f32> {
    match v {
        toml::Value::Float(f) => Some(*f as f32),
        toml::Value::Integer(i) => Some(*i as f32),
        _ => None,
    }
}

fn triple(well: usize, key: &'static str, v: &toml::Value) -> Result<[f32; 3], PotentialTomlError> {
    let err = || PotentialTomlError::WrongType {
        well,
        key,
        expected: "an array of 3 numbers",
        found: describe(v),
    };
    let toml::Value::Array(a) = v else {
        return Err(err());
    };
    match a.as_slice() {
        [x, y, z] => match (number(x), number(y), number(z)) {
            (Some(x), Some(y), Some(z)) => Ok([x, y, z]),
            _ => Err(err()),
        },
        _ => Err(err()),
    }
}

/// Parses and validates the wells of a potential file, at most `K` of them (an `[explorer]`
/// table is checked and ignored: see [`parse_potential_file`]).
pub fn parse_potential_toml<const K: usize>(
    text: &str,
) -> Result<heapless::Vec<Well, K>, PotentialTomlError> {
    parse_potential_file::<K>(text).map(|f| f.wells)
}

/// The `next` matrix: one row per well, each with one number per well (an error is the
/// habituation table's).
fn next_matrix(
    v: Option<&toml::Value>,
    wells: usize,
) -> Result<[[f32; MAX_WELLS]; MAX_WELLS], PotentialTomlError> {
    let bad = |message: String| PotentialTomlError::Habituation { message };
    let v = v.ok_or_else(|| bad("missing key `next`".into()))?;
    let shape = || {
        bad(std::format!(
            "next: expected {wells} rows of {wells} numbers (one per well), found {}",
            describe(v)
        ))
    };
    let toml::Value::Array(rows) = v else {
        return Err(shape());
    };
    if rows.len() != wells || wells > MAX_WELLS {
        return Err(shape());
    }
    let mut out = [[0.0f32; MAX_WELLS]; MAX_WELLS];
    for (i, (row, dst)) in rows.iter().zip(out.iter_mut()).enumerate() {
        let toml::Value::Array(cells) = row else {
            return Err(shape());
        };
        if cells.len() != wells {
            return Err(bad(std::format!(
                "next[{i}]: expected {wells} numbers, found {}",
                describe(row)
            )));
        }
        for (j, (cell, d)) in cells.iter().zip(dst.iter_mut()).enumerate() {
            *d = number(cell).ok_or_else(|| {
                bad(std::format!(
                    "next[{i}][{j}]: expected a number, found {}",
                    describe(cell)
                ))
            })?;
        }
    }
    Ok(out)
}

fn habituation_params(
    v: &toml::Value,
    wells: usize,
) -> Result<HabituationConfig, PotentialTomlError> {
    let bad = |message: String| PotentialTomlError::Habituation { message };
    let toml::Value::Table(t) = v else {
        return Err(bad(std::format!("expected a table, found {}", describe(v))));
    };
    const KEYS: [&str; 8] = [
        "expected_depth",
        "fatigue_s",
        "lead_s",
        "recover_s",
        "good_activity",
        "max_fatigue",
        "unexpected_depth",
        "next",
    ];
    let mut keys: std::vec::Vec<&String> = t.keys().collect();
    keys.sort();
    if let Some(key) = keys.into_iter().find(|k| !KEYS.contains(&k.as_str())) {
        return Err(bad(std::format!(
            "unknown key `{key}` (allowed: {})",
            KEYS.join(", ")
        )));
    }
    let num = |key: &'static str| {
        let v = t
            .get(key)
            .ok_or_else(|| bad(std::format!("missing key `{key}`")))?;
        number(v).ok_or_else(|| {
            bad(std::format!(
                "{key}: expected a number, found {}",
                describe(v)
            ))
        })
    };
    let h = HabituationConfig {
        fatigue_s: num("fatigue_s")?,
        recover_s: num("recover_s")?,
        good_activity: num("good_activity")?,
        max_fatigue: num("max_fatigue")?,
        unexpected_depth: num("unexpected_depth")?,
        // Optional: files written before the lead existed have none.
        lead_s: if t.contains_key("lead_s") {
            num("lead_s")?
        } else {
            0.0
        },
        expected_depth: if t.contains_key("expected_depth") {
            num("expected_depth")?
        } else {
            1.0
        },
        next: next_matrix(t.get("next"), wells)?,
    };
    h.validate()?;
    Ok(h)
}

fn explorer_params(v: &toml::Value) -> Result<ExplorerParams, PotentialTomlError> {
    let bad = |message: String| PotentialTomlError::Explorer { message };
    let toml::Value::Table(t) = v else {
        return Err(bad(std::format!("expected a table, found {}", describe(v))));
    };
    let mut keys: std::vec::Vec<&String> = t.keys().collect();
    keys.sort();
    if let Some(key) = keys.into_iter().find(|k| {
        !matches!(
            k.as_str(),
            "dt" | "steps_per_frame" | "sigma" | "max_step" | "margin"
        )
    }) {
        return Err(bad(std::format!(
            "unknown key `{key}` (allowed: dt, steps_per_frame, sigma, max_step, margin)"
        )));
    }
    let get = |key: &'static str| {
        t.get(key)
            .ok_or_else(|| bad(std::format!("missing key `{key}`")))
    };
    let num = |key: &'static str| {
        let v = get(key)?;
        number(v).ok_or_else(|| {
            bad(std::format!(
                "{key}: expected a number, found {}",
                describe(v)
            ))
        })
    };
    let steps = match get("steps_per_frame")? {
        toml::Value::Integer(i) => u32::try_from(*i).map_err(|_| {
            bad(std::format!(
                "steps_per_frame = {i} is outside the allowed range"
            ))
        })?,
        other => {
            return Err(bad(std::format!(
                "steps_per_frame: expected an integer, found {}",
                describe(other)
            )));
        }
    };
    let sigma_v = get("sigma")?;
    let sigma = triple(0, "sigma", sigma_v).map_err(|_| {
        bad(std::format!(
            "sigma: expected an array of 3 numbers, found {}",
            describe(sigma_v)
        ))
    })?;
    let p = ExplorerParams {
        dt: num("dt")?,
        steps_per_frame: steps,
        sigma,
        max_step: num("max_step")?,
        margin: match t.get("margin") {
            None => 0.0,
            Some(_) => num("margin")?,
        },
    };
    // The ranges (bounds are the eye's, checked when applied).
    p.apply(&ExplorerConfig::DEFAULT_EYE)?;
    Ok(p)
}

/// Parses and validates a potential file: its wells (at most `K`) and its `[explorer]`.
pub fn parse_potential_file<const K: usize>(
    text: &str,
) -> Result<PotentialFile<K>, PotentialTomlError> {
    let table: toml::Table =
        text.parse()
            .map_err(|e: toml::de::Error| PotentialTomlError::Syntax {
                message: e.to_string().trim_end().to_string(),
            })?;
    // Sorted for a deterministic first error.
    let mut keys: std::vec::Vec<&String> = table.keys().collect();
    keys.sort();
    if let Some(key) = keys
        .into_iter()
        .find(|k| !matches!(k.as_str(), "well" | "explorer" | "habituation"))
    {
        return Err(PotentialTomlError::UnknownTopLevelKey { key: key.clone() });
    }
    let explorer = table.get("explorer").map(explorer_params).transpose()?;
    let well_count = match table.get("well") {
        Some(toml::Value::Array(a)) => a.len(),
        _ => 0,
    };
    let habituation = table
        .get("habituation")
        .map(|v| habituation_params(v, well_count))
        .transpose()?;
    let wells = match table.get("well") {
        None => return Err(PotentialTomlError::NoWells),
        Some(toml::Value::Array(a)) => a,
        Some(_) => return Err(PotentialTomlError::WellsNotTables),
    };
    if wells.is_empty() {
        return Err(PotentialTomlError::NoWells);
    }
    if wells.len() > K {
        return Err(PotentialTomlError::TooManyWells {
            count: wells.len(),
            capacity: K,
        });
    }
    let mut out = heapless::Vec::new();
    for (i, w) in wells.iter().enumerate() {
        let toml::Value::Table(t) = w else {
            return Err(PotentialTomlError::WellsNotTables);
        };
        let mut keys: std::vec::Vec<&String> = t.keys().collect();
        keys.sort();
        if let Some(key) = keys
            .into_iter()
            .find(|k| !matches!(k.as_str(), "center" | "depth" | "width"))
        {
            return Err(PotentialTomlError::UnknownKey {
                well: i,
                key: key.clone(),
            });
        }
        let get = |key: &'static str| {
            t.get(key)
                .ok_or(PotentialTomlError::MissingKey { well: i, key })
        };
        let center = triple(i, "center", get("center")?)?;
        let depth_v = get("depth")?;
        let depth = number(depth_v).ok_or_else(|| PotentialTomlError::WrongType {
            well: i,
            key: "depth",
            expected: "a number",
            found: describe(depth_v),
        })?;
        let width = triple(i, "width", get("width")?)?;
        let well = Well {
            center,
            depth,
            width,
        };
        well.validate(i)?;
        out.push(well)
            .map_err(|_| PotentialTomlError::TooManyWells {
                count: wells.len(),
                capacity: K,
            })?;
    }
    Ok(PotentialFile {
        wells: out,
        explorer,
        habituation,
    })
}

/// Parses a potential file into a [`Potential`] of capacity `K`.
pub fn load_potential<const K: usize>(text: &str) -> Result<Potential<K>, PotentialTomlError> {
    let wells = parse_potential_toml::<K>(text)?;
    Ok(Potential::new(&wells)?)
}

/// Writes `wells` in the potential-file format (each number with enough digits to read back
/// the same `f32`).
pub fn write_potential_toml(wells: &[Well]) -> String {
    write_potential_file(wells, None, None)
}

/// Writes `wells` and, if given, the `[explorer]` and `[habituation]` tables.
pub fn write_potential_file(
    wells: &[Well],
    explorer: Option<&ExplorerParams>,
    habituation: Option<&HabituationConfig>,
) -> String {
    let mut s = String::new();
    if let Some(h) = habituation {
        let _ = writeln!(s, "[habituation]");
        let _ = writeln!(s, "fatigue_s = {:?}", h.fatigue_s);
        let _ = writeln!(s, "recover_s = {:?}", h.recover_s);
        let _ = writeln!(s, "good_activity = {:?}", h.good_activity);
        let _ = writeln!(s, "max_fatigue = {:?}", h.max_fatigue);
        let _ = writeln!(s, "unexpected_depth = {:?}", h.unexpected_depth);
        if h.lead_s > 0.0 {
            let _ = writeln!(s, "lead_s = {:?}", h.lead_s);
        }
        if h.expected_depth != 1.0 {
            let _ = writeln!(s, "expected_depth = {:?}", h.expected_depth);
        }
        let n = wells.len().min(MAX_WELLS);
        let rows: std::vec::Vec<String> = h
            .next
            .iter()
            .take(n)
            .map(|r| {
                let cells: std::vec::Vec<String> =
                    r.iter().take(n).map(|p| std::format!("{p:?}")).collect();
                std::format!("[{}]", cells.join(", "))
            })
            .collect();
        let _ = writeln!(s, "next = [{}]\n", rows.join(", "));
    }
    if let Some(e) = explorer {
        let _ = writeln!(s, "[explorer]");
        let _ = writeln!(s, "dt = {:?}", e.dt);
        let _ = writeln!(s, "steps_per_frame = {}", e.steps_per_frame);
        let _ = writeln!(
            s,
            "sigma = [{:?}, {:?}, {:?}]",
            e.sigma[0], e.sigma[1], e.sigma[2]
        );
        let _ = writeln!(s, "max_step = {:?}", e.max_step);
        let _ = writeln!(s, "margin = {:?}\n", e.margin);
    }
    for (i, w) in wells.iter().enumerate() {
        if i > 0 {
            s.push('\n');
        }
        // `{:?}` prints the shortest representation that reads back to the same f32, always
        // with a decimal point or exponent (so TOML reads a float, not an integer).
        let _ = writeln!(s, "[[well]]");
        let _ = writeln!(
            s,
            "center = [{:?}, {:?}, {:?}]",
            w.center[0], w.center[1], w.center[2]
        );
        let _ = writeln!(s, "depth = {:?}", w.depth);
        let _ = writeln!(
            s,
            "width = [{:?}, {:?}, {:?}]",
            w.width[0], w.width[1], w.width[2]
        );
    }
    s
}

#[cfg(test)]
mod tests;
