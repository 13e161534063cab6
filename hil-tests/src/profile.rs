//! Surgeon profiles: the hidden viewing habits of an emulated surgeon, phase by phase.
//!
//! ```toml
//! name = "surgeon-a"
//! [[phase]]
//! name = "exposure"
//! seconds = 25          # mean duration; each run jitters it by a seeded +-20 %
//! view = [0.35, 0.62]   # preferred tip position: fractions of the image width and height
//! depth_mm = 55         # preferred distance of the tip from the lens
//! tolerance = 0.08      # fraction of the image height within which the view counts as preferred
//! ```
//!
//! Phases run in order and repeat. The controller never sees a profile: the surgeon model
//! ([`crate::surgeon::Ergonomics`]) turns the distance of the actual view from the current
//! phase's preference into joint angles, and that is all that reaches the controller.

use std::ops::Range;
use std::path::Path;

use serde::Deserialize;
use toml::Spanned;

use crate::rng::SplitMix64;

/// Most phases in a profile.
pub const MAX_PHASES: usize = 16;
/// Range of a phase's mean duration, s.
pub const PHASE_SECONDS: (f64, f64) = (2.0, 3600.0);
/// Range of each preferred view fraction (the tip kept away from the very edge).
pub const VIEW_FRACTION: (f64, f64) = (0.05, 0.95);
/// Range of the preferred tip distance, mm (what the holder's insertion range can give).
pub const DEPTH_MM: (f64, f64) = (25.0, 75.0);
/// Range of the tolerance, fractions of the image height.
pub const TOLERANCE: (f64, f64) = (0.02, 0.4);
/// Each run stretches or shrinks every phase by up to this fraction of its mean duration.
pub const DURATION_JITTER: f64 = 0.2;

/// One phase of a surgeon's procedure and the view the surgeon wants during it.
#[derive(Debug, Clone, PartialEq)]
pub struct Phase {
    /// Name (for reports).
    pub name: String,
    /// Mean duration, s.
    pub seconds: f64,
    /// Preferred tip position, fractions of the image width and height.
    pub view: [f64; 2],
    /// Preferred distance of the tip from the lens, mm.
    pub depth_mm: f64,
    /// Within this fraction of the image height of `view` the view counts as preferred.
    pub tolerance: f64,
}

/// A surgeon: a name and the phases of their procedure.
#[derive(Debug, Clone, PartialEq)]
pub struct Profile {
    /// Name.
    pub name: String,
    /// Phases, in order (they repeat).
    pub phases: Vec<Phase>,
}

/// Why a profile file was refused: the message names the key and the line.
#[derive(Debug, Clone, PartialEq)]
pub struct ProfileError(pub String);

impl std::fmt::Display for ProfileError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.0)
    }
}

