//! The tip's disparity: the census at the tip, the marker's outline in both views, the dense
//! half-resolution map computed one band a frame, or an external depth image.

use autoscope_protocol::decision::TipSource;
use rand_core::RngCore;

use super::{Controller, DepthView, Frame, FrameViews, TipMeasure};
use crate::image::{Gray8Mut, Gray8View, Rgb8View};
use crate::stereo::{self, MarkerEdges};
use crate::track::{Detection, TrackOutput};

/// Points along the tracked marker where the tip's disparity is measured.
const TIP_SAMPLES: usize = 4;

/// The census disparity stands when it lies within this many pixels (or a tenth) of the
/// marker outline's; else the outline's does (the census can pass a wrong match on a uniform
/// marker, while the outline's is whole pixels).
const EDGE_AGREEMENT_PX: f32 = 2.0;

impl<'m, R: RngCore> Controller<'m, R> {
    /// Measures the tip of interest: `((id, [x, y, d], confidence), depth of this frame)`.
    pub(super) fn measure(
        &mut self,
        f: &Frame<'_>,
        track: &TrackOutput,
    ) -> Option<(TipMeasure, bool, TipSource)> {
        let inst = track.interest.filter(|i| i.frames_since_seen == 0)?;
        let det = track.detections().iter().min_by(|a, b| {
            let da = (a.tip[0] - inst.x).abs() + (a.tip[1] - inst.y).abs();
            let db = (b.tip[0] - inst.x).abs() + (b.tip[1] - inst.y).abs();
            da.total_cmp(&db)
        })?;
        // A marker whose distal end the image border cuts shows where the view ends, not where
        // the tip is: no tip this frame (the supervisor holds), rather than a move toward a
        // point that may lie tens of pixels short of the tip.
        if det.tip_at_border {
            return None;
        }
        // Where to measure the disparity: the tip itself lies on a depth edge (tip against
        // tissue) and the marker's inside is uniform, so a few points along the axis just
        // inside the tip, where the window holds the marker's distal end and side edges; failing
        // those, the marker's proximal end (its edge against the dark shaft; nearer or farther
        // than the tip by the marker's depth extent, better than no depth at all).
        let (tx, ty) = (det.depth_at[0], det.depth_at[1]);
        let (cx, cy) = (det.centroid[0], det.centroid[1]);
        let (ux, uy) = (cx - tx, cy - ty);
        let len = libm::sqrtf(ux * ux + uy * uy);
        if !(len.is_finite() && len > 0.0 && tx.is_finite() && ty.is_finite()) {
            return None;
        }
        let (ux, uy) = (ux / len, uy / len);
        let r = f32::from(self.config.tip.radius);
        let (w, h) = (self.config.eye_width, self.config.eye_height);
        let pixel = |(sx, sy): (f32, f32)| {
            (sx >= 0.0 && sy >= 0.0 && (sx as usize) < w && (sy as usize) < h)
                .then_some((sx as usize, sy as usize))
        };
        let mut near_tip = heapless::Vec::<(usize, usize), TIP_SAMPLES>::new();
        for k in [r - 1.0, r + 1.0, r + 3.0, r + 5.0] {
            if k < len
                && let Some(p) = pixel((tx + ux * k, ty + uy * k))
            {
                let _ = near_tip.push(p);
            }
        }
        let proximal = pixel((2.0 * cx - tx, 2.0 * cy - ty));
        let (d, fresh, source) = match f.views {
            // The census at the tip, checked against the marker's outline in both views (the
            // census needs texture, and a uniform close-up marker gives it none); failing both,
            // the dense map.
            FrameViews::Stereo { left, right } => {
                let census = self.tip_census(&left, &right, &near_tip);
                match (self.marker_edges(&left, &right, det), census) {
                    // Nearer than the disparity range covers: no depth to be had.
                    (MarkerEdges::BeyondRange, _) => return None,
                    (MarkerEdges::Measured { disparity: e, .. }, Some(c)) => {
                        let agree = libm::fabsf(c - e) <= EDGE_AGREEMENT_PX.max(0.1 * e);
                        Some(if agree {
                            (c, true, TipSource::TipSearch)
                        } else {
                            (e, true, TipSource::Outline)
                        })
                    }
                    (MarkerEdges::Measured { disparity: e, .. }, None) => {
                        Some((e, true, TipSource::Outline))
                    }
                    (MarkerEdges::Unknown, Some(c)) => Some((c, true, TipSource::TipSearch)),
                    (MarkerEdges::Unknown, None) => {
                        let proximal = proximal.as_slice();
                        let dense = |(d, fresh)| (d, fresh, TipSource::DenseMap);
                        self.dense_at(&left, &right, &near_tip)
                            .map(dense)
                            .or_else(|| {
                                self.tip_census(&left, &right, proximal)
                                    .map(|d| (d, true, TipSource::ProximalEnd))
                            })
                            .or_else(|| self.dense_at(&left, &right, proximal).map(dense))
                    }
                }
            }
            FrameViews::LeftDepth { depth, .. } => near_tip
                .iter()
                .chain(proximal.as_slice())
                .find_map(|&(px, py)| median_depth(&depth, px, py, 2))
                .map(|d| (d, true, TipSource::ExternalDepth)),
        }?;
        let max_d = f32::from(self.config.tip.max_disp);
        if !(d.is_finite() && (0.0..=max_d).contains(&d)) {
            return None;
        }
        Some((
            (inst.id, [inst.x, inst.y, d], inst.confidence),
            fresh,
            source,
        ))
    }

