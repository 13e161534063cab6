//! `autoscope track`: runs the firmware's tracking core on a PNG and prints JSON.
//!
//! `autoscope track --image FRAME.png [--sbs | --pixel-aspect A]
//!  [--thresholds R=0..110,G=80..255,B=0..160,S=110..255] [--config FILE] [--overlay OUT.png]
//!  [--repeat N] --json`
//!
//! Output: `{"width":..,"height":..,"tips":[{"id":..,"x":..,"y":..,"area":..,"axis_deg":..,
//! "class":..}],"ms_median":..}` (plus `interest_id`, `n_components` and `conditions`).
//! Coordinates are pixels of the given image; `ms_median` is the median time of
//! `Tracker::process` alone over `--repeat` runs on this thread.

use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Instant;

use autoscope_firmware::image::Rgb8View;
use autoscope_firmware::track::end_on::EndOnModel;
use autoscope_firmware::track::{
    ColorClass, MAX_CLASSES, PixelAspect, Range8, TrackConfig, TrackOutput, TrackScratch, Tracker,
};
use autoscope_host::image_io::{load_rgb, save_png_rgb_bytes};
use autoscope_host::{Failure, ValueError};
use autoscope_rt::config::{TrackFile, apply_track_file};
use clap::Args;

/// Arguments of `autoscope track`.
#[derive(Args, Debug)]
#[command(after_help = "Example:\n  autoscope track --image frame.png --sbs \
                        --thresholds R=0..110,G=80..255,B=0..160,S=110..255 --overlay out.png --json\n\n\
                        Exit codes: 0 tracked (possibly nothing found); 2 bad arguments, \
                        image or configuration.")]
pub struct TrackArgs {
    /// The frame (8-bit RGB, RGBA or grey PNG).
    #[arg(long)]
    image: PathBuf,
    /// The image is a whole side-by-side frame; its left half is tracked.
    #[arg(long, conflicts_with = "pixel_aspect")]
    sbs: bool,
    /// Pixel aspect (width / height of one pixel, an integer 1..=4; 2 = one eye of a
    /// side-by-side frame).
    #[arg(long)]
    pixel_aspect: Option<f64>,
    /// Thresholds of marker class 0, e.g. `R=0..110,G=80..255,B=0..160,S=110..255`.
    #[arg(long)]
    thresholds: Option<String>,
    /// A TOML tracking configuration (see docs/tracking.md).
    #[arg(long)]
    config: Option<PathBuf>,
    /// The camera's horizontal field of view, degrees (principal point at the centre): places
    /// the apex of a pointed marker seen nearly end-on from the marker's shape (`[track]
    /// marker_radius_mm`, `tip_cone_mm` of `--config`; docs/tracking.md, section 4), as the
    /// controller does.
    #[arg(long)]
    hfov_deg: Option<f32>,
    /// Write the frame with the mask, the components and the tips drawn.
    #[arg(long)]
    overlay: Option<PathBuf>,
    /// Timed runs of the tracking core.
    #[arg(long, default_value_t = 1)]
    repeat: u32,
    /// Print JSON (the only output format).
    #[arg(long)]
    json: bool,
}

/// Parses `R=0..110,G=80..255,B=0..160,S=110..255` (any subset, any order) over `base`.
pub fn parse_thresholds(s: &str, base: ColorClass) -> Result<ColorClass, ValueError> {
    let mut c = base;
    for part in s.split(',').map(str::trim).filter(|p| !p.is_empty()) {
        let (name, r) = part
            .split_once('=')
            .ok_or_else(|| ValueError::new("threshold", part, "CHANNEL=LO..HI"))?;
        let (lo, hi) = r
            .split_once("..")
            .ok_or_else(|| ValueError::new("threshold", part, "CHANNEL=LO..HI"))?;
        let num = |v: &str| {
            v.trim().trim_start_matches('=').parse::<u8>().map_err(|_| {
                ValueError::new(
                    "threshold",
                    part,
                    format!("LO..HI within 0..=255, not {v:?}"),
                )
            })
        };
        let range = Range8::new(num(lo)?, num(hi)?);
        match name.trim().to_ascii_uppercase().as_str() {
            "R" => c.r = range,
            "G" => c.g = range,
            "B" => c.b = range,
            "S" => c.s = range,
            other => {
                return Err(ValueError::new("threshold channel", other, "R, G, B or S"));
            }
        }
    }
    Ok(c)
}

