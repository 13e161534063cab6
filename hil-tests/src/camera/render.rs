//! The renderer: shading rows of both eyes (tissue cache, light falloff, speculars, sensor
//! noise) and the side-by-side packing.

use super::*;

/// Renders stereo frames.
pub struct StereoRenderer {
    /// Optics.
    pub cfg: CameraConfig,
    /// The tissue.
    pub tissue: Tissue,
    noise: SplitMix64,
    gain_lut: Vec<f64>,
    /// Marker-owner maps of the last render, left and right eye.
    marker_owner: [Vec<u8>; 2],
    /// The tissue seen by every pixel of each eye from `tissue_pose` (ray parameter and
    /// colour, or none): the tissue does not move, so while the scope stands still only the
    /// instruments need shading. Bit for bit what shading the tissue anew gives.
    tissue_cache: [Vec<TissueHit>; 2],
    tissue_pose: Option<ScopePose>,
    /// Threads shading rows (0: one per core, at most [`RENDER_THREADS`]).
    pub threads: usize,
}

impl StereoRenderer {
    /// A renderer with tissue at mean depth `plane_z` mm; `seed` drives texture and noise.
    pub fn new(cfg: CameraConfig, seed: u64, plane_z: f64) -> Self {
        Self {
            gain_lut: (0..=(GAIN_MAX_MM * GAIN_STEPS_PER_MM) as usize)
                .map(|i| Self::gain_exact(cfg.light_ref_mm, i as f64 / GAIN_STEPS_PER_MM))
                .collect(),
            tissue: Tissue::new(seed, plane_z),
            noise: SplitMix64::derive(seed, 0xCA3E),
            marker_owner: [Vec::new(), Vec::new()],
            tissue_cache: [Vec::new(), Vec::new()],
            tissue_pose: None,
            threads: 0,
            cfg,
        }
    }

    /// Light falloff `(ref / dist)^1.2`, clamped to 0.25..=1.3, from a table (a `powf` per
    /// ray was a fifth of the render time); linear between entries 1/8 mm apart.
    fn gain(&self, dist: f64) -> f64 {
        let x = (dist.max(1.0) * GAIN_STEPS_PER_MM).min((self.gain_lut.len() - 2) as f64);
        let i = x as usize;
        let f = x - i as f64;
        self.gain_lut[i] + (self.gain_lut[i + 1] - self.gain_lut[i]) * f
    }

    fn gain_exact(light_ref_mm: f64, dist: f64) -> f64 {
        (light_ref_mm / dist.max(1.0)).powf(1.2).clamp(0.25, 1.3)
    }

    /// The tissue as the ray `o + t d` meets it.
    fn shade_tissue(&self, o: V3, d: V3) -> TissueHit {
        self.shade_tissue_lanes(o, &[d])[0]
    }

