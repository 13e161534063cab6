//! The emulated robot on a real serial port, in real time (`autoscope-hil robot`): what a lab
//! runs the controller or the conformance tester against before its own holder is connected.

use std::io::{self, Write};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use autoscope_rt::Port;
use serialport::{SerialPort, TTYPort};

use crate::HilError;
use crate::robot::{RobotConfig, RobotEmulator};

/// A serial link to serve a robot on: an existing port, or a new pseudo-terminal pair whose
/// far end's path is printed on stdout for the peer to open. That far end stays open here, so
/// the link survives the peer closing and reopening it.
pub struct ServedLink {
    /// The end this process reads and writes.
    pub port: Box<dyn SerialPort>,
    /// What the peer opens.
    pub name: String,
    _far_end: Option<TTYPort>,
}

impl ServedLink {
    /// Opens `path` at `baud`, or with `None` a new pseudo-terminal pair (printing its path).
    pub fn open(path: Option<&str>, baud: u32) -> Result<Self, HilError> {
        let Some(path) = path else {
            let (near, far) =
                TTYPort::pair().map_err(|e| HilError::port("open", "a pseudo-terminal pair", e))?;
            let name = far.name().unwrap_or_default();
            println!("{name}");
            let _ = io::stdout().flush();
            return Ok(Self {
                port: Box::new(near),
                name,
                _far_end: Some(far),
            });
        };
        Ok(Self {
            port: autoscope_rt::open_serial(path, baud)
                .map_err(|e| HilError::port("open", path, e.reason()))?,
            name: path.to_string(),
            _far_end: None,
        })
    }
}

/// Where to serve a robot, as `autoscope-hil robot` and the robot bridge example take it:
/// `--port PATH [--baud N]`, or `--pty`.
#[derive(Debug, Clone, clap::Args)]
pub struct ServeArgs {
    /// The serial port to serve on.
    #[arg(long, conflicts_with = "pty", required_unless_present = "pty")]
    pub port: Option<String>,
    /// Open a pseudo-terminal pair instead and print the path to connect to on stdout.
    #[arg(long)]
    pub pty: bool,
    /// Baud rate of --port.
    #[arg(long, default_value_t = 115_200)]
    pub baud: u32,
}

impl ServeArgs {
    /// Opens the link the arguments name.
    pub fn open(&self) -> Result<ServedLink, HilError> {
        let path = if self.pty { None } else { self.port.as_deref() };
        ServedLink::open(path, self.baud)
    }
}

/// Physics step, us (as in the closed-loop scenarios).
pub const STEP_US: u64 = 1_000;

/// Serves a [`RobotEmulator`] on `port` until `stop` is set or the port fails: every
/// millisecond it takes the received bytes, steps the physics in 1 ms steps up to the wall
/// clock, and writes the replies that are due.
pub fn serve_robot(port: &mut dyn Port, cfg: RobotConfig, stop: &AtomicBool) -> io::Result<()> {
    let mut robot = RealTimeRobot::new(cfg);
    let t0 = Instant::now();
    let mut rx = vec![0u8; 4096];
    let mut tx = Vec::new();
    while !stop.load(Ordering::Relaxed) {
        let now_us = t0.elapsed().as_micros() as u64;
        loop {
            let n = port.read_available(&mut rx)?;
            if n == 0 {
                break;
            }
            robot.emulator.receive(now_us, &rx[..n]);
        }
        robot.advance(now_us, &mut tx);
        if !tx.is_empty() {
            port.write_bytes(&tx)?;
        }
        std::thread::sleep(Duration::from_micros(500));
    }
    Ok(())
}

/// The emulated robot on the wall clock, as `robot` and `serve` run it.
struct RealTimeRobot {
    emulator: RobotEmulator,
    stepped_us: u64,
}

impl RealTimeRobot {
    fn new(cfg: RobotConfig) -> Self {
        Self {
            emulator: RobotEmulator::new(cfg),
            stepped_us: 0,
        }
    }

