//! `autoscope rectify` and `autoscope calib-info`: an OpenCV stereo calibration applied to a
//! pair, and the rig's numbers.

use std::path::{Path, PathBuf};

use autoscope_firmware::calib::{Rectification, StereoCalibration};
use autoscope_firmware::image::Rgb8View;
use autoscope_firmware::rectify::RemapTable;
use autoscope_host::image_io::{RgbImage, load_rgb_pair, save_png_rgb};
use autoscope_host::{Failure, ValueError};
use clap::Args;
use serde_json::json;

/// `autoscope rectify`.
#[derive(Args, Debug)]
pub struct RectifyArgs {
    /// OpenCV stereo calibration (FileStorage YAML or XML).
    #[arg(long)]
    pub calib: PathBuf,
    /// Raw left image (PNG or JPEG).
    #[arg(long)]
    pub left: PathBuf,
    /// Raw right image.
    #[arg(long)]
    pub right: PathBuf,
    /// Rectified left image out (PNG).
    #[arg(long)]
    pub out_left: PathBuf,
    /// Rectified right image out (PNG).
    #[arg(long)]
    pub out_right: PathBuf,
    /// Free scaling as OpenCV's stereoRectify: -1 its default, 0 only valid pixels, 1 all of
    /// the source.
    #[arg(long, default_value_t = -1.0, allow_negative_numbers = true)]
    pub alpha: f64,
    /// Pixel aspect of the raw views, width over height (2: one eye of a squeezed side-by-side
    /// frame); the rectified views keep it. 1 is OpenCV's stereoRectify exactly.
    #[arg(long, default_value_t = 1.0)]
    pub pixel_aspect: f64,
}

/// `autoscope calib-info`.
#[derive(Args, Debug)]
pub struct CalibInfoArgs {
    /// OpenCV stereo calibration (FileStorage YAML or XML).
    #[arg(long)]
    pub calib: PathBuf,
    /// Report the disparity of a point this far from the lens, mm.
    #[arg(long)]
    pub working_distance_mm: Option<f64>,
    /// Millimetres per calibration unit (the unit of T: 1 when the chessboard was measured in
    /// mm).
    #[arg(long, default_value_t = 1.0)]
    pub unit_mm: f64,
    /// Free scaling, as `rectify --alpha`.
    #[arg(long, default_value_t = -1.0, allow_negative_numbers = true)]
    pub alpha: f64,
    /// Pixel aspect of the raw views, as `rectify --pixel-aspect`.
    #[arg(long, default_value_t = 1.0)]
    pub pixel_aspect: f64,
    /// Image size `WxH` when the file does not give one.
    #[arg(long, value_parser = parse_size)]
    pub image_size: Option<(usize, usize)>,
    /// Print JSON.
    #[arg(long)]
    pub json: bool,
}

/// `WxH` as the frame stream's sizes are given (each 1..=4096).
fn parse_size(s: &str) -> Result<(usize, usize), ValueError> {
    autoscope_host::stream::parse_size(s).map(|(w, h)| (usize::from(w), usize::from(h)))
}

fn check_alpha(alpha: f64, aspect: f64) -> Result<(), Failure> {
    if !(alpha.is_finite() && (-1.0..=1.0).contains(&alpha)) {
        return Err(Failure::BadInput(format!(
            "--alpha {alpha}: allowed -1..=1"
        )));
    }
    if !(aspect.is_finite() && (0.25..=4.0).contains(&aspect)) {
        return Err(Failure::BadInput(format!(
            "--pixel-aspect {aspect}: allowed 0.25..=4"
        )));
    }
    Ok(())
}

fn load(path: &Path, size: Option<(usize, usize)>) -> Result<StereoCalibration, Failure> {
    StereoCalibration::load(path, size)
        .map_err(|e| Failure::BadInput(format!("{}: {e}", path.display())))
}

/// Rectifies a raw pair with the calibration, through the core's fixed-point remap.
pub fn rectify(a: &RectifyArgs) -> Result<(), Failure> {
    check_alpha(a.alpha, a.pixel_aspect)?;
    let (left, right) = load_rgb_pair(&a.left, &a.right)?;
    let cal = load(&a.calib, Some((left.width, left.height)))?;
    let rect = cal.rectify_with_aspect(a.alpha, a.pixel_aspect);
    let tables = cal.remap_tables(&rect);
    let (w, h) = cal.size;
    for ((img, table), out) in [&left, &right]
        .into_iter()
        .zip(&tables)
        .zip([&a.out_left, &a.out_right])
    {
        let view = Rgb8View::packed(&img.data, w, h)
            .map_err(|e| Failure::BadInput(format!("image: {e}")))?;
        let t = RemapTable::new(table, w, h).map_err(|e| Failure::BadInput(e.to_string()))?;
        let mut data = vec![0u8; w * h * 3];
        t.apply(&view, &mut data)
            .map_err(|e| Failure::BadInput(e.to_string()))?;
        save_png_rgb(
            out,
            &RgbImage {
                width: w,
                height: h,
                data,
            },
        )?;
    }
    Ok(())
}