    /// [`shade_tissue`](Self::shade_tissue) of `N` rays from `o` at once: the same arithmetic
    /// per ray, in lock step, so that the rays' dependent chains (three surface iterations,
    /// each a texture fetch) overlap instead of waiting on each other.
    fn shade_tissue_lanes<const N: usize>(&self, o: V3, ds: &[V3; N]) -> [TissueHit; N] {
        let pz = self.tissue.plane_z;
        let mut out = [TissueHit::NONE; N];
        let inv_dz: [f64; N] = core::array::from_fn(|k| 1.0 / ds[k][2]);
        let mut t: [f64; N] = core::array::from_fn(|k| (pz - o[2]) * inv_dz[k]);
        let live: [bool; N] = core::array::from_fn(|k| ds[k][2] > 1e-9 && t[k] > 0.0);
        if !live.iter().any(|&l| l) {
            return out;
        }
        for _ in 0..3 {
            for (t, (d, inv)) in t.iter_mut().zip(ds.iter().zip(&inv_dz)) {
                let p = add(o, scale(*d, *t));
                let h = f64::from(self.tissue.sample_height(p[0], p[1]));
                *t = (pz + h - o[2]) * inv;
            }
        }
        for (hit, ((&d, &t), &live)) in out.iter_mut().zip(ds.iter().zip(&t).zip(&live)) {
            if !live {
                continue;
            }
            let dl = dot(d, d).sqrt();
            let l = scale(d, -1.0 / dl); // toward the light at the scope tip (coaxial)
            let p = add(o, scale(d, t));
            let s = self.tissue.sample(p[0], p[1]);
            let n = norm([-f64::from(s[4]), -f64::from(s[5]), -1.0]);
            let ndl = dot(n, l).max(0.0);
            let g = self.gain(t * dl);
            let spec = ndl.powi(60) * 150.0 * g;
            let kk = g * (0.3 + 0.7 * ndl);
            *hit = TissueHit {
                hit: true,
                t,
                rgb: [
                    f64::from(s[0]) * kk + spec,
                    f64::from(s[1]) * kk + spec,
                    f64::from(s[2]) * kk + spec,
                ],
            };
        }
        out
    }

    /// The colour of the ray `o + t d` in front of the tissue hit `tissue`, and the instrument
    /// whose marker it shows (+1, or 0).
    fn shade_ray(
        &self,
        o: V3,
        d: V3,
        tissue: TissueHit,
        instruments: &[InstrumentGeom],
        (eye, i, j): (usize, usize, usize),
    ) -> ([f64; 3], u8) {
        let mut best: Option<Hit> = tissue.hit.then_some(Hit {
            t: tissue.t,
            rgb: tissue.rgb,
            marker_owner: 0,
        });
        for geom in instruments.iter().filter(|g| g.covers(eye, i, j)) {
            let (ins, u, len) = (&geom.ins, geom.u, geom.len);
            let r2 = ins.radius_mm * ins.radius_mm;
            let w = sub(o, ins.trocar);
            let du = dot(d, u);
            let wu = dot(w, u);
            let a = dot(d, d) - du * du;
            let b = dot(d, w) - du * wu;
            let c = dot(w, w) - wu * wu - r2;
            let shaft_len = len - TIP_CONE_MM;
            let mut cand: Option<(f64, V3, f64, V3)> = None; // t, normal, axial s, radial
            if a > 1e-12 {
                let disc = b * b - a * c;
                if disc >= 0.0 {
                    let t = (-b - disc.sqrt()) / a;
                    if t > 0.0 {
                        let s = wu + t * du;
                        if (0.0..=shaft_len).contains(&s) {
                            let p = add(o, scale(d, t));
                            let n = norm(sub(sub(p, ins.trocar), scale(u, s)));
                            cand = Some((t, n, s, n));
                        }
                    }
                }
            }
            // The pointed distal end: a cone with its apex at the tip, axis -u.
            let (sa, ca) = (geom.sa, geom.ca);
            let k = ca * ca;
            let wp = sub(o, ins.tip);
            let (da, wa) = (-du, -dot(wp, u));
            let qa = da * da - k * dot(d, d);
            let qb = da * wa - k * dot(d, wp);
            let qc = wa * wa - k * dot(wp, wp);
            let mut roots = [f64::NAN; 2];
            if qa.abs() > 1e-12 {
                let disc = qb * qb - qa * qc;
                if disc >= 0.0 {
                    let sq = disc.sqrt();
                    roots = [(-qb - sq) / qa, (-qb + sq) / qa];
                    if roots[0] > roots[1] {
                        roots.swap(0, 1);
                    }
                }
            }
            for t in roots {
                if t.is_nan() || t <= 0.0 || cand.is_some_and(|(tc, ..)| tc <= t) {
                    continue;
                }
                let v = add(wp, scale(d, t));
                let h = -dot(v, u);
                if (0.0..=TIP_CONE_MM).contains(&h) {
                    let radial = norm(add(v, scale(u, h)));
                    let n = norm(add(scale(radial, ca), scale(u, sa)));
                    cand = Some((t, n, len - h, radial));
                    break;
                }
            }
            let Some((t, n, s, radial)) = cand else {
                continue;
            };
            if best.as_ref().is_some_and(|h| h.t <= t) {
                continue;
            }
            let dl = dot(d, d).sqrt();
            let l = scale(d, -1.0 / dl); // toward the light at the scope tip (coaxial)
            let ndl = dot(n, l).abs();
            let g = self.gain(t * dl);
            let on_marker = s >= len - MARKER_LEN_MM;
            let rgb = if on_marker {
                let k = g * (0.75 + 0.25 * ndl);
                let c = ins.marker.color();
                // A glossy marker: a white streak along the side that faces the coaxial light,
                // desaturated and clipped where it is brightest (in the tracker's eyes, not the
                // marker's colour). The streak follows the angle around the axis from the
                // light's direction (a rough cylinder under a light of some size, not a mirror
                // under a point), so an inclined marker shows it too, weaker by the sine of the
                // inclination: a marker seen end-on shows little of its side.
                let lu = dot(l, u);
                let side = sub(l, scale(u, lu));
                let sin_incl = dot(side, side).sqrt();
                // On the pointed end the normal leans toward the tip: a marker pointing away
                // from the lens shows a weaker streak on its cone than on its cylinder.
                let lean = dot(n, l) - dot(radial, l);
                let around = if sin_incl > 1e-6 {
                    ((dot(radial, side) + lean) / sin_incl).max(0.0)
                } else {
                    0.0
                };
                let spec =
                    around.powi(MARKER_GLOSS_EXPONENT) * self.cfg.marker_gloss * g * sin_incl;
                [c[0] * k + spec, c[1] * k + spec, c[2] * k + spec]
            } else {
                let k = g * (0.4 + 0.6 * ndl);
                let spec = ndl.powi(30) * 120.0 * g;
                [60.0 * k + spec, 60.0 * k + spec, 65.0 * k + spec]
            };
            let marker_owner = if on_marker {
                u8::try_from(geom.index + 1).unwrap_or(u8::MAX)
            } else {
                0
            };
            best = Some(Hit {
                t,
                rgb,
                marker_owner,
            });
        }
        best.map_or(([10.0, 5.0, 5.0], 0), |h| (h.rgb, h.marker_owner))
    }

