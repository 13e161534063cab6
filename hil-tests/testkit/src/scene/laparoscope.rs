//! Deterministic synthetic laparoscope frames with ground truth, for the tracking tests and the
//! tracking benchmark (before, `firmware/tests/common`).
//!
//! Scene conventions follow `track_anchor.py`: a 1920x1080 reference canvas with pinkish-red
//! textured tissue, fat patches, vignetting and white specular glints; instruments are shaded
//! cylinders entering from outside the frame (black shaft, grey metallic jaws on the last 80
//! canvas px, an 18 px shaft gap, then a saturated green marker band) with a white specular
//! streak along the shaft that cuts the band. The tip of the ground truth is the centre of the
//! band's distal edge. Frames are rendered at their own size from a crop of the canvas: the
//! instruments are supersampled (anti-aliased), the background is sampled at pixel centres,
//! and sensor noise is added from a seeded generator.
#![allow(missing_docs)]

/// A small seeded generator (xorshift64*). It stays beside the kit's PCG generator because
/// `track_anchor.py` renders these frames for OpenCV with the same xorshift64* draws: the two
/// must agree pixel for pixel.
#[derive(Clone)]
pub struct Rng(u64);

impl Rng {
    pub fn new(seed: u64) -> Self {
        Self(seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1)
    }
    pub fn next_u64(&mut self) -> u64 {
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        self.0.wrapping_mul(0x2545_F491_4F6C_DD1D)
    }
    /// Uniform in [0, 1).
    pub fn f(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 / (1u64 << 53) as f64
    }
    pub fn range(&mut self, lo: f64, hi: f64) -> f64 {
        lo + (hi - lo) * self.f()
    }
}

/// One instrument, canvas coordinates.
#[derive(Clone, Copy, Debug)]
pub struct Instrument {
    pub entry: (f64, f64),
    pub tip: (f64, f64),
    pub radius: f64,
    pub jaw_len: f64,
    pub gap: f64,
    pub band_len: f64,
    /// Marker colour (RGB, before shading).
    pub band: [f64; 3],
}

impl Instrument {
    pub const fn new(entry: (f64, f64), tip: (f64, f64), radius: f64, band_len: f64) -> Self {
        Self {
            entry,
            tip,
            radius,
            jaw_len: 80.0,
            gap: 18.0,
            band_len,
            band: [40.0, 185.0, 70.0],
        }
    }
    /// Unit vector entry -> tip.
    pub fn dir(&self) -> (f64, f64) {
        let (dx, dy) = (self.tip.0 - self.entry.0, self.tip.1 - self.entry.1);
        let n = (dx * dx + dy * dy).sqrt();
        (dx / n, dy / n)
    }
    /// Centre of the marker band's distal edge (canvas).
    pub fn marker_distal(&self) -> (f64, f64) {
        let u = self.dir();
        let b0 = self.jaw_len + self.gap;
        (self.tip.0 - u.0 * b0, self.tip.1 - u.1 * b0)
    }
}

/// The anchor's four instruments.
pub const INSTRUMENTS: [Instrument; 4] = [
    Instrument::new((-40.0, 1000.0), (650.0, 520.0), 26.0, 130.0),
    Instrument::new((1960.0, 1000.0), (1200.0, 580.0), 24.0, 130.0),
    Instrument::new((1500.0, -40.0), (1080.0, 400.0), 28.0, 140.0),
    Instrument::new((120.0, -40.0), (520.0, 330.0), 22.0, 115.0),
];

/// A frame: `crop` of the canvas resampled to `w x h`.
#[derive(Clone, Copy, Debug)]
pub struct FrameSpec {
    pub w: usize,
    pub h: usize,
    pub crop: (f64, f64, f64, f64),
}

