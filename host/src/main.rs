//! `autoscope`: the host tools around the Autoscope real-time box.
//!
//! Exit codes: 0 success, 1 the command ran and found a problem (e.g. a replay mismatch),
//! 2 bad arguments or input files, 3 an I/O or device error (missing, busy or vanished port).

use std::process::ExitCode;

use autoscope_host::{
    console, exit_with, explain, export_mcap, export_views, fit_potential, record_cmd, replay,
    run_video, stream, tune,
};
use clap::{Parser, Subcommand};

mod calib_cmd;
mod stereo;
mod track;

/// Host tools for the Autoscope robotic laparoscope controller.
#[derive(Parser)]
#[command(
    name = "autoscope",
    version,
    about,
    after_help = "Exit codes: 0 success; 1 the command ran and found a problem (e.g. a replay \
                  mismatch); 2 bad arguments or input files; 3 an I/O or device error (missing, \
                  busy or vanished port)."
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Print the protocol's limits and version.
    Info,
    /// Track instruments in a PNG frame with the firmware's core; prints JSON.
    Track(track::TrackArgs),
    /// Run the stereo engine on a rectified pair, score it against ground truth, time it.
    EvalStereo(stereo::EvalArgs),
    /// Side-by-side frame or video in, side-by-side out: left RGB | grey disparity (the
    /// research's depth unit; --json for its frame rate).
    Depth(stereo::DepthArgs),
    /// Fit attractor wells to recorded desired views (CSV t,x,y,d) and write the potential file.
    FitPotential(fit_potential::Args),
    /// Live telemetry and control of the controller over its console serial port.
    Console(console::ConsoleArgs),
    /// Send stereo frames to the controller over the frame stream (TCP).
    Stream(stream::StreamArgs),
    /// Propose marker colour thresholds from regions of a frame; write a mask overlay PNG.
    Tune(tune::TuneArgs),
    /// Check, repair (--truncate) and print crash-safe recordings.
    Record(record_cmd::RecordArgs),
    /// Re-run the controller on an `autoscope-rt --record` recording; report whether its
    /// outputs match bit for bit.
    Replay(replay::ReplayArgs),
    /// Rectify a raw stereo pair with an OpenCV stereo calibration (PNG out).
    Rectify(calib_cmd::RectifyArgs),
    /// A stereo calibration's rectified focal length, baseline, principal points and
    /// working disparity.
    CalibInfo(calib_cmd::CalibInfoArgs),
    /// Run the controller over a recorded side-by-side stereo video against a virtual holder
    /// that never moves: cycles.csv, an annotated video, a JSON summary.
    RunVideo(run_video::RunVideoArgs),
    /// The views a controller measured in recordings (t,x,y,d,activity CSV for fit-potential).
    ExportViews(export_views::ExportViewsArgs),
    /// Why a recorded run moved: one line per change of the command sent, with the check
    /// behind it.
    Explain(explain::ExplainArgs),
    /// A recording as MCAP for Foxglove: the left image with the tip and desired view drawn on
    /// it, decisions, telemetry, events, robot traffic and ergonomics, each on its own channel.
    ExportMcap(export_mcap::ExportMcapArgs),
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    match cli.command {
        Command::Info => {
            println!(
                "autoscope {} (protocol version {})",
                env!("CARGO_PKG_VERSION"),
                autoscope_protocol::VERSION
            );
            ExitCode::SUCCESS
        }
        Command::Track(args) => track::run(args),
        Command::EvalStereo(a) => match stereo::eval(&a) {
            Ok(j) => {
                println!("{j}");
                ExitCode::SUCCESS
            }
            Err(e) => {
                eprintln!("eval-stereo: {e}");
                ExitCode::from(e.exit_code())
            }
        },
        Command::Depth(a) => exit_with(stereo::depth(&a)),
        Command::FitPotential(args) => fit_potential::run(&args),
        Command::Console(args) => exit_with(console::run(args)),
        Command::Stream(args) => exit_with(stream::run(args)),
        Command::Tune(args) => exit_with(tune::run(args)),
        Command::Record(args) => exit_with(record_cmd::run(args)),
        Command::Replay(args) => exit_with(replay::run(args)),
        Command::ExportViews(a) => exit_with(export_views::run(&a)),
        Command::Explain(a) => exit_with(explain::run(&a)),
        Command::ExportMcap(a) => exit_with(export_mcap::run(&a)),
        Command::Rectify(a) => exit_with(calib_cmd::rectify(&a)),
        Command::CalibInfo(a) => exit_with(calib_cmd::calib_info(&a)),
        Command::RunVideo(a) => exit_with(run_video::run(&a).map(|s| {
            if a.json {
                println!("{}", run_video::summary_json(&s));
            } else {
                println!(
                    "{} frames, tip valid in {:.2} %, median cycle {:.2} ms; commands {:?}; \
                     wrote {}",
                    s.frames,
                    s.tip_valid_pct,
                    s.ms_median,
                    s.commands,
                    a.out.display()
                );
            }
        })),
    }
}
