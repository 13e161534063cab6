//! `autoscope-rt`: the Autoscope controller on the real-time box.
//!
//! Opens the robot, console and (optional) sensor serial ports, receives frames from the host
//! stream over TCP, and runs the control cycle at a fixed period. On SIGINT/SIGTERM, a closed
//! port or any error it sends STOP, waits for the robot's ACK, and exits with a clear message.
//!
//! A panic in the control loop is caught: the robot is sent STOP as after any error.
//!
//! Exit codes: 0 stopped on a signal with STOP acknowledged; 1 stopped after an error, a panic
//! or without a STOP acknowledgement (STOP sent); 2 bad arguments or configuration (including a
//! recording file that exists without `--force`); 3 a port or the stream address could not be
//! opened.

use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::Arc;
use std::sync::atomic::AtomicBool;
use std::time::Duration;

use autoscope_firmware::cycle::Controller;
use autoscope_firmware::node::Node;
use autoscope_firmware::stereo::Backend;
use autoscope_rt::config::parse_rt_config;
use autoscope_rt::record::{RecordWriter, Role};
use autoscope_rt::{
    FrameSlot, Port, RNG_STREAM, Runtime, StreamSecurity, open_serial, spawn_stream_server,
    stream_auth,
};
use clap::Parser;
use rand_pcg::Pcg32;

/// Autoscope real-time controller.
///
/// Example: autoscope-rt --config rt.toml
#[derive(Parser)]
#[command(
    name = "autoscope-rt",
    version,
    about,
    long_about = None,
    after_help = "Exit codes: 0 stopped on a signal with the robot's STOP acknowledged; 1 stopped \
                  after an error or a panic, or without a STOP acknowledgement (STOP sent); 2 bad \
                  arguments or configuration (a --record file that exists without --force); 3 a \
                  port or the stream address could not be opened."
)]
struct Args {
    /// TOML configuration (ports, stream, cycle, view, control, safety, potential).
    #[arg(long)]
    config: PathBuf,
    /// Listen address of the frame stream (overrides the config; loopback by default).
    #[arg(long)]
    listen: Option<String>,
    /// Accept a non-loopback frame-stream address (needs --stream-key-file).
    #[arg(long)]
    allow_remote: bool,
    /// The frame stream's pre-shared key (a file of at least 16 bytes): every stream
    /// connection must answer an HMAC-SHA256 challenge with it (docs/protocol.md).
    #[arg(long)]
    stream_key_file: Option<PathBuf>,
    /// Record every cycle's inputs and outputs (crash-safe log, docs/recording.md) for
    /// `autoscope replay FILE`. Frames are recorded whole: meant for test sessions. An
    /// existing file is not overwritten without --force. The file is synced to disk once a
    /// second and at exit.
    #[arg(long)]
    record: Option<PathBuf>,
    /// Overwrite the --record file if it exists.
    #[arg(long, requires = "record")]
    force: bool,
}

/// A warning when the console link cannot carry what every cycle sends on it (TELEMETRY,
/// DECISION and the longer of LINK_HEALTH / ROBOT_HEALTH, events aside): the runtime's write
/// waits for the bytes to go out, so an overfull link stretches every cycle.
fn console_bandwidth_warning(baud: u32, period_us: u64) -> Option<String> {
    use autoscope_protocol::console::{RobotHealth, Telemetry};
    use autoscope_protocol::decision::DecisionRecord;
    use autoscope_protocol::wire_len_for_payload;
    let per_cycle = wire_len_for_payload(Telemetry::LEN)
        + wire_len_for_payload(DecisionRecord::LEN)
        + wire_len_for_payload(RobotHealth::LEN);
    // 8N1: ten bits a byte.
    let capacity = f64::from(baud) / 10.0 * period_us as f64 / 1e6;
    (per_cycle as f64 > 0.8 * capacity).then(|| {
        format!(
            "the console link at {baud} baud carries {capacity:.0} bytes per {period_us} us \
             cycle, and each cycle sends about {per_cycle}: raise [ports] baud (both ends) or \
             the period"
        )
    })
}