impl FrameSpec {
    pub const FHD: Self = Self {
        w: 1920,
        h: 1080,
        crop: (0.0, 0.0, 1920.0, 1080.0),
    };
    pub const SBS_EYE: Self = Self {
        w: 960,
        h: 1080,
        crop: (0.0, 0.0, 1920.0, 1080.0),
    };
    pub const VGA: Self = Self {
        w: 640,
        h: 480,
        crop: (240.0, 0.0, 1440.0, 1080.0),
    };
    pub fn scale(&self) -> (f64, f64) {
        (self.w as f64 / self.crop.2, self.h as f64 / self.crop.3)
    }
    /// Pixel aspect (width / height of a pixel on the canvas).
    pub fn aspect(&self) -> u8 {
        let (sx, sy) = self.scale();
        (sy / sx).round() as u8
    }
    /// Canvas point -> frame pixel coordinates (pixel centres).
    pub fn map(&self, p: (f64, f64)) -> (f64, f64) {
        let (sx, sy) = self.scale();
        (
            (p.0 - self.crop.0 + 0.5) * sx - 0.5,
            (p.1 - self.crop.1 + 0.5) * sy - 0.5,
        )
    }
}

/// Value noise on a seeded lattice, smooth (smoothstep-interpolated), in [0, 1].
struct Noise {
    seed: u64,
    cell: f64,
}

fn hash(seed: u64, x: i64, y: i64) -> f64 {
    let mut h = seed
        ^ (x as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15)
        ^ (y as u64).wrapping_mul(0xC2B2_AE3D_27D4_EB4F);
    h ^= h >> 33;
    h = h.wrapping_mul(0xFF51_AFD7_ED55_8CCD);
    h ^= h >> 33;
    (h >> 11) as f64 / (1u64 << 53) as f64
}

impl Noise {
    fn at(&self, x: f64, y: f64) -> f64 {
        let mut acc = 0.0;
        let mut amp = 1.0;
        let mut total = 0.0;
        let mut cell = self.cell;
        for o in 0..3 {
            let (gx, gy) = (x / cell, y / cell);
            let (ix, iy) = (gx.floor(), gy.floor());
            let (fx, fy) = (gx - ix, gy - iy);
            let (sx, sy) = (fx * fx * (3.0 - 2.0 * fx), fy * fy * (3.0 - 2.0 * fy));
            let (ix, iy) = (ix as i64, iy as i64);
            let s = self.seed + o;
            let v00 = hash(s, ix, iy);
            let v10 = hash(s, ix + 1, iy);
            let v01 = hash(s, ix, iy + 1);
            let v11 = hash(s, ix + 1, iy + 1);
            let v = (v00 * (1.0 - sx) + v10 * sx) * (1.0 - sy) + (v01 * (1.0 - sx) + v11 * sx) * sy;
            acc += amp * v;
            total += amp;
            amp *= 0.5;
            cell *= 0.5;
        }
        acc / total
    }
}

fn smoothstep(e0: f64, e1: f64, x: f64) -> f64 {
    let t = ((x - e0) / (e1 - e0)).clamp(0.0, 1.0);
    t * t * (3.0 - 2.0 * t)
}

struct Glint {
    cx: f64,
    cy: f64,
    rx: f64,
    ry: f64,
    th: f64,
}

/// The continuous scene.
pub struct Scene {
    bright: Noise,
    dark: Noise,
    fat: Noise,
    glints: Vec<Glint>,
    pub instruments: Vec<Instrument>,
    seed: u64,
}

const TISSUE: [f64; 3] = [200.0, 92.0, 88.0];
const TISSUE_DARK: [f64; 3] = [150.0, 46.0, 50.0];
const FAT: [f64; 3] = [222.0, 172.0, 120.0];
const SHAFT: [f64; 3] = [35.0, 37.0, 40.0];
const JAWS: [f64; 3] = [152.0, 158.0, 160.0];