    /// Renders the left and right RGB8 images (packed, `width * height * 3` bytes each) of a
    /// still scene: [`render_exposure`](Self::render_exposure) with one sample.
    pub fn render(
        &mut self,
        pose: &ScopePose,
        instruments: &[Instrument],
        left: &mut Vec<u8>,
        right: &mut Vec<u8>,
    ) {
        let moment = Moment {
            pose: *pose,
            instruments: instruments.to_vec(),
        };
        self.render_exposure(std::slice::from_ref(&moment), left, right);
    }

    /// Renders one exposure: `moments` are the scope and the instruments at evenly spaced
    /// moments while the shutter is open (see [`exposure_moments`]), and a pixel is the mean of
    /// its colour at each moment (the sensor integrates the light, then clips), so a moving
    /// marker is smeared along its path and mixed with what lies behind it, and a moving scope
    /// smears the whole view. The marker owner map is that of the middle moment (the frame's
    /// own, where the truth is). While the scope stands still, only pixels that an instrument
    /// may cover are shaded more than once, and the tissue comes from the cache.
    ///
    /// Rows are shaded on up to [`RENDER_THREADS`] threads; each row's sensor noise comes from
    /// its own stream (frame, eye, row), so the pixels do not depend on the thread count.
    pub fn render_exposure(&mut self, moments: &[Moment], left: &mut Vec<u8>, right: &mut Vec<u8>) {
        let (w, h) = (self.cfg.width, self.cfg.height);
        let half_b = self.cfg.baseline_mm / 2.0;
        let Some(middle) = moments.get(moments.len() / 2) else {
            return self.render(&ScopePose::from_joints(0.0, 0.0, 0.0), &[], left, right);
        };
        let pose = &middle.pose;
        let poses: Vec<ScopePose> = moments.iter().map(|m| m.pose).collect();
        let scope_moves = poses.iter().any(|p| p != pose);
        let sets: Vec<Vec<InstrumentGeom>> = moments
            .iter()
            .map(|m| {
                let mut set: Vec<InstrumentGeom> = m
                    .instruments
                    .iter()
                    .enumerate()
                    .filter_map(|(k, ins)| InstrumentGeom::new(k, ins))
                    .collect();
                for g in &mut set {
                    g.boxes = [
                        g.image_boxes(&self.cfg, &m.pose, -half_b),
                        g.image_boxes(&self.cfg, &m.pose, half_b),
                    ];
                }
                set
            })
            .collect();
        let frame_seed = self.noise.next_raw();
        let threads = match self.threads {
            0 => std::thread::available_parallelism().map_or(1, |n| n.get()),
            n => n,
        }
        .clamp(1, RENDER_THREADS);
        // Both eyes' owner maps are written (the rows are shaded the same way); the right
        // eye's is scratch, kept only so that no frame allocates it anew.
        let [mut owner, mut right_owner] = std::mem::take(&mut self.marker_owner);
        for o in [&mut owner, &mut right_owner] {
            o.clear();
            o.resize(w * h, 0);
        }
        let [mut left_tissue, mut right_tissue] = std::mem::take(&mut self.tissue_cache);
        let tissue_known = !scope_moves
            && self.tissue_pose == Some(*pose)
            && left_tissue.len() == w * h
            && right_tissue.len() == w * h;
        if !tissue_known {
            for c in [&mut left_tissue, &mut right_tissue] {
                c.clear();
                c.resize(w * h, TissueHit::NONE);
            }
        }
        let this = &*self;
        for (eye, buf, own, tissue) in [
            (-1.0, &mut *left, &mut owner, &mut left_tissue),
            (1.0, &mut *right, &mut right_owner, &mut right_tissue),
        ] {
            buf.clear();
            buf.resize(w * h * 3, 0);
            let rows_per = h.div_ceil(threads).max(1);
            std::thread::scope(|sc| {
                for (part, ((chunk, own_chunk), tissue_chunk)) in buf
                    .chunks_mut(rows_per * w * 3)
                    .zip(own.chunks_mut(rows_per * w))
                    .zip(tissue.chunks_mut(rows_per * w))
                    .enumerate()
                {
                    let (sets, poses) = (&sets, &poses);
                    sc.spawn(move || {
                        for (r, ((row, own_row), tissue_row)) in chunk
                            .chunks_mut(w * 3)
                            .zip(own_chunk.chunks_mut(w))
                            .zip(tissue_chunk.chunks_mut(w))
                            .enumerate()
                        {
                            let j = part * rows_per + r;
                            let rows = RowBuffers {
                                out: row,
                                owner: own_row,
                                tissue: tissue_row,
                                tissue_known,
                            };
                            if scope_moves {
                                this.render_row_moving(poses, sets, eye, j, frame_seed, rows);
                            } else {
                                this.render_row(pose, sets, eye, j, frame_seed, rows);
                            }
                        }
                    });
                }
            });
        }
        self.marker_owner = [owner, right_owner];
        self.tissue_cache = [left_tissue, right_tissue];
        // After a moving scope the cache holds the last moment's tissue, of no pose to reuse.
        self.tissue_pose = (!scope_moves).then_some(*pose);
    }