    /// Steps the physics in [`STEP_US`] steps up to `now_us` and puts the replies due into
    /// `tx` (cleared first).
    fn advance(&mut self, now_us: u64, tx: &mut Vec<u8>) {
        while self.stepped_us + STEP_US <= now_us {
            self.stepped_us += STEP_US;
            self.emulator.step(self.stepped_us, STEP_US);
        }
        tx.clear();
        self.emulator.poll_tx(now_us, tx);
        // Nobody reads the command log of a served robot.
        let _ = self.emulator.take_log();
    }
}

/// What `autoscope-hil serve` runs: the scenario's world, its links and where it puts them.
#[derive(Debug, Clone)]
pub struct ServeOptions {
    /// The scenario (its surgeon, camera, robot and the controller configuration it implies).
    pub cfg: crate::scenario::ScenarioConfig,
    /// Where the pty symlinks and the controller's configuration go.
    pub ports_dir: std::path::PathBuf,
    /// The controller's frame stream address (written into the configuration).
    pub stream_to: std::net::SocketAddr,
    /// Stop after this long (`None`: until killed).
    pub seconds: Option<f64>,
}

/// Counters of a served session.
#[derive(Debug, Clone, Copy, Default)]
pub struct ServeStats {
    /// Camera frames sent to the controller's frame stream.
    pub frames_sent: u64,
    /// Frames skipped because rendering fell a period behind.
    pub frames_late: u64,
    /// Bytes the robot received.
    pub robot_rx_bytes: u64,
    /// Ergonomic samples written to the sensor link.
    pub sensor_samples: u64,
    /// Console bytes relayed each way (controller to operator, operator to controller).
    pub console_relayed: [u64; 2],
    /// Bytes no reader took (a link whose far end was not open), dropped.
    pub dropped_bytes: u64,
}

/// The link names under the ports directory.
pub const ROBOT_LINK: &str = "robot";
/// The ergonomic sensor's link.
pub const SENSOR_LINK: &str = "sensor";
/// The console's end of the console link (`autoscope console --port`).
pub const CONSOLE_LINK: &str = "console";
/// The controller's end of the console link (the configuration's `[ports] console`).
pub const CONTROLLER_CONSOLE_LINK: &str = "controller-console";
/// The controller configuration written into the ports directory.
pub const CONFIG_FILE: &str = "rt.toml";
/// How the configuration serve writes begins (a file that does not is not replaced).
const CONFIG_HEADER: &str = "# Written by `autoscope-hil serve";

/// A pseudo-terminal pair: this process keeps both ends (so a peer may close and reopen the
/// far one), the far end's path is linked as `dir/name`.
struct Pty {
    near: TTYPort,
    _far: TTYPort,
    link: std::path::PathBuf,
    target: String,
}

/// Puts `port`'s descriptor in non-blocking mode: a write then takes what fits and never
/// waits for a reader (serialport's timeout bounds only its poll, not the write after it).
fn set_nonblocking(port: &TTYPort) -> Result<(), HilError> {
    use std::os::fd::AsRawFd;
    let fd = port.as_raw_fd();
    // SAFETY: `fd` is the open descriptor `port` owns for as long as this call; F_GETFL and
    // F_SETFL only read and set its status flags.
    let ok = unsafe {
        let flags = libc::fcntl(fd, libc::F_GETFL);
        flags >= 0 && libc::fcntl(fd, libc::F_SETFL, flags | libc::O_NONBLOCK) >= 0
    };
    if ok {
        Ok(())
    } else {
        Err(HilError::port(
            "make non-blocking",
            port.name().unwrap_or_default(),
            io::Error::last_os_error(),
        ))
    }
}

