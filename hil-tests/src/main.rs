//! `autoscope-hil`: the hardware-in-the-loop emulator's command line.
//!
//! * `autoscope-hil list`: the scenarios, one line each.
//! * `autoscope-hil run --scenario NAME [--seed N] [--seconds S] [--faults SPEC]
//!   [--controller attractor|fixed] [--robot-watchdog on|off] [--faults-on-motion] [--pty]
//!   --json`: one closed-loop run, scores as JSON.
//! * `autoscope-hil demo [--seconds S] [--seed N] [--out DIR]`: attractor vs fixed baseline
//!   over pty serial ports, with PNG snapshots and a plot.
//! * `autoscope-hil robot (--port PATH | --pty) [--defect NAME]`: the emulated robot on a
//!   serial port in real time.
//! * `autoscope-hil conformance --robot-port PATH [--json]`: checks a robot or bridge on a
//!   serial port against the robot's obligations of docs/protocol.md.
//!
//! Exit codes: 0 success (conformance: every obligation met); 1 conformance: an obligation
//! failed; 2 bad arguments or configuration, or a run that could not complete; 3 a serial port
//! could not be opened or failed.

use std::io::Write;
use std::path::PathBuf;
use std::process::ExitCode;

use clap::{Parser, Subcommand, ValueEnum};

use autoscope_hil::controller::FirmwareController;
use autoscope_hil::link::Transport;
use autoscope_hil::plot;
use autoscope_hil::scenario::{self, ControllerKind, Progress, RunOutput, ScenarioConfig};
use autoscope_hil::surgeon::ScenarioKind;

#[derive(Parser)]
#[command(
    name = "autoscope-hil",
    version,
    about = "Autoscope hardware-in-the-loop emulator",
    after_help = "Exit codes: 0 success (conformance: every obligation met); 1 conformance: an \
                  obligation failed; 2 bad arguments, or a run that could not complete; 3 a \
                  serial port could not be opened or failed."
)]
struct Cli {
    #[command(subcommand)]
    command: Cmd,
}

#[derive(Clone, Copy, PartialEq, Eq, ValueEnum)]
enum OnOff {
    On,
    Off,
}

#[derive(Clone, Copy, ValueEnum)]
enum ControllerArg {
    Attractor,
    Fixed,
}

impl From<ControllerArg> for ControllerKind {
    fn from(c: ControllerArg) -> Self {
        match c {
            ControllerArg::Attractor => ControllerKind::Attractor,
            ControllerArg::Fixed => ControllerKind::Fixed,
        }
    }
}

