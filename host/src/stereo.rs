//! `autoscope eval-stereo` and `autoscope depth`: the firmware stereo engine on image files.

use std::fs;

use std::path::{Path, PathBuf};
use std::time::Instant;

use autoscope_firmware::image::{Gray8Mut, Gray8View, Rgb8View};
use autoscope_firmware::stereo::{
    Backend, BandPolicy, DISP_FRAC_BITS, DISP_STEP, StereoConfig, compute_disparity, disparity_px,
    downsample2, scratch_len_for, self_test_scratch_len, verified_backend,
};
use autoscope_host::image_io::{load_rgb, load_rgb_pair, save_png_rgb_bytes};
use autoscope_host::video::Encoding;
use autoscope_host::{Failure, depth_video};
use clap::{Args, ValueEnum};
use serde::Deserialize;

use autoscope_rt::clock::thread_cpu_ms;

/// Arguments of `autoscope eval-stereo`.
#[derive(Args, Debug)]
#[command(
    after_help = "Example:\n  autoscope eval-stereo --left data/aloe/aloeL.jpg \
                        --right data/aloe/aloeR.jpg --max-disp 224 --gt data/aloe/aloeGT.png --json\n\n\
                        Exit codes: 0 evaluated; 2 bad arguments, images or configuration."
)]
pub struct EvalArgs {
    /// Left image (PNG or JPEG).
    #[arg(long)]
    pub left: PathBuf,
    /// Right image (PNG or JPEG).
    #[arg(long)]
    pub right: PathBuf,
    /// Disparity range 0..D (rounded up to a multiple of 16 for the engine).
    #[arg(long)]
    pub max_disp: u16,
    /// Ground truth of the left image: PNG (value / scale, 0 = unknown) or PFM (inf or 0 =
    /// unknown).
    #[arg(long)]
    pub gt: Option<PathBuf>,
    /// Ground-truth scale: GT value = disparity * scale (PNG only).
    #[arg(long, default_value_t = 1.0)]
    pub gt_scale: f64,
    /// Write the left disparity as Middlebury PFM (invalid = +inf).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Timed runs (median reported).
    #[arg(long, default_value_t = 5)]
    pub repeat: u32,
    /// JSON file overriding fields of the engine configuration.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Implementation of the inner loops.
    #[arg(long, value_enum, default_value_t = BackendArg::Auto)]
    pub backend: BackendArg,
    /// Halve both images first (2 x 2 box, firmware `downsample2`); scores then need a GT of
    /// the halved size. For timing the half-resolution map of the control cycle.
    #[arg(long)]
    pub half: bool,
    /// Print the result as one JSON object (the only output format).
    #[arg(long)]
    pub json: bool,
}

/// Arguments of `autoscope depth`.
#[derive(Args, Debug)]
#[command(
    after_help = "Example:\n  autoscope depth --sbs frame_sbs.png --out depth_sbs.png --max-disp 64\n\n\
                        Exit codes: 0 written; 2 bad arguments, image or configuration."
)]
#[command(group(clap::ArgGroup::new("input").required(true).args(["sbs", "video"])))]
pub struct DepthArgs {
    /// Side-by-side frame, left | right (PNG or JPEG); the output is a PNG.
    #[arg(long)]
    pub sbs: Option<PathBuf>,
    /// Side-by-side video, left eye | right eye (any container ffmpeg reads, e.g. FHD with two
    /// 960 x 1080 eyes); the output is a video.
    #[arg(long, conflicts_with = "sbs")]
    pub video: Option<PathBuf>,
    /// Output: left RGB | grey disparity (grey = round(255 d / max_disp), black = invalid);
    /// a PNG for --sbs, a video (H.264, or FFV1 with --lossless) for --video.
    #[arg(long)]
    pub out: PathBuf,
    /// Disparity range, eye pixels (rounded up to a multiple of 16).
    #[arg(long, default_value_t = 64)]
    pub max_disp: u16,
    /// Frames computed at once (--video), one per thread; the maps do not depend on it.
    #[arg(long, default_value_t = 1)]
    pub threads: usize,
    /// Write the output video losslessly (FFV1 in Matroska) instead of H.264 (--video).
    #[arg(long)]
    pub lossless: bool,
    /// Print `{"frames","fps","ms_median","ms_max","width","height","max_disp","threads"}`
    /// (--video; width and height are one eye's, the map's).
    #[arg(long)]
    pub json: bool,
    /// JSON file overriding fields of the engine configuration.
    #[arg(long)]
    pub config: Option<PathBuf>,
}

