//! The real three-process set-up on one machine, as README.md gives it: `autoscope-hil serve`
//! (the emulated robot, surgeon and endoscope in real time, its links as pty devices),
//! `autoscope-rt --config` on the configuration serve wrote, and `autoscope console --port`
//! on serve's console link. Each is its own process, talking only through the ptys and the
//! frame stream. The console sees frames tracked, arms the controller, sees the served robot
//! move (its pose in ROBOT_HEALTH) and stand after an emergency stop.

use std::io::{BufRead, BufReader, Write};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::mpsc;
use std::time::{Duration, Instant};

const WAIT: Duration = Duration::from_secs(60);

/// A workspace binary next to this test's own (cargo test --workspace builds them all).
fn workspace_bin(name: &str) -> PathBuf {
    let exe = std::env::current_exe().expect("test executable");
    let dir = exe
        .parent()
        .and_then(Path::parent)
        .expect("target directory");
    let bin = dir.join(name);
    assert!(
        bin.exists(),
        "{} is not built: run the workspace's tests (cargo test --workspace), which build \
         autoscope-rt and autoscope too",
        bin.display()
    );
    bin
}

/// Kills the process when the test ends, passed or not.
struct Reaped(Child);

impl Drop for Reaped {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

/// Lines of `child`'s stdout and stderr, each tagged with `tag`.
fn lines_of(child: &mut Child, tag: &'static str, tx: &mpsc::Sender<(String, String)>) {
    let out = child.stdout.take().expect("piped stdout");
    let err = child.stderr.take().expect("piped stderr");
    for (stream, kind) in [
        (Box::new(out) as Box<dyn std::io::Read + Send>, "out"),
        (Box::new(err), "err"),
    ] {
        let tx = tx.clone();
        std::thread::spawn(move || {
            for l in BufReader::new(stream).lines().map_while(Result::ok) {
                let _ = tx.send((format!("{tag}:{kind}"), l));
            }
        });
    }
}

fn wait_for(
    rx: &mpsc::Receiver<(String, String)>,
    seen: &mut Vec<(String, String)>,
    what: &str,
    pred: impl Fn(&str, &str) -> bool,
) -> String {
    let t0 = Instant::now();
    while t0.elapsed() < WAIT {
        match rx.recv_timeout(Duration::from_millis(200)) {
            Ok((tag, l)) => {
                let hit = pred(&tag, &l);
                seen.push((tag, l.clone()));
                if hit {
                    return l;
                }
            }
            Err(mpsc::RecvTimeoutError::Timeout) => {}
            Err(mpsc::RecvTimeoutError::Disconnected) => break,
        }
    }
    let tail: Vec<String> = seen
        .iter()
        .rev()
        .take(40)
        .rev()
        .map(|(t, l)| format!("{t}: {l}"))
        .collect();
    panic!("never saw {what}; the last lines:\n{}", tail.join("\n"));
}

/// The processes spawn threads and ptys: one test at a time keeps the two cores for them.
static SERIAL: std::sync::Mutex<()> = std::sync::Mutex::new(());

fn serial() -> std::sync::MutexGuard<'static, ()> {
    SERIAL.lock().unwrap_or_else(|e| e.into_inner())
}

/// `autoscope-hil serve` and `autoscope-rt` on its configuration, as separate processes.
struct World {
    ports: PathBuf,
    config: PathBuf,
    stream_to: String,
    serve: Reaped,
    rt: Reaped,
}

