//! The study commands: learning a potential from the emulated assistant's sessions, and
//! every controller compared on every seed.

use super::*;

pub(crate) fn default_threads(threads: Option<usize>) -> Result<usize, HilError> {
    match threads {
        Some(n @ (0 | 65..)) => Err(HilError::invalid("--threads", n, "1..=64")),
        Some(n) => Ok(n),
        None => Ok(std::thread::available_parallelism().map_or(1, |n| n.get())),
    }
}

pub(crate) fn learn(
    profile: &str,
    seeds: &str,
    seconds: f64,
    out: &std::path::Path,
    views_out: Option<&std::path::Path>,
    threads: Option<usize>,
    derivation: &Derivation,
) -> ExitCode {
    let prep = || -> Result<_, HilError> {
        let profile = Profile::named_or_file(profile)
            .map_err(|e| HilError::invalid("--profile", profile, format!("a profile ({e})")))?;
        let seeds = autoscope_hil::study::parse_seeds(seeds)?;
        if !(10.0..=3600.0).contains(&seconds) {
            return Err(HilError::invalid("--seconds", seconds, "10..=3600"));
        }
        Ok((profile, seeds, default_threads(threads)?))
    };
    let (profile, seeds, threads) = match prep() {
        Ok(p) => p,
        Err(e) => return fail(e),
    };
    let (text, summary, views) =
        match autoscope_hil::study::learn(&profile, &seeds, seconds, threads, derivation) {
            Ok(r) => r,
            Err(e) => return fail(e),
        };
    if let Some(p) = views_out
        && let Err(e) = autoscope_hil::study::write_views_csv(p, &views)
    {
        eprintln!("autoscope-hil: cannot write {}: {e}", p.display());
        return ExitCode::from(3);
    }
    if let Err(e) = std::fs::write(out, text) {
        eprintln!("autoscope-hil: cannot write {}: {e}", out.display());
        return ExitCode::from(3);
    }
    if let Err(code) = print_json(&summary) {
        return code;
    }
    ExitCode::SUCCESS
}

#[allow(clippy::too_many_arguments)]
pub(crate) fn compare_cmd(
    scenario: &str,
    profile: Option<&str>,
    potential: Option<&std::path::Path>,
    seeds: &str,
    seconds: Option<f64>,
    controllers: &str,
    threads: Option<usize>,
    json: bool,
) -> ExitCode {
    let prep = || -> Result<_, HilError> {
        let base = config(scenario, 1, seconds, None, ControllerKind::Attractor)
            .and_then(|c| with_profile_and_potential(c, profile, potential))?;
        let seeds = autoscope_hil::study::parse_seeds(seeds)?;
        let kinds = controllers
            .split(',')
            .map(|n| {
                ControllerKind::from_name(n.trim()).ok_or_else(|| {
                    HilError::invalid("--controllers", n, "attractor, teach, fixed or assistant")
                })
            })
            .collect::<Result<Vec<_>, _>>()?;
        Ok((base, seeds, kinds, default_threads(threads)?))
    };
    let (base, seeds, kinds, threads) = match prep() {
        Ok(p) => p,
        Err(e) => return fail(e),
    };
    let c = match autoscope_hil::study::compare(&base, &seeds, &kinds, threads) {
        Ok(c) => c,
        Err(e) => return fail(e),
    };
    if json {
        if let Err(code) = print_json(&c) {
            return code;
        }
    } else {
        println!(
            "{} with {}, seeds {}..{}, {} s each{}",
            c.scenario,
            c.profile,
            seeds.first().copied().unwrap_or(0),
            seeds.last().copied().unwrap_or(0),
            c.seconds,
            if c.potential {
                ", learned potential"
            } else {
                ""
            }
        );
        println!(
            "{:<10} {:>16} {:>16} {:>12} {:>14} {:>7} {:>7}",
            "controller", "discomfort", "preferred %", "in view %", "adapt ms", "unsafe", "limits"
        );
        for (name, s) in &c.controllers {
            println!(
                "{name:<10} {:>8.4} ± {:<6.4} {:>7.2} ± {:<6.2} {:>12.2} {:>14.0} {:>7} {:>7}",
                s.discomfort_mean.mean,
                s.discomfort_mean.ci95,
                s.preferred_view_pct.mean,
                s.preferred_view_pct.ci95,
                s.tip_in_view_pct.mean,
                s.adapt_ms.mean,
                s.unsafe_commands,
                s.limit_violations
            );
        }
        for (name, p) in &c.paired {
            println!(
                "{name}: discomfort difference {:+.4} ± {:.4}, lower on {}/{} seeds",
                p.discomfort_diff_mean, p.ci95, p.wins, p.n
            );
        }
        if let Some(g) = c.gap_closed {
            println!(
                "gap between teach and the assistant closed: {:.0} %",
                100.0 * g
            );
        }
    }
    ExitCode::SUCCESS
}