impl Scene {
    pub fn new(seed: u64, instruments: &[Instrument]) -> Self {
        let mut rng = Rng::new(seed);
        let mut glints = Vec::new();
        for (count, rx, ry) in [(60, (2.0, 9.0), (2.0, 6.0)), (8, (8.0, 22.0), (5.0, 12.0))] {
            for _ in 0..count {
                glints.push(Glint {
                    cx: rng.f() * 1920.0,
                    cy: rng.f() * 1080.0,
                    rx: rng.range(rx.0, rx.1),
                    ry: rng.range(ry.0, ry.1),
                    th: rng.f() * std::f64::consts::PI,
                });
            }
        }
        Self {
            bright: Noise {
                seed: seed ^ 1,
                cell: 480.0,
            },
            dark: Noise {
                seed: seed ^ 2,
                cell: 640.0,
            },
            fat: Noise {
                seed: seed ^ 3,
                cell: 640.0,
            },
            glints,
            instruments: instruments.to_vec(),
            seed,
        }
    }

    fn background(&self, x: f64, y: f64) -> [f64; 3] {
        let bright = self.bright.at(x, y);
        let dark = 0.7 * smoothstep(0.45, 0.8, self.dark.at(x, y));
        let fat = 0.8 * smoothstep(0.62, 0.8, self.fat.at(x, y));
        let mut c = [0.0; 3];
        for k in 0..3 {
            let t = TISSUE[k] * (1.0 - dark) + TISSUE_DARK[k] * dark;
            c[k] = (t * (1.0 - fat) + FAT[k] * fat) * (0.8 + 0.3 * bright);
        }
        for g in &self.glints {
            let (dx, dy) = (x - g.cx, y - g.cy);
            if dx.abs() > 3.0 * g.rx.max(g.ry) || dy.abs() > 3.0 * g.rx.max(g.ry) {
                continue;
            }
            let a = dx * g.th.cos() + dy * g.th.sin();
            let b = -dx * g.th.sin() + dy * g.th.cos();
            let alpha = (1.6 * (-((a / g.rx).powi(2) + (b / g.ry).powi(2))).exp()).clamp(0.0, 1.0);
            for v in c.iter_mut() {
                *v = *v * (1.0 - alpha) + 255.0 * alpha;
            }
        }
        c
    }

    /// Colour and coverage of instrument `inst` at canvas point (x, y).
    fn instrument(inst: &Instrument, x: f64, y: f64) -> Option<[f64; 3]> {
        let u = inst.dir();
        let n = (-u.1, u.0);
        let (tx, ty) = inst.tip;
        let s = (tx - x) * u.0 + (ty - y) * u.1; // back from the tip
        let d = (x - tx) * n.0 + (y - ty) * n.1; // across
        let j = inst.jaw_len;
        if s < 0.0 {
            return None;
        }
        let rad = if s >= j {
            inst.radius
        } else {
            inst.radius * (0.5 + 0.3 * (s / j))
        };
        if d.abs() > rad {
            return None;
        }
        let q = (d.abs() / rad).min(1.0);
        let shade = 0.55 + 0.45 * (1.0 - q * q).sqrt();
        let (b0, b1) = (j + inst.gap, j + inst.gap + inst.band_len);
        let base = if s < j {
            JAWS
        } else if s >= b0 && s < b1 {
            inst.band
        } else {
            SHAFT
        };
        let streak = 0.85 * (-0.5 * ((d - 0.3 * rad) / 1.4).powi(2)).exp();
        let mut c = [0.0; 3];
        for k in 0..3 {
            c[k] = base[k] * shade * (1.0 - streak) + 255.0 * streak;
        }
        Some(c)
    }

