//! The textured tissue surface: seeded value noise, colour and height.

/// Texels per side of the tissue texture.
pub(crate) const TEX: usize = 1024;
/// Texel size, mm.
pub(crate) const TEXEL_MM: f64 = 0.25;

/// The tissue: a bumpy surface `Z = plane_z + h(X, Y)` with a procedural albedo.
pub struct Tissue {
    /// Mean depth of the surface, world mm.
    pub plane_z: f64,
    /// Per texel: r, g, b (0..255 albedo), height mm, dh/dx, dh/dy.
    tex: Vec<[f32; 6]>,
    /// The height channel alone, the same values: the ray-surface iterations read nothing
    /// else, and a sixth of the bytes stays in cache (a moving scope's frames spend most
    /// of their time there).
    height: Vec<f32>,
}

pub(crate) fn hash2(ix: i64, iy: i64, seed: u64) -> f64 {
    let mut h = (ix as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15)
        ^ (iy as u64).wrapping_mul(0xC2B2_AE3D_27D4_EB4F)
        ^ seed.wrapping_mul(0x1656_67B1_9E37_79F9);
    h ^= h >> 29;
    h = h.wrapping_mul(0xBF58_476D_1CE4_E5B9);
    h ^= h >> 32;
    (h >> 11) as f64 / (1u64 << 53) as f64
}

pub(crate) fn value_noise(x: f64, y: f64, seed: u64) -> f64 {
    let (fx, fy) = (x.floor(), y.floor());
    let (ix, iy) = (fx as i64, fy as i64);
    let (tx, ty) = (x - fx, y - fy);
    let (sx, sy) = (tx * tx * (3.0 - 2.0 * tx), ty * ty * (3.0 - 2.0 * ty));
    let a = hash2(ix, iy, seed);
    let b = hash2(ix + 1, iy, seed);
    let c = hash2(ix, iy + 1, seed);
    let d = hash2(ix + 1, iy + 1, seed);
    let top = a + (b - a) * sx;
    let bot = c + (d - c) * sx;
    top + (bot - top) * sy
}

pub(crate) fn fbm(x: f64, y: f64, seed: u64, octaves: u32) -> f64 {
    let (mut sum, mut amp, mut fr, mut norm) = (0.0, 1.0, 1.0, 0.0);
    for o in 0..octaves {
        sum += amp * value_noise(x * fr, y * fr, seed.wrapping_add(u64::from(o)));
        norm += amp;
        amp *= 0.5;
        fr *= 2.0;
    }
    sum / norm
}

impl Tissue {
    /// A procedural tissue surface at mean depth `plane_z` (world mm), from `seed`.
    pub fn new(seed: u64, plane_z: f64) -> Self {
        let mut tex = vec![[0f32; 6]; TEX * TEX];
        let half = TEX as f64 * TEXEL_MM / 2.0;
        for j in 0..TEX {
            for i in 0..TEX {
                let x = i as f64 * TEXEL_MM - half;
                let y = j as f64 * TEXEL_MM - half;
                let h = 3.0 * (fbm(x / 25.0, y / 25.0, seed ^ 0x11, 3) - 0.5) * 2.0;
                let m = 0.72 + 0.45 * fbm(x / 3.0, y / 3.0, seed ^ 0x22, 5);
                let fine = fbm(x / 0.6, y / 0.6, seed ^ 0x33, 2) - 0.5;
                let vein = (fbm(x / 12.0, y / 12.0, seed ^ 0x44, 4) - 0.5).abs();
                let mut rgb = [190.0 * m, 80.0 * m + 18.0 * fine, 70.0 * m + 14.0 * fine];
                if vein < 0.025 {
                    let k = 1.0 - 0.45 * (1.0 - vein / 0.025);
                    rgb = [rgb[0] * k, rgb[1] * k * 0.8, rgb[2] * k * 1.05];
                }
                let t = &mut tex[j * TEX + i];
                t[0] = rgb[0] as f32;
                t[1] = rgb[1] as f32;
                t[2] = rgb[2] as f32;
                t[3] = h as f32;
            }
        }
        for j in 0..TEX {
            for i in 0..TEX {
                let h = |a: usize, b: usize| tex[b.min(TEX - 1) * TEX + a.min(TEX - 1)][3];
                let gx = (h(i + 1, j) - h(i.saturating_sub(1), j)) / (2.0 * TEXEL_MM as f32);
                let gy = (h(i, j + 1) - h(i, j.saturating_sub(1))) / (2.0 * TEXEL_MM as f32);
                tex[j * TEX + i][4] = gx;
                tex[j * TEX + i][5] = gy;
            }
        }
        let height = tex.iter().map(|t| t[3]).collect();
        Self {
            plane_z,
            tex,
            height,
        }
    }

    /// The four texels around world (x, y) (top-left index) and the bilinear weights.
    fn texel(x: f64, y: f64) -> (usize, f32, f32) {
        let half = TEX as f64 * TEXEL_MM / 2.0;
        // TEXEL_MM is a power of two: multiplying by its inverse is exact.
        const PER_MM: f64 = 1.0 / TEXEL_MM;
        let u = ((x + half) * PER_MM).clamp(0.0, (TEX - 2) as f64);
        let v = ((y + half) * PER_MM).clamp(0.0, (TEX - 2) as f64);
        let (iu, iv) = (u as usize, v as usize);
        (
            iv * TEX + iu,
            (u - iu as f64) as f32,
            (v - iv as f64) as f32,
        )
    }

    pub(crate) fn sample(&self, x: f64, y: f64) -> [f32; 6] {
        let (i, fu, fv) = Self::texel(x, y);
        // The four texels once, then every channel blended as `sample_height` blends its own.
        let (a, b) = (self.tex[i], self.tex[i + 1]);
        let (c, d) = (self.tex[i + TEX], self.tex[i + TEX + 1]);
        core::array::from_fn(|k| {
            let top = a[k] + (b[k] - a[k]) * fu;
            let bot = c[k] + (d[k] - c[k]) * fu;
            top + (bot - top) * fv
        })
    }

    /// The height channel alone (the ray-surface iterations need nothing else).
    pub(crate) fn sample_height(&self, x: f64, y: f64) -> f32 {
        let (i, fu, fv) = Self::texel(x, y);
        let at = |j: usize| self.height[j];
        let top = at(i) + (at(i + 1) - at(i)) * fu;
        let bot = at(i + TEX) + (at(i + TEX + 1) - at(i + TEX)) * fu;
        top + (bot - top) * fv
    }

    /// Height of the surface at world (x, y), mm (for scripts that keep tips above it).
    pub fn surface_z(&self, x: f64, y: f64) -> f64 {
        self.plane_z + f64::from(self.sample(x, y)[3])
    }
}
