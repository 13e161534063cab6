//! The plot of the samples and the fitted wells, and writing it as PNG.

use super::*;

/// Draws the samples (x-y) and each well's 1- and 2-sigma ellipses into an RGB image.
/// Returns `(width, height, pixels)`.
pub fn render_plot(samples: &[[f64; 3]], wells: &[Well]) -> (u32, u32, Vec<u8>) {
    const MAX_SIDE: f64 = 1000.0;
    const PALETTE: [[u8; 3]; 8] = [
        [220, 40, 40],
        [30, 110, 220],
        [20, 160, 60],
        [230, 140, 0],
        [150, 50, 190],
        [0, 170, 170],
        [200, 60, 140],
        [120, 120, 0],
    ];
    let (mut x0, mut x1, mut y0, mut y1) = (f64::MAX, f64::MIN, f64::MAX, f64::MIN);
    let mut extend = |x: f64, y: f64| {
        x0 = x0.min(x);
        x1 = x1.max(x);
        y0 = y0.min(y);
        y1 = y1.max(y);
    };
    for p in samples {
        extend(p[0], p[1]);
    }
    for w in wells {
        let (cx, cy) = (f64::from(w.center[0]), f64::from(w.center[1]));
        let (sx, sy) = (f64::from(w.width[0]), f64::from(w.width[1]));
        extend(cx - 2.0 * sx, cy - 2.0 * sy);
        extend(cx + 2.0 * sx, cy + 2.0 * sy);
    }
    if x0 > x1 {
        (x0, x1, y0, y1) = (0.0, 1.0, 0.0, 1.0);
    }
    let pad = 0.04 * (x1 - x0).max(y1 - y0).max(1.0);
    let (x0, x1, y0, y1) = (x0 - pad, x1 + pad, y0 - pad, y1 + pad);
    let scale = (MAX_SIDE / (x1 - x0)).min(MAX_SIDE / (y1 - y0));
    let width = (((x1 - x0) * scale).ceil() as u32).clamp(16, 1000);
    let height = (((y1 - y0) * scale).ceil() as u32).clamp(16, 1000);
    let mut img = vec![255u8; (width * height * 3) as usize];
    let mut put = |px: f64, py: f64, rgb: [u8; 3], blend: f64| {
        let (ix, iy) = (px.floor(), py.floor());
        if ix < 0.0 || iy < 0.0 || ix >= f64::from(width) || iy >= f64::from(height) {
            return;
        }
        let o = ((iy as u32 * width + ix as u32) * 3) as usize;
        for (c, &v) in img[o..o + 3].iter_mut().zip(&rgb) {
            *c = (f64::from(*c) * (1.0 - blend) + f64::from(v) * blend).round() as u8;
        }
    };
    let to_px = |x: f64, y: f64| ((x - x0) * scale, (y - y0) * scale);
    // Samples: translucent dots, so dense regions read darker.
    for p in samples {
        let (px, py) = to_px(p[0], p[1]);
        for (dx, dy) in [(0.0, 0.0), (1.0, 0.0), (0.0, 1.0), (1.0, 1.0)] {
            put(px + dx, py + dy, [40, 40, 40], 0.35);
        }
    }
    for (i, w) in wells.iter().enumerate() {
        let rgb = PALETTE[i % PALETTE.len()];
        let (cx, cy) = (f64::from(w.center[0]), f64::from(w.center[1]));
        let (sx, sy) = (f64::from(w.width[0]), f64::from(w.width[1]));
        for (k, blend) in [(1.0, 1.0), (2.0, 0.6)] {
            let perimeter = 2.0 * std::f64::consts::PI * k * sx.max(sy) * scale;
            let steps = (perimeter * 2.0).max(64.0) as usize;
            for s in 0..steps {
                let a = s as f64 / steps as f64 * std::f64::consts::TAU;
                let (px, py) = to_px(cx + k * sx * a.cos(), cy + k * sy * a.sin());
                for (dx, dy) in [(0.0, 0.0), (1.0, 0.0), (0.0, 1.0), (1.0, 1.0)] {
                    put(px + dx - 0.5, py + dy - 0.5, rgb, blend);
                }
            }
        }
        let (px, py) = to_px(cx, cy);
        for t in -6..=6 {
            let t = f64::from(t);
            for o in [-0.5, 0.5] {
                put(px + t, py + o, rgb, 1.0);
                put(px + o, py + t, rgb, 1.0);
            }
        }
    }
    (width, height, img)
}

pub(crate) fn write_png(path: &Path, width: u32, height: u32, rgb: &[u8]) -> Result<(), FitError> {
    crate::image_io::save_png_rgb_bytes(path, width as usize, height as usize, rgb).map_err(|e| {
        FitError::Write {
            path: e.path,
            error: e.why,
        }
    })
}