impl Pty {
    fn open(dir: &std::path::Path, name: &str) -> Result<Self, HilError> {
        let (mut near, far) =
            TTYPort::pair().map_err(|e| HilError::port("open", "a pseudo-terminal pair", e))?;
        near.set_timeout(Duration::from_millis(0))
            .map_err(|e| HilError::port("set the timeout of", name, e))?;
        set_nonblocking(&near)?;
        let target = far.name().ok_or_else(|| {
            HilError::port("name", name, "the pseudo-terminal has no device path")
        })?;
        let link = dir.join(name);
        // Only a link this command made before is replaced, never a file.
        match std::fs::symlink_metadata(&link) {
            Ok(m) if m.file_type().is_symlink() => {
                std::fs::remove_file(&link).map_err(|e| HilError::file("replace", &link, e))?
            }
            Ok(_) => {
                return Err(HilError::invalid(
                    "--ports-dir",
                    dir.display(),
                    format!("a directory where {name} is not a file (choose another)"),
                ));
            }
            Err(_) => {}
        }
        std::os::unix::fs::symlink(&target, &link)
            .map_err(|e| HilError::file("link", &link, format!("to {target}: {e}")))?;
        Ok(Self {
            near,
            _far: far,
            link,
            target,
        })
    }

    /// Reads what is there now (nothing is an empty slice).
    fn read<'b>(&mut self, buf: &'b mut [u8]) -> io::Result<&'b [u8]> {
        use std::io::Read;
        match self.near.read(buf) {
            Ok(n) => Ok(&buf[..n]),
            Err(e) if is_transient(&e) => Ok(&buf[..0]),
            Err(e) => Err(e),
        }
    }

    /// Writes what the pty takes now; returns the bytes it did not take (no reader drains a
    /// far end nobody opened: those bytes are history, not worth blocking for).
    fn write(&mut self, bytes: &[u8]) -> io::Result<u64> {
        let mut rest = bytes;
        while !rest.is_empty() {
            match self.near.write(rest) {
                Ok(0) => break,
                Ok(n) => rest = &rest[n..],
                Err(e) if is_transient(&e) => break,
                Err(e) => return Err(e),
            }
        }
        Ok(rest.len() as u64)
    }
}

/// A read or write that found nothing to do now, not a broken link.
fn is_transient(e: &io::Error) -> bool {
    matches!(
        e.kind(),
        io::ErrorKind::TimedOut | io::ErrorKind::WouldBlock | io::ErrorKind::Interrupted
    )
}

impl Drop for Pty {
    fn drop(&mut self) {
        // Only the link this process made (another serve may have replaced it since).
        if std::fs::read_link(&self.link).is_ok_and(|t| t == std::path::Path::new(&self.target)) {
            let _ = std::fs::remove_file(&self.link);
        }
    }
}

/// The ports directory, held by one serve at a time through `DIR/serve.pid`.
struct DirLock {
    path: std::path::PathBuf,
}

/// The process-id file of the serve using a ports directory.
pub const PID_FILE: &str = "serve.pid";

impl DirLock {
    fn take(dir: &std::path::Path) -> Result<Self, HilError> {
        let path = dir.join(PID_FILE);
        if let Some(pid) = std::fs::read_to_string(&path)
            .ok()
            .and_then(|t| t.trim().parse::<i32>().ok())
            && pid > 0
            && pid != std::process::id() as i32
            // SAFETY: signal 0 sends nothing; kill only checks that the process exists.
            && (unsafe { libc::kill(pid, 0) } == 0
                || io::Error::last_os_error().raw_os_error() == Some(libc::EPERM))
        {
            return Err(HilError::invalid(
                "--ports-dir",
                dir.display(),
                format!(
                    "a directory no other serve uses (another autoscope-hil serve, pid {pid}, \
                     uses it: stop it or choose another)"
                ),
            ));
        }
        std::fs::write(&path, format!("{}\n", std::process::id()))
            .map_err(|e| HilError::file("write", &path, e))?;
        Ok(Self { path })
    }
}

impl Drop for DirLock {
    fn drop(&mut self) {
        let _ = std::fs::remove_file(&self.path);
    }
}