    /// The left image of the last [`render`](Self::render), one byte a pixel: the index + 1
    /// of the instrument whose marker the pixel shows, 0 for anything else.
    pub fn left_marker_owner(&self) -> &[u8] {
        &self.marker_owner[0]
    }

    /// The rays of row `j` of `eye` (-1 left, 1 right) from `pose`.
    fn row_rays<'s>(&'s self, pose: &ScopePose, eye: f64, j: usize) -> RowRays<'s> {
        let e = usize::from(eye > 0.0);
        let dy = (j as f64 - self.cfg.cy()) / self.cfg.focal_y_px();
        RowRays {
            origin: add(pose.origin, scale(pose.x, eye * self.cfg.baseline_mm / 2.0)),
            pose: *pose,
            row: add(pose.z, scale(pose.y, dy)),
            f: self.cfg.focal_px,
            cx: self.cfg.cx(),
            lens_row: self.cfg.lens.as_ref().map(|l| l.row(e, j, self.cfg.width)),
        }
    }

    /// The tissue that every ray of a row meets.
    fn shade_tissue_row(&self, rays: &RowRays<'_>, tissue: &mut [TissueHit]) {
        const LANES: usize = 8;
        let done = tissue.len() - tissue.len() % LANES;
        for (c, hits) in tissue[..done].chunks_exact_mut(LANES).enumerate() {
            let ds: [V3; LANES] = core::array::from_fn(|k| rays.ray(c * LANES + k));
            hits.copy_from_slice(&self.shade_tissue_lanes(rays.origin, &ds));
        }
        for (i, hit) in tissue.iter_mut().enumerate().skip(done) {
            *hit = self.shade_tissue(rays.origin, rays.ray(i));
        }
    }

    /// One row of a still scope: the tissue from the cache (or shaded into it), the
    /// instruments at each moment where they may cover the pixel.
    fn render_row(
        &self,
        pose: &ScopePose,
        sets: &[Vec<InstrumentGeom>],
        eye: f64,
        j: usize,
        frame_seed: u64,
        rows: RowBuffers<'_>,
    ) {
        let RowBuffers {
            out,
            owner,
            tissue,
            tissue_known,
        } = rows;
        let e = usize::from(eye > 0.0);
        let middle = sets.len() / 2;
        let still: &[InstrumentGeom] = sets.get(middle).map_or(&[], Vec::as_slice);
        let inv_n = 1.0 / sets.len().max(1) as f64;
        let rays = self.row_rays(pose, eye, j);
        if !tissue_known {
            self.shade_tissue_row(&rays, tissue);
        }
        let o = rays.origin;
        let colours = owner
            .iter_mut()
            .zip(tissue.iter())
            .enumerate()
            .map(|(i, (own, &seen))| {
                let d = rays.ray(i);
                let moving = sets.len() > 1 && sets.iter().flatten().any(|g| g.covers(e, i, j));
                let (rgb, marker_owner) = if moving {
                    let mut sum = [0.0; 3];
                    let mut marker_owner = 0;
                    for (k, set) in sets.iter().enumerate() {
                        let (c, m) = self.shade_ray(o, d, seen, set, (e, i, j));
                        for (s, c) in sum.iter_mut().zip(c) {
                            *s += c;
                        }
                        if k == middle {
                            marker_owner = m;
                        }
                    }
                    (sum.map(|s| s * inv_n), marker_owner)
                } else {
                    self.shade_ray(o, d, seen, still, (e, i, j))
                };
                *own = marker_owner;
                rgb
            });
        self.expose_row(out, colours, eye, j, frame_seed);
    }

    /// One row of a moving scope: every moment's rays from that moment's pose, through the
    /// tissue and the instruments as they were then (the tissue row buffer is scratch here).
    fn render_row_moving(
        &self,
        poses: &[ScopePose],
        sets: &[Vec<InstrumentGeom>],
        eye: f64,
        j: usize,
        frame_seed: u64,
        rows: RowBuffers<'_>,
    ) {
        let RowBuffers {
            out, owner, tissue, ..
        } = rows;
        let e = usize::from(eye > 0.0);
        let middle = poses.len() / 2;
        let inv_n = 1.0 / poses.len().max(1) as f64;
        let mut sum = vec![[0.0f64; 3]; owner.len()];
        for (k, (pose, set)) in poses.iter().zip(sets).enumerate() {
            let rays = self.row_rays(pose, eye, j);
            self.shade_tissue_row(&rays, tissue);
            for (i, ((acc, own), &seen)) in sum
                .iter_mut()
                .zip(owner.iter_mut())
                .zip(tissue.iter())
                .enumerate()
            {
                let (c, m) = self.shade_ray(rays.origin, rays.ray(i), seen, set, (e, i, j));
                for (s, c) in acc.iter_mut().zip(c) {
                    *s += c;
                }
                if k == middle {
                    *own = m;
                }
            }
        }
        let colours = sum.into_iter().map(|s| s.map(|s| s * inv_n));
        self.expose_row(out, colours, eye, j, frame_seed);
    }

    /// The sensor's output of a row of mean colours: its noise (from the row's own stream,
    /// frame, eye and row, so that no pixel depends on the thread count), rounded and clipped.
    fn expose_row(
        &self,
        out: &mut [u8],
        colours: impl Iterator<Item = [f64; 3]>,
        eye: f64,
        j: usize,
        frame_seed: u64,
    ) {
        // Triangular noise from two bytes: std of (a + b - 255) is 255 / sqrt(6) = 104.1.
        let nk = self.cfg.noise_sigma / 104.1;
        let stream = ((j as u64) << 1) | u64::from(eye > 0.0);
        let mut noise = SplitMix64::derive(frame_seed, stream);
        for (px, rgb) in out.chunks_exact_mut(3).zip(colours) {
            let r = noise.next_raw().to_le_bytes();
            for k in 0..3 {
                let n = (f64::from(r[2 * k]) + f64::from(r[2 * k + 1]) - 255.0) * nk;
                // Round half up (as `round` on the non-negative values kept), without its call.
                px[k] = (rgb[k] + n + 0.5).clamp(0.0, 255.0) as u8;
            }
        }
    }
}

