//! `autoscope fit-potential`: attractor wells fitted to recorded desired views.
//!
//! ```text
//! autoscope fit-potential --input VIEWS.csv [--input MORE.csv ...] [--wells K|auto]
//!                         [--min-activity A] [--seed N] --out POTENTIAL.toml [--plot OUT.png]
//! ```
//!
//! Reads the samples `(x, y, d)` of CSV files with a header line naming the columns `t,x,y,d`
//! and optionally `activity` (any order; other columns are ignored; blank lines and `#`
//! comments are skipped; `autoscope export-views` and `autoscope-hil learn` write them). With
//! an `activity` column only the samples of at least `--min-activity` count: the views the
//! controller itself judged good. It fits a Gaussian mixture with diagonal covariances by EM
//! (started from k-means++ and a few Lloyd iterations, deterministic for a seed) with `K`
//! components, or with `auto` the number of 1 to 8 of lowest BIC, and writes the potential
//! file the firmware loads (`autoscope_firmware::attractor::toml_config`): the wells and the
//! `[explorer]` noise derived from the density as [`crate::potential_model`] documents (U from
//! `-ln p` scaled to the noise). A JSON summary goes to stdout. `--plot` draws the samples (x
//! right, y down, as in the image) and each well's 1- and 2-sigma ellipses.
//!
//! Exit codes: 0 success, 2 bad arguments or input (the CSV error names the file, line and
//! reason), 3 the output could not be written.

use std::fmt;

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use autoscope_firmware::attractor::{
    MAX_WELLS, MAX_WIDTH, MIN_DEPTH, MIN_WIDTH, Potential, Well, toml_config,
};
use rand_core::{RngCore, SeedableRng};
use rand_pcg::Pcg64;
use serde::Serialize;

use crate::ValueError;

mod input;
mod mixture;
mod plot;
pub use input::*;
pub use mixture::*;
pub use plot::*;

/// Arguments of `autoscope fit-potential`.
#[derive(clap::Args, Debug, Clone)]
#[command(
    after_help = "Example:\n  autoscope fit-potential --input run1.csv --input run2.csv \
                        --wells 3 --out potential.toml --plot wells.png\n\n\
                        Exit codes: 0 fitted and written; 2 bad arguments or input files; \
                        3 the output could not be written."
)]
pub struct Args {
    /// Recorded views: CSV with a header line naming the columns t,x,y,d and optionally
    /// activity (repeatable).
    #[arg(long = "input", required = true, value_name = "VIEWS.csv")]
    pub inputs: Vec<PathBuf>,
    /// Number of wells to fit (1 to 8), or `auto`: the number of lowest BIC.
    #[arg(long, default_value = "auto", value_name = "K|auto", value_parser = parse_wells)]
    pub wells: WellCount,
    /// With an activity column, only samples of at least this activity are fitted (0..=1).
    #[arg(long, default_value_t = 0.6, value_name = "A")]
    pub min_activity: f64,
    /// The heaviest well's barrier at activity 1, in units of sigma^2/2 (1..=40).
    #[arg(long, default_value_t = crate::potential_model::Derivation::default().barrier)]
    pub barrier: f64,
    /// Each well at least this fraction of the distance to the nearest other well wide, so
    /// that the basins meet (0..=1; 0: the recorded spread only).
    #[arg(long, default_value_t = crate::potential_model::Derivation::default().basin)]
    pub basin: f64,
    /// The heaviest well's stiffness per sub-step at activity 1 (0.001..=0.5).
    #[arg(long, default_value_t = crate::potential_model::Derivation::default().stiffness)]
    pub stiffness: f64,
    /// Habituation: time constant of a shown, poor well's fatigue, s (0: none, the research's
    /// explorer without memory; else 0.05..=3600).
    #[arg(long, default_value_t = crate::potential_model::DEFAULT_FATIGUE_S, value_name = "S")]
    pub fatigue: f64,
    /// Habituation: time constant of a well's recovery, s (0.05..=3600).
    #[arg(long, default_value_t = crate::potential_model::DEFAULT_RECOVER_S, value_name = "S")]
    pub recover: f64,
    /// Depth scale of the wells least expected next after a good view, by the recorded order
    /// of the wells (0..=1; 1: no expectation).
    #[arg(long, default_value_t = crate::potential_model::DEFAULT_UNEXPECTED_DEPTH, value_name = "U")]
    pub unexpected_depth: f64,
    /// Lead of the explorer's activity over the measured one, s (0..=10; 0: none): the
    /// surgeon's posture answers a camera move late, and the lead cancels that lag.
    #[arg(long, default_value_t = crate::potential_model::DEFAULT_ACTIVITY_LEAD_S, value_name = "S")]
    pub activity_lead: f64,
    /// Depth scale of the well most expected next (1..=2; 1: its learned depth): it holds a
    /// freed view while the camera moves there and the posture answers.
    #[arg(long, default_value_t = crate::potential_model::DEFAULT_EXPECTED_DEPTH, value_name = "E")]
    pub expected_depth: f64,
    /// Seed of the k-means++ start (the fit is deterministic for a seed).
    #[arg(long, default_value_t = 0, value_name = "N")]
    pub seed: u64,
    /// The potential file to write (TOML, loaded by the firmware config).
    #[arg(long, value_name = "POTENTIAL.toml")]
    pub out: PathBuf,
    /// Also draw the fitted wells over the samples into this PNG.
    #[arg(long, value_name = "OUT.png")]
    pub plot: Option<PathBuf>,
}