fn put(img: &mut [u8], w: usize, h: usize, x: i64, y: i64, c: [u8; 3]) {
    if x >= 0 && y >= 0 && (x as usize) < w && (y as usize) < h {
        let i = 3 * (y as usize * w + x as usize);
        img[i..i + 3].copy_from_slice(&c);
    }
}

fn line(img: &mut [u8], w: usize, h: usize, a: (f64, f64), b: (f64, f64), c: [u8; 3]) {
    let n = ((b.0 - a.0).abs().max((b.1 - a.1).abs()).ceil() as usize).max(1);
    for k in 0..=n {
        let t = k as f64 / n as f64;
        let x = a.0 + (b.0 - a.0) * t;
        let y = a.1 + (b.1 - a.1) * t;
        put(img, w, h, x.round() as i64, y.round() as i64, c);
    }
}

/// Draws the closed masks, the detections and the tips onto `img` (the whole image; the
/// tracked view is its left `view_w` columns).
fn draw_overlay(
    img: &mut [u8],
    w: usize,
    h: usize,
    view: &Rgb8View<'_>,
    cfg: &TrackConfig,
    out: &TrackOutput,
    scratch: &mut TrackScratch,
) -> Result<(), Failure> {
    const TINT: [[u8; 3]; MAX_CLASSES] =
        [[255, 0, 255], [0, 255, 255], [255, 255, 0], [255, 128, 0]];
    for (ci, class) in cfg.active_classes().iter().enumerate() {
        let mask = scratch
            .closed_mask(view, class, cfg.dilations, cfg.erosions)
            .map_err(|e| Failure::BadInput(e.to_string()))?;
        for y in 0..mask.height() {
            for x in 0..mask.width() {
                if mask.get(x, y) {
                    let i = 3 * (y * w + x);
                    for (p, t) in img[i..i + 3].iter_mut().zip(TINT[ci]) {
                        *p = ((u16::from(*p) + u16::from(t)) / 2) as u8;
                    }
                }
            }
        }
    }
    for d in out.detections() {
        let [x0, y0, x1, y1] = d.bbox.map(f64::from);
        let yellow = [255, 255, 0];
        line(img, w, h, (x0, y0), (x1, y0), yellow);
        line(img, w, h, (x1, y0), (x1, y1), yellow);
        line(img, w, h, (x1, y1), (x0, y1), yellow);
        line(img, w, h, (x0, y1), (x0, y0), yellow);
        let c = (f64::from(d.centroid[0]), f64::from(d.centroid[1]));
        let t = (f64::from(d.tip[0]), f64::from(d.tip[1]));
        line(img, w, h, c, t, [0, 200, 255]);
    }
    for i in out.instruments() {
        let (x, y) = (f64::from(i.x), f64::from(i.y));
        let red = [255, 0, 0];
        line(img, w, h, (x - 8.0, y), (x + 8.0, y), red);
        line(img, w, h, (x, y - 8.0), (x, y + 8.0), red);
    }
    Ok(())
}

/// Runs the command; exit code 0, 2 on bad arguments or files, 3 when the overlay cannot be
/// written.
pub fn run(args: TrackArgs) -> ExitCode {
    match run_inner(args) {
        Ok(json) => {
            println!("{json}");
            ExitCode::SUCCESS
        }
        Err(e) => {
            eprintln!("autoscope track: {e}");
            ExitCode::from(e.exit_code())
        }
    }
}

