//! The test scenes: a synthetic stereo pair for the runtime's tests (textured tissue with a
//! green marker, the tracker's default class, the right eye shifted by a known disparity), and
//! laparoscope frames with instruments and their ground truth for the tracker ([`laparoscope`]).

pub mod laparoscope;

/// The marker's colour, inside the default green class.
pub const MARKER_RGB: [u8; 3] = [40, 190, 110];

/// Where the marker lies in the left eye: columns `x0..x1`, rows `y0..y1`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct MarkerBox {
    /// First column.
    pub x0: usize,
    /// One past the last column.
    pub x1: usize,
    /// First row.
    pub y0: usize,
    /// One past the last row.
    pub y1: usize,
}

/// The left and the right eye (each `w x h` RGB8, rows top to bottom) one after the other
/// (the stream's `Separate` layout): tissue texture everywhere, the marker in `marker` of the
/// left eye, everything `disparity` columns further left in the right eye.
pub fn marker_pair(w: usize, h: usize, disparity: usize, marker: MarkerBox) -> Vec<u8> {
    let mut out = Vec::with_capacity(w * h * 6);
    for eye in 0..2 {
        out.extend(eye_rows(w, h, if eye == 0 { 0 } else { disparity }, marker));
    }
    out
}

/// The same eyes side by side in each row (the stream's `SideBySide` layout).
pub fn marker_side_by_side(w: usize, h: usize, disparity: usize, marker: MarkerBox) -> Vec<u8> {
    let (l, r) = (eye_rows(w, h, 0, marker), eye_rows(w, h, disparity, marker));
    let mut out = Vec::with_capacity(w * h * 6);
    for y in 0..h {
        out.extend_from_slice(&l[3 * w * y..3 * w * (y + 1)]);
        out.extend_from_slice(&r[3 * w * y..3 * w * (y + 1)]);
    }
    out
}

/// One eye whose scene point `x + shift` appears at column `x`.
fn eye_rows(w: usize, h: usize, shift: usize, m: MarkerBox) -> Vec<u8> {
    let mut out = Vec::with_capacity(w * h * 3);
    for y in 0..h {
        for x in 0..w {
            let xs = x + shift;
            let px = if (m.x0..m.x1).contains(&xs) && (m.y0..m.y1).contains(&y) {
                MARKER_RGB
            } else {
                tissue(xs, y)
            };
            out.extend_from_slice(&px);
        }
    }
    out
}

fn tissue(x: usize, y: usize) -> [u8; 3] {
    tissue_at(x as f32 + 0.5, y as f32 + 0.5)
}

/// A hash of a lattice point: the random values the tissue texture interpolates.
pub fn hash(x: i32, y: i32) -> u32 {
    let mut h = (x as u32).wrapping_mul(0x9E37_79B1) ^ (y as u32).wrapping_mul(0x85EB_CA77);
    h ^= h >> 15;
    h = h.wrapping_mul(0x2C1B_3C6D);
    h ^ (h >> 12)
}

/// The tests' tissue at scene point `(x, y)`: smooth value noise on a 3 px lattice, pinkish
/// red, never inside the tracker's marker classes, with enough structure for the census.
pub fn tissue_at(x: f32, y: f32) -> [u8; 3] {
    let (xi, yi) = ((x / 3.0).floor() as i32, (y / 3.0).floor() as i32);
    let (fx, fy) = (x / 3.0 - xi as f32, y / 3.0 - yi as f32);
    let v = |a, b| (hash(a, b) & 0xFF) as f32;
    let top = v(xi, yi) * (1.0 - fx) + v(xi + 1, yi) * fx;
    let bot = v(xi, yi + 1) * (1.0 - fx) + v(xi + 1, yi + 1) * fx;
    let t = top * (1.0 - fy) + bot * fy;
    [
        (150.0 + t * 0.35) as u8,
        (60.0 + t * 0.25) as u8,
        (55.0 + t * 0.2) as u8,
    ]
}

/// The chroma of a 4:2:0 codec over an RGB8 image `w x h` (rows top to bottom, packed): each
/// 2 x 2 block's colour differences averaged (BT.601), each pixel keeping its own luma, the
/// block's chroma repeated over it as a nearest-neighbour decoder does. A colour mask's edges
/// then move by up to a block; the luma's stay.
pub fn chroma_420(rgb: &mut [u8], w: usize, h: usize) {
    let split = |p: &[u8]| {
        let (r, g, b) = (f64::from(p[0]), f64::from(p[1]), f64::from(p[2]));
        let y = 0.299 * r + 0.587 * g + 0.114 * b;
        (y, b - y, r - y)
    };
    for by in (0..h).step_by(2) {
        for bx in (0..w).step_by(2) {
            let block: Vec<usize> = [(bx, by), (bx + 1, by), (bx, by + 1), (bx + 1, by + 1)]
                .into_iter()
                .filter(|&(x, y)| x < w && y < h)
                .map(|(x, y)| 3 * (y * w + x))
                .collect();
            let n = block.len() as f64;
            let (mut cb, mut cr) = (0.0, 0.0);
            for &i in &block {
                let (_, u, v) = split(&rgb[i..i + 3]);
                cb += u / n;
                cr += v / n;
            }
            for &i in &block {
                let (l, _, _) = split(&rgb[i..i + 3]);
                let (r, b) = (l + cr, l + cb);
                let g = (l - 0.299 * r - 0.114 * b) / 0.587;
                for (k, c) in [r, g, b].into_iter().enumerate() {
                    rgb[i + k] = c.round().clamp(0.0, 255.0) as u8;
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_right_eye_is_the_left_shifted_by_the_disparity() {
        let m = MarkerBox {
            x0: 28,
            x1: 34,
            y0: 10,
            y1: 20,
        };
        let (w, h, d) = (64, 48, 8);
        let pair = marker_pair(w, h, d, m);
        let (l, r) = pair.split_at(w * h * 3);
        let px = |img: &[u8], x: usize, y: usize| {
            [
                img[3 * (y * w + x)],
                img[3 * (y * w + x) + 1],
                img[3 * (y * w + x) + 2],
            ]
        };
        assert_eq!(px(l, 30, 15), MARKER_RGB);
        assert_eq!(px(r, 30 - d, 15), MARKER_RGB);
        assert_ne!(px(r, 30, 15), MARKER_RGB);
        for y in 0..h {
            for x in 0..w - d {
                assert_eq!(px(l, x + d, y), px(r, x, y));
            }
        }
        let sbs = marker_side_by_side(w, h, d, m);
        assert_eq!(&sbs[..3 * w], &l[..3 * w]);
        assert_eq!(&sbs[3 * w..6 * w], &r[..3 * w]);
    }
}