/// `--backend` values.
#[derive(ValueEnum, Clone, Copy, Debug)]
pub enum BackendArg {
    /// Fastest supported.
    Auto,
    /// Portable scalar code.
    Scalar,
    /// AVX2.
    Avx2,
    /// AVX-512.
    Avx512,
}

impl From<BackendArg> for Backend {
    fn from(b: BackendArg) -> Self {
        match b {
            BackendArg::Auto => Backend::Auto,
            BackendArg::Scalar => Backend::Scalar,
            BackendArg::Avx2 => Backend::Avx2,
            BackendArg::Avx512 => Backend::Avx512,
        }
    }
}

/// Fields of a `--config` JSON file; every one optional.
#[derive(Deserialize, Default, Debug)]
#[serde(deny_unknown_fields)]
struct ConfigFile {
    p1: Option<u16>,
    p2: Option<u16>,
    p2_adapt: Option<u16>,
    uniqueness: Option<u8>,
    lr_max_diff: Option<u8>,
    subpixel: Option<bool>,
    fill_holes: Option<bool>,
    /// "fill" or "invalid".
    band: Option<String>,
    /// 0 (full search) or the coarse-to-fine window.
    search_window: Option<u16>,
}

/// Ground truth in pixels, `NaN` = unknown.
pub fn read_gt(path: &Path, scale: f64) -> Result<(usize, usize, Vec<f32>), Failure> {
    let bytes =
        fs::read(path).map_err(|e| Failure::BadInput(format!("{}: {e}", path.display())))?;
    if bytes.starts_with(b"Pf") || bytes.starts_with(b"PF") {
        return read_pfm(path, &bytes);
    }
    if !(scale.is_finite() && scale > 0.0) {
        return Err(Failure::BadInput(format!(
            "--gt-scale {scale} must be positive"
        )));
    }
    let mut dec = png::Decoder::new(std::io::Cursor::new(&bytes[..]));
    dec.set_transformations(png::Transformations::EXPAND);
    let mut reader = dec
        .read_info()
        .map_err(|e| Failure::BadInput(format!("{}: not a PNG or PFM: {e}", path.display())))?;
    let size = reader
        .output_buffer_size()
        .ok_or_else(|| Failure::BadInput(format!("{}: PNG too large", path.display())))?;
    let mut buf = vec![0u8; size];
    let info = reader
        .next_frame(&mut buf)
        .map_err(|e| Failure::BadInput(format!("{}: PNG: {e}", path.display())))?;
    let (w, h) = (info.width as usize, info.height as usize);
    let channels = info.color_type.samples();
    let sixteen = info.bit_depth == png::BitDepth::Sixteen;
    let bps = if sixteen { 2 } else { 1 };
    let buf = &buf[..info.buffer_size()];
    if buf.len() != w * h * channels * bps {
        return Err(Failure::BadInput(format!(
            "{}: unexpected PNG layout",
            path.display()
        )));
    }
    let gt = (0..w * h)
        .map(|i| {
            let o = i * channels * bps;
            let v = if sixteen {
                f64::from(u16::from_be_bytes([buf[o], buf[o + 1]]))
            } else {
                f64::from(buf[o])
            };
            if v == 0.0 {
                f32::NAN
            } else {
                (v / scale) as f32
            }
        })
        .collect();
    Ok((w, h, gt))
}