impl std::error::Error for ProfileError {}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct ProfileFile {
    name: Spanned<String>,
    #[serde(default)]
    phase: Vec<Spanned<PhaseFile>>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct PhaseFile {
    name: Spanned<String>,
    seconds: Spanned<f64>,
    view: Spanned<[f64; 2]>,
    depth_mm: Spanned<f64>,
    tolerance: Spanned<f64>,
}

/// 1-based line of byte `offset` in `text`.
fn line_of(text: &str, offset: usize) -> usize {
    1 + text
        .as_bytes()
        .iter()
        .take(offset)
        .filter(|&&b| b == b'\n')
        .count()
}

impl Profile {
    /// Parses and validates a profile (see the module docs).
    pub fn parse(text: &str) -> Result<Self, ProfileError> {
        let file: ProfileFile = toml::from_str(text).map_err(|e| {
            let line = e
                .span()
                .map(|s| format!(" (line {})", line_of(text, s.start)))
                .unwrap_or_default();
            ProfileError(format!("surgeon profile{line}: {}", e.message().trim()))
        })?;
        let at = |span: Range<usize>| line_of(text, span.start);
        let err = |key: &str, span: Range<usize>, what: String| {
            ProfileError(format!(
                "surgeon profile: `{key}` (line {}): {what}",
                at(span)
            ))
        };
        let name = file.name.get_ref().trim().to_string();
        if name.is_empty() {
            return Err(err("name", file.name.span(), "must not be empty".into()));
        }
        if file.phase.is_empty() {
            return Err(ProfileError(
                "surgeon profile: `phase`: at least one [[phase]] table is required".into(),
            ));
        }
        if file.phase.len() > MAX_PHASES {
            return Err(err(
                "phase",
                file.phase[MAX_PHASES].span(),
                format!("at most {MAX_PHASES} phases"),
            ));
        }
        let range = |key: &str, v: &Spanned<f64>, (lo, hi): (f64, f64)| {
            let x = *v.get_ref();
            if x.is_finite() && (lo..=hi).contains(&x) {
                Ok(x)
            } else {
                Err(err(key, v.span(), format!("{x} is outside {lo}..={hi}")))
            }
        };
        let mut phases = Vec::with_capacity(file.phase.len());
        for (i, p) in file.phase.iter().enumerate() {
            let p = p.get_ref();
            let key = |k: &str| format!("phase[{i}].{k}");
            let name = p.name.get_ref().trim().to_string();
            if name.is_empty() {
                return Err(err(&key("name"), p.name.span(), "must not be empty".into()));
            }
            let seconds = range(&key("seconds"), &p.seconds, PHASE_SECONDS)?;
            let view = *p.view.get_ref();
            for v in view {
                if !(v.is_finite() && (VIEW_FRACTION.0..=VIEW_FRACTION.1).contains(&v)) {
                    return Err(err(
                        &key("view"),
                        p.view.span(),
                        format!(
                            "{v} is outside {}..={} (fractions of the image)",
                            VIEW_FRACTION.0, VIEW_FRACTION.1
                        ),
                    ));
                }
            }
            phases.push(Phase {
                name,
                seconds,
                view,
                depth_mm: range(&key("depth_mm"), &p.depth_mm, DEPTH_MM)?,
                tolerance: range(&key("tolerance"), &p.tolerance, TOLERANCE)?,
            });
        }
        Ok(Self { name, phases })
    }

    /// Reads and parses a profile file.
    pub fn load(path: &Path) -> Result<Self, ProfileError> {
        let text = std::fs::read_to_string(path)
            .map_err(|e| ProfileError(format!("cannot read {}: {e}", path.display())))?;
        Self::parse(&text).map_err(|e| ProfileError(format!("{}: {}", path.display(), e.0)))
    }

    /// The built-in profile named `name`.
    pub fn builtin(name: &str) -> Option<Self> {
        BUILTIN
            .iter()
            .find(|(n, _)| *n == name)
            .and_then(|(_, text)| Self::parse(text).ok())
    }

    /// A built-in profile by name, or else a profile file at that path.
    pub fn named_or_file(arg: &str) -> Result<Self, ProfileError> {
        match Self::builtin(arg) {
            Some(p) => Ok(p),
            None => Self::load(Path::new(arg)),
        }
    }
}

/// The built-in profiles: (name, TOML).
pub const BUILTIN: [(&str, &str); 3] = [
    ("surgeon-a", include_str!("../profiles/surgeon-a.toml")),
    ("surgeon-b", include_str!("../profiles/surgeon-b.toml")),
    ("surgeon-c", include_str!("../profiles/surgeon-c.toml")),
];

/// One run's phase schedule: every phase's duration jittered by a seeded +-20 %, in order,
/// repeating until the run ends.
#[derive(Debug, Clone, PartialEq)]
pub struct Schedule {
    /// (start s, end s, phase index), contiguous from 0.
    pub spans: Vec<(f64, f64, usize)>,
}

impl Schedule {
    /// The schedule of `profile` for a run of `seconds`, jittered by `seed`.
    pub fn new(profile: &Profile, seconds: f64, seed: u64) -> Self {
        let mut r = SplitMix64::derive(seed, 0x9A5E);
        let mut spans = Vec::new();
        let mut t = 0.0;
        let n = profile.phases.len().max(1);
        let mut k = 0usize;
        while t < seconds && spans.len() < 100_000 {
            let i = k % n;
            let mean = profile.phases.get(i).map_or(seconds, |p| p.seconds);
            let d = mean * (1.0 + DURATION_JITTER * (2.0 * r.uniform() - 1.0));
            spans.push((t, t + d, i));
            t += d;
            k += 1;
        }
        Self { spans }
    }