/// The rays of one image row from one pose: the eye's centre and each pixel's direction
/// (through the lens's ray table when the camera has one).
pub(crate) struct RowRays<'a> {
    origin: V3,
    pose: ScopePose,
    /// The direction of the row's pixel at `cx` on the ideal camera.
    row: V3,
    f: f64,
    cx: f64,
    lens_row: Option<&'a [[f64; 2]]>,
}

impl RowRays<'_> {
    /// The direction of pixel `i`'s ray (not unit length).
    fn ray(&self, i: usize) -> V3 {
        let p = &self.pose;
        match self.lens_row.and_then(|r| r.get(i)) {
            Some(&[x, y]) => add(p.z, add(scale(p.x, x), scale(p.y, y))),
            None => add(self.row, scale(p.x, (i as f64 - self.cx) / self.f)),
        }
    }
}

/// One row's buffers for [`StereoRenderer::render_row`].
pub(crate) struct RowBuffers<'a> {
    out: &'a mut [u8],
    owner: &'a mut [u8],
    tissue: &'a mut [TissueHit],
    tissue_known: bool,
}

/// Most threads [`StereoRenderer::render`] uses.
pub const RENDER_THREADS: usize = 4;

/// Packs a left and a right image into one side-by-side RGB8 frame (`2 width x height`).
pub fn side_by_side(left: &[u8], right: &[u8], width: usize, height: usize) -> Vec<u8> {
    let mut out = Vec::with_capacity(left.len() + right.len());
    for j in 0..height {
        out.extend_from_slice(&left[j * width * 3..(j + 1) * width * 3]);
        out.extend_from_slice(&right[j * width * 3..(j + 1) * width * 3]);
    }
    out
}