/// How many wells to fit.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum WellCount {
    /// The number of lowest BIC, 1 to [`MAX_WELLS`].
    Auto,
    /// Exactly this many.
    Fixed(usize),
}

/// `--wells`: `auto` or a count.
pub fn parse_wells(s: &str) -> Result<WellCount, ValueError> {
    if s.eq_ignore_ascii_case("auto") {
        return Ok(WellCount::Auto);
    }
    match s.parse::<usize>() {
        Ok(k) if (1..=MAX_WELLS).contains(&k) => Ok(WellCount::Fixed(k)),
        _ => Err(ValueError::new(
            "wells",
            s,
            format!("auto or a count within 1..={MAX_WELLS}"),
        )),
    }
}

/// A malformed CSV line.
#[derive(Debug, Clone, PartialEq)]
pub struct CsvError {
    /// 1-based line number (the header is line 1 unless preceded by blank or comment lines).
    pub line: usize,
    /// What is wrong.
    pub reason: String,
}

impl fmt::Display for CsvError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "line {}: {}", self.line, self.reason)
    }
}

/// Why `fit-potential` failed.
#[derive(Debug)]
pub enum FitError {
    /// An argument is out of range.
    BadArgs(String),
    /// An input file could not be read.
    Read {
        /// The file.
        path: PathBuf,
        /// The I/O error.
        error: std::io::Error,
    },
    /// An input file is malformed.
    Csv {
        /// The file.
        path: PathBuf,
        /// The line and reason.
        error: CsvError,
    },
    /// Fewer samples than wells.
    TooFewSamples {
        /// Samples read.
        samples: usize,
        /// Wells asked for.
        wells: usize,
    },
    /// The fitted wells do not pass the firmware's validation (e.g. coordinates beyond its
    /// range).
    Invalid(String),
    /// An output file could not be written.
    Write {
        /// The file.
        path: PathBuf,
        /// What failed.
        error: String,
    },
}

impl FitError {
    /// The process exit code: 2 for bad arguments or input, 3 for an output error.
    pub fn exit_code(&self) -> u8 {
        match self {
            Self::Write { .. } => 3,
            _ => 2,
        }
    }
}

impl fmt::Display for FitError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::BadArgs(m) => write!(f, "{m}"),
            Self::Read { path, error } => write!(f, "{}: {error}", path.display()),
            Self::Csv { path, error } => write!(f, "{}:{error}", path.display()),
            Self::TooFewSamples { samples, wells } => {
                write!(f, "{samples} samples are too few to fit {wells} wells")
            }
            Self::Invalid(m) => write!(f, "fitted potential rejected: {m}"),
            Self::Write { path, error } => write!(f, "cannot write {}: {error}", path.display()),
        }
    }
}

impl std::error::Error for FitError {}

/// The JSON summary printed on success.
#[derive(Debug, Serialize)]
pub struct Summary {
    /// Samples read, over all inputs.
    pub samples: usize,
    /// The fitted mixture.
    pub mixture: Mixture,
    /// The wells written.
    pub wells: Vec<WellJson>,
    /// The potential file written.
    pub out: PathBuf,
    /// The plot written, if any.
    pub plot: Option<PathBuf>,
    /// Every number of wells tried and its BIC.
    pub bic: Vec<crate::potential_model::BicRow>,
}