    /// The span (start, end, phase) holding `t` s (the last one past the end).
    pub fn at(&self, t: f64) -> (f64, f64, usize) {
        self.spans
            .get(self.occurrence(t))
            .copied()
            .unwrap_or((0.0, f64::INFINITY, 0))
    }

    /// Index of the span holding `t` (phase occurrences count from 0).
    pub fn occurrence(&self, t: f64) -> usize {
        self.spans
            .partition_point(|s| s.1 <= t)
            .min(self.spans.len().saturating_sub(1))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn builtins_parse_with_three_distinct_off_centre_phases() {
        for (name, _) in BUILTIN {
            let p = Profile::builtin(name).expect(name);
            assert!(p.phases.len() >= 3, "{name}");
            for (i, a) in p.phases.iter().enumerate() {
                let off = (a.view[0] - 0.5).hypot(a.view[1] - 0.5);
                assert!(off > 2.0 * a.tolerance, "{name} phase {i} is at the centre");
                for b in &p.phases[i + 1..] {
                    let d = (a.view[0] - b.view[0]).hypot(a.view[1] - b.view[1]);
                    assert!(
                        d > a.tolerance + b.tolerance,
                        "{name}: {} ~ {}",
                        a.name,
                        b.name
                    );
                }
            }
        }
    }

    #[test]
    fn errors_name_the_key_and_the_line() {
        let base = "name = \"x\"\n[[phase]]\nname = \"a\"\nseconds = 20\nview = [0.3, 0.6]\n\
                    depth_mm = 50\ntolerance = 0.08\n";
        assert!(Profile::parse(base).is_ok());
        let e = Profile::parse(&base.replace("depth_mm = 50", "depth_mm = 500")).unwrap_err();
        assert!(
            e.0.contains("phase[0].depth_mm") && e.0.contains("line 6"),
            "{e}"
        );
        let e =
            Profile::parse(&base.replace("view = [0.3, 0.6]", "view = [0.3, 1.6]")).unwrap_err();
        assert!(
            e.0.contains("phase[0].view") && e.0.contains("line 5"),
            "{e}"
        );
        let e = Profile::parse(&format!("{base}colour = 3\n")).unwrap_err();
        assert!(e.0.contains("colour") && e.0.contains("line 8"), "{e}");
        let e = Profile::parse("name = \"x\"\n").unwrap_err();
        assert!(e.0.contains("phase"), "{e}");
        let e = Profile::parse(&base.replace("tolerance = 0.08\n", "")).unwrap_err();
        assert!(e.0.contains("tolerance"), "{e}");
    }

    #[test]
    fn the_schedule_repeats_the_phases_with_jittered_durations() {
        let p = Profile::builtin("surgeon-a").unwrap();
        let s = Schedule::new(&p, 400.0, 3);
        let n = p.phases.len();
        for (k, &(a, b, i)) in s.spans.iter().enumerate() {
            assert_eq!(i, k % n);
            let mean = p.phases[i].seconds;
            assert!((b - a) >= 0.8 * mean - 1e-9 && (b - a) <= 1.2 * mean + 1e-9);
        }
        assert!(s.spans.last().unwrap().1 >= 400.0);
        assert_ne!(s, Schedule::new(&p, 400.0, 4));
        assert_eq!(s.at(0.0).2, 0);
        assert_eq!(s.at(s.spans[1].0 + 0.01).2, 1 % n);
    }
}
