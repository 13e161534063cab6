//! Problem II end to end: recorded sessions of the emulated camera assistant become a learned
//! potential (`learn`), and every controller is scored on the same seeds against the surgeon's
//! hidden discomfort (`compare`), with paired statistics over the seeds.

use std::sync::Mutex;
use std::sync::atomic::{AtomicUsize, Ordering};

use autoscope_firmware::attractor::toml_config;
use autoscope_host::potential_model::{self, BicRow, Derivation};
use serde::Serialize;

use crate::HilError;
use crate::profile::Profile;
use crate::scenario::{self, ControllerKind, RunOutput, ScenarioConfig, TraceRow, round4};
use crate::surgeon::ScenarioKind;

/// Runs `cfgs` on `threads` threads (each run renders on one), in any order; results in the
/// order of `cfgs`. `progress(done, total, cfg)` is called as each run ends.
pub fn run_many(
    cfgs: &[ScenarioConfig],
    threads: usize,
    progress: &(dyn Fn(usize, usize, &ScenarioConfig) + Sync),
) -> Vec<Result<RunOutput, HilError>> {
    let next = AtomicUsize::new(0);
    let done = AtomicUsize::new(0);
    let results: Mutex<Vec<Option<Result<RunOutput, HilError>>>> =
        Mutex::new((0..cfgs.len()).map(|_| None).collect());
    std::thread::scope(|s| {
        for _ in 0..threads.clamp(1, cfgs.len().max(1)) {
            s.spawn(|| {
                loop {
                    let i = next.fetch_add(1, Ordering::Relaxed);
                    let Some(cfg) = cfgs.get(i) else { break };
                    let mut cfg = cfg.clone();
                    cfg.render_threads = 1;
                    let r = crate::controller::for_scenario(&cfg)
                        .map_err(|e| HilError::controller("configure", e))
                        .and_then(|mut c| Ok(scenario::run(&cfg, c.as_mut(), None)?))
                        .map_err(|e| HilError::StudyRun {
                            controller: cfg.controller.name(),
                            seed: cfg.seed,
                            error: Box::new(e),
                        });
                    if let Ok(mut slots) = results.lock()
                        && let Some(slot) = slots.get_mut(i)
                    {
                        *slot = Some(r);
                    }
                    let n = done.fetch_add(1, Ordering::Relaxed) + 1;
                    progress(n, cfgs.len(), &cfg);
                }
            });
        }
    });
    results
        .into_inner()
        .unwrap_or_default()
        .into_iter()
        .zip(cfgs)
        .map(|(r, cfg)| {
            r.unwrap_or_else(|| {
                Err(HilError::StudyRun {
                    controller: cfg.controller.name(),
                    seed: cfg.seed,
                    error: Box::new(HilError::controller("run", "its thread ended early")),
                })
            })
        })
        .collect()
}

/// A progress bar on stderr for `total` runs (`indicatif`: drawn only on a terminal).
pub fn progress_bar(label: &str, total: usize) -> impl Fn(usize, usize, &ScenarioConfig) + Sync {
    let style = indicatif::ProgressStyle::with_template(
        "{prefix} [{bar:30}] {pos}/{len} runs ({msg}) {elapsed}",
    )
    .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar())
    .progress_chars("#>.");
    let bar = indicatif::ProgressBar::new(total as u64)
        .with_style(style)
        .with_prefix(label.to_string());
    move |done, total, cfg| {
        bar.set_position(done as u64);
        bar.set_message(format!("last: {} seed {}", cfg.controller.name(), cfg.seed));
        if done == total {
            bar.finish();
        }
    }
}

/// Seeds `A..B` (inclusive), e.g. `1..10`, or one seed.
pub fn parse_seeds(s: &str) -> Result<Vec<u64>, HilError> {
    let bad = || HilError::invalid("--seeds", s, "seeds as A..B (inclusive) or N");
    let (a, b) = match s.split_once("..") {
        Some((a, b)) => (
            a.trim().parse::<u64>().map_err(|_| bad())?,
            b.trim().parse::<u64>().map_err(|_| bad())?,
        ),
        None => {
            let n = s.trim().parse::<u64>().map_err(|_| bad())?;
            (n, n)
        }
    };
    if b < a || b - a >= 1000 {
        return Err(HilError::invalid(
            "--seeds",
            s,
            "A <= B and at most 1000 seeds",
        ));
    }
    Ok((a..=b).collect())
}