fn rows<const R: usize, const C: usize>(m: &nalgebra::SMatrix<f64, R, C>) -> Vec<Vec<f64>> {
    (0..R)
        .map(|r| (0..C).map(|c| m[(r, c)]).collect())
        .collect()
}

/// The largest difference between two rectifications, relative to each matrix's largest
/// element.
fn max_relative_difference(a: &Rectification, b: &Rectification) -> f64 {
    fn rel(x: &[f64], y: &[f64]) -> f64 {
        let scale = y.iter().fold(f64::MIN_POSITIVE, |m, v| m.max(v.abs()));
        x.iter()
            .zip(y)
            .fold(0.0, |m, (p, q)| m.max((p - q).abs() / scale))
    }
    [
        rel(a.r1.as_slice(), b.r1.as_slice()),
        rel(a.r2.as_slice(), b.r2.as_slice()),
        rel(a.p1.as_slice(), b.p1.as_slice()),
        rel(a.p2.as_slice(), b.p2.as_slice()),
    ]
    .into_iter()
    .fold(0.0, f64::max)
}

/// Prints the rig's rectified focal length, baseline, principal points and working disparity.
pub fn calib_info(a: &CalibInfoArgs) -> Result<(), Failure> {
    check_alpha(a.alpha, a.pixel_aspect)?;
    if !(a.unit_mm.is_finite() && a.unit_mm > 0.0) {
        return Err(Failure::BadInput(format!(
            "--unit-mm {}: a positive length",
            a.unit_mm
        )));
    }
    let cal = load(&a.calib, a.image_size)?;
    let r = cal.rectify_with_aspect(a.alpha, a.pixel_aspect);
    let baseline_mm = r.baseline() * a.unit_mm;
    let disparity = match a.working_distance_mm {
        Some(z) if z.is_finite() && z > 0.0 => Some(r.focal_px() * baseline_mm / z),
        Some(z) => {
            return Err(Failure::BadInput(format!(
                "--working-distance-mm {z}: a positive distance"
            )));
        }
        None => None,
    };
    let stored = cal
        .stored
        .as_ref()
        .filter(|_| a.alpha == -1.0 && a.pixel_aspect == 1.0)
        .map(|s| max_relative_difference(&r, s));
    let (w, h) = cal.size;
    let j = json!({
        "image_width": w,
        "image_height": h,
        "alpha": a.alpha,
        "pixel_aspect": a.pixel_aspect,
        "focal_px": r.focal_px(),
        "baseline": r.baseline(),
        "baseline_mm": baseline_mm,
        "principal_left": [r.p1[(0, 2)], r.p1[(1, 2)]],
        "principal_right": [r.p2[(0, 2)], r.p2[(1, 2)]],
        "working_distance_mm": a.working_distance_mm,
        "disparity_at_working_distance": disparity,
        "roi_left": r.roi[0],
        "roi_right": r.roi[1],
        "distortion_coefficients": [cal.left.distortion_len, cal.right.distortion_len],
        "R1": rows(&r.r1),
        "R2": rows(&r.r2),
        "P1": rows(&r.p1),
        "P2": rows(&r.p2),
        "Q": rows(&r.q),
        "stored_max_relative_difference": stored,
    });
    if a.json {
        println!("{j:#}");
    } else {
        println!("eyes {w} x {h}");
        println!("rectified focal length {:.3} px", r.focal_px());
        println!("baseline {:.4} units = {baseline_mm:.3} mm", r.baseline());
        println!(
            "principal points left ({:.2}, {:.2}), right ({:.2}, {:.2})",
            r.p1[(0, 2)],
            r.p1[(1, 2)],
            r.p2[(0, 2)],
            r.p2[(1, 2)]
        );
        if let (Some(z), Some(d)) = (a.working_distance_mm, disparity) {
            println!("disparity at {z} mm: {d:.2} px");
        }
        if let Some(d) = stored {
            println!("stored R1/R2/P1/P2 agree to {d:.2e} (relative)");
        }
    }
    Ok(())
}