fn read_pfm(path: &Path, bytes: &[u8]) -> Result<(usize, usize, Vec<f32>), Failure> {
    let bad = |m: &str| Failure::BadInput(format!("{}: PFM: {m}", path.display()));
    // Header: "Pf\n<w> <h>\n<scale>\n", whitespace separated.
    let mut fields = Vec::new();
    let mut pos = 0;
    while fields.len() < 4 && pos < bytes.len() {
        while pos < bytes.len() && bytes[pos].is_ascii_whitespace() {
            pos += 1;
        }
        let start = pos;
        while pos < bytes.len() && !bytes[pos].is_ascii_whitespace() {
            pos += 1;
        }
        fields.push(String::from_utf8_lossy(&bytes[start..pos]).to_string());
    }
    pos += 1; // the single whitespace after the scale
    if fields.len() < 4 || fields[0] != "Pf" {
        return Err(bad("only grey PFM (Pf) is supported"));
    }
    let w: usize = fields[1].parse().map_err(|_| bad("bad width"))?;
    let h: usize = fields[2].parse().map_err(|_| bad("bad height"))?;
    let scale: f64 = fields[3].parse().map_err(|_| bad("bad scale"))?;
    let n = w.checked_mul(h).ok_or_else(|| bad("too large"))?;
    let data = bytes.get(pos..).ok_or_else(|| bad("truncated"))?;
    if w == 0 || h == 0 || data.len() < n * 4 {
        return Err(bad("truncated"));
    }
    let mut gt = vec![f32::NAN; n];
    for row in 0..h {
        for x in 0..w {
            let o = (row * w + x) * 4;
            let b = [data[o], data[o + 1], data[o + 2], data[o + 3]];
            let v = if scale < 0.0 {
                f32::from_le_bytes(b)
            } else {
                f32::from_be_bytes(b)
            };
            let y = h - 1 - row;
            gt[y * w + x] = if v.is_finite() && v != 0.0 {
                v
            } else {
                f32::NAN
            };
        }
    }
    Ok((w, h, gt))
}

/// Writes a disparity map (1/16 px, negative = invalid) as Middlebury PFM.
pub fn write_pfm(path: &Path, w: usize, h: usize, disp: &[i16]) -> Result<(), Failure> {
    let mut out = format!("Pf\n{w} {h}\n-1\n").into_bytes();
    for y in (0..h).rev() {
        for &v in &disp[y * w..(y + 1) * w] {
            let f = disparity_px(v).unwrap_or(f32::INFINITY);
            out.extend_from_slice(&f.to_le_bytes());
        }
    }
    fs::write(path, out)
        .map_err(|e| Failure::Device(format!("cannot write {}: {e}", path.display())))
}

/// `cfg` with its backend replaced by the one that passed the start-up self-test against the
/// scalar engine (`stereo::verified_backend`: `Auto` falls back to the next backend, with a
/// warning; a named backend that fails is an error), so no map comes from an unchecked one.
fn self_tested(mut cfg: StereoConfig) -> Result<StereoConfig, Failure> {
    let mut scratch = vec![0u8; self_test_scratch_len()];
    let requested = cfg.backend;
    cfg.backend =
        verified_backend(requested, &mut scratch).map_err(|e| Failure::Device(e.to_string()))?;
    if requested == Backend::Auto && cfg.backend != Backend::best() {
        eprintln!(
            "warning: the {:?} stereo backend failed its self-test on this machine; using {:?}",
            Backend::best(),
            cfg.backend
        );
    }
    Ok(cfg)
}

fn load_config(path: Option<&Path>, max_disp: u16) -> Result<StereoConfig, Failure> {
    let nd = max_disp.div_ceil(DISP_STEP).saturating_mul(DISP_STEP);
    let mut cfg = StereoConfig::with_max_disp(nd);
    if let Some(p) = path {
        let text = fs::read_to_string(p)
            .map_err(|e| Failure::BadInput(format!("{}: {e}", p.display())))?;
        let f: ConfigFile = serde_json::from_str(&text)
            .map_err(|e| Failure::BadInput(format!("{}: {e}", p.display())))?;
        cfg.p1 = f.p1.unwrap_or(cfg.p1);
        cfg.p2 = f.p2.unwrap_or(cfg.p2);
        cfg.p2_adapt = f.p2_adapt.unwrap_or(cfg.p2_adapt);
        cfg.uniqueness = f.uniqueness.unwrap_or(cfg.uniqueness);
        cfg.lr_max_diff = f.lr_max_diff.unwrap_or(cfg.lr_max_diff);
        cfg.subpixel = f.subpixel.unwrap_or(cfg.subpixel);
        cfg.fill_holes = f.fill_holes.unwrap_or(cfg.fill_holes);
        cfg.search_window = f.search_window.unwrap_or(cfg.search_window);
        cfg.band = match f.band.as_deref() {
            None => cfg.band,
            Some("fill") => BandPolicy::Fill,
            Some("invalid") => BandPolicy::Invalid,
            Some(o) => {
                return Err(Failure::BadInput(format!(
                    "{}: band = {o:?}, expected \"fill\" or \"invalid\"",
                    p.display()
                )));
            }
        };
    }
    cfg.validate()
        .map_err(|e| Failure::BadInput(e.to_string()))?;
    Ok(cfg)
}