/// The views a run's controller measured: `(t s, x, y, d, activity)` of every frame with a
/// reported tip and activity (the input `fit-potential` documents).
pub fn views_of(trace: &[TraceRow]) -> Vec<[f64; 5]> {
    trace
        .iter()
        .filter_map(|r| {
            let tip = r.tip?;
            let a = r.activity?;
            Some([r.t_us as f64 / 1e6, tip[0], tip[1], tip[2], a])
        })
        .collect()
}

pub use autoscope_host::export_views::write_views_csv;

/// Samples of at least this activity are the good views a potential is fitted to.
pub const GOOD_VIEW_ACTIVITY: f64 = 0.6;
/// Every this many frames one sample (consecutive frames barely differ).
pub const SAMPLE_EVERY: usize = 3;

/// What `learn` produced.
#[derive(Debug, Clone, Serialize)]
pub struct LearnSummary {
    /// Profile name.
    pub profile: String,
    /// Seeds of the assistant's sessions.
    pub seeds: Vec<u64>,
    /// Length of each session, s.
    pub seconds: f64,
    /// Views recorded.
    pub views: usize,
    /// Samples fitted (good views, every third frame).
    pub samples: usize,
    /// Every number of wells tried and its BIC.
    pub bic: Vec<BicRow>,
    /// The wells: centre, depth, width.
    pub wells: Vec<([f32; 3], f32, [f32; 3])>,
    /// Explorer: dt, steps per frame, sigma.
    pub explorer: (f32, u32, [f32; 3]),
    /// The assistant's sessions' mean discomfort.
    pub assistant_discomfort_mean: f64,
}

/// Runs the assistant on every seed, fits and derives the potential; returns its file text and
/// a summary.
pub fn learn(
    profile: &Profile,
    seeds: &[u64],
    seconds: f64,
    threads: usize,
    derivation: &Derivation,
) -> Result<(String, LearnSummary, Vec<[f64; 5]>), HilError> {
    derivation
        .validate()
        .map_err(|e| HilError::invalid("derivation", &e, "constants within their ranges"))?;
    let cfgs: Vec<ScenarioConfig> = seeds
        .iter()
        .map(|&seed| {
            let mut c = ScenarioConfig::new(ScenarioKind::Procedure, seed);
            c.seconds = seconds;
            c.profile = Some(profile.clone());
            c.controller = ControllerKind::Assistant;
            c
        })
        .collect();
    let bar = progress_bar("learn", cfgs.len());
    let runs = run_many(&cfgs, threads, &bar);
    let mut views = Vec::new();
    let mut discomfort = Vec::new();
    for r in runs {
        let r = r?;
        discomfort.push(r.metrics.discomfort_mean.unwrap_or(1.0));
        views.extend(views_of(&r.trace));
    }
    let samples: Vec<[f64; 3]> = views
        .iter()
        .filter(|v| v[4] >= GOOD_VIEW_ACTIVITY)
        .step_by(SAMPLE_EVERY)
        .map(|v| [v[1], v[2], v[3]])
        .collect();
    if samples.len() < 50 {
        return Err(HilError::invalid(
            "good views recorded",
            samples.len(),
            "at least 50 to fit a potential",
        ));
    }
    let (mixture, bic) =
        potential_model::select_mixture(&samples, autoscope_firmware::attractor::MAX_WELLS, 1);
    let (wells, explorer) = potential_model::derive(&mixture, derivation)
        .map_err(|e| HilError::controller("derive the potential", e))?;
    let mut text = format!(
        "# Attractor potential learned by `autoscope-hil learn` for profile {} from {} \
         assistant sessions\n# of {seconds} s (seeds {}..{}): {} good views, {} wells by BIC.\n",
        profile.name,
        seeds.len(),
        seeds.first().copied().unwrap_or(0),
        seeds.last().copied().unwrap_or(0),
        samples.len(),
        wells.len()
    );
    // The sessions' views in order (time restarts with each session) give the wells' order.
    let mut sessions: Vec<Vec<([f64; 3], f64)>> = Vec::new();
    let mut last_t = f64::INFINITY;
    for v in &views {
        if v[0] < last_t || sessions.is_empty() {
            sessions.push(Vec::new());
        }
        last_t = v[0];
        if let Some(s) = sessions.last_mut() {
            s.push(([v[1], v[2], v[3]], v[4]));
        }
    }
    let next = potential_model::transitions(&sessions, &wells, GOOD_VIEW_ACTIVITY);
    text.push_str(&toml_config::write_potential_file(
        &wells,
        Some(&explorer),
        derivation
            .habituation(GOOD_VIEW_ACTIVITY, next, &wells, explorer.dt)
            .as_ref(),
    ));
    let summary = LearnSummary {
        profile: profile.name.clone(),
        seeds: seeds.to_vec(),
        seconds,
        views: views.len(),
        samples: samples.len(),
        bic,
        wells: wells.iter().map(|w| (w.center, w.depth, w.width)).collect(),
        explorer: (explorer.dt, explorer.steps_per_frame, explorer.sigma),
        assistant_discomfort_mean: mean(&discomfort),
    };
    Ok((text, summary, views))
}

