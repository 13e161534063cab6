//! `autoscope-hil`: the hardware-in-the-loop emulator's command line.
//!
//! * `autoscope-hil list`: the scenarios and the built-in surgeon profiles, one line each.
//! * `autoscope-hil run --scenario NAME [--seed N] [--seconds S] [--faults SPEC]
//!   [--controller attractor|teach|fixed|assistant] [--profile P] [--potential FILE]
//!   [--robot-watchdog on|off] [--faults-on-motion] [--pty] --json`: one closed-loop run,
//!   scores as JSON.
//! * `autoscope-hil demo [--seconds S] [--seed N] [--out DIR] [--profile P] [--potential F]`:
//!   the procedure with the learned potential, teach by showing and the fixed centre over pty
//!   serial ports, with PNG snapshots and plots.
//! * `autoscope-hil learn --profile P --seeds A..B [--seconds S] --out POTENTIAL.toml`: the
//!   emulated assistant's sessions fitted into a potential.
//! * `autoscope-hil compare --profile P [--potential F] --seeds A..B [--seconds S]
//!   [--controllers LIST] --json`: every controller on every seed, scored and paired.
//! * `autoscope-hil robot (--port PATH | --pty) [--defect NAME]`: the emulated robot on a
//!   serial port in real time.
//! * `autoscope-hil conformance --robot-port PATH [--json]`: checks a robot or bridge on a
//!   serial port against the robot's obligations of docs/protocol.md.
//!
//! Exit codes: 0 success (conformance: every obligation met); 1 conformance: an obligation
//! failed; 2 bad arguments or configuration, or a run that could not complete; 3 a serial port
//! could not be opened or failed.

use std::path::PathBuf;
use std::process::ExitCode;

use clap::{Parser, Subcommand, ValueEnum};

use autoscope_hil::HilError;
use autoscope_hil::link::Transport;
use autoscope_hil::plot;
use autoscope_hil::profile::Profile;
use autoscope_hil::scenario::{self, ControllerKind, Progress, RunOutput, ScenarioConfig};
use autoscope_hil::surgeon::ScenarioKind;
use autoscope_host::potential_model::Derivation;

mod cli;
use cli::*;

/// The controller under test: the firmware controller in the configuration's mode
/// (attractor, or the fixed-target baseline).
fn make_controller(
    cfg: &ScenarioConfig,
    record: Option<(&std::path::Path, bool)>,
) -> Result<Box<dyn scenario::ControllerUnderTest>, HilError> {
    let (path, overwrite) = record.map_or((None, false), |(p, f)| (Some(p), f));
    autoscope_hil::controller::for_scenario_recorded(cfg, path, overwrite)
}

/// Sets the profile (a built-in name or a file) and the potential file of `cfg`, checked.
fn with_profile_and_potential(
    mut cfg: ScenarioConfig,
    profile: Option<&str>,
    potential: Option<&std::path::Path>,
) -> Result<ScenarioConfig, HilError> {
    if let Some(p) = profile {
        let named = Profile::named_or_file(p)
            .map_err(|e| HilError::invalid("--profile", p, format!("a profile ({e})")))?;
        cfg.profile = Some(named);
    }
    if let Some(p) = potential {
        let text = std::fs::read_to_string(p).map_err(|e| HilError::file("read", p, e))?;
        cfg.potential = Some(text);
    }
    cfg.check().map_err(|e| match potential {
        Some(p) => HilError::invalid("--potential", p.display(), e.to_string()),
        None => e.into(),
    })?;
    Ok(cfg)
}

fn fail(msg: impl std::fmt::Display) -> ExitCode {
    eprintln!("autoscope-hil: {msg}");
    ExitCode::from(2)
}

/// Prints `value` as one line of JSON; the exit code of a failure when it cannot be.
fn print_json(value: &impl serde::Serialize) -> Result<(), ExitCode> {
    let line = serde_json::to_string(value).map_err(fail)?;
    println!("{line}");
    Ok(())
}