impl World {
    fn start(
        dir: &Path,
        tx: &mpsc::Sender<(String, String)>,
        rx: &mpsc::Receiver<(String, String)>,
        seen: &mut Vec<(String, String)>,
    ) -> Self {
        let ports = dir.join("ports");
        let port = std::net::TcpListener::bind("127.0.0.1:0")
            .unwrap()
            .local_addr()
            .unwrap()
            .port();
        let stream_to = format!("127.0.0.1:{port}");
        let mut serve = Reaped(
            Command::new(env!("CARGO_BIN_EXE_autoscope-hil"))
                .args([
                    "serve",
                    "--scenario",
                    "follow",
                    "--seed",
                    "3",
                    "--ports-dir",
                ])
                .arg(&ports)
                .args(["--stream-to", &stream_to, "--seconds", "120"])
                .stdout(Stdio::piped())
                .stderr(Stdio::piped())
                .spawn()
                .expect("spawn autoscope-hil serve"),
        );
        lines_of(&mut serve.0, "serve", tx);
        let banner = wait_for(rx, seen, "serve's banner", |t, l| {
            t == "serve:out" && l.contains("links in")
        });
        assert!(banner.contains(&ports.display().to_string()), "{banner}");
        let config = ports.join("rt.toml");
        let mut rt = Reaped(
            Command::new(workspace_bin("autoscope-rt"))
                .arg("--config")
                .arg(&config)
                .stdout(Stdio::piped())
                .stderr(Stdio::piped())
                .spawn()
                .expect("spawn autoscope-rt"),
        );
        lines_of(&mut rt.0, "rt", tx);
        Self {
            ports,
            config,
            stream_to,
            serve,
            rt,
        }
    }
}

fn json(l: &str) -> serde_json::Value {
    serde_json::from_str(l).unwrap_or(serde_json::Value::Null)
}

#[test]
fn serve_rt_and_console_run_as_three_processes_over_ptys_and_the_frame_stream() {
    let _serial = serial();
    let dir = tempfile::tempdir().unwrap();
    let (tx, rx) = mpsc::channel();
    let mut seen = Vec::new();
    let mut w = World::start(dir.path(), &tx, &rx, &mut seen);
    let (ports, config, stream_to) = (w.ports.clone(), w.config.clone(), w.stream_to.clone());
    let text = std::fs::read_to_string(&config).unwrap();
    assert!(text.contains(stream_to.as_str()), "{text}");
    // A second serve on the same directory is refused, and leaves the first one's links.
    let second = Command::new(env!("CARGO_BIN_EXE_autoscope-hil"))
        .args(["serve", "--seconds", "1", "--ports-dir"])
        .arg(&ports)
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&second.stderr);
    assert_eq!(second.status.code(), Some(3), "{err}");
    assert!(err.contains("another autoscope-hil serve"), "{err}");
    for link in ["robot", "sensor", "console", "controller-console"] {
        let p = ports.join(link);
        assert!(
            std::fs::symlink_metadata(&p).is_ok_and(|m| m.file_type().is_symlink()),
            "{} is not a link",
            p.display()
        );
    }
    let mut console = Reaped(
        Command::new(workspace_bin("autoscope"))
            .args(["console", "--json", "--wait", "--port"])
            .arg(ports.join("console"))
            .stdin(Stdio::piped())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .expect("spawn autoscope console"),
    );
    lines_of(&mut console.0, "console", &tx);
    let mut stdin = console.0.stdin.take().unwrap();
    let is_console = |t: &str| t == "console:out";

    // The endoscope's frames reach the controller, which finds the instrument.
    wait_for(&rx, &mut seen, "a tracked tip", |t, l| {
        is_console(t) && json(l)["type"] == "telemetry" && json(l)["tip_valid"] == true
    });
    let first = wait_for(&rx, &mut seen, "a robot report with a pose", |t, l| {
        is_console(t) && json(l)["type"] == "robot_health" && json(l)["pan_deg"].is_number()
    });
    let pose = |l: &str| {
        let v = json(l);
        [v["pan_deg"].as_f64(), v["tilt_deg"].as_f64()]
    };
    let start = pose(&first);

    // Armed, it drives the served robot: the pose the robot reports changes.
    writeln!(stdin, "arm").unwrap();
    wait_for(&rx, &mut seen, "the controller tracking", |t, l| {
        is_console(t) && json(l)["type"] == "telemetry" && json(l)["state"] == "tracking"
    });
    wait_for(
        &rx,
        &mut seen,
        "the robot moved by the controller",
        |t, l| {
            is_console(t) && json(l)["type"] == "robot_health" && {
                let p = pose(l);
                p.iter()
                    .zip(&start)
                    .any(|(a, b)| matches!((a, b), (Some(a), Some(b)) if (a - b).abs() > 0.2))
            }
        },
    );

    // The emergency stop: E-STOPPED, and the robot reports standing still.
    writeln!(stdin, "estop").unwrap();
    wait_for(&rx, &mut seen, "e-stopped telemetry", |t, l| {
        is_console(t) && json(l)["type"] == "telemetry" && json(l)["state"] == "e-stopped"
    });
    // Standing: five reports in a row (about 0.7 s) still, at one pose.
    let still_run = std::cell::RefCell::new((0u32, [None, None]));
    wait_for(
        &rx,
        &mut seen,
        "the robot standing after the e-stop",
        |t, l| {
            if !(is_console(t) && json(l)["type"] == "robot_health") {
                return false;
            }
            let mut run = still_run.borrow_mut();
            let p = pose(l);
            if json(l)["moving"] == false && p == run.1 {
                run.0 += 1;
            } else {
                *run = (0, p);
            }
            run.0 >= 5
        },
    );

    // `status` answered before the console quits.
    writeln!(stdin, "status").unwrap();
    writeln!(stdin, "quit").unwrap();
    wait_for(&rx, &mut seen, "the status report", |t, l| {
        is_console(t) && json(l)["type"] == "status"
    });
    let status = console.0.wait().unwrap();
    assert!(status.success(), "console exited with {status}");

    // The controller and the world end on a signal, the world removing its links.
    for child in [&w.rt.0, &w.serve.0] {
        let _ = Command::new("kill")
            .args(["-TERM", &child.id().to_string()])
            .status();
    }
    let summary = wait_for(&rx, &mut seen, "serve's summary", |t, l| {
        t == "serve:err" && l.contains("frames sent")
    });
    assert!(w.serve.0.wait().unwrap().success(), "{summary}");
    let sent: u64 = summary
        .split("serve: ")
        .nth(1)
        .and_then(|s| s.split(' ').next())
        .and_then(|n| n.parse().ok())
        .unwrap_or(0);
    assert!(sent > 10, "{summary}");
    for left in [
        "robot",
        "sensor",
        "console",
        "controller-console",
        "rt.toml",
        "serve.pid",
    ] {
        assert!(
            std::fs::symlink_metadata(ports.join(left)).is_err(),
            "{left} left behind in {}",
            ports.display()
        );
    }
}