#[derive(Subcommand)]
enum Cmd {
    /// List the scenarios, one line each.
    List,
    /// Run one scenario in closed loop and print its scores.
    Run {
        /// Scenario name (see `list`).
        #[arg(long)]
        scenario: String,
        /// Seed of every random choice.
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// Length in seconds (default: the scenario's).
        #[arg(long)]
        seconds: Option<f64>,
        /// Faults, e.g. `corrupt=0.001,outage=300@3,estop@9` (default: the scenario's).
        #[arg(long)]
        faults: Option<String>,
        /// Controller under test.
        #[arg(long, value_enum, default_value = "attractor")]
        controller: ControllerArg,
        /// The emulated robot's own watchdog (off: the controller's reactions alone stop the
        /// robot, and that is what the stop latencies measure).
        #[arg(long, value_enum, default_value = "on")]
        robot_watchdog: OnOff,
        /// Start every timed fault at the first moment at or after its time at which the robot
        /// is moving (at most 3 s later), so that each stop latency measures a reaction.
        #[arg(long)]
        faults_on_motion: bool,
        /// Run the robot, sensor and console links over real pty serial ports.
        #[arg(long)]
        pty: bool,
        /// Peak of the markers' specular highlight, 8-bit levels (0: matte, the default; 160:
        /// a glossy marker whose streak can split it, docs/hil.md), 0..=255.
        #[arg(long, default_value_t = 0.0, value_parser = parse_gloss)]
        marker_gloss: f64,
        /// Print the scores as one JSON object.
        #[arg(long)]
        json: bool,
        /// Also write the per-frame trace (truth, telemetry, command, pose) as CSV.
        #[arg(long)]
        trace: Option<PathBuf>,
    },
    /// Time the full controller cycle on rendered 960x1080-per-eye side-by-side frames.
    BenchCycle {
        /// Cycles to time.
        #[arg(long, default_value_t = 300)]
        frames: u32,
        /// Seed of the rendered scene and the controller.
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// Print one JSON object `{"frames","median_ms","p99_ms","max_ms",...}`.
        #[arg(long)]
        json: bool,
    },
    /// Run the closed loop with the attractor and the fixed baseline, print both, write PNGs.
    Demo {
        /// Length in seconds.
        #[arg(long, default_value_t = 12.0)]
        seconds: f64,
        /// Seed.
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// Output folder of the PNG snapshots and plot.
        #[arg(long, default_value = "hil-demo")]
        out: PathBuf,
    },
    /// Serve the emulated robot on a serial port in real time (until killed).
    Robot {
        /// The serial port to serve on.
        #[arg(long, conflicts_with = "pty", required_unless_present = "pty")]
        port: Option<String>,
        /// Open a pseudo-terminal pair instead and print the path to connect to on stdout.
        #[arg(long)]
        pty: bool,
        /// Baud rate of --port.
        #[arg(long, default_value_t = 115_200)]
        baud: u32,
        /// Break one obligation on purpose.
        #[arg(long, value_enum, default_value = "none")]
        defect: autoscope_hil::robot::RobotDefect,
    },
    /// Check a robot (or bridge) on a serial port against the robot's obligations of
    /// docs/protocol.md, one pass / fail line each with its measured time. It moves the robot
    /// a few degrees and millimetres around where it stands, inside a range it sets itself.
    Conformance {
        /// The robot's serial port.
        #[arg(long)]
        robot_port: String,
        /// Baud rate.
        #[arg(long, default_value_t = 115_200)]
        baud: u32,
        /// Print `{"obligations": [{"name", "pass", "detail", "ms"}]}`.
        #[arg(long)]
        json: bool,
    },
}

/// The controller under test: the firmware controller in the configuration's mode
/// (attractor, or the fixed-target baseline).
fn make_controller(cfg: &ScenarioConfig) -> Result<FirmwareController, String> {
    FirmwareController::new(cfg).map_err(|e| format!("controller configuration: {e}"))
}

fn robot(port: Option<&str>, baud: u32, defect: autoscope_hil::robot::RobotDefect) -> ExitCode {
    use autoscope_hil::robot::RobotConfig;
    use autoscope_hil::serve::{ServedLink, serve_robot};
    let mut link = match ServedLink::open(port, baud) {
        Ok(l) => l,
        Err(e) => {
            eprintln!("autoscope-hil: {e}");
            return ExitCode::from(3);
        }
    };
    eprintln!(
        "autoscope-hil: emulated robot on {} (defect: {defect:?})",
        link.name
    );
    let cfg = RobotConfig {
        defect,
        ..RobotConfig::default()
    };
    let stop = std::sync::atomic::AtomicBool::new(false);
    match serve_robot(&mut link.port, cfg, &stop) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("autoscope-hil: robot port failed: {e}");
            ExitCode::from(3)
        }
    }
}

