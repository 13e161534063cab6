//! The demo: the procedure with the learned potential, teach by showing and the fixed centre
//! over pty serial ports, and the table of their metrics.

use super::*;

pub(crate) fn print_metrics(runs: &[&RunOutput]) {
    type Row = (&'static str, fn(&scenario::Metrics) -> String);
    let rows: [Row; 20] = [
        ("controller", |m| m.controller.to_string()),
        ("frames", |m| m.frames.to_string()),
        ("discomfort_mean", |m| {
            m.discomfort_mean.map_or("-".into(), |v| format!("{v:.3}"))
        }),
        ("preferred_view_pct", |m| {
            m.preferred_view_pct
                .map_or("-".into(), |v| format!("{v:.1}"))
        }),
        ("activity_mean", |m| {
            m.activity_mean.map_or("-".into(), |v| format!("{v:.3}"))
        }),
        ("adapt_ms", |m| {
            m.adapt_ms.map_or("-".into(), |v| format!("{v:.0}"))
        }),
        ("phase_changes", |m| m.phase_changes.to_string()),
        ("tip_in_view_pct", |m| format!("{:.2}", m.tip_in_view_pct)),
        ("tip_tracked_pct", |m| {
            m.tip_tracked_pct.map_or("-".into(), |v| format!("{v:.2}"))
        }),
        ("tip_precision_pct", |m| {
            m.tip_precision_pct
                .map_or("-".into(), |v| format!("{v:.2}"))
        }),
        ("tip_error_px p50/95", |m| {
            m.tip_error_px
                .map_or("-".into(), |e| format!("{:.1}/{:.1}", e.median, e.p95))
        }),
        ("tip_disparity_error_px p50/95", |m| {
            m.tip_disparity_error_px
                .map_or("-".into(), |e| format!("{:.1}/{:.1}", e.median, e.p95))
        }),
        ("centering_rms_px", |m| format!("{:.2}", m.centering_rms_px)),
        ("camera_moves", |m| m.camera_moves.to_string()),
        ("unsafe_commands", |m| m.unsafe_commands.to_string()),
        ("limit_violations", |m| m.limit_violations.to_string()),
        ("max_stop_latency_ms", |m| {
            format!("{:.2}", m.max_stop_latency_ms)
        }),
        ("deadline_misses", |m| m.deadline_misses.to_string()),
        ("recenter_ms", |m| {
            m.recenter_ms.map_or("-".into(), |r| format!("{r:.0}"))
        }),
        ("robot_nacks", |m| m.robot_nacks.to_string()),
    ];
    let width = rows.iter().map(|(name, _)| name.len()).max().unwrap_or(0);
    for (name, f) in rows {
        print!("{name:<width$}");
        for r in runs {
            print!(" {:>12}", f(&r.metrics));
        }
        println!();
    }
}

/// The potential the demo loads unless `--potential` is given: learned by
/// `autoscope-hil learn --profile surgeon-a --seeds 1..10 --seconds 100` (docs/attractor.md).
pub(crate) const DEMO_POTENTIAL: &str = include_str!("../../profiles/surgeon-a.potential.toml");

pub(crate) fn demo(
    seconds: f64,
    seed: u64,
    out: &std::path::Path,
    profile: &str,
    potential: Option<&std::path::Path>,
) -> ExitCode {
    if !(seconds > 0.0 && seconds <= 3600.0) {
        return fail(format!("--seconds {seconds}: must be within (0, 3600]"));
    }
    if let Err(e) = std::fs::create_dir_all(out) {
        return fail(format!("cannot create {}: {e}", out.display()));
    }
    let mut base = ScenarioConfig::new(ScenarioKind::Procedure, seed);
    base.seconds = seconds;
    base.potential = Some(DEMO_POTENTIAL.to_string());
    let base = match with_profile_and_potential(base, Some(profile), potential) {
        Ok(c) => c,
        Err(e) => return fail(e),
    };
    let wells: Vec<[f64; 2]> = base
        .potential
        .as_deref()
        .and_then(|t| {
            autoscope_firmware::attractor::toml_config::parse_potential_toml::<
                { autoscope_firmware::attractor::MAX_WELLS },
            >(t)
            .ok()
        })
        .map(|w| {
            w.iter()
                .map(|w| [f64::from(w.center[0]), f64::from(w.center[1])])
                .collect()
        })
        .unwrap_or_default();
    let mut results = Vec::new();
    for kind in [
        ControllerKind::Attractor,
        ControllerKind::Teach,
        ControllerKind::Fixed,
    ] {
        let mut cfg = base.clone();
        cfg.controller = kind;
        cfg.transport = Transport::Pty;
        let n = (seconds * cfg.frame_rate_hz) as u32;
        cfg.snapshot_frames = vec![n / 4, n / 2, 3 * n / 4];
        let style =
            indicatif::ProgressStyle::with_template("{prefix:<9} [{bar:30}] {msg} {elapsed}")
                .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar())
                .progress_chars("#>.");
        let progress = indicatif::ProgressBar::new((seconds * 1e6) as u64)
            .with_style(style)
            .with_prefix(kind.name());
        let mut bar = |p: &Progress| {
            if !p.frames.is_multiple_of(3) {
                return;
            }
            progress.set_length(p.total_us);
            progress.set_position(p.t_us);
            progress.set_message(format!(
                "{:5.1}s frame {:4} state {:<16} tip {} unsafe {}",
                p.t_us as f64 / 1e6,
                p.frames,
                p.state.map_or("-".to_string(), |s| format!("{s:?}")),
                if p.in_view { "in view " } else { "LOST    " },
                p.unsafe_commands
            ));
        };
        let r = match run_one(&cfg, Some(&mut bar), None) {
            Ok(r) => r,
            Err(e) => return fail(e),
        };
        progress.finish();
        for s in &r.snapshots {
            let p = out.join(format!("{}-frame{:04}.png", kind.name(), s.frame_id));
            if let Err(e) = plot::write_snapshot(&p, s) {
                return fail(format!("{}: {e}", p.display()));
            }
        }
        let p = out.join(format!("{}-plot.png", kind.name()));
        let shown: &[[f64; 2]] = if kind == ControllerKind::Attractor {
            &wells
        } else {
            &[]
        };
        if let Err(e) =
            plot::write_time_plot(&p, &r.trace, cfg.camera.width, cfg.camera.height, shown)
        {
            return fail(format!("{}: {e}", p.display()));
        }
        results.push(r);
    }
    println!(
        "scenario procedure, profile {}, seed {seed}, {seconds} s, links over pty serial ports; \
         the attractor runs the potential learned from the emulated assistant's sessions",
        base.profile.as_ref().map_or("-", |p| p.name.as_str())
    );
    let refs: Vec<&RunOutput> = results.iter().collect();
    print_metrics(&refs);
    println!("wrote snapshots and plots to {}", out.display());
    ExitCode::SUCCESS
}