/// The controller configuration for `opts`: the scenario's controller written as the
/// runtime's TOML (as `autoscope-hil run --record` does), its ports the served links, its
/// frame stream on `stream_to`.
pub fn controller_config_text(opts: &ServeOptions) -> Result<String, HilError> {
    let cfg = &opts.cfg;
    if cfg.camera.lens.is_some() {
        return Err(HilError::invalid(
            "--calibration",
            "a lensed camera",
            "none: serve renders an ideal (rectified) camera only",
        ));
    }
    let text = crate::recording::runtime_config_text(cfg)?;
    let mut table: toml::Table = text
        .parse()
        .map_err(|e| HilError::controller("read back its runtime configuration", e))?;
    let path =
        |name: &str| toml::Value::String(opts.ports_dir.join(name).to_string_lossy().into_owned());
    let mut ports = toml::Table::new();
    ports.insert("robot".into(), path(ROBOT_LINK));
    ports.insert("sensor".into(), path(SENSOR_LINK));
    ports.insert("console".into(), path(CONTROLLER_CONSOLE_LINK));
    table.insert("ports".into(), toml::Value::Table(ports));
    let mut stream = toml::Table::new();
    stream.insert(
        "listen".into(),
        toml::Value::String(opts.stream_to.to_string()),
    );
    table.insert("stream".into(), toml::Value::Table(stream));
    let note = format!(
        "{CONFIG_HEADER} --scenario {} --seed {}`: the emulated robot, sensor\n\
         # and console links are pty links in {}; frames arrive on [stream] listen.\n",
        cfg.kind.name(),
        cfg.seed,
        opts.ports_dir.display()
    );
    let body = toml::to_string(&table)
        .map_err(|e| HilError::controller("write its runtime configuration", e))?;
    Ok(note + &body)
}

/// What the camera thread shares with the world loop.
#[derive(Debug, Clone, Copy, Default)]
struct Shared {
    /// The robot's pose, for the camera.
    pose: [f64; 3],
    /// The instrument of interest as the camera last saw it, for the surgeon's posture.
    truth: Option<crate::camera::InstrumentTruth>,
}