    /// The disparity of the marker `det`'s tip from its outline in both views (the right view's
    /// rows rectified first on a calibrated rig).
    fn marker_edges(
        &mut self,
        left: &Rgb8View<'_>,
        right: &Rgb8View<'_>,
        det: &Detection,
    ) -> MarkerEdges {
        let Some(class) = self
            .tracker
            .config()
            .classes
            .get(usize::from(det.class))
            .copied()
        else {
            return MarkerEdges::Unknown;
        };
        let max_disp = self.config.tip.max_disp;
        let ty = det.depth_at[1].max(0.0) as usize;
        let (y0, y1) = (
            ty.saturating_sub(stereo::EDGE_ROWS),
            ty + stereo::EDGE_ROWS + 1,
        );
        match self.mem.rectify.as_mut() {
            Some(r) => match r.right_rows(right, y0, y1) {
                Ok(right) => stereo::marker_edge_disparity(
                    left,
                    &right,
                    &class,
                    det.bbox,
                    det.depth_at,
                    max_disp,
                ),
                Err(_) => MarkerEdges::Unknown,
            },
            None => {
                stereo::marker_edge_disparity(left, right, &class, det.bbox, det.depth_at, max_disp)
            }
        }
    }

    /// The tip fast path at full resolution: the median of the confident, left-right
    /// consistent measurements at `pixels`.
    fn tip_census(
        &mut self,
        left_rgb: &Rgb8View<'_>,
        right_rgb: &Rgb8View<'_>,
        pixels: &[(usize, usize)],
    ) -> Option<f32> {
        let (w, h) = (self.config.eye_width, self.config.eye_height);
        if let (Some(y0), Some(y1)) = (
            pixels.iter().map(|p| p.1).min(),
            pixels.iter().map(|p| p.1).max(),
        ) {
            self.gray_rows_for_search(left_rgb, right_rgb, y0, y1)?;
        }
        let left = Gray8View::packed(self.mem.gray_left, w, h).ok()?;
        let right = Gray8View::packed(self.mem.gray_right, w, h).ok()?;
        let mut found = heapless::Vec::<f32, TIP_SAMPLES>::new();
        for &(px, py) in pixels {
            self.tip_searches
                .set(self.tip_searches.get().saturating_add(1));
            if let Ok(t) =
                stereo::tip_disparity(&left, &right, px as u32, py as u32, &self.config.tip)
                && t.consistent
                && t.confidence.to_num::<f32>() >= self.config.tip_min_confidence
            {
                let _ = found.push(t.disparity.to_num::<f32>());
            }
        }
        stereo::median(&mut found)
    }