/// Accuracy over known GT pixels with `x >= band` (invalid output counted as bad).
#[derive(Debug, Clone, Copy)]
pub struct Accuracy {
    /// Percent with |d - gt| > 1 or invalid.
    pub bad1: f64,
    /// Percent with |d - gt| > 2 or invalid.
    pub bad2: f64,
    /// Percent with |d - gt| > 4 or invalid.
    pub bad4: f64,
    /// Mean |d - gt| over the valid ones.
    pub mae: f64,
    /// Fraction of the scored pixels with a valid output.
    pub density: f64,
}

/// Scores `disp` (1/16 px) against `gt` (NaN = unknown) on columns `x >= band`.
pub fn accuracy(disp: &[i16], gt: &[f32], w: usize, band: usize) -> Accuracy {
    let (mut n, mut valid, mut b1, mut b2, mut b4, mut sum) = (0u64, 0u64, 0u64, 0u64, 0u64, 0.0);
    for (i, (&d, &g)) in disp.iter().zip(gt).enumerate() {
        if i % w < band || !g.is_finite() {
            continue;
        }
        n += 1;
        if d < 0 {
            b1 += 1;
            b2 += 1;
            b4 += 1;
            continue;
        }
        valid += 1;
        let e = (f64::from(d) / f64::from(1u32 << DISP_FRAC_BITS) - f64::from(g)).abs();
        sum += e;
        b1 += u64::from(e > 1.0);
        b2 += u64::from(e > 2.0);
        b4 += u64::from(e > 4.0);
    }
    let pct = |v: u64| autoscope_host::percent(v, n);
    Accuracy {
        bad1: pct(b1),
        bad2: pct(b2),
        bad4: pct(b4),
        mae: if valid > 0 { sum / valid as f64 } else { 0.0 },
        density: if n > 0 { valid as f64 / n as f64 } else { 0.0 },
    }
}

/// Runs the engine on a grey pair; returns the disparities.
pub fn run_engine(
    l: &[u8],
    r: &[u8],
    w: usize,
    h: usize,
    cfg: &StereoConfig,
    scratch: &mut Vec<u8>,
) -> Result<Vec<i16>, Failure> {
    let lv = Gray8View::packed(l, w, h).map_err(|e| Failure::BadInput(e.to_string()))?;
    let rv = Gray8View::packed(r, w, h).map_err(|e| Failure::BadInput(e.to_string()))?;
    scratch.resize(scratch_len_for(w, h, cfg), 0);
    let mut out = vec![0i16; w * h];
    compute_disparity(&lv, &rv, cfg, &mut out, scratch)
        .map_err(|e| Failure::BadInput(e.to_string()))?;
    Ok(out)
}

fn half(g: &[u8], w: usize, h: usize) -> Result<Vec<u8>, Failure> {
    let src = Gray8View::packed(g, w, h).map_err(|e| Failure::BadInput(e.to_string()))?;
    let mut out = vec![0u8; (w / 2) * (h / 2)];
    let mut dst =
        Gray8Mut::packed(&mut out, w / 2, h / 2).map_err(|e| Failure::BadInput(e.to_string()))?;
    downsample2(&src, &mut dst).map_err(|e| Failure::BadInput(e.to_string()))?;
    Ok(out)
}

