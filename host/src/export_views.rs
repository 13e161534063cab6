//! `autoscope export-views FILE.aslog [FILE.aslog ...] --out VIEWS.csv`: the views a
//! controller measured in recorded sessions, as the `t,x,y,d,activity` CSV that
//! `autoscope fit-potential` reads.
//!
//! A view is one cycle's telemetry with a valid tip: its controller time (s), the tip's image
//! position and disparity (px, from the telemetry's 1/16 px), and the activity (0..1). The
//! telemetry is read where each recorder sees it: the console bytes a controller wrote
//! (`autoscope-rt --record`, `autoscope-hil run --record`) or the bytes a console read
//! (`autoscope console --record`). A damaged region is skipped (the decoder resynchronises
//! on the next frame) and counted in the summary; the views around it are kept.

use std::path::{Path, PathBuf};

use autoscope_protocol::console::{
    ACTIVITY_SCALE, ControllerMessage, POSITION_SCALE, TelemetryFlags,
};
use clap::Args;

use crate::Failure;
use crate::recording_messages::{self, Item};

/// Arguments of `autoscope export-views`.
#[derive(Args, Debug)]
#[command(
    after_help = "Example:\n  autoscope-hil run --scenario procedure --profile surgeon-a \
                        --controller assistant --record s1.aslog\n  \
                        autoscope export-views s1.aslog s2.aslog --out views.csv\n  \
                        autoscope fit-potential --input views.csv --out potential.toml\n\n\
                        Exit codes: 0 written; 2 a file is not a recording or holds no \
                        telemetry; 3 the output cannot be written."
)]
pub struct ExportViewsArgs {
    /// Recordings written by `autoscope-rt --record`, `autoscope-hil run --record` or
    /// `autoscope console --record`.
    #[arg(required = true, value_name = "FILE.aslog")]
    pub files: Vec<PathBuf>,
    /// The CSV to write (`t,x,y,d,activity`).
    #[arg(long, value_name = "VIEWS.csv")]
    pub out: PathBuf,
    /// Print the summary as one JSON object.
    #[arg(long)]
    pub json: bool,
}

/// One measured view: `[t s, x px, y px, d px, activity]`.
pub type ViewRow = [f64; 5];

/// What one recording gave.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct FileViews {
    /// The recording.
    pub file: String,
    /// Telemetry messages read.
    pub telemetry: u64,
    /// Of which with a valid tip (the views written).
    pub views: u64,
    /// Bytes skipped as damaged (a corrupt region or a torn tail).
    pub damaged_bytes: u64,
}

/// The views of one recording, in the order they were recorded, with its summary.
pub fn views_of_recording(path: &Path) -> Result<(Vec<ViewRow>, FileViews), Failure> {
    let name = path.display().to_string();
    let mut rows = Vec::new();
    let mut telemetry = 0;
    let read = recording_messages::read(path, |item| {
        let Item::Controller(_, _, ControllerMessage::Telemetry(t)) = item else {
            return;
        };
        telemetry += 1;
        if !t.flags.contains(TelemetryFlags::TIP_VALID) {
            return;
        }
        let px = |v: i32| f64::from(v) / f64::from(POSITION_SCALE);
        rows.push([
            t.time_us as f64 / 1e6,
            px(t.tip[0]),
            px(t.tip[1]),
            px(t.tip[2]),
            f64::from(t.activity) / f64::from(ACTIVITY_SCALE),
        ]);
    })?;
    if telemetry == 0 {
        return Err(Failure::BadInput(format!(
            "{name}: holds no controller telemetry (was the console link recorded?)"
        )));
    }
    let summary = FileViews {
        file: name,
        telemetry,
        views: rows.len() as u64,
        damaged_bytes: read.damaged_bytes,
    };
    Ok((rows, summary))
}

/// Writes views as the `t,x,y,d,activity` CSV (`autoscope fit-potential`'s input).
pub fn write_views_csv(path: &Path, views: &[ViewRow]) -> csv::Result<()> {
    let mut w = csv::Writer::from_path(path)?;
    w.write_record(["t", "x", "y", "d", "activity"])?;
    for v in views {
        w.write_record([
            format!("{:.4}", v[0]),
            format!("{:.3}", v[1]),
            format!("{:.3}", v[2]),
            format!("{:.4}", v[3]),
            format!("{:.4}", v[4]),
        ])?;
    }
    Ok(w.flush()?)
}

/// `autoscope export-views`.
pub fn run(args: &ExportViewsArgs) -> Result<(), Failure> {
    let mut all = Vec::new();
    let mut files = Vec::new();
    for f in &args.files {
        let (rows, summary) = views_of_recording(f)?;
        all.extend(rows);
        files.push(summary);
    }
    write_views_csv(&args.out, &all)
        .map_err(|e| Failure::Device(format!("{}: {e}", args.out.display())))?;
    if args.json {
        let j = serde_json::json!({
            "out": args.out.display().to_string(),
            "views": all.len(),
            "files": files,
        });
        println!("{j}");
    } else {
        for s in &files {
            let damaged = if s.damaged_bytes > 0 {
                format!(" ({} damaged bytes skipped)", s.damaged_bytes)
            } else {
                String::new()
            };
            eprintln!(
                "{}: {} views of {} telemetry messages{damaged}",
                s.file, s.views, s.telemetry
            );
        }
        println!("{} views written to {}", all.len(), args.out.display());
    }
    Ok(())
}