    /// The dense half-resolution map at the first of `pixels` that has a disparity. The flag
    /// says whether the depth is of this frame (or of a dense band no older than a frame may
    /// be); an older band's depth places the tip but drives no depth motion.
    fn dense_at(
        &mut self,
        left_rgb: &Rgb8View<'_>,
        right_rgb: &Rgb8View<'_>,
        pixels: &[(usize, usize)],
    ) -> Option<(f32, bool)> {
        let (w, h) = (self.config.eye_width, self.config.eye_height);
        let (hw, hh) = ((w / 2).max(1), (h / 2).max(1));
        let band_rows = hh
            .div_ceil(usize::from(self.config.dense_bands.max(1)))
            .max(1);
        // The frame's one band goes where the tip needs it when that band is stale: the tip
        // then has a depth of this frame even on the first frame, and the other bands wait one
        // frame (see `dense_band`).
        if let Some(&(_, py)) = pixels.first() {
            let band = (py / 2) / band_rows;
            if !self.band_done && !self.band_fresh(band) {
                self.dense_band(left_rgb, right_rgb, band);
            }
        }
        let map = self.mem.disparity.get(..hw * hh)?;
        let fresh = |y: usize| self.band_fresh(y / band_rows);
        let depth_like = |x: usize, y: usize| -> Option<f32> {
            // The half-resolution map's disparity, in full-resolution pixels.
            stereo::disparity_px(*map.get(y * hw + x)?).map(|d| d * 2.0)
        };
        pixels.iter().find_map(|&(px, py)| {
            median_window(hw, hh, px / 2, py / 2, 2, depth_like).map(|d| (d, fresh(py / 2)))
        })
    }

    /// Runs the tip-disparity searches this cycle did not need (no instrument, or fewer
    /// sample points) at the image centre and discards them, so that every stereo cycle does
    /// the same [`TIP_SAMPLES`] + 1 searches whatever the content: the cycle's cost is its
    /// worst case every time, and a deadline met once is met always.
    pub(super) fn pad_tip_work(&mut self, left_rgb: &Rgb8View<'_>, right_rgb: &Rgb8View<'_>) {
        let (w, h) = (self.config.eye_width, self.config.eye_height);
        // The same grey conversion a real search does.
        if self
            .gray_rows_for_search(left_rgb, right_rgb, h / 2, h / 2)
            .is_none()
        {
            return;
        }
        let (Ok(left), Ok(right)) = (
            Gray8View::packed(self.mem.gray_left, w, h),
            Gray8View::packed(self.mem.gray_right, w, h),
        ) else {
            return;
        };
        let (cx, cy) = ((w / 2) as u32, (h / 2) as u32);
        for _ in usize::from(self.tip_searches.get())..TIP_SAMPLES + 1 {
            let r = stereo::tip_disparity(&left, &right, cx, cy, &self.config.tip);
            core::hint::black_box(&r);
        }
    }

    /// Converts to grey the full-resolution rows a tip search at rows `y0..=y1` reads (its
    /// window and the census around it). Only the rows a cycle reads are converted: the
    /// others keep older frames' values and are never read.
    fn gray_rows_for_search(
        &mut self,
        left: &Rgb8View<'_>,
        right: &Rgb8View<'_>,
        y0: usize,
        y1: usize,
    ) -> Option<()> {
        let m = usize::from(self.config.tip.radius) + stereo::CENSUS_RY;
        self.gray_rows(left, right, y0.saturating_sub(m)..y1.saturating_add(m + 1))
    }

    /// Converts `rows` (clipped) of both views to grey.
    fn gray_rows(
        &mut self,
        left: &Rgb8View<'_>,
        right: &Rgb8View<'_>,
        rows: core::ops::Range<usize>,
    ) -> Option<()> {
        let (y0, y1) = (rows.start, rows.end);
        let (w, h) = (self.config.eye_width, self.config.eye_height);
        left.to_gray_rows(
            &mut Gray8Mut::packed(self.mem.gray_left, w, h).ok()?,
            y0,
            y1,
        )
        .ok()?;
        let mut gray_right = Gray8Mut::packed(self.mem.gray_right, w, h).ok()?;
        match self.mem.rectify.as_mut() {
            // A calibrated rig: `right` is the raw view; its rows are rectified first.
            Some(r) => r
                .right_rows(right, y0, y1)
                .ok()?
                .to_gray_rows(&mut gray_right, y0, y1)
                .ok(),
            None => right.to_gray_rows(&mut gray_right, y0, y1).ok(),
        }
    }

    /// Whether dense band `band` is no older than a frame may be (never computed: not fresh).
    fn band_fresh(&self, band: usize) -> bool {
        let max_age = self.config.safety.max_frame_age_periods;
        self.band_frame
            .get(band)
            .is_some_and(|&b| b != 0 && self.frames.wrapping_sub(b) <= max_age)
    }