fn mean(v: &[f64]) -> f64 {
    if v.is_empty() {
        0.0
    } else {
        v.iter().sum::<f64>() / v.len() as f64
    }
}

/// Mean and the half-width of its 95 % interval (Student's t over the seeds).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct MeanCi {
    /// Mean over the seeds.
    pub mean: f64,
    /// Half-width of the 95 % confidence interval of the mean.
    pub ci95: f64,
}

/// Two-sided 95 % quantile of Student's t with `df` degrees of freedom.
fn t95(df: usize) -> f64 {
    const T: [f64; 30] = [
        12.706, 4.303, 3.182, 2.776, 2.571, 2.447, 2.365, 2.306, 2.262, 2.228, 2.201, 2.179, 2.160,
        2.145, 2.131, 2.120, 2.110, 2.101, 2.093, 2.086, 2.080, 2.074, 2.069, 2.064, 2.060, 2.056,
        2.052, 2.048, 2.045, 2.042,
    ];
    match df {
        0 => f64::INFINITY,
        d if d <= 30 => T[d - 1],
        d if d <= 60 => 2.00 + 0.042 * (60 - d) as f64 / 30.0,
        _ => 1.96,
    }
}

impl MeanCi {
    /// Of `v` (an empty sample has no mean and no interval, one value no interval: both are
    /// written as null).
    pub fn of(v: &[f64]) -> Self {
        let n = v.len();
        let m = if n == 0 { f64::NAN } else { mean(v) };
        let ci = if n < 2 {
            f64::NAN
        } else {
            let var = v.iter().map(|x| (x - m).powi(2)).sum::<f64>() / (n - 1) as f64;
            t95(n - 1) * (var / n as f64).sqrt()
        };
        Self {
            mean: round4(m),
            ci95: round4(ci),
        }
    }
}

/// One controller's scores over the seeds.
#[derive(Debug, Clone, Serialize)]
pub struct ControllerScores {
    /// Discomfort.
    pub discomfort_mean: MeanCi,
    /// Preferred views.
    pub preferred_view_pct: MeanCi,
    /// Tip in view.
    pub tip_in_view_pct: MeanCi,
    /// Camera moves.
    pub camera_moves: MeanCi,
    /// Adaptation time over the seeds where the view became preferred after a change.
    pub adapt_ms: MeanCi,
    /// Seeds after whose every phase change the view never became preferred.
    pub adapt_never: usize,
    /// Activity.
    pub activity_mean: MeanCi,
    /// Sum over the seeds.
    pub unsafe_commands: u32,
    /// Sum over the seeds.
    pub limit_violations: u32,
}

/// Attractor minus another controller, seed by seed.
#[derive(Debug, Clone, Serialize)]
pub struct Paired {
    /// Mean of the per-seed differences of discomfort (negative: the attractor is better).
    pub discomfort_diff_mean: f64,
    /// Half-width of its 95 % interval.
    pub ci95: f64,
    /// Seeds on which the attractor's discomfort was lower.
    pub wins: usize,
    /// Seeds.
    pub n: usize,
}

/// The JSON of `compare`.
#[derive(Debug, Clone, Serialize)]
pub struct Comparison {
    /// Scenario.
    pub scenario: &'static str,
    /// Profile.
    pub profile: String,
    /// Seeds.
    pub seeds: Vec<u64>,
    /// Length of each run, s.
    pub seconds: f64,
    /// Whether the attractor ran a learned potential.
    pub potential: bool,
    /// Per controller.
    pub controllers: std::collections::BTreeMap<&'static str, ControllerScores>,
    /// `attractor_vs_teach`, `attractor_vs_fixed`, `attractor_vs_assistant` where both ran.
    pub paired: std::collections::BTreeMap<String, Paired>,
    /// Fraction of the gap between teach and the assistant the attractor closes:
    /// `(teach - attractor) / (teach - assistant)` of the mean discomforts (where all three
    /// ran).
    pub gap_closed: Option<f64>,
}