/// `autoscope eval-stereo`.
pub fn eval(a: &EvalArgs) -> Result<serde_json::Value, Failure> {
    let (l, r) = load_rgb_pair(&a.left, &a.right)?;
    if a.max_disp == 0 {
        return Err(Failure::BadInput("--max-disp must be at least 1".into()));
    }
    let mut cfg = load_config(a.config.as_deref(), a.max_disp)?;
    cfg.backend = a.backend.into();
    if !cfg.backend.is_supported() {
        return Err(Failure::BadInput(format!(
            "backend {:?} is not supported by this CPU",
            a.backend
        )));
    }
    let cfg = self_tested(cfg)?;
    let (mut w, mut h) = (l.width, l.height);
    let (mut lg, mut rg) = (l.gray(), r.gray());
    if a.half {
        lg = half(&lg, w, h)?;
        rg = half(&rg, w, h)?;
        (w, h) = (w / 2, h / 2);
    }
    let mut scratch = Vec::new();
    let disp = run_engine(&lg, &rg, w, h, &cfg, &mut scratch)?;
    let mut out = vec![0i16; w * h];
    let lv = Gray8View::packed(&lg, w, h).map_err(|e| Failure::BadInput(e.to_string()))?;
    let rv = Gray8View::packed(&rg, w, h).map_err(|e| Failure::BadInput(e.to_string()))?;
    let mut times = Vec::new();
    let mut cpu = Vec::new();
    for _ in 0..a.repeat.max(1) {
        let c0 = thread_cpu_ms();
        let t0 = Instant::now();
        compute_disparity(&lv, &rv, &cfg, &mut out, &mut scratch)
            .map_err(|e| Failure::BadInput(e.to_string()))?;
        times.push(t0.elapsed().as_secs_f64() * 1e3);
        cpu.push(thread_cpu_ms() - c0);
    }
    times.sort_by(f64::total_cmp);
    cpu.sort_by(f64::total_cmp);
    let ms = times[times.len() / 2];
    let cpu_ms = cpu[cpu.len() / 2];
    let band = usize::from(a.max_disp).min(w);
    let dens_all = accuracy(&disp, &vec![1.0f32; w * h], w, band).density;
    let mut j = serde_json::json!({
        "width": w,
        "height": h,
        "max_disp": a.max_disp,
        "ms_median": ms,
        "mde_per_s": (w * h) as f64 * f64::from(cfg.max_disp) / (ms / 1e3) / 1e6,
        "density": dens_all,
        "cpu_ms_median": cpu_ms,
        // The backend that passed the self-test (never `Auto` here).
        "backend": format!("{:?}", cfg.backend),
    });
    if let Some(gtp) = &a.gt {
        let (gw, gh, gt) = read_gt(gtp, a.gt_scale)?;
        if (gw, gh) != (w, h) {
            return Err(Failure::BadInput(format!(
                "ground truth is {gw}x{gh}, images are {w}x{h}"
            )));
        }
        let acc = accuracy(&disp, &gt, w, band);
        j["bad1"] = acc.bad1.into();
        j["bad2"] = acc.bad2.into();
        j["bad4"] = acc.bad4.into();
        j["mae"] = acc.mae.into();
        j["density"] = acc.density.into();
    }
    if let Some(p) = &a.out {
        write_pfm(p, w, h, &disp)?;
    }
    Ok(j)
}

