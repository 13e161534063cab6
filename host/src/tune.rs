//! `autoscope tune`: proposes the tracker's colour thresholds (R, G, B ranges and a minimum
//! HSV saturation S) from marker pixels the user boxes in a frame.
//!
//! 1. Marker pixels: inside the regions, the pixels whose colour (quantised to 16 levels a
//!    channel) is at least [`LIKELIHOOD_RATIO`] times more frequent inside the regions than in
//!    a ring around them (the regions hold the marker plus some background, the ring holds
//!    the background next to it), and belongs to the marker colour: the most frequent such colour and
//!    the such colours connected to it in the colour cube that hold at least 1/[`MODE_FRACTION`]
//!    of its count (this leaves out the instrument's jaws and highlights, also rare outside).
//! 2. Start: the 1st..99th percentiles of the marker pixels' R, G, B and S.
//! 3. Coordinate ascent: each range in turn is set to the one that maximises the IoU of the
//!    threshold mask with the marker pixels over the whole frame (exact, from histograms of the
//!    pixels that pass the other ranges), until nothing changes.
//! 4. Margin: each bound then moves out to the middle of the gap it can widen into without
//!    taking in more than 0.1 % of the marker count of extra background, so that the next frame
//!    (other lighting, the other eye) is still inside.
//!
//! S is OpenCV's 8-bit HSV saturation, bit-exact: `S = (diff * round((255 << 12) / V) + 2048)
//! >> 12` with `V = max(R, G, B)`, `diff = V - min(R, G, B)`, 0 when `V = 0`.

use std::path::{Path, PathBuf};

use clap::Args;

use crate::Failure;
use crate::image_io::{RgbImage, load_png_rgb, save_png_gray, save_png_rgb};

/// How much more frequent a colour must be inside the regions to count as marker.
pub const LIKELIHOOD_RATIO: f64 = 4.0;
/// A marker colour bin holds at least 1/this of the most frequent one.
pub const MODE_FRACTION: u64 = 50;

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

    /// Whether a pixel passes.
    pub fn accepts(&self, p: [u8; 3]) -> bool {
        let s = saturation(p);
        (self.r.0..=self.r.1).contains(&p[0])
            && (self.g.0..=self.g.1).contains(&p[1])
            && (self.b.0..=self.b.1).contains(&p[2])
            && (self.s.0..=self.s.1).contains(&s)
    }
}

const fn sdiv_table() -> [u32; 256] {
    let mut t = [0u32; 256];
    let mut v = 1;
    while v < 256 {
        // round((255 << 12) / v), exact in integers (no ties occur).
        t[v] = ((255u32 << 12) * 2 + v as u32) / (2 * v as u32);
        v += 1;
    }
    t
}

static SDIV: [u32; 256] = sdiv_table();

/// OpenCV's 8-bit HSV saturation of an RGB pixel (bit-exact).
pub fn saturation(p: [u8; 3]) -> u8 {
    let v = p[0].max(p[1]).max(p[2]);
    let mn = p[0].min(p[1]).min(p[2]);
    let diff = u32::from(v - mn);
    ((diff * SDIV[v as usize] + (1 << 11)) >> 12) as u8
}

/// The mask of an image under thresholds, one byte a pixel (1 = marker).
pub fn threshold_mask(img: &RgbImage, t: &Thresholds) -> Vec<u8> {
    img.data
        .chunks_exact(3)
        .map(|p| u8::from(t.accepts([p[0], p[1], p[2]])))
        .collect()
}

/// The proposal and how well it separates the marker pixels.
#[derive(Debug, Clone, PartialEq)]
pub struct Proposal {
    /// The thresholds.
    pub thresholds: Thresholds,
    /// Pixels labelled as marker inside the regions.
    pub marker_pixels: u64,
    /// Marker pixels the thresholds accept.
    pub true_positives: u64,
    /// Other pixels they accept.
    pub false_positives: u64,
}

