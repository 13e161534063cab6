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

use std::io::Write;
use std::path::PathBuf;
use std::process::ExitCode;

use clap::{Parser, Subcommand, ValueEnum};

use autoscope_hil::link::Transport;
use autoscope_hil::plot;
use autoscope_hil::profile::Profile;
use autoscope_hil::scenario::{self, ControllerKind, Progress, RunOutput, ScenarioConfig};
use autoscope_hil::surgeon::ScenarioKind;
use autoscope_host::potential_model::Derivation;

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
    Teach,
    Fixed,
    Assistant,
}

impl From<ControllerArg> for ControllerKind {
    fn from(c: ControllerArg) -> Self {
        match c {
            ControllerArg::Attractor => ControllerKind::Attractor,
            ControllerArg::Teach => ControllerKind::Teach,
            ControllerArg::Fixed => ControllerKind::Fixed,
            ControllerArg::Assistant => ControllerKind::Assistant,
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
        /// Controller under test: the attractor (the learned potential with --potential, else
        /// one well at the image centre), teach by showing, the fixed image centre, or the
        /// emulated camera assistant (procedure scenario).
        #[arg(long, value_enum, default_value = "attractor")]
        controller: ControllerArg,
        /// The surgeon profile of the procedure scenario: a built-in name (see `list`) or a
        /// TOML file.
        #[arg(long, value_name = "NAME|FILE.toml")]
        profile: Option<String>,
        /// The attractor's potential file (as written by `learn` or `autoscope fit-potential`).
        #[arg(long, value_name = "POTENTIAL.toml")]
        potential: Option<PathBuf>,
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
        /// Render raw views through an OpenCV stereo calibration's distortion and
        /// misalignment (for the scenario's eye size, e.g. hil-tests/calib/test-distorted.yml);
        /// the controller gets the same calibration and rectifies every frame.
        #[arg(long, value_name = "CALIB.yml|xml")]
        calibration: Option<PathBuf>,
        /// Print the scores as one JSON object.
        #[arg(long)]
        json: bool,
        /// Also write the per-frame trace (truth, telemetry, command, pose) as CSV.
        #[arg(long)]
        trace: Option<PathBuf>,
        /// Record the run in `autoscope-rt --record`'s format (docs/recording.md): every
        /// frame, every link's bytes and the controller's configuration, so that `autoscope
        /// replay` re-runs it and `autoscope export-views` reads its views. About 2 x width x
        /// height x 3 bytes per frame.
        #[arg(long, value_name = "FILE.aslog")]
        record: Option<PathBuf>,
        /// Overwrite an existing --record file.
        #[arg(long, requires = "record")]
        force: bool,
    },
    /// Learn a potential: the emulated camera assistant's sessions with a surgeon profile,
    /// their good views fitted (wells by BIC) and derived into a potential file.
    Learn {
        /// The surgeon profile: a built-in name (see `list`) or a TOML file.
        #[arg(long, value_name = "NAME|FILE.toml")]
        profile: String,
        /// Seeds of the sessions, A..B inclusive.
        #[arg(long, value_name = "A..B")]
        seeds: String,
        /// Length of each session, s.
        #[arg(long, default_value_t = 100.0)]
        seconds: f64,
        /// The potential file to write.
        #[arg(long, value_name = "POTENTIAL.toml")]
        out: PathBuf,
        /// Also write the recorded views (t,x,y,d,activity; `autoscope fit-potential` reads it).
        #[arg(long, value_name = "VIEWS.csv")]
        views: Option<PathBuf>,
        /// Runs in parallel (default: one per core).
        #[arg(long)]
        threads: Option<usize>,
        /// The heaviest well's barrier at activity 1, in units of sigma^2/2 (1..=40).
        #[arg(long, default_value_t = Derivation::default().barrier)]
        barrier: f64,
        /// The heaviest well's stiffness per sub-step at activity 1 (0.001..=0.5).
        #[arg(long, default_value_t = Derivation::default().stiffness)]
        stiffness: f64,
        /// Each well at least this fraction of the distance to the nearest other well wide
        /// (0..=1; 0: the recorded spread only).
        #[arg(long, default_value_t = Derivation::default().basin)]
        basin: f64,
        /// Habituation: time constant of a shown, poor well's fatigue, s (0: none, the
        /// research's explorer without memory; else 0.05..=3600).
        #[arg(long, default_value_t = Derivation::default().fatigue_s, value_name = "S")]
        fatigue: f64,
        /// Habituation: time constant of a well's recovery, s (0.05..=3600).
        #[arg(long, default_value_t = Derivation::default().recover_s, value_name = "S")]
        recover: f64,
        /// Depth scale of the wells least expected next after a good view, by the recorded
        /// order of the wells (0..=1; 1: no expectation).
        #[arg(long, default_value_t = Derivation::default().unexpected_depth, value_name = "U")]
        unexpected_depth: f64,
        /// Lead of the explorer's activity over the measured one, s (0..=10; 0: none): the
        /// surgeon's posture answers a camera move late, and the lead cancels that lag.
        #[arg(long, default_value_t = Derivation::default().activity_lead_s, value_name = "S")]
        activity_lead: f64,
        /// Depth scale of the well most expected next (1..=2; 1: its learned depth): it
        /// holds a freed view while the camera moves there and the posture answers.
        #[arg(long, default_value_t = Derivation::default().expected_depth, value_name = "E")]
        expected_depth: f64,
    },
    /// Score controllers on the same seeds: the surgeon's hidden discomfort, preferred views,
    /// adaptation after phase changes, safety; paired differences attractor minus the others.
    Compare {
        /// Scenario name (see `list`).
        #[arg(long, default_value = "procedure")]
        scenario: String,
        /// The surgeon profile: a built-in name (see `list`) or a TOML file.
        #[arg(long, value_name = "NAME|FILE.toml")]
        profile: Option<String>,
        /// The attractor's potential file (as `learn` writes it).
        #[arg(long, value_name = "POTENTIAL.toml")]
        potential: Option<PathBuf>,
        /// Seeds, A..B inclusive.
        #[arg(long, value_name = "A..B")]
        seeds: String,
        /// Length of each run, s (default: the scenario's).
        #[arg(long)]
        seconds: Option<f64>,
        /// Controllers, comma separated: attractor, teach, fixed, assistant.
        #[arg(long, default_value = "attractor,teach,fixed,assistant")]
        controllers: String,
        /// Runs in parallel (default: one per core).
        #[arg(long)]
        threads: Option<usize>,
        /// Print one JSON object (else a table).
        #[arg(long)]
        json: bool,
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
        /// Render raw views through this calibration (960 x 1080 eyes, e.g.
        /// hil-tests/calib/fhd-sbs-distorted.yml): the cycle then rectifies every frame.
        #[arg(long)]
        calibration: Option<PathBuf>,
    },
    /// The procedure with a surgeon's hidden preferences: the attractor on its learned
    /// potential, teach by showing and the fixed centre on the same seed; print all three,
    /// write snapshots and plots.
    Demo {
        /// Length in seconds.
        #[arg(long, default_value_t = 60.0)]
        seconds: f64,
        /// The surgeon profile: a built-in name (see `list`) or a TOML file.
        #[arg(long, default_value = "surgeon-a", value_name = "NAME|FILE.toml")]
        profile: String,
        /// The attractor's potential (default: the one learned for surgeon-a, shipped in
        /// hil-tests/profiles/).
        #[arg(long, value_name = "POTENTIAL.toml")]
        potential: Option<PathBuf>,
        /// Seed.
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// Output folder of the PNG snapshots and plot.
        #[arg(long, default_value = "hil-demo")]
        out: PathBuf,
    },
    /// The emulated world in real time as its own process, for the real three-process set-up
    /// on one machine: the robot, the surgeon's ergonomic sensor and the console link as pty
    /// devices (stable links in --ports-dir), and the stereo endoscope streaming what it sees
    /// from the robot's pose to the controller's frame stream. It writes the controller's
    /// configuration into --ports-dir and prints the two commands to run next (docs/hil.md).
    Serve {
        /// Scenario (see `list`): the surgeon's instruments and posture, the camera, the robot.
        #[arg(long, default_value = "follow")]
        scenario: String,
        /// Seed of the surgeon and the rendering.
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// Where the pty links (robot, sensor, console, controller-console) and rt.toml go.
        #[arg(long, default_value = "/tmp/autoscope-hil")]
        ports_dir: PathBuf,
        /// The controller's frame stream address (written into rt.toml's [stream] listen).
        #[arg(long, default_value = "127.0.0.1:7700")]
        stream_to: std::net::SocketAddr,
        /// The controller configuration written: the attractor, teach by showing, or the fixed
        /// image centre.
        #[arg(long, value_enum, default_value = "attractor")]
        controller: ControllerArg,
        /// The surgeon profile of the procedure scenario (a built-in name or a TOML file).
        #[arg(long, value_name = "NAME|FILE.toml")]
        profile: Option<String>,
        /// The attractor's potential file.
        #[arg(long, value_name = "POTENTIAL.toml")]
        potential: Option<PathBuf>,
        /// Stop after this many seconds (default: until interrupted).
        #[arg(long)]
        seconds: Option<f64>,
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
    /// Film a scenario's instruments from a scope that never moves, as a side-by-side video
    /// (FHD: the benchmark camera's 960 x 1080 eyes with 2:1 pixels) with the truth of every
    /// tip in a CSV (`frame,t,instrument,of_interest,x,y,d,shown`): a recorded video with
    /// ground truth, for `autoscope run-video`.
    RenderVideo {
        /// The scenario whose instruments move (see `list`).
        #[arg(long, default_value = "follow")]
        scenario: String,
        /// Seed.
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// Length, s.
        #[arg(long, default_value_t = 10.0)]
        seconds: f64,
        /// Frames per second.
        #[arg(long, default_value_t = 30.0)]
        fps: f64,
        /// Render raw views through this calibration (for 960 x 1080 eyes, e.g.
        /// hil-tests/calib/fhd-sbs-distorted.yml); the truth stays rectified.
        #[arg(long)]
        calibration: Option<PathBuf>,
        /// Encode losslessly (FFV1 in Matroska) instead of H.264.
        #[arg(long)]
        lossless: bool,
        /// H.264 constant rate factor (0..=51).
        #[arg(long, default_value_t = 18)]
        crf: u8,
        /// The video out (e.g. sbs.mp4, or sbs.mkv with --lossless).
        #[arg(long)]
        out: PathBuf,
        /// The truth CSV out.
        #[arg(long)]
        truth: PathBuf,
    },
    /// Score `autoscope run-video`'s cycles.csv against `render-video`'s truth: the frames
    /// whose tip lies within the tolerance of a shown true tip, the error, the disparity error.
    ScoreVideo {
        /// render-video's truth CSV.
        #[arg(long)]
        truth: PathBuf,
        /// run-video's cycles.csv.
        #[arg(long)]
        cycles: PathBuf,
        /// Distance to a true tip that counts, view pixels.
        #[arg(long, default_value_t = 3.0)]
        tolerance_px: f64,
    },
}

/// The controller under test: the firmware controller in the configuration's mode
/// (attractor, or the fixed-target baseline).
fn make_controller(
    cfg: &ScenarioConfig,
    record: Option<(&std::path::Path, bool)>,
) -> Result<Box<dyn scenario::ControllerUnderTest>, String> {
    let (path, overwrite) = record.map_or((None, false), |(p, f)| (Some(p), f));
    autoscope_hil::controller::for_scenario_recorded(cfg, path, overwrite)
}

/// Sets the profile (a built-in name or a file) and the potential file of `cfg`, checked.
fn with_profile_and_potential(
    mut cfg: ScenarioConfig,
    profile: Option<&str>,
    potential: Option<&std::path::Path>,
) -> Result<ScenarioConfig, String> {
    if let Some(p) = profile {
        cfg.profile = Some(Profile::named_or_file(p).map_err(|e| format!("--profile: {e}"))?);
    }
    if let Some(p) = potential {
        let text =
            std::fs::read_to_string(p).map_err(|e| format!("--potential {}: {e}", p.display()))?;
        cfg.potential = Some(text);
    }
    cfg.check().map_err(|e| match potential {
        Some(p) => format!("--potential {}: {e}", p.display()),
        None => e.to_string(),
    })?;
    Ok(cfg)
}

#[allow(clippy::too_many_arguments)]
fn serve(
    scenario: &str,
    seed: u64,
    ports_dir: PathBuf,
    stream_to: std::net::SocketAddr,
    controller: ControllerArg,
    profile: Option<&str>,
    potential: Option<&std::path::Path>,
    seconds: Option<f64>,
) -> ExitCode {
    use autoscope_hil::serve::{CONSOLE_LINK, ServeOptions, serve_world};
    if matches!(controller, ControllerArg::Assistant) {
        return fail("serve --controller assistant: the emulated assistant is not a controller configuration autoscope-rt can run (attractor, teach or fixed)"
            .to_string());
    }
    if let Some(s) = seconds
        && !(s > 0.0 && s.is_finite())
    {
        return fail(format!("--seconds {s}: must be positive"));
    }
    let cfg = config(scenario, seed, None, None, controller.into())
        .and_then(|c| with_profile_and_potential(c, profile, potential));
    let cfg = match cfg {
        Ok(c) => c,
        Err(e) => return fail(e),
    };
    // An absolute directory: the configuration names the links by it.
    let ports_dir = match std::path::absolute(&ports_dir) {
        Ok(p) => p,
        Err(e) => return fail(format!("--ports-dir {}: {e}", ports_dir.display())),
    };
    let opts = ServeOptions {
        cfg,
        ports_dir: ports_dir.clone(),
        stream_to,
        seconds,
    };
    let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    for sig in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        if let Err(e) = signal_hook::flag::register(sig, stop.clone()) {
            return fail(format!("cannot handle signal {sig}: {e}"));
        }
    }
    let mut ready = |config: &std::path::Path| {
        println!(
            "autoscope-hil serve: {scenario} (seed {seed}) in real time; links in {}\n\
             next, in two other terminals:\n  \
             cargo run --release -p autoscope-rt -- \
             --config {}\n  \
             cargo run --release -p autoscope-host -- console --port {}",
            ports_dir.display(),
            config.display(),
            ports_dir.join(CONSOLE_LINK).display()
        );
        let _ = std::io::Write::flush(&mut std::io::stdout());
    };
    match serve_world(&opts, &stop, &mut ready) {
        Ok(s) => {
            eprintln!(
                "autoscope-hil serve: {} frames sent ({} late), {} ergonomic samples, robot received {} bytes, console relayed {} / {} bytes, {} bytes nobody read",
                s.frames_sent,
                s.frames_late,
                s.sensor_samples,
                s.robot_rx_bytes,
                s.console_relayed[0],
                s.console_relayed[1],
                s.dropped_bytes
            );
            ExitCode::SUCCESS
        }
        Err(e) => {
            eprintln!("autoscope-hil: {e}");
            ExitCode::from(3)
        }
    }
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
    let mut link = match autoscope_rt::open_serial(port, baud) {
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
    record: Option<(&std::path::Path, bool)>,
) -> Result<RunOutput, String> {
    let mut c = make_controller(cfg, record)?;
    scenario::run(cfg, c.as_mut(), progress).map_err(|e| e.to_string())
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
            controller,
            profile,
            potential,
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
                controller.into(),
            )
            .and_then(|c| with_profile_and_potential(c, profile.as_deref(), potential.as_deref()));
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
        Cmd::Robot {
            port,
            pty,
            baud,
            defect,
        } => robot(if pty { None } else { port.as_deref() }, baud, defect),
        Cmd::Serve {
            scenario,
            seed,
            ports_dir,
            stream_to,
            controller,
            profile,
            potential,
            seconds,
        } => serve(
            &scenario,
            seed,
            ports_dir,
            stream_to,
            controller,
            profile.as_deref(),
            potential.as_deref(),
            seconds,
        ),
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
            let read = |p: &PathBuf| {
                std::fs::read_to_string(p).map_err(|e| format!("{}: {e}", p.display()))
            };
            let score = read(&truth).and_then(|t| {
                read(&cycles)
                    .and_then(|c| autoscope_hil::still_video::score_video(&t, &c, tolerance_px))
            });
            match score.and_then(|s| serde_json::to_string(&s).map_err(|e| e.to_string())) {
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
const DEMO_POTENTIAL: &str = include_str!("../profiles/surgeon-a.potential.toml");

fn demo(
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
        let r = match run_one(&cfg, Some(&mut bar), None) {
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

fn default_threads(threads: Option<usize>) -> Result<usize, String> {
    match threads {
        Some(0) | Some(65..) => Err("--threads must be within 1..=64".into()),
        Some(n) => Ok(n),
        None => Ok(std::thread::available_parallelism().map_or(1, |n| n.get())),
    }
}

fn learn(
    profile: &str,
    seeds: &str,
    seconds: f64,
    out: &std::path::Path,
    views_out: Option<&std::path::Path>,
    threads: Option<usize>,
    derivation: &Derivation,
) -> ExitCode {
    let prep = || -> Result<_, String> {
        let profile = Profile::named_or_file(profile).map_err(|e| format!("--profile: {e}"))?;
        let seeds = autoscope_hil::study::parse_seeds(seeds).map_err(|e| format!("--seeds {e}"))?;
        if !(10.0..=3600.0).contains(&seconds) {
            return Err(format!("--seconds {seconds}: must be within 10..=3600"));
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
    match serde_json::to_string(&summary) {
        Ok(s) => println!("{s}"),
        Err(e) => return fail(e),
    }
    ExitCode::SUCCESS
}

#[allow(clippy::too_many_arguments)]
fn compare_cmd(
    scenario: &str,
    profile: Option<&str>,
    potential: Option<&std::path::Path>,
    seeds: &str,
    seconds: Option<f64>,
    controllers: &str,
    threads: Option<usize>,
    json: bool,
) -> ExitCode {
    let prep = || -> Result<_, String> {
        let base = config(scenario, 1, seconds, None, ControllerKind::Attractor)
            .and_then(|c| with_profile_and_potential(c, profile, potential))?;
        let seeds = autoscope_hil::study::parse_seeds(seeds).map_err(|e| format!("--seeds {e}"))?;
        let kinds = controllers
            .split(',')
            .map(|n| {
                ControllerKind::from_name(n.trim()).ok_or_else(|| {
                    format!("--controllers: unknown `{n}` (attractor, teach, fixed, assistant)")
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
        match serde_json::to_string(&c) {
            Ok(s) => println!("{s}"),
            Err(e) => return fail(e),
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
