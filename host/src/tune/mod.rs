//! `autoscope tune`: proposes the tracker's colour thresholds (R, G, B ranges and an HSV
//! saturation range S) for one marker colour from a few small boxes on some of its markers.
//!
//! The boxes need not cover every marker: other markers of the same colour, and the rest of a
//! boxed marker, are expected outside them. So the evidence is colour *densities*, not counts:
//!
//! 1. Marker colours: colours (quantised to 16 levels a channel) at least [`LIKELIHOOD_RATIO`]
//!    times more frequent, as a fraction of the pixels, inside the boxes than outside; of the
//!    groups of such colours connected in the colour cube, the one holding the most boxed pixels,
//!    and in it the colours that hold at least 1/[`MODE_FRACTION`] of its most frequent one (this
//!    leaves out jaws, highlights and background a box may hold). Positives: the boxed pixels of
//!    a marker colour.
//! 2. Background: the pixels outside the boxes whose colour is not a marker colour nor next to
//!    one in the colour cube (next to one: the unboxed markers and their shading, neither
//!    counted for nor against); the boxed pixels of other colours.
//! 3. Start from the positives' 1st..99th percentiles of R, G, B and S; coordinate ascent sets
//!    each range in turn to the one that maximises positives / (positives + background
//!    accepted), exact from histograms, until nothing changes.
//! 4. Margin: each bound moves out to the middle of the gap it can widen into before it takes
//!    in more than [`BACKGROUND_ALLOWANCE`] of the background; the gap on each side is reported
//!    (levels of headroom before background enters), so a tight margin is visible.
//!
//! S is the firmware's own saturation, `round(255 (max - min) / max)`
//! ([`autoscope_firmware::track::saturation`]), and the masks are the firmware's
//! ([`pixel_in_class`]): the thresholds mean in the controller exactly what they meant here.

use std::path::{Path, PathBuf};

use clap::Args;

use autoscope_firmware::track::{ColorClass, Range8, pixel_in_class, saturation};

use crate::Failure;
use crate::ValueError;
use crate::image_io::{RgbImage, load_rgb, save_png_gray, save_png_rgb};

mod propose;
pub use propose::*;

/// How much more frequent (as a fraction of the pixels) a colour must be inside the boxes than
/// outside to count as a marker colour.
pub const LIKELIHOOD_RATIO: f64 = 4.0;
/// Least saturation (at a colour bin's centre) of a marker colour.
pub const MIN_MARKER_SATURATION: u8 = 60;
/// A marker colour bin holds at least 1/this of the most frequent one.
pub const MODE_FRACTION: u64 = 50;
/// The background a bound may take in while it widens for margin: this fraction of the
/// background pixels (at least one).
pub const BACKGROUND_ALLOWANCE: f64 = 1e-5;

/// A region of interest in pixels.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Roi {
    /// Left column.
    pub x: usize,
    /// Top row.
    pub y: usize,
    /// Width.
    pub w: usize,
    /// Height.
    pub h: usize,
}

/// Parses `X,Y,W,H`.
pub fn parse_roi(s: &str) -> Result<Roi, ValueError> {
    let v: Vec<&str> = s.split(',').map(str::trim).collect();
    let [x, y, w, h] = v[..] else {
        return Err(ValueError::new("region", s, "X,Y,W,H (e.g. 410,220,60,40)"));
    };
    let num = |t: &str| {
        t.parse::<usize>().map_err(|_| {
            ValueError::new(
                "region",
                s,
                format!("X,Y,W,H of non-negative integers, not {t:?}"),
            )
        })
    };
    let roi = Roi {
        x: num(x)?,
        y: num(y)?,
        w: num(w)?,
        h: num(h)?,
    };
    if roi.w == 0 || roi.h == 0 {
        return Err(ValueError::new(
            "region",
            s,
            "a width and height above 0, not an empty one",
        ));
    }
    Ok(roi)
}

/// Inclusive colour thresholds, in the order and syntax of `autoscope track --thresholds`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Thresholds {
    /// R range.
    pub r: (u8, u8),
    /// G range.
    pub g: (u8, u8),
    /// B range.
    pub b: (u8, u8),
    /// HSV S range (8-bit).
    pub s: (u8, u8),
}

impl Thresholds {
    /// `R=a..b,G=a..b,B=a..b,S=a..b`.
    pub fn cli(&self) -> String {
        format!(
            "R={}..{},G={}..{},B={}..{},S={}..{}",
            self.r.0, self.r.1, self.g.0, self.g.1, self.b.0, self.b.1, self.s.0, self.s.1
        )
    }

    /// A TOML snippet for the controller configuration (a `[[track.class]]` table of
    /// `autoscope-rt`'s configuration; `[[class]]` in `autoscope track --config`).
    pub fn toml(&self) -> String {
        format!(
            "[[track.class]]\nr = [{}, {}]\ng = [{}, {}]\nb = [{}, {}]\ns = [{}, {}]\n",
            self.r.0, self.r.1, self.g.0, self.g.1, self.b.0, self.b.1, self.s.0, self.s.1
        )
    }