/// `autoscope depth`.
pub fn depth(a: &DepthArgs) -> Result<(), Failure> {
    if a.max_disp == 0 {
        return Err(Failure::BadInput("--max-disp must be at least 1".into()));
    }
    let cfg = self_tested(load_config(a.config.as_deref(), a.max_disp)?)?;
    if let Some(video) = &a.video {
        let encoding = if a.lossless {
            Encoding::Lossless
        } else {
            Encoding::H264Fast { crf: 18 }
        };
        let s = depth_video::run(video, &a.out, &cfg, a.threads, encoding)?;
        if a.json {
            println!("{}", depth_video::summary_json(&s));
        } else {
            println!(
                "{} frames of {} x {} with {} disparities: {:.2} fps, {:.1} ms per map \
                 (median, max {:.1}) on {} thread(s); wrote {}",
                s.frames,
                s.width,
                s.height,
                s.max_disp,
                s.fps,
                s.ms_median,
                s.ms_max,
                s.threads,
                a.out.display()
            );
        }
        return Ok(());
    }
    let Some(sbs) = &a.sbs else {
        return Err(Failure::BadInput("give --sbs FILE or --video FILE".into()));
    };
    let bad = |e: String| Failure::BadInput(format!("{}: {e}", sbs.display()));
    let img = load_rgb(sbs)?;
    let view =
        Rgb8View::packed(&img.data, img.width, img.height).map_err(|e| bad(e.to_string()))?;
    let frame = depth_video::depth_frame(&view, &cfg, &mut Default::default())
        .map_err(|e| bad(e.to_string()))?;
    let (w, h) = (img.width / 2, img.height);
    save_png_rgb_bytes(&a.out, 2 * w, h, &frame)?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn data(name: &str) -> PathBuf {
        Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("../data/aloe")
            .join(name)
    }

    /// Regression guard on the real Middlebury pair: fails if accuracy drops below what the
    /// tuned defaults reach (bad-2 9.60 %, bad-1 16.79 % on known pixels with x >= 224,
    /// invalid = bad; see docs/BENCHMARKS.md), with a small margin.
    #[test]
    fn aloe_accuracy_regression() {
        let l = load_rgb(&data("aloeL.jpg")).unwrap();
        let r = load_rgb(&data("aloeR.jpg")).unwrap();
        let (w, h, gt) = read_gt(&data("aloeGT.png"), 1.0).unwrap();
        assert_eq!((w, h), (l.width, l.height));
        let cfg = StereoConfig::with_max_disp(224);
        let disp = run_engine(&l.gray(), &r.gray(), w, h, &cfg, &mut Vec::new()).unwrap();
        let acc = accuracy(&disp, &gt, w, 224);
        assert!(acc.bad2 <= 9.9, "bad-2 rose to {:.2} %", acc.bad2);
        assert!(acc.bad1 <= 17.1, "bad-1 rose to {:.2} %", acc.bad1);
        assert!(acc.density > 0.999);
    }

    /// The coarse-to-fine search from a `--config` file, on the same pair: windows of 32 of the
    /// 224 disparities keep bad-1 and bad-2 below OpenCV SGBM's 18.67 % and 14.93 % (measured
    /// 17.97 % and 11.00 %; docs/stereo.md, section 7).
    #[test]
    fn aloe_accuracy_of_the_coarse_to_fine_search() {
        let p = std::env::temp_dir().join(format!("autoscope-c2f-{}.json", std::process::id()));
        fs::write(&p, br#"{"search_window": 32}"#).unwrap();
        let cfg = load_config(Some(&p), 224).unwrap();
        let _ = fs::remove_file(&p);
        assert_eq!(cfg.search_window, 32);
        let l = load_rgb(&data("aloeL.jpg")).unwrap();
        let r = load_rgb(&data("aloeR.jpg")).unwrap();
        let (w, h, gt) = read_gt(&data("aloeGT.png"), 1.0).unwrap();
        let disp = run_engine(&l.gray(), &r.gray(), w, h, &cfg, &mut Vec::new()).unwrap();
        let acc = accuracy(&disp, &gt, w, 224);
        assert!(acc.bad2 <= 11.3, "bad-2 rose to {:.2} %", acc.bad2);
        assert!(acc.bad1 <= 18.3, "bad-1 rose to {:.2} %", acc.bad1);
    }

    #[test]
    fn pfm_round_trip() {
        let p = std::env::temp_dir().join(format!("autoscope-pfm-{}.pfm", std::process::id()));
        let disp = [16i16, -1, 40, 0, 8, 1000];
        write_pfm(&p, 3, 2, &disp).unwrap();
        let (w, h, back) = read_gt(&p, 1.0).unwrap();
        assert_eq!((w, h), (3, 2));
        assert_eq!(back[0], 1.0);
        assert!(back[1].is_nan());
        assert_eq!(back[2], 2.5);
        assert!(back[3].is_nan(), "0 = unknown in GT");
        assert_eq!(back[5], 62.5);
        let _ = fs::remove_file(&p);
    }

    #[test]
    fn bad_files_are_errors() {
        let p = std::env::temp_dir().join(format!("autoscope-bad-{}.png", std::process::id()));
        fs::write(&p, b"not an image").unwrap();
        assert!(load_rgb(&p).is_err());
        assert!(read_gt(&p, 1.0).is_err());
        fs::write(&p, b"Pf\n2 2\n-1\n").unwrap();
        assert!(read_gt(&p, 1.0).is_err());
        let _ = fs::remove_file(&p);
        assert!(load_rgb(Path::new("/nonexistent/x.png")).is_err());
    }
}
