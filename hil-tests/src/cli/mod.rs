//! The command line: the subcommands, their flags and the values they parse; the commands
//! that do more than one run are in the submodules.

use super::*;

mod demo;
mod ports;
mod study;
pub(crate) use demo::*;
pub(crate) use ports::*;
pub(crate) use study::*;

#[derive(Parser)]
#[command(
    name = "autoscope-hil",
    version,
    about = "Autoscope hardware-in-the-loop emulator",
    after_help = "Exit codes: 0 success (conformance: every obligation met); 1 conformance: an \
                  obligation failed; 2 bad arguments, or a run that could not complete; 3 a \
                  serial port could not be opened or failed."
)]
/// The command line.
pub(crate) struct Cli {
    #[command(subcommand)]
    pub(crate) command: Cmd,
}

#[derive(Clone, Copy, PartialEq, Eq, ValueEnum)]
pub(crate) enum OnOff {
    On,
    Off,
}

#[derive(Clone, Copy, ValueEnum)]
pub(crate) enum ControllerArg {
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

/// How the desired view is chosen, as `run` and `serve` take it.
#[derive(clap::Args)]
pub(crate) struct ViewArgs {
    /// Controller under test: the attractor (the learned potential with --potential, else one
    /// well at the image centre), teach by showing, the fixed image centre, or the emulated
    /// camera assistant (procedure scenario; `run` only: autoscope-rt cannot run it).
    #[arg(long, value_enum, default_value = "attractor")]
    pub(crate) controller: ControllerArg,
    /// The surgeon profile of the procedure scenario: a built-in name (see `list`) or a TOML
    /// file.
    #[arg(long, value_name = "NAME|FILE.toml")]
    pub(crate) profile: Option<String>,
    /// The attractor's potential file (as written by `learn` or `autoscope fit-potential`).
    #[arg(long, value_name = "POTENTIAL.toml")]
    pub(crate) potential: Option<PathBuf>,
}

#[derive(Subcommand)]
pub(crate) enum Cmd {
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
        #[command(flatten)]
        view: ViewArgs,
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
        #[command(flatten)]
        view: ViewArgs,
        /// Stop after this many seconds (default: until interrupted).
        #[arg(long)]
        seconds: Option<f64>,
    },
    /// Serve the emulated robot on a serial port in real time (until killed).
    Robot {
        #[command(flatten)]
        link: autoscope_hil::serve::ServeArgs,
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

/// `--marker-gloss`: a level in 0..=255.
pub(crate) fn parse_gloss(s: &str) -> Result<f64, HilError> {
    match s.parse::<f64>() {
        Ok(v) if (0.0..=255.0).contains(&v) => Ok(v),
        _ => Err(HilError::invalid(
            "--marker-gloss",
            s,
            "a level within 0..=255",
        )),
    }
}