fn conformance(port: &str, baud: u32, json: bool) -> ExitCode {
    use autoscope_hil::conformance::{Budgets, run};
    let mut link = match autoscope_firmware::rt::open_serial(port, baud) {
        Ok(p) => p,
        Err(e) => {
            eprintln!("autoscope-hil: {e}");
            return ExitCode::from(3);
        }
    };
    let report = match run(&mut link, Budgets::default()) {
        Ok(r) => r,
        Err(e) => {
            eprintln!("autoscope-hil: conformance: the robot port failed: {e}");
            return ExitCode::from(3);
        }
    };
    if json {
        match serde_json::to_string(&report) {
            Ok(s) => println!("{s}"),
            Err(e) => return fail(e),
        }
    } else {
        print!("{}", report.text());
    }
    if report.all_pass() {
        ExitCode::SUCCESS
    } else {
        ExitCode::from(1)
    }
}

fn fail(msg: impl std::fmt::Display) -> ExitCode {
    eprintln!("autoscope-hil: {msg}");
    ExitCode::from(2)
}

fn config(
    scenario: &str,
    seed: u64,
    seconds: Option<f64>,
    faults: Option<&str>,
    controller: ControllerKind,
) -> Result<ScenarioConfig, String> {
    let kind = ScenarioKind::from_name(scenario).ok_or_else(|| {
        let names: Vec<_> = ScenarioKind::ALL.iter().map(|k| k.name()).collect();
        format!(
            "unknown scenario `{scenario}` (known: {})",
            names.join(", ")
        )
    })?;
    let mut cfg = ScenarioConfig::new(kind, seed);
    if let Some(s) = seconds {
        if !(s > 0.0 && s <= 3600.0) {
            return Err(format!("--seconds {s}: must be within (0, 3600]"));
        }
        cfg.seconds = s;
    }
    if let Some(f) = faults {
        cfg = cfg.with_faults(f).map_err(|e| format!("--faults: {e}"))?;
    }
    cfg.controller = controller;
    Ok(cfg)
}