    /// The firmware's colour class of these thresholds.
    pub fn class(&self) -> ColorClass {
        ColorClass {
            r: Range8::new(self.r.0, self.r.1),
            g: Range8::new(self.g.0, self.g.1),
            b: Range8::new(self.b.0, self.b.1),
            s: Range8::new(self.s.0, self.s.1),
        }
    }

    /// Whether a pixel passes (the firmware's rule).
    pub fn accepts(&self, p: [u8; 3]) -> bool {
        pixel_in_class(&self.class(), p[0], p[1], p[2])
    }
}

/// The mask of an image under thresholds, one byte a pixel (1 = marker).
pub fn threshold_mask(img: &RgbImage, t: &Thresholds) -> Vec<u8> {
    let c = t.class();
    img.data
        .chunks_exact(3)
        .map(|p| u8::from(pixel_in_class(&c, p[0], p[1], p[2])))
        .collect()
}

/// The image dimmed, the mask painted magenta and the regions outlined in yellow.
pub fn overlay(img: &RgbImage, mask: &[u8], rois: &[Roi]) -> RgbImage {
    let mut out = img.clone();
    for (p, &m) in out.data.chunks_exact_mut(3).zip(mask) {
        if m != 0 {
            p.copy_from_slice(&[255, 0, 255]);
        } else {
            for v in p.iter_mut() {
                *v /= 2;
            }
        }
    }
    let w = img.width;
    let mut put = |x: usize, y: usize| {
        let i = (y * w + x) * 3;
        out.data[i..i + 3].copy_from_slice(&[255, 255, 0]);
    };
    for r in rois {
        for x in r.x..r.x + r.w {
            put(x, r.y);
            put(x, r.y + r.h - 1);
        }
        for y in r.y..r.y + r.h {
            put(r.x, y);
            put(r.x + r.w - 1, y);
        }
    }
    out
}

/// Arguments of `autoscope tune`.
#[derive(Args, Debug, Clone)]
#[command(after_help = "Example:\n  \
    autoscope tune --image frame.png --roi 512,609,8,8 --roi 1192,274,8,8 --overlay mask.png\n\n\
Put one or a few small boxes (--roi X,Y,W,H, e.g. 8x8) inside marker bands of one colour; the\n\
other markers of that colour may stay unboxed (run once per colour). Prints a config snippet,\n\
the --thresholds argument of `autoscope track`, the margin of every bound and the tips the\n\
firmware's tracker finds with the thresholds in this frame.")]
pub struct TuneArgs {
    /// The frame (PNG, one view).
    #[arg(long)]
    pub image: PathBuf,
    /// A box X,Y,W,H inside a marker (repeat for more boxes; one is enough).
    #[arg(long = "roi", value_parser = parse_roi, required = true)]
    pub rois: Vec<Roi>,
    /// Pixel aspect of the frame for the tracking check (2 = one eye of a side-by-side frame).
    #[arg(long, default_value_t = 1)]
    pub pixel_aspect: u8,
    /// Where to write the mask overlay PNG (default: IMAGE_STEM.tune-overlay.png beside it).
    #[arg(long)]
    pub overlay: Option<PathBuf>,
    /// Also write the bare mask (0/255 greyscale PNG) here.
    #[arg(long)]
    pub mask: Option<PathBuf>,
    /// Print the result as JSON.
    #[arg(long)]
    pub json: bool,
}

fn default_overlay(image: &Path) -> PathBuf {
    let stem = image
        .file_stem()
        .map_or_else(|| "frame".into(), |s| s.to_string_lossy().into_owned());
    image.with_file_name(format!("{stem}.tune-overlay.png"))
}

/// The tips the firmware's tracker (default configuration, class 0 = `t`) finds in `img`.
pub fn tips_found(img: &RgbImage, t: &Thresholds, aspect: u8) -> Result<Vec<[f32; 2]>, Failure> {
    use autoscope_firmware::image::Rgb8View;
    use autoscope_firmware::track::{PixelAspect, TrackConfig, TrackScratch, Tracker};
    let aspect = PixelAspect::new(aspect)
        .ok_or_else(|| Failure::BadInput(format!("--pixel-aspect {aspect}: expected 1..=4")))?;
    let mut cfg = TrackConfig::default();
    cfg.classes[0] = t.class();
    let mut tracker =
        Tracker::new(cfg).map_err(|e| Failure::BadInput(format!("thresholds: {e}")))?;
    let view = Rgb8View::packed(&img.data, img.width, img.height)
        .map_err(|e| Failure::BadInput(format!("image: {e}")))?;
    let mut scratch = Box::new(TrackScratch::new());
    let out = tracker
        .process(&view, aspect, &mut scratch)
        .map_err(|e| Failure::BadInput(format!("tracking: {e}")))?;
    Ok(out.instruments().iter().map(|i| [i.x, i.y]).collect())
}