    /// Renders `spec` as packed RGB.
    pub fn render(&self, spec: &FrameSpec) -> Vec<u8> {
        let (sx, sy) = spec.scale();
        let (nx, ny) = (
            ((2.0 / sx).round() as usize).max(2),
            ((2.0 / sy).round() as usize).max(2),
        );
        let mut noise = Rng::new(self.seed ^ ((spec.w as u64) << 32) ^ spec.h as u64);
        // Instrument bounding boxes, canvas.
        let boxes: Vec<(f64, f64, f64, f64)> = self
            .instruments
            .iter()
            .map(|i| {
                let r = i.radius + 2.0;
                (
                    i.tip.0.min(i.entry.0) - r,
                    i.tip.1.min(i.entry.1) - r,
                    i.tip.0.max(i.entry.0) + r,
                    i.tip.1.max(i.entry.1) + r,
                )
            })
            .collect();
        let mut out = vec![0u8; spec.w * spec.h * 3];
        for py in 0..spec.h {
            for px in 0..spec.w {
                // Canvas footprint of this pixel.
                let x0 = spec.crop.0 + px as f64 / sx;
                let y0 = spec.crop.1 + py as f64 / sy;
                let (cx, cy) = (x0 + 0.5 / sx, y0 + 0.5 / sy);
                let mut c = self.background(cx, cy);
                let near: Vec<usize> = boxes
                    .iter()
                    .enumerate()
                    .filter(|(_, b)| {
                        cx + 1.0 / sx >= b.0
                            && cx - 1.0 / sx <= b.2
                            && cy + 1.0 / sy >= b.1
                            && cy - 1.0 / sy <= b.3
                    })
                    .map(|(i, _)| i)
                    .collect();
                if !near.is_empty() {
                    let mut acc = [0.0; 3];
                    for j in 0..ny {
                        for i in 0..nx {
                            let x = x0 + (i as f64 + 0.5) / (nx as f64 * sx);
                            let y = y0 + (j as f64 + 0.5) / (ny as f64 * sy);
                            let mut v = c;
                            for &k in &near {
                                if let Some(col) = Self::instrument(&self.instruments[k], x, y) {
                                    v = col;
                                }
                            }
                            for k in 0..3 {
                                acc[k] += v[k];
                            }
                        }
                    }
                    let n = (nx * ny) as f64;
                    c = acc.map(|a| a / n);
                }
                let rr2 =
                    0.5 * ((cx - 960.0) / 960.0).powi(2) + 0.5 * ((cy - 540.0) / 540.0).powi(2);
                let vig = 1.0 - 0.35 * rr2;
                let o = 3 * (py * spec.w + px);
                for k in 0..3 {
                    // Approximately Gaussian sensor noise, sigma about 3.
                    let e = (noise.f() + noise.f() + noise.f() - 1.5) * 6.0;
                    out[o + k] = (c[k] * vig + e).round().clamp(0.0, 255.0) as u8;
                }
            }
        }
        out
    }

    /// Ground-truth tips (marker distal edge centres) in pixels of `spec`.
    pub fn truth(&self, spec: &FrameSpec) -> Vec<(f64, f64)> {
        self.instruments
            .iter()
            .map(|i| spec.map(i.marker_distal()))
            .collect()
    }
}

/// Adversarial images at `w x h` (packed RGB), named.
pub fn adversarial(w: usize, h: usize) -> Vec<(&'static str, Vec<u8>)> {
    let green = [40u8, 185, 70];
    let mut all = vec![0u8; w * h * 3];
    let mut checker = vec![0u8; w * h * 3];
    let mut dots = vec![0u8; w * h * 3];
    let mut noise = vec![0u8; w * h * 3];
    let mut stripes = vec![0u8; w * h * 3];
    let mut rng = Rng::new(99);
    for y in 0..h {
        for x in 0..w {
            let o = 3 * (y * w + x);
            all[o..o + 3].copy_from_slice(&green);
            if (x + y) % 2 == 0 {
                checker[o..o + 3].copy_from_slice(&green);
            }
            if x % 8 == 0 && y % 8 == 0 {
                dots[o..o + 3].copy_from_slice(&green);
            }
            if x % 8 == 0 {
                stripes[o..o + 3].copy_from_slice(&green);
            }
            let v = rng.next_u64();
            if v & 1 == 1 {
                noise[o..o + 3].copy_from_slice(&green);
            } else {
                noise[o] = (v >> 8) as u8;
                noise[o + 1] = (v >> 16) as u8;
                noise[o + 2] = (v >> 24) as u8;
            }
        }
    }
    vec![
        ("all foreground", all),
        ("pixel checkerboard", checker),
        ("isolated dots, 8 px grid", dots),
        ("random noise", noise),
        ("1 px stripes, 8 px period", stripes),
    ]
}