fn main() -> ExitCode {
    let args = Args::parse();
    if let Some(path) = &args.record
        && path.exists()
        && !args.force
    {
        eprintln!(
            "autoscope-rt: {} exists; give --force to overwrite it",
            path.display()
        );
        return ExitCode::from(2);
    }
    let text = match std::fs::read_to_string(&args.config) {
        Ok(t) => t,
        Err(e) => {
            eprintln!("autoscope-rt: cannot read {}: {e}", args.config.display());
            return ExitCode::from(2);
        }
    };
    let base = args.config.parent().map(PathBuf::from).unwrap_or_default();
    let mut cfg = match parse_rt_config(&text, &base) {
        Ok(c) => c,
        Err(e) => {
            eprintln!("autoscope-rt: {}: {e}", args.config.display());
            return ExitCode::from(2);
        }
    };
    if let Some(l) = args.listen {
        cfg.listen = l;
    }
    if let Some(w) = console_bandwidth_warning(cfg.baud, cfg.period_us) {
        eprintln!("autoscope-rt: warning: {w}");
    }
    let Ok(listen) = cfg.listen.parse() else {
        eprintln!(
            "autoscope-rt: --listen {} is not an address like 127.0.0.1:7700",
            cfg.listen
        );
        return ExitCode::from(2);
    };
    let open = |path: &str| -> Result<Box<dyn Port>, autoscope_rt::OpenSerialError> {
        open_serial(path, cfg.baud).map(|p| Box::new(p) as Box<dyn Port>)
    };
    let (robot, console) = match (open(&cfg.robot_port), open(&cfg.console_port)) {
        (Ok(r), Ok(c)) => (r, c),
        (Err(e), _) | (_, Err(e)) => {
            eprintln!("autoscope-rt: {e}");
            return ExitCode::from(3);
        }
    };
    let sensor = match cfg.sensor_port.as_deref().map(open).transpose() {
        Ok(s) => s,
        Err(e) => {
            eprintln!("autoscope-rt: {e}");
            return ExitCode::from(3);
        }
    };
    let c = &cfg.controller;
    let max_frame = c.eye_width * c.eye_height * 3 * 2;
    let key_file = args.stream_key_file.clone().or(cfg.stream_key_file.clone());
    let key = match key_file
        .as_deref()
        .map(stream_auth::read_key_file)
        .transpose()
    {
        Ok(k) => k,
        Err(e) => {
            eprintln!("autoscope-rt: {e}");
            return ExitCode::from(2);
        }
    };
    let security = StreamSecurity {
        allow_remote: args.allow_remote || cfg.stream_allow_remote,
        key,
        ..StreamSecurity::default()
    };
    if let Err(e) = security.check_listen(&listen) {
        eprintln!("autoscope-rt: {e}");
        return ExitCode::from(2);
    }
    let slot = FrameSlot::new(max_frame);
    let addr = match spawn_stream_server(listen, slot.clone(), security) {
        Ok((a, _)) => a,
        Err(e) => {
            eprintln!("autoscope-rt: cannot listen on {listen}: {e}");
            return ExitCode::from(3);
        }
    };
    let mem = autoscope_rt::config::controller_memory(&cfg);
    let controller = match Controller::new(
        cfg.controller.clone(),
        mem,
        Pcg32::new(cfg.seed, RNG_STREAM),
    ) {
        Ok(c) => c,
        Err(e) => {
            eprintln!("autoscope-rt: {}: {e}", args.config.display());
            return ExitCode::from(2);
        }
    };
    let stereo = controller.config().dense.backend;
    if cfg.controller.dense.backend == Backend::Auto && stereo != Backend::best() {
        eprintln!(
            "autoscope-rt: warning: the {:?} stereo backend failed its self-test on this \
             machine (its maps differ from the scalar engine's); the dense map runs on {stereo:?}",
            Backend::best()
        );
    }
    let stop = Arc::new(AtomicBool::new(false));
    for sig in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        if let Err(e) = signal_hook::flag::register(sig, stop.clone()) {
            eprintln!("autoscope-rt: cannot handle signal {sig}: {e}");
            return ExitCode::from(1);
        }
    }
    if cfg.realtime {
        for w in enter_realtime(cfg.priority) {
            eprintln!("autoscope-rt: warning: {w}");
        }
    }
    eprintln!(
        "autoscope-rt: robot {}, console {}, sensor {}, frames on {addr}, period {} us, \
         stereo {stereo:?} (self-tested)",
        cfg.robot_port,
        cfg.console_port,
        cfg.sensor_port.as_deref().unwrap_or("none"),
        cfg.period_us
    );
    let mut rt = Runtime::new(
        Node::new(controller),
        robot,
        console,
        sensor,
        slot,
        cfg.period_us,
    );
    if let Some(path) = &args.record {
        let started = RecordWriter::create(path, Role::Controller).and_then(|w| {
            let base = std::fs::canonicalize(&base).unwrap_or(base.clone());
            rt.record_to(w, &text, &base.to_string_lossy(), cfg.seed)
        });
        if let Err(e) = started {
            eprintln!("autoscope-rt: cannot record to {}: {e}", path.display());
            let _ = rt.stop_robot(Duration::from_millis(500));
            return ExitCode::from(2);
        }
        eprintln!("autoscope-rt: recording every cycle to {}", path.display());
    }
    let end = rt.run_guarded(&stop, Duration::from_millis(500));
    let (result, acked) = (end.result, end.stop_acknowledged);
    if let Some(e) = rt.recording_error() {
        eprintln!("autoscope-rt: warning: the recording stopped: {e}");
    }
    if let Err(e) = rt.finish_recording() {
        eprintln!("autoscope-rt: warning: the recording's end was not written: {e}");
    }
    let now_us = rt.now_us();
    for link in autoscope_protocol::console::LinkId::ALL {
        let h = rt.node.link_health(*link, now_us);
        eprintln!("autoscope-rt: {}", autoscope_rt::link_log::totals_line(&h));
    }
    let misses = rt.deadline_misses();
    match result {
        Ok(()) if acked => {
            eprintln!(
                "autoscope-rt: stopped on signal; robot STOP acknowledged; {misses} deadline misses"
            );
            ExitCode::SUCCESS
        }
        Ok(()) => {
            eprintln!(
                "autoscope-rt: stopped on signal; robot did NOT acknowledge STOP within 500 ms (its own watchdog stops it)"
            );
            ExitCode::from(1)
        }
        Err(e) => {
            eprintln!(
                "autoscope-rt: {e}; STOP {}; exiting",
                if acked {
                    "acknowledged"
                } else {
                    "sent, not acknowledged (the robot's watchdog stops it)"
                }
            );
            ExitCode::from(1)
        }
    }
}