fn config(
    scenario: &str,
    seed: u64,
    seconds: Option<f64>,
    faults: Option<&str>,
    controller: ControllerKind,
) -> Result<ScenarioConfig, HilError> {
    let kind = ScenarioKind::from_name(scenario).ok_or_else(|| {
        let names: Vec<_> = ScenarioKind::ALL.iter().map(|k| k.name()).collect();
        HilError::invalid(
            "--scenario",
            scenario,
            format!("a known scenario ({})", names.join(", ")),
        )
    })?;
    let mut cfg = ScenarioConfig::new(kind, seed);
    if let Some(s) = seconds {
        if !(s > 0.0 && s <= 3600.0) {
            return Err(HilError::invalid("--seconds", s, "a time within (0, 3600]"));
        }
        cfg.seconds = s;
    }
    if let Some(f) = faults {
        cfg = cfg
            .with_faults(f)
            .map_err(|e| HilError::invalid("--faults", f, e.to_string()))?;
    }
    cfg.controller = controller;
    Ok(cfg)
}

fn run_one(
    cfg: &ScenarioConfig,
    progress: Option<&mut dyn FnMut(&Progress)>,
    record: Option<(&std::path::Path, bool)>,
) -> Result<RunOutput, HilError> {
    let mut c = make_controller(cfg, record)?;
    Ok(scenario::run(cfg, c.as_mut(), progress)?)
}