    /// The band computed longest ago (never computed counts as oldest; ties: the first), so
    /// that the bands not claimed by the tip take turns.
    pub(super) fn stalest_band(&self) -> usize {
        let bands = usize::from(self.config.dense_bands.clamp(1, 16));
        let frames = self.frames;
        (0..bands)
            .max_by_key(|&k| {
                let b = self.band_frame.get(k).copied().unwrap_or(0);
                let age = if b == 0 {
                    u32::MAX
                } else {
                    frames.wrapping_sub(b)
                };
                (age, core::cmp::Reverse(k))
            })
            .unwrap_or(0)
    }

    /// Computes band `band` of the dense half-resolution map from this frame (its vertical
    /// paths start afresh at its top; only its rows are converted to grey and halved). One band
    /// a frame: the first call of a frame computes, later ones do nothing, so every cycle does
    /// the same bounded share of the work. Returns whether the band was computed.
    pub(super) fn dense_band(
        &mut self,
        left: &Rgb8View<'_>,
        right: &Rgb8View<'_>,
        band: usize,
    ) -> bool {
        if self.band_done {
            return false;
        }
        self.band_done = true;
        let (w, h) = (self.config.eye_width, self.config.eye_height);
        let (hw, hh) = ((w / 2).max(1), (h / 2).max(1));
        let ok = (|| -> Option<()> {
            let bands = usize::from(self.config.dense_bands.max(1));
            let band_rows = hh.div_ceil(bands);
            let (y0, y1) = ((band * band_rows).min(hh), ((band + 1) * band_rows).min(hh));
            if y0 < y1 {
                let (fy0, fy1) = (2 * y0, 2 * y1);
                self.gray_rows(left, right, fy0..fy1)?;
                let full = fy0 * w..fy1 * w;
                let half = y0 * hw..y1 * hw;
                for (g, hbuf) in [
                    (&*self.mem.gray_left, &mut *self.mem.half_left),
                    (&*self.mem.gray_right, &mut *self.mem.half_right),
                ] {
                    let src = Gray8View::packed(g.get(full.clone())?, w, fy1 - fy0).ok()?;
                    let mut dst =
                        Gray8Mut::packed(hbuf.get_mut(half.clone())?, hw, y1 - y0).ok()?;
                    stereo::downsample2(&src, &mut dst).ok()?;
                }
                let rows = y0 * hw..y1 * hw;
                let hl =
                    Gray8View::packed(self.mem.half_left.get(rows.clone())?, hw, y1 - y0).ok()?;
                let hr =
                    Gray8View::packed(self.mem.half_right.get(rows.clone())?, hw, y1 - y0).ok()?;
                let out = self.mem.disparity.get_mut(rows)?;
                stereo::compute_disparity(
                    &hl,
                    &hr,
                    &self.config.dense,
                    out,
                    self.mem.stereo_scratch,
                )
                .ok()?;
                if let Some(b) = self.band_frame.get_mut(band) {
                    // This frame's count (never 0: "not yet").
                    *b = self.frames.max(1);
                }
            }
            Some(())
        })();
        ok.is_some()
    }
}

/// Median of the valid values in a `(2r+1)^2` window (bounded: at most 81 values).
fn median_window(
    w: usize,
    h: usize,
    cx: usize,
    cy: usize,
    r: usize,
    value: impl Fn(usize, usize) -> Option<f32>,
) -> Option<f32> {
    let mut vals = [0f32; 81];
    let mut n = 0;
    let r = r.min(4);
    for y in cy.saturating_sub(r)..=(cy + r).min(h.saturating_sub(1)) {
        for x in cx.saturating_sub(r)..=(cx + r).min(w.saturating_sub(1)) {
            if let Some(v) = value(x, y)
                && n < vals.len()
            {
                vals[n] = v;
                n += 1;
            }
        }
    }
    if n == 0 {
        return None;
    }
    let vals = &mut vals[..n];
    vals.sort_unstable_by(f32::total_cmp);
    Some(vals[n / 2])
}

fn median_depth(depth: &DepthView<'_>, x: usize, y: usize, r: usize) -> Option<f32> {
    use autoscope_protocol::stream::{DEPTH_FRAC_BITS, DEPTH_INVALID};
    median_window(depth.width, depth.height, x, y, r, |x, y| {
        let v = *depth.data.get(y * depth.width + x)?;
        (v != DEPTH_INVALID).then(|| f32::from(v) / (1u32 << DEPTH_FRAC_BITS) as f32)
    })
}
