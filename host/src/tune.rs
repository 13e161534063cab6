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
use crate::image_io::{RgbImage, load_rgb, save_png_gray, save_png_rgb};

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
pub fn parse_roi(s: &str) -> Result<Roi, String> {
    let v: Vec<&str> = s.split(',').map(str::trim).collect();
    let [x, y, w, h] = v[..] else {
        return Err(format!("expected X,Y,W,H (e.g. 410,220,60,40), got {s:?}"));
    };
    let num = |t: &str| {
        t.parse::<usize>()
            .map_err(|_| format!("{t:?} in {s:?} is not a non-negative integer"))
    };
    let roi = Roi {
        x: num(x)?,
        y: num(y)?,
        w: num(w)?,
        h: num(h)?,
    };
    if roi.w == 0 || roi.h == 0 {
        return Err(format!("region {s:?} is empty"));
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

/// The proposal and how well it separates the marker pixels.
#[derive(Debug, Clone, PartialEq)]
pub struct Proposal {
    /// The thresholds.
    pub thresholds: Thresholds,
    /// Pixels labelled as marker inside the regions (the positives).
    pub marker_pixels: u64,
    /// Marker pixels the thresholds accept.
    pub true_positives: u64,
    /// Background pixels they accept.
    pub false_positives: u64,
    /// Background pixels (the reference the false positives are counted in).
    pub background_pixels: u64,
    /// Pixels outside the boxes of a colour at or next to a marker colour that the thresholds
    /// accept (the unboxed markers, mostly).
    pub other_marker_pixels: u64,
    /// Headroom of each bound, `[below lo, above hi]` levels for R, G, B, S: how far it could
    /// move out before more than the allowance of background enters (None for a bound at 0 or
    /// 255, which has nowhere to move).
    pub margin: [[Option<u8>; 2]; 4],
}

const CH: usize = 4; // R, G, B, S

fn passes(px: &[u8; CH], lo: &[u8; CH], hi: &[u8; CH], skip: usize) -> bool {
    (0..CH).all(|c| c == skip || (lo[c]..=hi[c]).contains(&px[c]))
}

fn percentile(hist: &[u64; 256], q: f64) -> u8 {
    let total: u64 = hist.iter().sum();
    let target = (q * total as f64).floor() as u64;
    let mut acc = 0;
    for (v, &n) in hist.iter().enumerate() {
        acc += n;
        if acc > target {
            return v as u8;
        }
    }
    255
}

/// Best inclusive range `lo..=hi` by TP / (P + FP); `lo_only` keeps `hi` at 255.
fn best_range(pos: &[u64; 256], neg: &[u64; 256], p: u64, lo_only: bool) -> (u8, u8, f64) {
    let mut cp = [0u64; 257];
    let mut cn = [0u64; 257];
    for v in 0..256 {
        cp[v + 1] = cp[v] + pos[v];
        cn[v + 1] = cn[v] + neg[v];
    }
    let mut best = (0u8, 255u8, -1.0f64);
    for lo in 0..256 {
        let his: Box<dyn Iterator<Item = usize>> = if lo_only {
            Box::new(std::iter::once(255))
        } else {
            Box::new(lo..256)
        };
        for hi in his {
            let tp = cp[hi + 1] - cp[lo];
            let fp = cn[hi + 1] - cn[lo];
            let score = tp as f64 / (p + fp).max(1) as f64;
            // Prefer the widest range among equals (strictly better only replaces).
            if score > best.2 + 1e-12 {
                best = (lo as u8, hi as u8, score);
            }
        }
    }
    best
}

/// Proposes thresholds from the marker pixels in `rois` (one or more boxes on markers of one
/// colour).
pub fn propose(img: &RgbImage, rois: &[Roi]) -> Result<Proposal, Failure> {
    let (w, h) = (img.width, img.height);
    if rois.is_empty() {
        return Err(Failure::BadInput("give at least one --roi".into()));
    }
    for r in rois {
        if r.x + r.w > w || r.y + r.h > h {
            return Err(Failure::BadInput(format!(
                "region {},{},{},{} runs outside the {w}x{h} image",
                r.x, r.y, r.w, r.h
            )));
        }
    }
    let mut inside = vec![false; w * h];
    for r in rois {
        for y in r.y..r.y + r.h {
            inside[y * w + r.x..y * w + r.x + r.w].fill(true);
        }
    }
    let px: Vec<[u8; CH]> = img
        .data
        .chunks_exact(3)
        .map(|p| [p[0], p[1], p[2], saturation(p[0], p[1], p[2])])
        .collect();
    let bin = |p: &[u8; CH]| {
        (usize::from(p[0]) >> 4) << 8 | (usize::from(p[1]) >> 4) << 4 | usize::from(p[2]) >> 4
    };
    let mut hin = vec![0u64; 4096];
    let mut hout = vec![0u64; 4096];
    for (p, &ins) in px.iter().zip(&inside) {
        if ins {
            hin[bin(p)] += 1;
        } else {
            hout[bin(p)] += 1;
        }
    }
    let n_in = hin.iter().sum::<u64>().max(1) as f64;
    let n_out = hout.iter().sum::<u64>().max(1) as f64;
    let min_in = ((n_in / 500.0) as u64).max(2);
    // A bin's saturation at its centre colour: markers are saturated colours (the class rule
    // has an S floor), so the dark shaft, grey jaws and white glints a box may hold never join.
    let bin_saturation = |b: usize| {
        let c = |v: usize| (v * 16 + 8) as u8;
        saturation(c(b >> 8), c((b >> 4) & 15), c(b & 15))
    };
    let candidate: Vec<bool> = (0..4096)
        .map(|b| {
            hin[b] >= min_in
                && bin_saturation(b) >= MIN_MARKER_SATURATION
                && (hin[b] as f64 / n_in) >= LIKELIHOOD_RATIO * (hout[b] as f64 / n_out)
        })
        .collect();
    let neighbours = |b: usize| {
        let (r, g, bl) = ((b >> 8) as i32, ((b >> 4) & 15) as i32, (b & 15) as i32);
        let mut v = Vec::with_capacity(26);
        for dr in -1..=1 {
            for dg in -1..=1 {
                for db in -1..=1 {
                    let (nr, ng, nb) = (r + dr, g + dg, bl + db);
                    if (dr, dg, db) != (0, 0, 0)
                        && (0..16).contains(&nr)
                        && (0..16).contains(&ng)
                        && (0..16).contains(&nb)
                    {
                        v.push((nr << 8 | ng << 4 | nb) as usize);
                    }
                }
            }
        }
        v
    };
    // The marker colour: of the groups of candidate colours connected in the quantised RGB
    // cube (26-neighbours), the one holding the most boxed pixels (a marker's shading spreads
    // it over many colours, so a single frequent colour of the background a box holds must not
    // win); in it, the colours holding at least 1/MODE_FRACTION of its most frequent one.
    let mut group = vec![usize::MAX; 4096];
    let mut best: Option<(u64, usize)> = None;
    for seed in 0..4096 {
        if !candidate[seed] || group[seed] != usize::MAX {
            continue;
        }
        group[seed] = seed;
        let (mut stack, mut total) = (vec![seed], 0u64);
        while let Some(b) = stack.pop() {
            total += hin[b];
            for n in neighbours(b) {
                if candidate[n] && group[n] == usize::MAX {
                    group[n] = seed;
                    stack.push(n);
                }
            }
        }
        if best.is_none_or(|(t, _)| total > t) {
            best = Some((total, seed));
        }
    }
    let mut is_marker_bin = vec![false; 4096];
    if let Some((_, g)) = best {
        let mode = (0..4096)
            .filter(|&b| group[b] == g)
            .map(|b| hin[b])
            .max()
            .unwrap_or(0);
        let min_count = (mode / MODE_FRACTION).max(min_in);
        for b in 0..4096 {
            is_marker_bin[b] = group[b] == g && hin[b] >= min_count;
        }
    }
    // Colours at or next to a marker colour: outside the boxes, neither for nor against.
    let mut near_marker = is_marker_bin.clone();
    for b in (0..4096).filter(|&b| is_marker_bin[b]) {
        for n in neighbours(b) {
            near_marker[n] = true;
        }
    }
    #[derive(Clone, Copy, PartialEq)]
    enum Kind {
        Positive,
        Background,
        Unknown,
    }
    let kind: Vec<Kind> = px
        .iter()
        .zip(&inside)
        .map(
            |(p, &ins)| match (ins, is_marker_bin[bin(p)], near_marker[bin(p)]) {
                (true, true, _) => Kind::Positive,
                (true, false, _) | (false, _, false) => Kind::Background,
                (false, _, true) => Kind::Unknown,
            },
        )
        .collect();
    let p_count = kind.iter().filter(|&&k| k == Kind::Positive).count() as u64;
    let bg_count = kind.iter().filter(|&&k| k == Kind::Background).count() as u64;
    if p_count < 10 {
        return Err(Failure::BadInput(format!(
            "the boxes hold only {p_count} pixels of a colour that is denser inside them than \
             outside: put the boxes on markers (one or a few small boxes, e.g. 8x8, inside \
             the marker bands)"
        )));
    }
    // Start from robust percentiles of the marker pixels.
    let mut lo = [0u8; CH];
    let mut hi = [255u8; CH];
    for c in 0..CH {
        let mut hist = [0u64; 256];
        for (p, &k) in px.iter().zip(&kind) {
            if k == Kind::Positive {
                hist[usize::from(p[c])] += 1;
            }
        }
        lo[c] = percentile(&hist, 0.01);
        hi[c] = if c == 3 { 255 } else { percentile(&hist, 0.99) };
    }
    let hists = |c: usize, lo: &[u8; CH], hi: &[u8; CH]| {
        let mut pos = [0u64; 256];
        let mut neg = [0u64; 256];
        for (p, &k) in px.iter().zip(&kind) {
            if k != Kind::Unknown && passes(p, lo, hi, c) {
                if k == Kind::Positive {
                    pos[usize::from(p[c])] += 1;
                } else {
                    neg[usize::from(p[c])] += 1;
                }
            }
        }
        (pos, neg)
    };
    for _round in 0..8 {
        let mut changed = false;
        for c in 0..CH {
            let (pos, neg) = hists(c, &lo, &hi);
            let (l, hgh, _) = best_range(&pos, &neg, p_count, c == 3);
            if (l, hgh) != (lo[c], hi[c]) {
                changed = true;
                lo[c] = l;
                hi[c] = hgh;
            }
        }
        if !changed {
            break;
        }
    }
    // Margin: move each bound into the middle of the gap it can widen into for free.
    let allowance = ((bg_count as f64 * BACKGROUND_ALLOWANCE) as u64).max(1);
    let mut margin = [[None; 2]; CH];
    for c in 0..CH {
        let (_, neg) = hists(c, &lo, &hi);
        let mut extra = 0;
        let mut v = lo[c];
        while v > 0 && extra + neg[usize::from(v - 1)] <= allowance {
            extra += neg[usize::from(v - 1)];
            v -= 1;
        }
        let gap = lo[c] - v;
        lo[c] -= gap / 2;
        margin[c][0] = (lo[c] > 0).then_some(gap - gap / 2);
        if c == 3 {
            continue;
        }
        let mut extra = 0;
        let mut v = hi[c];
        while v < 255 && extra + neg[usize::from(v + 1)] <= allowance {
            extra += neg[usize::from(v + 1)];
            v += 1;
        }
        let gap = v - hi[c];
        hi[c] += gap / 2;
        margin[c][1] = (hi[c] < 255).then_some(gap - gap / 2);
    }
    let thresholds = Thresholds {
        r: (lo[0], hi[0]),
        g: (lo[1], hi[1]),
        b: (lo[2], hi[2]),
        s: (lo[3], hi[3]),
    };
    let class = thresholds.class();
    let (mut tp, mut fp, mut other) = (0, 0, 0);
    for (p, &k) in px.iter().zip(&kind) {
        if pixel_in_class(&class, p[0], p[1], p[2]) {
            match k {
                Kind::Positive => tp += 1,
                Kind::Background => fp += 1,
                Kind::Unknown => other += 1,
            }
        }
    }
    Ok(Proposal {
        thresholds,
        marker_pixels: p_count,
        true_positives: tp,
        false_positives: fp,
        background_pixels: bg_count,
        other_marker_pixels: other,
        margin,
    })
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
        assert!(parse_roi("1,2,3").unwrap_err().contains("X,Y,W,H"));
        assert!(parse_roi("1,2,-3,4").unwrap_err().contains("\"-3\""));
        assert!(parse_roi("1,2,0,4").unwrap_err().contains("empty"));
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