/// Runs the world of `opts` in real time until `stop` is set (or `opts.seconds` pass): the
/// emulated robot on `ports_dir/robot`, the surgeon's ergonomic sensor on `ports_dir/sensor`,
/// the console link relayed between `ports_dir/controller-console` and `ports_dir/console`,
/// and the stereo endoscope rendering the surgeon's instruments from the robot's pose and
/// streaming them to the controller's frame stream (reconnecting when it is not there).
/// `ready` is called once the links and the configuration exist, with the configuration's
/// path.
pub fn serve_world(
    opts: &ServeOptions,
    stop: &AtomicBool,
    ready: &mut dyn FnMut(&std::path::Path),
) -> Result<ServeStats, HilError> {
    use std::sync::{Arc, Mutex};
    let cfg = &opts.cfg;
    cfg.check()?;
    std::fs::create_dir_all(&opts.ports_dir)
        .map_err(|e| HilError::file("create the ports directory", &opts.ports_dir, e))?;
    let config_text = controller_config_text(opts)?;
    let _lock = DirLock::take(&opts.ports_dir)?;
    let config_path = opts.ports_dir.join(CONFIG_FILE);
    // Never overwrite a configuration someone else wrote.
    if let Ok(old) = std::fs::read_to_string(&config_path)
        && !old.starts_with(CONFIG_HEADER)
    {
        return Err(HilError::invalid(
            "--ports-dir",
            opts.ports_dir.display(),
            format!("a directory whose {CONFIG_FILE} serve wrote, or none (choose another)"),
        ));
    }
    let mut robot_pty = Pty::open(&opts.ports_dir, ROBOT_LINK)?;
    let mut sensor_pty = Pty::open(&opts.ports_dir, SENSOR_LINK)?;
    let mut ctl_console = Pty::open(&opts.ports_dir, CONTROLLER_CONSOLE_LINK)?;
    let mut op_console = Pty::open(&opts.ports_dir, CONSOLE_LINK)?;
    std::fs::write(&config_path, config_text)
        .map_err(|e| HilError::file("write", &config_path, e))?;
    ready(&config_path);

    let shared = Arc::new(Mutex::new(Shared {
        pose: cfg.robot.initial,
        truth: None,
    }));
    let t0 = Instant::now();
    let until = opts
        .seconds
        .map(|s| t0 + Duration::from_secs_f64(s.max(0.0)));
    let camera_stop = Arc::new(AtomicBool::new(false));
    let camera = {
        let (cfg, shared, camera_stop) = (cfg.clone(), shared.clone(), camera_stop.clone());
        let to = opts.stream_to;
        std::thread::spawn(move || camera_loop(&cfg, to, &shared, &camera_stop, t0))
    };

    let mut robot = RealTimeRobot::new(cfg.robot.clone());
    let mut ergo = crate::surgeon::Ergonomics::new(cfg.seed);
    let schedule = cfg.schedule();
    let mut stats = ServeStats::default();
    let mut next_sample_us = 0u64;
    let mut sensor_seq = 0u16;
    let mut last_robot_rx: Option<u64> = None;
    let (mut buf, mut tx) = (vec![0u8; 8192], Vec::new());
    let result = loop {
        let now = Instant::now();
        if stop.load(Ordering::Relaxed) || until.is_some_and(|u| now >= u) {
            break Ok(());
        }
        let now_us = t0.elapsed().as_micros() as u64;
        let step = (|| -> io::Result<()> {
            // Robot: its commands, physics in 1 ms steps, its replies.
            let rx = robot_pty.read(&mut buf)?;
            if !rx.is_empty() {
                stats.robot_rx_bytes += rx.len() as u64;
                last_robot_rx = Some(now_us);
                robot.emulator.receive(now_us, rx);
            }
            robot.advance(now_us, &mut tx);
            stats.dropped_bytes += robot_pty.write(&tx)?;
            let truth = match shared.lock() {
                Ok(mut s) => {
                    s.pose = robot.emulator.pose();
                    s.truth
                }
                Err(_) => None,
            };
            // The surgeon's posture, sampled by the ergonomic sensor while a controller is
            // there to read it (it talks to the robot).
            if now_us >= next_sample_us {
                next_sample_us = now_us + cfg.sensor_period_us;
                let t_s = script_time(cfg, now_us);
                if let Some(s) = &schedule
                    && let Some(p) = cfg.profile.as_ref().and_then(|p| p.phases.get(s.at(t_s).2))
                {
                    ergo.set_preference(Some(p));
                }
                let angles = ergo.update(
                    cfg.sensor_period_us as f64 * 1e-6,
                    &cfg.camera,
                    truth.as_ref(),
                );
                if last_robot_rx.is_some_and(|t| now_us.saturating_sub(t) < 1_000_000) {
                    let frame = crate::surgeon::ergo_frame(sensor_seq, now_us, &angles);
                    sensor_seq = sensor_seq.wrapping_add(1);
                    stats.sensor_samples += 1;
                    stats.dropped_bytes += sensor_pty.write(&frame)?;
                }
            }
            // Console: relayed both ways.
            let up = ctl_console.read(&mut buf)?;
            stats.console_relayed[0] += up.len() as u64;
            stats.dropped_bytes += op_console.write(up)?;
            let down = op_console.read(&mut buf)?;
            stats.console_relayed[1] += down.len() as u64;
            stats.dropped_bytes += ctl_console.write(down)?;
            Ok(())
        })();
        if let Err(e) = step {
            break Err(HilError::port("serve", "a served link", e));
        }
        std::thread::sleep(Duration::from_micros(500));
    };
    camera_stop.store(true, Ordering::Relaxed);
    let (sent, late) = camera.join().unwrap_or((0, 0));
    stats.frames_sent = sent;
    stats.frames_late = late;
    let _ = std::fs::remove_file(&config_path);
    result.map(|()| stats)
}