/// Runs every controller on every seed and scores them.
pub fn compare(
    base: &ScenarioConfig,
    seeds: &[u64],
    controllers: &[ControllerKind],
    threads: usize,
) -> Result<Comparison, HilError> {
    let mut cfgs = Vec::new();
    for &k in controllers {
        for &seed in seeds {
            let mut c = base.clone();
            c.seed = seed;
            c.controller = k;
            cfgs.push(c);
        }
    }
    let bar = progress_bar("compare", cfgs.len());
    let runs = run_many(&cfgs, threads, &bar);
    let mut by_kind: std::collections::BTreeMap<&'static str, Vec<scenario::Metrics>> =
        Default::default();
    for (c, r) in cfgs.iter().zip(runs) {
        let r = r?;
        by_kind
            .entry(c.controller.name())
            .or_default()
            .push(r.metrics);
    }
    let col = |ms: &[scenario::Metrics], f: fn(&scenario::Metrics) -> Option<f64>| {
        MeanCi::of(&ms.iter().filter_map(f).collect::<Vec<_>>())
    };
    let mut scores = std::collections::BTreeMap::new();
    for (&name, ms) in &by_kind {
        scores.insert(
            name,
            ControllerScores {
                discomfort_mean: col(ms, |m| m.discomfort_mean),
                preferred_view_pct: col(ms, |m| m.preferred_view_pct),
                tip_in_view_pct: col(ms, |m| Some(m.tip_in_view_pct)),
                camera_moves: col(ms, |m| Some(f64::from(m.camera_moves))),
                adapt_ms: col(ms, |m| m.adapt_ms),
                adapt_never: ms.iter().filter(|m| m.adapt_ms.is_none()).count(),
                activity_mean: col(ms, |m| m.activity_mean),
                unsafe_commands: ms.iter().map(|m| m.unsafe_commands).sum(),
                limit_violations: ms.iter().map(|m| m.limit_violations).sum(),
            },
        );
    }
    let mut paired = std::collections::BTreeMap::new();
    if let Some(att) = by_kind.get("attractor") {
        for other in ["teach", "fixed", "assistant"] {
            let Some(o) = by_kind.get(other) else {
                continue;
            };
            let diffs: Vec<f64> = att
                .iter()
                .zip(o)
                .filter_map(|(a, b)| Some(a.discomfort_mean? - b.discomfort_mean?))
                .collect();
            let mc = MeanCi::of(&diffs);
            paired.insert(
                format!("attractor_vs_{other}"),
                Paired {
                    discomfort_diff_mean: mc.mean,
                    ci95: mc.ci95,
                    wins: diffs.iter().filter(|&&d| d < 0.0).count(),
                    n: diffs.len(),
                },
            );
        }
    }
    let gap_closed = match (
        scores.get("attractor"),
        scores.get("teach"),
        scores.get("assistant"),
    ) {
        (Some(a), Some(t), Some(h)) if t.discomfort_mean.mean > h.discomfort_mean.mean => {
            Some(round4(
                (t.discomfort_mean.mean - a.discomfort_mean.mean)
                    / (t.discomfort_mean.mean - h.discomfort_mean.mean),
            ))
        }
        _ => None,
    };
    Ok(Comparison {
        scenario: base.kind.name(),
        profile: base
            .profile
            .as_ref()
            .map_or(String::new(), |p| p.name.clone()),
        seeds: seeds.to_vec(),
        seconds: base.seconds,
        potential: base.potential.is_some(),
        controllers: scores,
        paired,
        gap_closed,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn seeds_and_intervals() {
        assert_eq!(parse_seeds("3..5").unwrap(), vec![3, 4, 5]);
        assert_eq!(parse_seeds("7").unwrap(), vec![7]);
        assert!(parse_seeds("5..3").is_err());
        assert!(parse_seeds("a..b").is_err());
        let m = MeanCi::of(&[1.0, 2.0, 3.0, 4.0]);
        assert_eq!(m.mean, 2.5);
        // sd 1.291, se 0.6455, t(3) 3.182.
        assert!((m.ci95 - 2.054).abs() < 1e-3, "{m:?}");
        assert!(MeanCi::of(&[1.0]).ci95.is_nan());
        assert!(MeanCi::of(&[]).mean.is_nan());
    }
}