/// A well as JSON.
#[derive(Debug, Serialize)]
pub struct WellJson {
    /// Centre.
    pub center: [f32; 3],
    /// Depth.
    pub depth: f32,
    /// Width.
    pub width: [f32; 3],
}

/// Runs the command; the caller prints the error.
pub fn execute(args: &Args) -> Result<Summary, FitError> {
    if !(0.0..=1.0).contains(&args.min_activity) {
        return Err(FitError::BadArgs(format!(
            "--min-activity {} is outside 0..=1",
            args.min_activity
        )));
    }
    let mut samples = Vec::new();
    // Each file's good and poor views in order, for the order of the wells.
    let mut sessions: Vec<Vec<([f64; 3], f64)>> = Vec::new();
    for path in &args.inputs {
        let text = std::fs::read_to_string(path).map_err(|error| FitError::Read {
            path: path.clone(),
            error,
        })?;
        let views = parse_views(&text).map_err(|error| FitError::Csv {
            path: path.clone(),
            error,
        })?;
        sessions.push(
            views
                .iter()
                .filter_map(|(v, a)| a.map(|a| (*v, a)))
                .collect(),
        );
        samples.extend(
            views
                .into_iter()
                .filter(|(_, a)| a.is_none_or(|a| a >= args.min_activity))
                .map(|(v, _)| v),
        );
    }
    let least = match args.wells {
        WellCount::Auto => 1,
        WellCount::Fixed(k) => k,
    };
    if samples.len() < least.max(8) {
        return Err(FitError::TooFewSamples {
            samples: samples.len(),
            wells: least,
        });
    }
    let (mixture, bic) = match args.wells {
        WellCount::Auto => crate::potential_model::select_mixture(&samples, MAX_WELLS, args.seed),
        WellCount::Fixed(k) => {
            let m = fit_mixture(&samples, k, args.seed);
            let b = crate::potential_model::bic(&m, samples.len());
            (m, vec![crate::potential_model::BicRow { wells: k, bic: b }])
        }
    };
    let derivation = crate::potential_model::Derivation {
        barrier: args.barrier,
        stiffness: args.stiffness,
        basin: args.basin,
        fatigue_s: args.fatigue,
        recover_s: args.recover,
        unexpected_depth: args.unexpected_depth,
        activity_lead_s: args.activity_lead,
        expected_depth: args.expected_depth,
        ..Default::default()
    };
    derivation
        .validate()
        .map_err(|e| FitError::BadArgs(format!("--{e}")))?;
    let (wells, explorer) = crate::potential_model::derive(&mixture, &derivation)
        .map_err(|e| FitError::Invalid(e.to_string()))?;
    Potential::<MAX_WELLS>::new(&wells).map_err(|e| FitError::Invalid(e.to_string()))?;
    let mut text = format!(
        "# Attractor potential written by `autoscope fit-potential` from {} samples\n\
         # ({} wells, seed {}). Loaded by autoscope_firmware::attractor::toml_config.\n",
        samples.len(),
        wells.len(),
        args.seed
    );
    let next = crate::potential_model::transitions(&sessions, &wells, args.min_activity);
    let habituation = derivation.habituation(args.min_activity, next, &wells, explorer.dt);
    if let Some(h) = &habituation {
        h.validate()
            .map_err(|e| FitError::BadArgs(format!("--fatigue/--recover: {e}")))?;
    }
    text.push_str(&toml_config::write_potential_file(
        &wells,
        Some(&explorer),
        habituation.as_ref(),
    ));
    std::fs::write(&args.out, text).map_err(|e| FitError::Write {
        path: args.out.clone(),
        error: e.to_string(),
    })?;
    if let Some(plot) = &args.plot {
        let (w, h, rgb) = render_plot(&samples, &wells);
        write_png(plot, w, h, &rgb)?;
    }
    Ok(Summary {
        samples: samples.len(),
        mixture,
        wells: wells
            .iter()
            .map(|w| WellJson {
                center: w.center,
                depth: w.depth,
                width: w.width,
            })
            .collect(),
        out: args.out.clone(),
        plot: args.plot.clone(),
        bic,
    })
}