/// Locks memory and raises the calling thread to SCHED_FIFO where permitted; returns a
/// warning for each step that the OS refused.
fn enter_realtime(priority: u8) -> Vec<String> {
    let mut warnings = Vec::new();
    #[cfg(target_os = "linux")]
    {
        use nix::sys::mman::{MlockAllFlags, mlockall};
        if let Err(e) = mlockall(MlockAllFlags::MCL_CURRENT | MlockAllFlags::MCL_FUTURE) {
            warnings.push(format!(
                "mlockall refused ({e}): memory may be paged out; run as root or raise RLIMIT_MEMLOCK"
            ));
        }
    }
    use thread_priority::{
        RealtimeThreadSchedulePolicy, ThreadPriority, ThreadSchedulePolicy,
        set_thread_priority_and_policy, thread_native_id,
    };
    let prio = ThreadPriority::Crossplatform(
        priority
            .min(99)
            .try_into()
            .unwrap_or(thread_priority::ThreadPriorityValue::MAX),
    );
    if let Err(e) = set_thread_priority_and_policy(
        thread_native_id(),
        prio,
        ThreadSchedulePolicy::Realtime(RealtimeThreadSchedulePolicy::Fifo),
    ) {
        warnings.push(format!(
            "SCHED_FIFO refused ({e:?}): the loop runs at normal priority and may miss deadlines"
        ));
    }
    warnings
}