fn run_inner(args: TrackArgs) -> Result<String, Failure> {
    let _ = args.json;
    if args.repeat == 0 {
        return Err(Failure::BadInput("--repeat must be at least 1".into()));
    }
    let mut cfg = TrackConfig::default();
    let mut marker = TrackFile::marker_shape(None);
    if let Some(path) = &args.config {
        let text = std::fs::read_to_string(path)
            .map_err(|e| Failure::BadInput(format!("{}: {e}", path.display())))?;
        let f: TrackFile = toml::from_str(&text)
            .map_err(|e| Failure::BadInput(format!("{}: {e}", path.display())))?;
        marker = TrackFile::marker_shape(Some(&f));
        apply_track_file(&mut cfg, f)
            .map_err(|e| Failure::BadInput(format!("{}: {e}", path.display())))?;
    }
    let marker = marker.map_err(|e| Failure::BadInput(format!("configuration: {e}")))?;
    if let Some(t) = &args.thresholds {
        cfg.classes[0] = parse_thresholds(t, cfg.classes[0])?;
    }
    let aspect = match (args.sbs, args.pixel_aspect) {
        (true, _) => PixelAspect::SIDE_BY_SIDE,
        (false, None) => PixelAspect::SQUARE,
        (false, Some(a)) => {
            if a.fract() != 0.0 || !(1.0..=4.0).contains(&a) {
                return Err(Failure::BadInput(format!(
                    "--pixel-aspect {a}: expected an integer 1..=4"
                )));
            }
            PixelAspect::new(a as u8)
                .ok_or_else(|| Failure::BadInput(format!("--pixel-aspect {a}")))?
        }
    };
    let img = load_rgb(&args.image)?;
    let (mut rgb, w, h) = (img.data, img.width, img.height);
    let full = Rgb8View::packed(&rgb, w, h).map_err(|e| Failure::BadInput(e.to_string()))?;
    let view = if args.sbs {
        full.split_side_by_side()
            .map_err(|e| Failure::BadInput(e.to_string()))?
            .0
    } else {
        full
    };
    if let Some(hfov) = args.hfov_deg {
        if !(10.0..=170.0).contains(&hfov) {
            return Err(Failure::BadInput(format!(
                "--hfov-deg {hfov}: expected 10..=170 degrees"
            )));
        }
        cfg.end_on = marker.map(|shape| {
            EndOnModel::for_view(
                (view.width(), view.height()),
                f32::from(aspect.get()),
                hfov,
                shape,
            )
        });
    }
    let mut tracker =
        Tracker::new(cfg).map_err(|e| Failure::BadInput(format!("configuration: {e}")))?;
    let mut scratch = Box::new(TrackScratch::new());
    let mut times = Vec::with_capacity(args.repeat as usize);
    let mut out = TrackOutput::default();
    for _ in 0..args.repeat {
        let t = Instant::now();
        out = tracker
            .process(&view, aspect, &mut scratch)
            .map_err(|e| Failure::BadInput(e.to_string()))?;
        times.push(t.elapsed().as_secs_f64() * 1e3);
    }
    times.sort_by(f64::total_cmp);
    let ms_median = times[times.len() / 2];
    let tips: Vec<_> = out
        .instruments()
        .iter()
        .filter(|i| i.frames_since_seen == 0)
        .map(|i| {
            serde_json::json!({
                "id": i.id,
                "x": (f64::from(i.x) * 1000.0).round() / 1000.0,
                "y": (f64::from(i.y) * 1000.0).round() / 1000.0,
                "area": i.area,
                "axis_deg": (f64::from(i.axis_deg) * 100.0).round() / 100.0,
                "class": i.class,
            })
        })
        .collect();
    let conditions: Vec<&str> = out.conditions.names().collect();
    if let Some(path) = &args.overlay {
        let src = rgb.clone();
        let v = Rgb8View::packed(&src, w, h).map_err(|e| Failure::BadInput(e.to_string()))?;
        let v = if args.sbs {
            v.split_side_by_side()
                .map_err(|e| Failure::BadInput(e.to_string()))?
                .0
        } else {
            v
        };
        draw_overlay(&mut rgb, w, h, &v, tracker.config(), &out, &mut scratch)?;
        save_png_rgb_bytes(path, w, h, &rgb)?;
    }
    let json = serde_json::json!({
        "width": w,
        "height": h,
        "tips": tips,
        "ms_median": (ms_median * 10000.0).round() / 10000.0,
        "interest_id": out.interest.map(|i| i.id),
        "n_components": out.n_components,
        "conditions": conditions,
    });
    Ok(json.to_string())
}
