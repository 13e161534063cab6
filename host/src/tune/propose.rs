//! Proposing thresholds: histograms of the marker's pixels inside the boxes against the
//! background outside, and the range of each channel that separates them best.

use super::*;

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

pub(crate) const CH: usize = 4; // R, G, B, S

pub(crate) fn passes(px: &[u8; CH], lo: &[u8; CH], hi: &[u8; CH], skip: usize) -> bool {
    (0..CH).all(|c| c == skip || (lo[c]..=hi[c]).contains(&px[c]))
}

pub(crate) fn percentile(hist: &[u64; 256], q: f64) -> u8 {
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
pub(crate) fn best_range(
    pos: &[u64; 256],
    neg: &[u64; 256],
    p: u64,
    lo_only: bool,
) -> (u8, u8, f64) {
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