impl Proposal {
    /// IoU of the mask with the marker pixels.
    pub fn iou(&self) -> f64 {
        self.true_positives as f64 / (self.marker_pixels + self.false_positives).max(1) as f64
    }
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

/// Proposes thresholds from the marker pixels in `rois`.
pub fn propose(img: &RgbImage, rois: &[Roi]) -> Result<Proposal, Failure> {
    let (w, h) = (img.width, img.height);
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
        .map(|p| [p[0], p[1], p[2], saturation([p[0], p[1], p[2]])])
        .collect();
    let bin = |p: &[u8; CH]| {
        (usize::from(p[0]) >> 4) << 8 | (usize::from(p[1]) >> 4) << 4 | usize::from(p[2]) >> 4
    };
    // The background reference: a ring around each region (the scene varies across the
    // frame, so the colours next to the marker are what it must stand out from).
    let mut near = vec![false; w * h];
    for r in rois {
        let m = (r.w.max(r.h) / 2).max(8);
        for y in r.y.saturating_sub(m)..(r.y + r.h + m).min(h) {
            near[y * w + r.x.saturating_sub(m)..y * w + (r.x + r.w + m).min(w)].fill(true);
        }
    }
    let mut hin = vec![0u64; 4096];
    let mut hout = vec![0u64; 4096];
    for ((p, &ins), &nr) in px.iter().zip(&inside).zip(&near) {
        if ins {
            hin[bin(p)] += 1;
        } else if nr {
            hout[bin(p)] += 1;
        }
    }
    let n_in = hin.iter().sum::<u64>().max(1) as f64;
    let n_out = hout.iter().sum::<u64>().max(1) as f64;
    let candidate: Vec<bool> = (0..4096)
        .map(|b| {
            hin[b] >= 3
                && (hout[b] == 0
                    || (hin[b] as f64 / n_in) > LIKELIHOOD_RATIO * (hout[b] as f64 / n_out))
        })
        .collect();
    // The marker colour: the most frequent candidate colour and the candidate colours
    // connected to it (26-neighbours in the quantised RGB cube) that are not rare.
    let mut is_marker_bin = vec![false; 4096];
    if let Some(mode) = (0..4096).filter(|&b| candidate[b]).max_by_key(|&b| hin[b]) {
        let min_count = (hin[mode] / MODE_FRACTION).max(3);
        let mut stack = vec![mode];
        is_marker_bin[mode] = true;
        while let Some(b) = stack.pop() {
            let (r, g, bl) = ((b >> 8) as i32, ((b >> 4) & 15) as i32, (b & 15) as i32);
            for dr in -1..=1 {
                for dg in -1..=1 {
                    for db in -1..=1 {
                        let (nr, ng, nb) = (r + dr, g + dg, bl + db);
                        if !(0..16).contains(&nr)
                            || !(0..16).contains(&ng)
                            || !(0..16).contains(&nb)
                        {
                            continue;
                        }
                        let n = (nr << 8 | ng << 4 | nb) as usize;
                        if !is_marker_bin[n] && candidate[n] && hin[n] >= min_count {
                            is_marker_bin[n] = true;
                            stack.push(n);
                        }
                    }
                }
            }
        }
    }
    let label: Vec<bool> = px
        .iter()
        .zip(&inside)
        .map(|(p, &ins)| ins && is_marker_bin[bin(p)])
        .collect();
    let p_count = label.iter().filter(|&&l| l).count() as u64;
    if p_count < 10 {
        return Err(Failure::BadInput(format!(
            "the regions hold only {p_count} pixels whose colour is rarer outside them: \
             box the markers (and little else), and give every marker a region"
        )));
    }
    // Start from robust percentiles of the marker pixels.
    let mut lo = [0u8; CH];
    let mut hi = [255u8; CH];
    for c in 0..CH {
        let mut hist = [0u64; 256];
        for (p, &l) in px.iter().zip(&label) {
            if l {
                hist[usize::from(p[c])] += 1;
            }
        }
        lo[c] = percentile(&hist, 0.01);
        hi[c] = if c == 3 { 255 } else { percentile(&hist, 0.99) };
    }
    let hists = |c: usize, lo: &[u8; CH], hi: &[u8; CH]| {
        let mut pos = [0u64; 256];
        let mut neg = [0u64; 256];
        for (p, &l) in px.iter().zip(&label) {
            if passes(p, lo, hi, c) {
                if l {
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
    let allowance = (p_count / 1000).max(1);
    for c in 0..CH {
        let (_, neg) = hists(c, &lo, &hi);
        let mut extra = 0;
        let mut v = lo[c];
        while v > 0 && extra + neg[usize::from(v - 1)] <= allowance {
            extra += neg[usize::from(v - 1)];
            v -= 1;
        }
        lo[c] -= (lo[c] - v) / 2;
        if c == 3 {
            continue;
        }
        let mut extra = 0;
        let mut v = hi[c];
        while v < 255 && extra + neg[usize::from(v + 1)] <= allowance {
            extra += neg[usize::from(v + 1)];
            v += 1;
        }
        hi[c] += (v - hi[c]) / 2;
    }
    let thresholds = Thresholds {
        r: (lo[0], hi[0]),
        g: (lo[1], hi[1]),
        b: (lo[2], hi[2]),
        s: (lo[3], hi[3]),
    };
    let (mut tp, mut fp) = (0, 0);
    for (p, &l) in px.iter().zip(&label) {
        if passes(p, &lo, &hi, usize::MAX) {
            if l {
                tp += 1;
            } else {
                fp += 1;
            }
        }
    }
    Ok(Proposal {
        thresholds,
        marker_pixels: p_count,
        true_positives: tp,
        false_positives: fp,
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
    autoscope tune --image frame.png --roi 410,220,60,40 --roi 900,610,50,50 --overlay mask.png\n\n\
Box every marker band in the frame with a --roi (a little background inside is fine; a marker\n\
left outside every region counts against the thresholds). Prints a config snippet and the\n\
--thresholds argument of `autoscope track`.")]
pub struct TuneArgs {
    /// The frame (PNG, one view).
    #[arg(long)]
    pub image: PathBuf,
    /// A region X,Y,W,H around a marker (repeat for each marker).
    #[arg(long = "roi", value_parser = parse_roi, required = true)]
    pub rois: Vec<Roi>,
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

/// Runs `autoscope tune`.
pub fn run(args: TuneArgs) -> Result<(), Failure> {
    let img = load_png_rgb(&args.image)?;
    let p = propose(&img, &args.rois)?;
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
    let precision = p.true_positives as f64 / (p.true_positives + p.false_positives).max(1) as f64;
    let recall = p.true_positives as f64 / p.marker_pixels.max(1) as f64;
    if args.json {
        println!(
            "{}",
            serde_json::json!({
                "r": [t.r.0, t.r.1], "g": [t.g.0, t.g.1], "b": [t.b.0, t.b.1], "s": [t.s.0, t.s.1],
                "thresholds": t.cli(),
                "marker_pixels": p.marker_pixels,
                "true_positives": p.true_positives,
                "false_positives": p.false_positives,
                "iou": p.iou(),
                "precision": precision,
                "recall": recall,
                "overlay": overlay_path,
            })
        );
    } else {
        println!(
            "# autoscope tune: {} marker pixels in {} region(s) of {}",
            p.marker_pixels,
            args.rois.len(),
            args.image.display()
        );
        println!(
            "# mask vs marker pixels: IoU {:.3}, precision {precision:.3}, recall {recall:.3} \
             ({} other pixels accepted)",
            p.iou(),
            p.false_positives
        );
        print!("{}", t.toml());
        println!();
        println!("# autoscope track --thresholds {}", t.cli());
        println!("# overlay: {}", overlay_path.display());
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn saturation_matches_the_opencv_formula_on_every_pair() {
        // The fixed-point formula of track_anchor.py (check_saturation_formula), with its
        // table computed in floating point as numpy does.
        for v in 0..=255u32 {
            for mn in 0..=v {
                let table = if v == 0 {
                    0
                } else {
                    ((255u64 << 12) as f64 / f64::from(v)).round() as u64
                };
                let want = ((u64::from(v - mn) * table + (1 << 11)) >> 12) as u8;
                let p = [v as u8, ((v + mn) / 2) as u8, mn as u8];
                assert_eq!(saturation(p), want, "v={v} min={mn}");
            }
        }
        assert_eq!(saturation([0, 0, 0]), 0);
        assert_eq!(saturation([255, 0, 0]), 255);
        assert_eq!(saturation([40, 185, 70]), 200);
    }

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