/// A tmux server of its own, 80 x 24, running one command; killed when dropped.
struct Tmux {
    socket: String,
}

impl Tmux {
    fn start(cmd: &str) -> Self {
        let socket = format!("autoscope-test-{}", std::process::id());
        let ok = Command::new("tmux")
            .args(["-L", &socket, "new-session", "-d", "-x", "80", "-y", "24"])
            .args(["-s", "console", cmd])
            .env("TERM", "xterm-256color")
            .status()
            .map_err(|e| format!("{e}"));
        assert!(
            ok.as_ref().is_ok_and(|s| s.success()),
            "tmux could not start ({ok:?}); the TUI test needs tmux (apt-get install tmux)"
        );
        Self { socket }
    }

    fn screen(&self) -> String {
        let out = Command::new("tmux")
            .args(["-L", &self.socket, "capture-pane", "-p", "-t", "console"])
            .output()
            .expect("tmux capture-pane");
        String::from_utf8_lossy(&out.stdout).into_owned()
    }

    fn keys(&self, keys: &[&str]) {
        let ok = Command::new("tmux")
            .args(["-L", &self.socket, "send-keys", "-t", "console"])
            .args(keys)
            .status()
            .expect("tmux send-keys");
        assert!(ok.success());
    }

    /// Waits until the screen satisfies `pred`; returns it.
    fn wait(&self, what: &str, pred: impl Fn(&str) -> bool) -> String {
        let t0 = Instant::now();
        let mut s = String::new();
        while t0.elapsed() < WAIT {
            s = self.screen();
            if pred(&s) {
                return s;
            }
            std::thread::sleep(Duration::from_millis(100));
        }
        panic!("the console never showed {what}; its screen:\n{s}");
    }
}