/// The surgeon's script time at `now_us`: the scenario's script, started again at its end.
fn script_time(cfg: &crate::scenario::ScenarioConfig, now_us: u64) -> f64 {
    (now_us as f64 * 1e-6) % cfg.seconds.max(1.0)
}

/// Renders the scene at the robot's pose at the frame rate and streams it to `to`,
/// reconnecting every half second while the controller is not there. Returns the frames sent
/// and the frames skipped as late.
fn camera_loop(
    cfg: &crate::scenario::ScenarioConfig,
    to: std::net::SocketAddr,
    shared: &std::sync::Mutex<Shared>,
    stop: &AtomicBool,
    t0: Instant,
) -> (u64, u64) {
    use crate::camera::{ScopePose, StereoRenderer, truth};
    use crate::surgeon::{SurgeonScript, TISSUE_Z};
    use autoscope_host::stream::{FrameSender, SourceFrame};
    use autoscope_protocol::stream::Layout;
    let cam = &cfg.camera;
    let script = match cfg.schedule() {
        Some(s) => SurgeonScript::procedure(s, cfg.seconds, cfg.seed),
        None => SurgeonScript::new(cfg.kind, cfg.seconds, cfg.seed),
    };
    let mut renderer = StereoRenderer::new(cam.clone(), cfg.seed, TISSUE_Z);
    let period = Duration::from_secs_f64(1.0 / cfg.frame_rate_hz);
    let (mut sent, mut late) = (0u64, 0u64);
    let mut sender: Option<FrameSender<io::BufWriter<std::net::TcpStream>>> = None;
    let mut next_connect = Instant::now();
    let (mut left, mut right) = (Vec::new(), Vec::new());
    let mut k = 0u64;
    let mut start = Instant::now();
    while !stop.load(Ordering::Relaxed) {
        if sender.is_none() {
            if Instant::now() < next_connect {
                std::thread::sleep(Duration::from_millis(20));
                continue;
            }
            next_connect = Instant::now() + Duration::from_millis(500);
            match std::net::TcpStream::connect_timeout(&to, Duration::from_millis(200)) {
                Ok(s) => {
                    // Frames are timed from the connection: the wait for a controller is
                    // not lateness.
                    k = 0;
                    start = Instant::now();
                    let _ = s.set_nodelay(true);
                    // A controller that stops reading must not keep serve from ending.
                    let _ = s.set_write_timeout(Some(Duration::from_secs(1)));
                    sender = Some(FrameSender::new(
                        io::BufWriter::with_capacity(1 << 16, s),
                        None,
                    ));
                }
                Err(_) => continue,
            }
        }
        let due = start + period.mul_f64(k as f64);
        let now = Instant::now();
        if now > due + period {
            late += 1;
            k += 1;
            continue;
        }
        if due > now {
            std::thread::sleep(due - now);
        }
        k += 1;
        let now_us = t0.elapsed().as_micros() as u64;
        let state = script.at(script_time(cfg, now_us));
        let pose = shared.lock().map_or(cfg.robot.initial, |s| s.pose);
        let spose = ScopePose::from_joints(pose[0], pose[1], pose[2]);
        let ioi = truth(cam, &spose, &state.instruments)
            .get(state.of_interest)
            .copied()
            .flatten();
        if let Ok(mut s) = shared.lock() {
            s.truth = ioi;
        }
        renderer.render(&spose, &state.instruments, &mut left, &mut right);
        left.extend_from_slice(&right);
        let frame = SourceFrame {
            width: cam.width as u16,
            height: cam.height as u16,
            layout: Layout::Separate,
            pixels: std::mem::take(&mut left),
        };
        let ok = sender
            .as_mut()
            .is_some_and(|s| s.send(&frame, now_us).is_ok());
        left = frame.pixels;
        if ok {
            sent += 1;
        } else {
            // The controller went away: connect again when it is back.
            sender = None;
        }
    }
    (sent, late)
}
