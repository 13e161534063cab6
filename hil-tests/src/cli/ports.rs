//! The commands on serial ports: the controller served to an external program, the emulated
//! robot in real time, and the robot conformance check.

use super::*;

pub(crate) fn serve(
    scenario: &str,
    seed: u64,
    ports_dir: PathBuf,
    stream_to: std::net::SocketAddr,
    view: &ViewArgs,
    seconds: Option<f64>,
) -> ExitCode {
    use autoscope_hil::serve::{CONSOLE_LINK, ServeOptions, serve_world};
    let (controller, profile, potential) = (
        view.controller,
        view.profile.as_deref(),
        view.potential.as_deref(),
    );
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

pub(crate) fn robot(
    link: &autoscope_hil::serve::ServeArgs,
    defect: autoscope_hil::robot::RobotDefect,
) -> ExitCode {
    use autoscope_hil::robot::RobotConfig;
    use autoscope_hil::serve::serve_robot;
    let mut link = match link.open() {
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

pub(crate) fn conformance(port: &str, baud: u32, json: bool) -> ExitCode {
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
        if let Err(code) = print_json(&report) {
            return code;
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