impl Drop for Tmux {
    fn drop(&mut self) {
        let _ = Command::new("tmux")
            .args(["-L", &self.socket, "kill-server"])
            .status();
    }
}

/// The operator's TUI, tried the way a person tries it: in tmux at 80 x 24, against the real
/// runtime and the served world; every assertion is on the captured screen.
#[test]
fn the_console_tui_under_tmux_shows_the_live_controller_and_says_when_it_is_gone() {
    let _serial = serial();
    let dir = tempfile::tempdir().unwrap();
    let (tx, rx) = mpsc::channel();
    let mut seen = Vec::new();
    let mut w = World::start(dir.path(), &tx, &rx, &mut seen);
    let cmd = format!(
        "{} console --port {}",
        workspace_bin("autoscope").display(),
        w.ports.join("console").display()
    );
    let tmux = Tmux::start(&cmd);

    // Live: the controller's state, the robot panel with the pose and the camera rate, the
    // link counters on the border and the whole footer, all inside 80 x 24.
    let fps_of = |s: &str| -> f64 {
        s.lines()
            .find_map(|l| l.split("cam ").nth(1))
            .and_then(|r| r.split(' ').next())
            .and_then(|v| v.parse().ok())
            .unwrap_or(0.0)
    };
    let s = tmux.wait("the disarmed controller with the robot and camera", |s| {
        s.contains("state DISARMED") && s.contains("pan ") && fps_of(s) > 5.0
    });
    for want in [
        "link up",
        "reconnects",
        "q quit",
        "robot rx",
        "sensor rx",
        "console rx",
    ] {
        assert!(s.contains(want), "{want:?} missing:\n{s}");
    }

    // One key arms; the decisions panel explains the commands.
    tmux.keys(&["a"]);
    let s = tmux.wait("the armed controller tracking", |s| {
        s.contains("state TRACKING") || s.contains("state HOLDING")
    });
    assert!(s.contains("decisions (newest first)"), "{s}");

    // SPACE: the e-stop is sent, confirmed by the controller's state.
    tmux.keys(&["Space"]);
    let s = tmux.wait("the e-stopped controller", |s| {
        s.contains("state E-STOPPED")
    });
    assert!(
        s.contains("sent EMERGENCY STOP") || s.contains("emergency_stop"),
        "{s}"
    );
    // After an e-stop one `a` does not re-arm: it asks for the word.
    tmux.keys(&["a"]);
    tmux.wait("the re-arm prompt", |s| {
        s.contains("RE-ARM after an e-stop")
    });
    tmux.keys(&["Escape"]);
    std::thread::sleep(Duration::from_millis(500));
    assert!(tmux.screen().contains("state E-STOPPED"));

    // The controller dies: within a second the console says its state is old.
    let _ = w.rt.0.kill();
    let _ = w.rt.0.wait();
    let t0 = Instant::now();
    let s = tmux.wait("the stale-telemetry banner", |s| {
        s.contains("NO TELEMETRY FOR")
    });
    // The banner's own age of the silence, read off the first screen that shows it (the
    // screen is polled, so the wall clock here would also count the polling).
    let age: f64 = s
        .split("NO TELEMETRY FOR ")
        .nth(1)
        .and_then(|r| r.split(' ').next())
        .and_then(|v| v.parse().ok())
        .unwrap_or(f64::MAX);
    assert!(age <= 1.0, "shown only after {age} s of silence:\n{s}");
    assert!(t0.elapsed() < Duration::from_secs(3), "{s}");
    assert!(s.contains("(old)"), "{s}");
    drop(tmux);
    let _ = w.serve.0.kill();
}