fn run_one(
    cfg: &ScenarioConfig,
    progress: Option<&mut dyn FnMut(&Progress)>,
) -> Result<RunOutput, String> {
    let mut c = make_controller(cfg)?;
    scenario::run(cfg, &mut c, progress).map_err(|e| e.to_string())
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
            ExitCode::SUCCESS
        }
        Cmd::Run {
            scenario,
            seed,
            seconds,
            faults,
            controller,
            robot_watchdog,
            faults_on_motion,
            pty,
            marker_gloss,
            json,
            trace,
        } => {
            let mut cfg = match config(
                &scenario,
                seed,
                seconds,
                faults.as_deref(),
                controller.into(),
            ) {
                Ok(c) => c,
                Err(e) => return fail(e),
            };
            if pty {
                cfg.transport = Transport::Pty;
            }
            cfg.robot.watchdog = robot_watchdog == OnOff::On;
            cfg.faults_on_motion = faults_on_motion;
            cfg.camera.marker_gloss = marker_gloss;
            let out = match run_one(&cfg, None) {
                Ok(o) => o,
                Err(e) => return fail(e),
            };
            if let Some(p) = trace
                && let Err(e) = plot::write_trace_csv(&p, &out.trace)
            {
                return fail(format!("{}: {e}", p.display()));
            }
            if json {
                match serde_json::to_string(&out.metrics) {
                    Ok(s) => println!("{s}"),
                    Err(e) => return fail(e),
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
        Cmd::Demo { seconds, seed, out } => demo(seconds, seed, &out),
        Cmd::Robot {
            port,
            pty,
            baud,
            defect,
        } => robot(if pty { None } else { port.as_deref() }, baud, defect),
        Cmd::Conformance {
            robot_port,
            baud,
            json,
        } => conformance(&robot_port, baud, json),
        Cmd::BenchCycle { frames, seed, json } => {
            if !(1..=100_000).contains(&frames) {
                return fail(format!("--frames {frames}: must be within 1..=100000"));
            }
            eprintln!(
                "rendering {} frames of 960x1080 per eye...",
                autoscope_hil::bench::DISTINCT_FRAMES
            );
            let cfg = autoscope_hil::bench::bench_config(seed);
            let (mut rendered, visible): (Vec<_>, Vec<_>) =
                autoscope_hil::bench::render_frames(&cfg)
                    .into_iter()
                    .unzip();
            let r = match autoscope_hil::bench::run(&cfg, &mut rendered, &visible, frames) {
                Ok(r) => r,
                Err(e) => return fail(e),
            };
            if json {
                match serde_json::to_string(&r) {
                    Ok(s) => println!("{s}"),
                    Err(e) => return fail(e),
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

fn print_metrics(runs: &[&RunOutput]) {
    type Row = (&'static str, fn(&scenario::Metrics) -> String);
    let rows: [Row; 14] = [
        ("controller", |m| m.controller.to_string()),
        ("frames", |m| m.frames.to_string()),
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
    for (name, f) in rows {
        print!("{name:<20}");
        for r in runs {
            print!(" {:>12}", f(&r.metrics));
        }
        println!();
    }
}

fn demo(seconds: f64, seed: u64, out: &std::path::Path) -> ExitCode {
    if !(seconds > 0.0 && seconds <= 3600.0) {
        return fail(format!("--seconds {seconds}: must be within (0, 3600]"));
    }
    if let Err(e) = std::fs::create_dir_all(out) {
        return fail(format!("cannot create {}: {e}", out.display()));
    }
    let mut results = Vec::new();
    for kind in [ControllerKind::Attractor, ControllerKind::Fixed] {
        let mut cfg = ScenarioConfig::new(ScenarioKind::Follow, seed);
        cfg.seconds = seconds;
        cfg.controller = kind;
        cfg.transport = Transport::Pty;
        let n = (seconds * cfg.frame_rate_hz) as u32;
        cfg.snapshot_frames = vec![n / 4, n / 2, 3 * n / 4];
        let mut bar = |p: &Progress| {
            if !p.frames.is_multiple_of(3) {
                return;
            }
            let frac = p.t_us as f64 / p.total_us.max(1) as f64;
            let w = 30;
            let done = ((frac * w as f64) as usize).min(w);
            eprint!(
                "\r{:<9} [{}{}] {:5.1}s frame {:4} state {:<16} tip {} unsafe {}",
                kind.name(),
                "#".repeat(done),
                ".".repeat(w - done),
                p.t_us as f64 / 1e6,
                p.frames,
                p.state.map_or("-".to_string(), |s| format!("{s:?}")),
                if p.in_view { "in view " } else { "LOST    " },
                p.unsafe_commands
            );
            let _ = std::io::stderr().flush();
        };
        let r = match run_one(&cfg, Some(&mut bar)) {
            Ok(r) => r,
            Err(e) => return fail(e),
        };
        eprintln!();
        for s in &r.snapshots {
            let p = out.join(format!("{}-frame{:04}.png", kind.name(), s.frame_id));
            if let Err(e) = plot::write_snapshot(&p, s) {
                return fail(format!("{}: {e}", p.display()));
            }
        }
        let p = out.join(format!("{}-plot.png", kind.name()));
        if let Err(e) = plot::write_time_plot(&p, &r.trace, cfg.camera.width, cfg.camera.height) {
            return fail(format!("{}: {e}", p.display()));
        }
        results.push(r);
    }
    println!("scenario follow, seed {seed}, {seconds} s, links over pty serial ports");
    let refs: Vec<&RunOutput> = results.iter().collect();
    print_metrics(&refs);
    println!("wrote snapshots and plots to {}", out.display());
    ExitCode::SUCCESS
}

/// `--marker-gloss`: a level in 0..=255.
fn parse_gloss(s: &str) -> Result<f64, String> {
    let v: f64 = s
        .parse()
        .map_err(|_| format!("`{s}` is not a number (0..=255)"))?;
    if (0.0..=255.0).contains(&v) {
        Ok(v)
    } else {
        Err(format!("{v} is outside 0..=255"))
    }
}