/// Runs `autoscope fit-potential`: prints the JSON summary, or the error on stderr.
pub fn run(args: &Args) -> ExitCode {
    match execute(args) {
        Ok(summary) => match serde_json::to_string_pretty(&summary) {
            Ok(json) => {
                println!("{json}");
                ExitCode::SUCCESS
            }
            Err(e) => {
                eprintln!("error: {e}");
                ExitCode::from(3)
            }
        },
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::from(e.exit_code())
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Samples of a known mixture (Box-Muller on a seeded generator).
    fn mixture_samples(comps: &[(f64, [f64; 3], [f64; 3])], n: usize, seed: u64) -> String {
        let mut rng = Pcg64::seed_from_u64(seed);
        let mut normal = || {
            let u1 = 1.0 - uniform(&mut rng);
            let u2 = uniform(&mut rng);
            (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
        };
        let mut csv = String::from("t,x,y,d\n");
        let total: f64 = comps.iter().map(|c| c.0).sum();
        let mut t = 0.0;
        for (w, mean, sd) in comps {
            let count = (n as f64 * w / total).round() as usize;
            for _ in 0..count {
                let p: Vec<f64> = (0..3).map(|k| mean[k] + sd[k] * normal()).collect();
                csv.push_str(&format!("{t:.3},{:.3},{:.3},{:.3}\n", p[0], p[1], p[2]));
                t += 1.0 / 30.0;
            }
        }
        csv
    }

    const KNOWN: [(f64, [f64; 3], [f64; 3]); 3] = [
        (0.5, [480.0, 540.0, 48.0], [40.0, 50.0, 3.0]),
        (0.3, [250.0, 300.0, 30.0], [30.0, 25.0, 2.0]),
        (0.2, [700.0, 800.0, 70.0], [35.0, 40.0, 4.0]),
    ];

    #[test]
    fn recovers_a_known_mixture() {
        let data = parse_csv(&mixture_samples(&KNOWN, 3000, 1)).unwrap();
        assert_eq!(data.len(), 3000);
        for seed in [0, 1, 2] {
            let m = fit_mixture(&data, 3, seed);
            assert!(m.converged);
            for (c, (w, mean, sd)) in m.components.iter().zip(KNOWN) {
                assert!((c.weight - w).abs() < 0.02, "{c:?}");
                for k in 0..3 {
                    // Standard error of the mean is sd / sqrt(n w) < 1.7 % of sd.
                    assert!(
                        (c.mean[k] - mean[k]).abs() < 0.1 * sd[k],
                        "{c:?} vs {mean:?}"
                    );
                    assert!(
                        (c.var[k].sqrt() / sd[k] - 1.0).abs() < 0.1,
                        "{c:?} vs {sd:?}"
                    );
                }
            }
            let wells = wells_of(&m);
            assert_eq!(wells[0].depth, 1.0);
            assert!((wells[2].depth - 0.4).abs() < 0.05);
        }
        // Deterministic for a seed.
        assert_eq!(fit_mixture(&data, 3, 7), fit_mixture(&data, 3, 7));
    }

    #[test]
    fn single_well_and_degenerate_data() {
        let data = vec![[10.0, 20.0, 5.0]; 50];
        let m = fit_mixture(&data, 2, 0);
        let wells = wells_of(&m);
        Potential::<MAX_WELLS>::new(&wells).unwrap();
        for w in &wells {
            assert_eq!(w.center, [10.0, 20.0, 5.0]);
            assert_eq!(w.width, [MIN_WIDTH; 3]);
        }
        let one = fit_mixture(
            &parse_csv(&mixture_samples(&KNOWN[..1], 500, 3)).unwrap(),
            1,
            0,
        );
        assert_eq!(one.components.len(), 1);
        assert!((one.components[0].weight - 1.0).abs() < 1e-12);
    }

    #[test]
    fn csv_errors_name_line_and_reason() {
        let err = |s: &str| parse_csv(s).unwrap_err().to_string();
        assert_eq!(
            err("t,x,y\n0,1,2\n"),
            "line 1: header `t,x,y` lacks the column `d` (expected t,x,y,d)"
        );
        assert_eq!(
            err("t,x,y,d\n0,1,2,3\n\n0.1,1,2\n"),
            "line 4: expected 4 fields, found 3"
        );
        assert_eq!(
            err("# recorded\nt,x,y,d\n0,1,2,3\n0.1,1,abc,3\n"),
            "line 4: y = `abc` is not a number"
        );
        assert_eq!(
            err("t,x,y,d\n0,NaN,2,3\n"),
            "line 2: x = `NaN` is not finite"
        );
        assert_eq!(
            err(""),
            "line 1: empty file: expected a header line t,x,y,d"
        );
        assert!(err("t,x,x,y,d\n").contains("twice"));
        // Column order, extra columns, CRLF and a BOM are fine.
        let ok = parse_csv("\u{feff}d,t,y,x,activity\r\n3,0,2,1,0.9\r\n").unwrap();
        assert_eq!(ok, vec![[1.0, 2.0, 3.0]]);
    }

    #[test]
    fn writes_a_loadable_potential_and_a_plot() {
        let dir = std::env::temp_dir().join(format!("autoscope-fit-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let a = dir.join("a.csv");
        let b = dir.join("b.csv");
        std::fs::write(&a, mixture_samples(&KNOWN[..2], 1200, 5)).unwrap();
        std::fs::write(&b, mixture_samples(&KNOWN[2..], 400, 6)).unwrap();
        let args = Args {
            inputs: vec![a.clone(), b],
            wells: WellCount::Fixed(3),
            min_activity: 0.6,
            barrier: 16.0,
            stiffness: 0.2,
            basin: 0.0,
            fatigue: 1.5,
            recover: 8.0,
            unexpected_depth: 0.3,
            activity_lead: 1.0,
            expected_depth: 2.0,
            seed: 4,
            out: dir.join("potential.toml"),
            plot: Some(dir.join("plot.png")),
        };
        let summary = execute(&args).unwrap();
        assert_eq!(summary.samples, 1600);
        // Round trip: the firmware parser reads back exactly the wells fitted.
        let text = std::fs::read_to_string(&args.out).unwrap();
        let back = toml_config::parse_potential_file::<MAX_WELLS>(&text).unwrap();
        assert_eq!(back.wells.len(), 3);
        for (w, j) in back.wells.iter().zip(&summary.wells) {
            assert_eq!((w.center, w.depth, w.width), (j.center, j.depth, j.width));
        }
        assert!(back.explorer.is_some(), "the derived noise is written");
        // The samples have no activity column: the memory is written without an order.
        let memory = back.habituation.expect("the wells' memory is written");
        assert_eq!(memory.fatigue_s, 1.5);
        assert!(memory.next.iter().all(|r| r.iter().all(|&p| p == 0.0)));
        let plain = execute(&Args {
            fatigue: 0.0,
            ..args.clone()
        })
        .unwrap();
        assert_eq!(plain.wells.len(), 3);
        let text0 = std::fs::read_to_string(&args.out).unwrap();
        assert!(!text0.contains("[habituation]"), "--fatigue 0: no memory");
        let e = execute(&Args {
            recover: 0.0,
            ..args.clone()
        })
        .unwrap_err();
        assert!(e.to_string().contains("recover"), "{e}");
        toml_config::load_potential::<MAX_WELLS>(&text).unwrap();
        // `auto` picks the three components the samples were drawn from.
        let auto = execute(&Args {
            wells: WellCount::Auto,
            ..args.clone()
        })
        .unwrap();
        assert_eq!(auto.wells.len(), 3, "{:?}", auto.bic);
        // The plot decodes, with the wells' colours on it.
        let plot = crate::image_io::load_rgb(args.plot.as_ref().unwrap()).unwrap();
        assert!(plot.width >= 16 && plot.height >= 16);
        let red = plot
            .data
            .chunks_exact(3)
            .filter(|p| p == &[220, 40, 40])
            .count();
        assert!(red > 100, "{red} pixels of the first well's colour");
        // Bad input: exit code 2 with the file and line; unwritable output: 3.
        std::fs::write(&a, "t,x,y,d\n0,1,2,3\n1,2,3\n").unwrap();
        let e = execute(&args).unwrap_err();
        assert_eq!(e.exit_code(), 2);
        assert!(
            e.to_string()
                .ends_with("a.csv:line 3: expected 4 fields, found 3"),
            "{e}"
        );
        assert!(parse_wells("9").is_err());
        assert_eq!(parse_wells("AUTO"), Ok(WellCount::Auto));
        let e = execute(&Args {
            min_activity: 2.0,
            ..args.clone()
        })
        .unwrap_err();
        assert_eq!(e.to_string(), "--min-activity 2 is outside 0..=1");
        std::fs::write(&a, mixture_samples(&KNOWN, 300, 7)).unwrap();
        let e = execute(&Args {
            out: dir.join("no-such-dir").join("p.toml"),
            ..args.clone()
        })
        .unwrap_err();
        assert_eq!(e.exit_code(), 3);
        let e = execute(&Args {
            inputs: vec![dir.join("missing.csv")],
            ..args
        })
        .unwrap_err();
        assert_eq!(e.exit_code(), 2);
        std::fs::remove_dir_all(&dir).ok();
    }
}