fn main() -> ExitCode {
    let cli = match Cli::try_parse() {
        Ok(c) => c,
        Err(e) => {
            let _ = e.print();
            return match e.kind() {
                clap::error::ErrorKind::DisplayHelp | clap::error::ErrorKind::DisplayVersion => {
                    ExitCode::SUCCESS
                }
                _ => ExitCode::from(2),
            };
        }
    };
    match cli.command {
        Cmd::List => {
            for k in ScenarioKind::ALL {
                println!("{:<11} {}", k.name(), k.description());
            }
            println!("\nsurgeon profiles (--profile NAME, or a TOML file):");
            for (name, _) in autoscope_hil::profile::BUILTIN {
                if let Some(p) = Profile::builtin(name) {
                    let phases: Vec<String> = p
                        .phases
                        .iter()
                        .map(|ph| {
                            format!(
                                "{} {:.0}s at ({:.2}, {:.2}) {:.0} mm",
                                ph.name, ph.seconds, ph.view[0], ph.view[1], ph.depth_mm
                            )
                        })
                        .collect();
                    println!("{name:<11} {}", phases.join("; "));
                }
            }
            ExitCode::SUCCESS
        }
        Cmd::Run {
            scenario,
            seed,
            seconds,
            faults,
            view,
            robot_watchdog,
            faults_on_motion,
            pty,
            marker_gloss,
            calibration,
            json,
            trace,
            record,
            force,
        } => {
            let cfg = config(
                &scenario,
                seed,
                seconds,
                faults.as_deref(),
                view.controller.into(),
            )
            .and_then(|c| {
                with_profile_and_potential(c, view.profile.as_deref(), view.potential.as_deref())
            });
            let mut cfg = match cfg {
                Ok(c) => c,
                Err(e) => return fail(e),
            };
            if pty {
                cfg.transport = Transport::Pty;
            }
            cfg.robot.watchdog = robot_watchdog == OnOff::On;
            cfg.faults_on_motion = faults_on_motion;
            cfg.camera.marker_gloss = marker_gloss;
            if let Some(path) = &calibration {
                match autoscope_hil::lens::load_onto(&cfg.camera, path) {
                    Ok(c) => cfg.camera = c,
                    Err(e) => return fail(e),
                }
            }
            let out = match run_one(&cfg, None, record.as_deref().map(|p| (p, force))) {
                Ok(o) => o,
                Err(e) => return fail(e),
            };
            if let Some(p) = trace
                && let Err(e) = plot::write_trace_csv(&p, &out.trace)
            {
                return fail(format!("{}: {e}", p.display()));
            }
            if json {
                if let Err(code) = print_json(&out.metrics) {
                    return code;
                }
            } else {
                print_metrics(&[&out]);
                let console_timeout_ms = cfg.console_timeout_us as f64 / 1e3;
                for f in scenario::check(cfg.kind, &out.metrics, console_timeout_ms) {
                    println!("threshold missed: {f}");
                }
            }
            ExitCode::SUCCESS
        }
        Cmd::Demo {
            seconds,
            seed,
            out,
            profile,
            potential,
        } => demo(seconds, seed, &out, &profile, potential.as_deref()),
        Cmd::Learn {
            profile,
            seeds,
            seconds,
            out,
            views,
            threads,
            barrier,
            stiffness,
            basin,
            fatigue,
            recover,
            unexpected_depth,
            activity_lead,
            expected_depth,
        } => {
            let d = Derivation {
                barrier,
                stiffness,
                basin,
                fatigue_s: fatigue,
                recover_s: recover,
                unexpected_depth,
                activity_lead_s: activity_lead,
                expected_depth,
                ..Derivation::default()
            };
            learn(
                &profile,
                &seeds,
                seconds,
                &out,
                views.as_deref(),
                threads,
                &d,
            )
        }
        Cmd::Compare {
            scenario,
            profile,
            potential,
            seeds,
            seconds,
            controllers,
            threads,
            json,
        } => compare_cmd(
            &scenario,
            profile.as_deref(),
            potential.as_deref(),
            &seeds,
            seconds,
            &controllers,
            threads,
            json,
        ),
        Cmd::Robot { link, defect } => robot(&link, defect),
        Cmd::Serve {
            scenario,
            seed,
            ports_dir,
            stream_to,
            view,
            seconds,
        } => serve(&scenario, seed, ports_dir, stream_to, &view, seconds),
        Cmd::RenderVideo {
            scenario,
            seed,
            seconds,
            fps,
            calibration,
            lossless,
            crf,
            out,
            truth,
        } => {
            let encoding = if lossless {
                autoscope_host::video::Encoding::Lossless
            } else {
                autoscope_host::video::Encoding::H264 { crf: crf.min(51) }
            };
            let made = config(
                &scenario,
                seed,
                Some(seconds),
                None,
                ControllerKind::Attractor,
            )
            .and_then(|cfg| {
                autoscope_hil::still_video::write_video(
                    cfg,
                    calibration.as_deref(),
                    fps,
                    &out,
                    &truth,
                    encoding,
                )
            });
            match made {
                Ok(n) => {
                    println!(
                        "wrote {n} frames to {} and {}",
                        out.display(),
                        truth.display()
                    );
                    ExitCode::SUCCESS
                }
                Err(e) => fail(e),
            }
        }
        Cmd::ScoreVideo {
            truth,
            cycles,
            tolerance_px,
        } => {
            let read =
                |p: &PathBuf| std::fs::read_to_string(p).map_err(|e| HilError::file("read", p, e));
            let score = read(&truth).and_then(|t| {
                read(&cycles)
                    .and_then(|c| autoscope_hil::still_video::score_video(&t, &c, tolerance_px))
            });
            match score.map(|s| serde_json::json!(s).to_string()) {
                Ok(s) => {
                    println!("{s}");
                    ExitCode::SUCCESS
                }
                Err(e) => fail(e),
            }
        }
        Cmd::Conformance {
            robot_port,
            baud,
            json,
        } => conformance(&robot_port, baud, json),
        Cmd::BenchCycle {
            frames,
            seed,
            json,
            calibration,
        } => {
            if !(1..=100_000).contains(&frames) {
                return fail(format!("--frames {frames}: must be within 1..=100000"));
            }
            eprintln!(
                "rendering {} frames of 960x1080 per eye...",
                autoscope_hil::bench::DISTINCT_FRAMES
            );
            let mut cfg = autoscope_hil::bench::bench_config(seed);
            if let Some(path) = &calibration {
                match autoscope_hil::lens::load_onto(&cfg.camera, path) {
                    Ok(c) => cfg.camera = c,
                    Err(e) => return fail(e),
                }
            }
            let (mut rendered, visible): (Vec<_>, Vec<_>) =
                autoscope_hil::bench::render_frames(&cfg)
                    .into_iter()
                    .unzip();
            let r = match autoscope_hil::bench::run(&cfg, &mut rendered, &visible, frames) {
                Ok(r) => r,
                Err(e) => return fail(e),
            };
            if json {
                if let Err(code) = print_json(&r) {
                    return code;
                }
            } else {
                println!(
                    "{} cycles at {}x{} per eye: median {:.2} ms, p99 {:.2} ms, max {:.2} ms",
                    r.frames, r.eye_width, r.eye_height, r.median_ms, r.p99_ms, r.max_ms
                );
            }
            ExitCode::SUCCESS
        }
    }
}