/// Runs `autoscope tune`.
pub fn run(args: TuneArgs) -> Result<(), Failure> {
    let img = load_rgb(&args.image)?;
    let p = propose(&img, &args.rois)?;
    let tips = tips_found(&img, &p.thresholds, args.pixel_aspect)?;
    let mask = threshold_mask(&img, &p.thresholds);
    let overlay_path = args
        .overlay
        .clone()
        .unwrap_or_else(|| default_overlay(&args.image));
    save_png_rgb(&overlay_path, &overlay(&img, &mask, &args.rois))?;
    if let Some(m) = &args.mask {
        let bytes: Vec<u8> = mask.iter().map(|&v| v * 255).collect();
        save_png_gray(m, img.width, img.height, &bytes)?;
    }
    let t = p.thresholds;
    let recall = p.true_positives as f64 / p.marker_pixels.max(1) as f64;
    let bg_rate = p.false_positives as f64 / p.background_pixels.max(1) as f64;
    let m = p.margin;
    let min_margin = m.iter().flatten().flatten().min().copied();
    let fmt = |v: Option<u8>| v.map_or("-".to_string(), |v| v.to_string());
    if args.json {
        println!(
            "{}",
            serde_json::json!({
                "r": [t.r.0, t.r.1], "g": [t.g.0, t.g.1], "b": [t.b.0, t.b.1], "s": [t.s.0, t.s.1],
                "thresholds": t.cli(),
                "marker_pixels": p.marker_pixels,
                "true_positives": p.true_positives,
                "false_positives": p.false_positives,
                "background_pixels": p.background_pixels,
                "other_marker_pixels": p.other_marker_pixels,
                "recall": recall,
                "background_accepted": bg_rate,
                "margin": {"r": m[0], "g": m[1], "b": m[2], "s": m[3], "min": min_margin},
                "tips": tips,
                "overlay": overlay_path,
            })
        );
    } else {
        println!(
            "# autoscope tune: {} marker pixels in {} box(es) of {}",
            p.marker_pixels,
            args.rois.len(),
            args.image.display()
        );
        println!(
            "# boxed marker pixels accepted {:.1} %; background accepted {} of {} ({:.4} %); \
             {} pixels of the marker colour outside the boxes accepted",
            100.0 * recall,
            p.false_positives,
            p.background_pixels,
            100.0 * bg_rate,
            p.other_marker_pixels
        );
        println!(
            "# margin, levels before background enters below lo / above hi (- at 0 or 255): \
             R {}/{} G {}/{} B {}/{} S {}/{}; smallest {}{}",
            fmt(m[0][0]),
            fmt(m[0][1]),
            fmt(m[1][0]),
            fmt(m[1][1]),
            fmt(m[2][0]),
            fmt(m[2][1]),
            fmt(m[3][0]),
            fmt(m[3][1]),
            fmt(min_margin),
            if min_margin.is_some_and(|v| v < 4) {
                " (tight: another frame's lighting may cross it)"
            } else {
                ""
            }
        );
        print!("{}", t.toml());
        println!();
        println!("# autoscope track --thresholds {}", t.cli());
        println!(
            "# the firmware's tracker finds {} tip(s) with them in this frame: {}",
            tips.len(),
            tips.iter()
                .map(|t| format!("({:.1}, {:.1})", t[0], t[1]))
                .collect::<Vec<_>>()
                .join(" ")
        );
        println!("# overlay: {}", overlay_path.display());
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn roi_parsing_names_the_problem() {
        assert_eq!(
            parse_roi("1, 2,3,4").unwrap(),
            Roi {
                x: 1,
                y: 2,
                w: 3,
                h: 4
            }
        );
        let err = |s| parse_roi(s).unwrap_err().to_string();
        assert!(err("1,2,3").contains("X,Y,W,H"));
        assert!(err("1,2,-3,4").contains("\"-3\""));
        assert!(err("1,2,0,4").contains("empty"));
    }

    #[test]
    fn range_search_separates_two_populations() {
        let mut pos = [0u64; 256];
        let mut neg = [0u64; 256];
        pos[100..=120].fill(10);
        neg[0..=90].fill(50);
        neg[130..=255].fill(50);
        let (lo, hi, score) = best_range(&pos, &neg, 210, false);
        // Any range inside the gaps is perfect; the search keeps the first (widest low end).
        assert!(
            (91..=100).contains(&lo) && (120..=129).contains(&hi),
            "{lo}..{hi}"
        );
        assert_eq!(score, 1.0);
        let (lo, hi, _) = best_range(&pos, &neg, 210, true);
        assert_eq!(hi, 255);
        assert!(lo >= 91);
    }
}
