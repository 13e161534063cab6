//! Fixed-point stereo engine: census transform + semi-global matching in one raster pass.
//!
//! Input is a rectified grey pair (`yL = yR`; a left pixel `x` matches the right pixel `x - d`).
//! Colour frames are converted with [`crate::image::rgb_to_gray`] (BT.601 luma, bit-exact with
//! OpenCV's `cvtColor(BGR2GRAY)`) before they come here.
//!
//! Pipeline for each image row, top to bottom, with memory `O(width x disparities)`:
//! 1. census transform 9 x 7 (62 bits in a `u64`) of the left and the right row
//!    ([`census`]);
//! 2. matching cost `C(x, d) = Hamming(census_L(x), census_R(x - d))`, 0..=62 (a right pixel left
//!    of the image counts as a flat patch, descriptor 0);
//! 3. semi-global aggregation along 5 paths: left-to-right, top-left, top and top-right in the
//!    forward sweep of the row, right-to-left in a backward sweep of the same row. The three
//!    paths from the row above live in line buffers updated in place, so no cost volume is kept.
//!    Penalty `P1` for a 1 px disparity step, `P2` for larger steps, lowered where the grey level
//!    changes along the path (`P2_eff = max(P1 + 1, P2 * a / (a + |dI|))` with
//!    `a = p2_adapt`, off when `p2_adapt = 0`);
//! 4. winner-take-all with a uniqueness ratio, parabolic sub-pixel refinement in 1/16 px;
//! 5. right disparities from the same aggregated costs (`argmin_d S(xr + d, d)`) and a
//!    left-right consistency check;
//! 6. the left band (`x < max_disp`) per [`BandPolicy`], and optional hole filling along the row
//!    (an invalid run takes the smaller, i.e. farther, of its two valid neighbours).
//!
//! Output: `i16` disparities in 1/16 px ([`DISP_FRAC_BITS`]), [`INVALID_DISPARITY`] where no
//! disparity is known. All arithmetic is integer; every backend ([`Backend`]) gives bit-identical
//! results. See docs/stereo.md for the formats and measured accuracy.

mod census;
pub(crate) mod kernels;
mod marker_edges;
use crate::simd::stereo as simd;
mod tip;

use core::fmt;

use crate::image::{Gray8Mut, Gray8View};
pub use census::{CENSUS_BITS, CENSUS_RX, CENSUS_RY};
use kernels::{Kernels, LEAD, PAD, PAD8, Planes, SLOT_PAD};
pub use marker_edges::{EDGE_ROWS, MIN_EDGE_ROWS, MarkerEdges, marker_edge_disparity};
pub use tip::{TipConfig, TipDisparity, tip_disparity};

/// Fractional bits of the disparities written by [`compute_disparity`] (1/16 px).
pub const DISP_FRAC_BITS: u32 = 4;
/// Output value of a pixel without a valid disparity (any negative value means invalid).
pub const INVALID_DISPARITY: i16 = -1;

/// A disparity of the dense map in pixels of the map's own resolution, or `None` where it has
/// none: where the map's fixed point ends and the controller's `f32` begins.
pub fn disparity_px(raw: i16) -> Option<f32> {
    (raw >= 0).then(|| f32::from(raw) / (1u32 << DISP_FRAC_BITS) as f32)
}

/// The median of `values` (the mean of the middle two for an even count; None when empty);
/// sorts them.
pub fn median(values: &mut [f32]) -> Option<f32> {
    values.sort_unstable_by(f32::total_cmp);
    let n = values.len();
    match n {
        0 => None,
        _ if n % 2 == 1 => Some(values[n / 2]),
        _ => Some(0.5 * (values[n / 2 - 1] + values[n / 2])),
    }
}

/// Largest image width the engine accepts.
pub const MAX_WIDTH: usize = 8192;
/// Largest image height the engine accepts.
pub const MAX_HEIGHT: usize = 8192;
/// Largest disparity range (`max_disp`); it must also be a multiple of [`DISP_STEP`].
pub const MAX_DISP: u16 = 512;
/// Largest `p2`: path costs are kept in `u8`, and they reach `62 + p2`.
pub const MAX_P2: u16 = 255 - CENSUS_BITS as u16;
/// `max_disp` must be a multiple of this (the SIMD lane count).
pub const DISP_STEP: u16 = 16;

/// Why a stereo call failed. Nothing is written to the output on error.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum StereoError {
    /// A configuration field is out of its range.
    InvalidConfig {
        /// Name of the field.
        field: &'static str,
        /// Value given.
        value: u32,
        /// Smallest accepted value.
        min: u32,
        /// Largest accepted value.
        max: u32,
    },
    /// `max_disp` is not a multiple of [`DISP_STEP`].
    MaxDispNotMultiple {
        /// Value given.
        max_disp: u16,
    },
    /// Left and right images differ in size.
    SizeMismatch {
        /// Left width and height.
        left: (usize, usize),
        /// Right width and height.
        right: (usize, usize),
    },
    /// The image is larger than [`MAX_WIDTH`] x [`MAX_HEIGHT`].
    ImageTooLarge {
        /// Width.
        width: usize,
        /// Height.
        height: usize,
    },
    /// The output buffer does not have `width * height` entries.
    OutputSize {
        /// Entries needed.
        needed: usize,
        /// Entries given.
        got: usize,
    },
    /// The scratch buffer is smaller than [`scratch_len`].
    ScratchTooSmall {
        /// Bytes needed.
        needed: usize,
        /// Bytes given.
        got: usize,
    },
    /// The requested SIMD backend is not supported by this CPU.
    BackendUnsupported {
        /// The backend asked for.
        backend: Backend,
    },
    /// A point lies outside the image.
    PointOutOfBounds {
        /// Column.
        x: u32,
        /// Row.
        y: u32,
        /// Image width.
        width: usize,
        /// Image height.
        height: usize,
    },
    /// A destination view has the wrong size.
    DestinationSize {
        /// Width and height needed.
        needed: (usize, usize),
        /// Width and height given.
        got: (usize, usize),
    },
}

impl fmt::Display for StereoError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::InvalidConfig {
                field,
                value,
                min,
                max,
            } => write!(
                f,
                "stereo config: {field} = {value} is outside {min}..={max}"
            ),
            Self::MaxDispNotMultiple { max_disp } => {
                write!(
                    f,
                    "stereo config: max_disp = {max_disp} is not a multiple of {DISP_STEP}"
                )
            }
            Self::SizeMismatch { left, right } => write!(
                f,
                "left image is {}x{}, right image is {}x{}",
                left.0, left.1, right.0, right.1
            ),
            Self::ImageTooLarge { width, height } => write!(
                f,
                "image {width}x{height} exceeds the {MAX_WIDTH}x{MAX_HEIGHT} limit"
            ),
            Self::OutputSize { needed, got } => {
                write!(f, "disparity output has {got} entries, {needed} needed")
            }
            Self::ScratchTooSmall { needed, got } => {
                write!(f, "stereo scratch has {got} bytes, {needed} needed")
            }
            Self::BackendUnsupported { backend } => {
                write!(f, "backend {backend:?} is not supported by this CPU")
            }
            Self::PointOutOfBounds {
                x,
                y,
                width,
                height,
            } => write!(f, "point ({x}, {y}) is outside the {width}x{height} image"),
            Self::DestinationSize { needed, got } => write!(
                f,
                "destination is {}x{}, {}x{} needed",
                got.0, got.1, needed.0, needed.1
            ),
        }
    }
}

/// Implementation of the inner loops. All give bit-identical results.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Backend {
    /// The fastest one this CPU supports (detected with `cpuid` at the first call).
    #[default]
    Auto,
    /// Portable scalar code.
    Scalar,
    /// x86-64 AVX2 (16 disparities per instruction).
    Avx2,
    /// x86-64 AVX-512 BW + BITALG (64 disparities per instruction).
    Avx512,
}

impl Backend {
    /// Whether this CPU can run the backend (`Auto` and `Scalar` always can).
    pub fn is_supported(self) -> bool {
        self.kernels().is_some()
    }

    /// The backend `Auto` resolves to on this CPU.
    pub fn best() -> Backend {
        #[cfg(target_arch = "x86_64")]
        {
            if simd::Avx512::detect().is_some() {
                return Backend::Avx512;
            }
            if simd::Avx2::detect().is_some() {
                return Backend::Avx2;
            }
        }
        Backend::Scalar
    }

    fn kernels(self) -> Option<Kernels> {
        match self {
            Backend::Auto => Backend::best().kernels(),
            Backend::Scalar => Some(Kernels::Scalar),
            #[cfg(target_arch = "x86_64")]
            Backend::Avx2 => simd::Avx2::detect().map(Kernels::Avx2),
            #[cfg(target_arch = "x86_64")]
            Backend::Avx512 => simd::Avx512::detect().map(Kernels::Avx512),
            #[cfg(not(target_arch = "x86_64"))]
            Backend::Avx2 | Backend::Avx512 => None,
        }
    }
}

/// What to do with the left band `x < max_disp`, where part of the disparity range falls
/// outside the right image.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum BandPolicy {
    /// Match as everywhere else (a right pixel outside the image is a flat patch) and let the
    /// checks and hole filling decide: a best estimate.
    #[default]
    Fill,
    /// Mark every pixel with `x < max_disp` invalid.
    Invalid,
}

/// Parameters of [`compute_disparity`]. `Default` gives the tuned defaults (see docs/stereo.md).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct StereoConfig {
    /// Number of disparities searched, `0..max_disp`; a multiple of 16 in `16..=512`.
    pub max_disp: u16,
    /// Penalty of a 1 px disparity change along a path, in Hamming-distance units (1..=255).
    pub p1: u16,
    /// Penalty of a larger disparity change (`p1 + 1..=`[`MAX_P2`]).
    pub p2: u16,
    /// Grey-level scale of the P2 adaptation (0 = constant P2; else 1..=255).
    pub p2_adapt: u16,
    /// Uniqueness margin in percent (0..=99): the best total must beat every total at more
    /// than 1 px from it by this margin, else the pixel is invalid. 0 disables the test.
    pub uniqueness: u8,
    /// Largest left-right disagreement in pixels (0..=254); 255 disables the check.
    pub lr_max_diff: u8,
    /// Parabolic sub-pixel refinement (else whole pixels, still in 1/16 px units).
    pub subpixel: bool,
    /// Fill invalid pixels along each row from their farther valid neighbour.
    pub fill_holes: bool,
    /// Left-band policy.
    pub band: BandPolicy,
    /// Implementation of the inner loops.
    pub backend: Backend,
}

impl Default for StereoConfig {
    fn default() -> Self {
        Self {
            max_disp: 64,
            p1: 24,
            p2: 190,
            p2_adapt: 16,
            uniqueness: 15,
            lr_max_diff: 1,
            subpixel: true,
            fill_holes: true,
            band: BandPolicy::Fill,
            backend: Backend::Auto,
        }
    }
}

impl StereoConfig {
    /// The defaults with another disparity range.
    pub fn with_max_disp(max_disp: u16) -> Self {
        Self {
            max_disp,
            ..Self::default()
        }
    }

    /// Checks every field; the error names the first bad one.
    pub fn validate(&self) -> Result<(), StereoError> {
        fn range(field: &'static str, v: u32, min: u32, max: u32) -> Result<(), StereoError> {
            if v < min || v > max {
                Err(StereoError::InvalidConfig {
                    field,
                    value: v,
                    min,
                    max,
                })
            } else {
                Ok(())
            }
        }
        range(
            "max_disp",
            self.max_disp.into(),
            DISP_STEP.into(),
            MAX_DISP.into(),
        )?;
        if !self.max_disp.is_multiple_of(DISP_STEP) {
            return Err(StereoError::MaxDispNotMultiple {
                max_disp: self.max_disp,
            });
        }
        range("p1", self.p1.into(), 1, 255)?;
        range("p2", self.p2.into(), u32::from(self.p1) + 1, MAX_P2.into())?;
        range("p2_adapt", self.p2_adapt.into(), 0, 255)?;
        range("uniqueness", self.uniqueness.into(), 0, 99)?;
        Ok(())
    }
}

/// Counts of one [`compute_disparity`] call.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct StereoStats {
    /// Pixels with a valid disparity in the output.
    pub valid: u32,
    /// Pixels rejected by the uniqueness test (before hole filling).
    pub rejected_unique: u32,
    /// Pixels rejected by the left-right check (before hole filling).
    pub rejected_lr: u32,
    /// Pixels given a value by hole filling.
    pub filled: u32,
}

const fn round_up(v: usize, m: usize) -> usize {
    v.div_ceil(m) * m
}

/// Scratch layout: `u64` arrays, then `u16` arrays, then `u8` arrays, each part a whole number
/// of `u64` words.
#[derive(Clone, Copy)]
struct Layout {
    cl: usize,
    rrev: usize,
    trow: usize,
    mins: usize,
    small: usize,
    ctmp: usize,
    planes: usize,
    path: usize,
    single: usize,
}

impl Layout {
    const fn new(width: usize, nd: usize) -> Self {
        let s = nd + SLOT_PAD;
        Self {
            cl: width,
            rrev: width + nd + 8,
            trow: LEAD + width * s + SLOT_PAD,
            mins: width,
            small: width + 32,
            ctmp: census::census_tmp_len(width),
            planes: 8 * (width + nd + 64),
            path: LEAD + width * s + SLOT_PAD,
            single: LEAD + s + SLOT_PAD,
        }
    }

    const fn u64_words(&self) -> usize {
        self.cl + self.rrev
    }

    /// u16 entries.
    const fn u16_len(&self) -> usize {
        self.trow + 3 * self.mins + 2 * self.small
    }

    /// u8 entries.
    const fn u8_len(&self) -> usize {
        self.ctmp + self.planes + 3 * self.path + 2 * self.single
    }

    const fn total_words(&self) -> usize {
        self.u64_words() + self.u16_len().div_ceil(4) + self.u8_len().div_ceil(8)
    }
}

/// Bytes of scratch memory [`compute_disparity`] needs for this geometry (independent of the
/// backend). Sizes beyond the limits give a value no buffer can have (`usize::MAX`), so the call
/// then fails with [`StereoError::ScratchTooSmall`] or a size error.
pub const fn scratch_len(width: usize, height: usize, max_disp: u16) -> usize {
    if width == 0 || height == 0 || width > MAX_WIDTH || height > MAX_HEIGHT {
        return usize::MAX;
    }
    let nd = round_up(max_disp as usize, DISP_STEP as usize);
    let l = Layout::new(width, nd);
    // + 8 bytes so that the u64 words can be aligned inside any byte buffer.
    l.total_words() * 8 + 8
}

/// Dense disparity map of the left image.
///
/// `out` has `width * height` entries, row-major: disparity in 1/16 px or
/// [`INVALID_DISPARITY`]. `scratch` has at least [`scratch_len`] bytes. Work is bounded by
/// `width * height * max_disp`.
pub fn compute_disparity(
    left: &Gray8View<'_>,
    right: &Gray8View<'_>,
    cfg: &StereoConfig,
    out: &mut [i16],
    scratch: &mut [u8],
) -> Result<StereoStats, StereoError> {
    cfg.validate()?;
    let (w, h) = (left.width(), left.height());
    if (w, h) != (right.width(), right.height()) {
        return Err(StereoError::SizeMismatch {
            left: (w, h),
            right: (right.width(), right.height()),
        });
    }
    if w > MAX_WIDTH || h > MAX_HEIGHT {
        return Err(StereoError::ImageTooLarge {
            width: w,
            height: h,
        });
    }
    if out.len() != w * h {
        return Err(StereoError::OutputSize {
            needed: w * h,
            got: out.len(),
        });
    }
    let needed = scratch_len(w, h, cfg.max_disp);
    if scratch.len() < needed {
        return Err(StereoError::ScratchTooSmall {
            needed,
            got: scratch.len(),
        });
    }
    let kernels = cfg
        .backend
        .kernels()
        .ok_or(StereoError::BackendUnsupported {
            backend: cfg.backend,
        })?;
    let nd = cfg.max_disp as usize;
    let layout = Layout::new(w, nd);
    let (_, words, _) = bytemuck::pod_align_to_mut::<u8, u64>(scratch);
    let Some(words) = words.get_mut(..layout.total_words()) else {
        return Err(StereoError::ScratchTooSmall {
            needed,
            got: scratch.len(),
        });
    };
    let (w64, rest) = words.split_at_mut(layout.u64_words());
    let (w16, w8) = rest.split_at_mut(layout.u16_len().div_ceil(4));
    let (cl, rrev) = w64.split_at_mut(layout.cl);
    let mut bufs = Buffers::split(
        bytemuck::cast_slice_mut(w16),
        bytemuck::cast_slice_mut(w8),
        &layout,
    );
    Ok(run(left, right, cfg, kernels, out, cl, rrev, &mut bufs))
}

struct Buffers<'a> {
    trow: &'a mut [u16],
    mins: [&'a mut [u16]; 3],
    dl: &'a mut [u16],
    dr: &'a mut [u16],
    ctmp: &'a mut [u8],
    planes: &'a mut [u8],
    paths: [&'a mut [u8]; 3],
    l0: &'a mut [u8],
    l4: &'a mut [u8],
}

impl<'a> Buffers<'a> {
    fn split(h: &'a mut [u16], b: &'a mut [u8], l: &Layout) -> Self {
        let (trow, h) = h.split_at_mut(l.trow);
        let (m0, h) = h.split_at_mut(l.mins);
        let (m1, h) = h.split_at_mut(l.mins);
        let (m2, h) = h.split_at_mut(l.mins);
        let (dl, h) = h.split_at_mut(l.small);
        let (dr, _) = h.split_at_mut(l.small);
        let (ctmp, b) = b.split_at_mut(l.ctmp);
        let (planes, b) = b.split_at_mut(l.planes);
        let (p0, b) = b.split_at_mut(l.path);
        let (p1, b) = b.split_at_mut(l.path);
        let (p2, b) = b.split_at_mut(l.path);
        let (l0, b) = b.split_at_mut(l.single);
        let (l4, _) = b.split_at_mut(l.single);
        Self {
            trow,
            mins: [m0, m1, m2],
            dl,
            dr,
            ctmp,
            planes,
            paths: [p0, p1, p2],
            l0,
            l4,
        }
    }
}

/// `P2` per absolute grey-level difference.
fn p2_table(cfg: &StereoConfig) -> [u16; 256] {
    let mut t = [cfg.p2; 256];
    if cfg.p2_adapt > 0 {
        let a = u32::from(cfg.p2_adapt);
        for (g, v) in t.iter_mut().enumerate() {
            let p = u32::from(cfg.p2) * a / (a + g as u32);
            *v = p.max(u32::from(cfg.p1) + 1) as u16;
        }
    }
    t
}

#[inline]
fn zero_slot(arr: &mut [u8], slot: usize, s: usize, nd: usize) {
    let start = LEAD + slot * s;
    if let Some(v) = arr.get_mut(start..start + nd) {
        v.fill(0);
    }
}

/// Parabolic sub-pixel disparity in 1/16 px (OpenCV's formula, integer).
#[inline]
fn subpixel16(t: &[u16], d: usize) -> i32 {
    let base = (d as i32) << DISP_FRAC_BITS;
    if d == 0 || d + 1 >= t.len() {
        return base;
    }
    let (cm, c0, cp) = (i32::from(t[d - 1]), i32::from(t[d]), i32::from(t[d + 1]));
    let denom2 = (cm + cp - 2 * c0).max(1);
    base + ((cm - cp) * 16 + denom2) / (denom2 * 2)
}

#[allow(clippy::too_many_arguments)]
fn run(
    left: &Gray8View<'_>,
    right: &Gray8View<'_>,
    cfg: &StereoConfig,
    k: Kernels,
    out: &mut [i16],
    cl: &mut [u64],
    rrev: &mut [u64],
    b: &mut Buffers<'_>,
) -> StereoStats {
    let (w, h) = (left.width(), left.height());
    let nd = cfg.max_disp as usize;
    let s = nd + SLOT_PAD;
    let p1 = cfg.p1;
    let p2t = p2_table(cfg);
    let mut stats = StereoStats::default();

    for p in b.paths.iter_mut() {
        p.fill(PAD8);
        for slot in 0..w {
            zero_slot(p, slot, s, nd);
        }
    }
    for m in b.mins.iter_mut() {
        m.fill(0);
    }
    b.l0.fill(PAD8);
    b.l4.fill(PAD8);
    b.trow.fill(PAD);
    rrev.fill(0);
    let band_end = match cfg.band {
        BandPolicy::Fill => 0,
        BandPolicy::Invalid => nd.min(w),
    };

    for y in 0..h {
        if !census::census_row(left, y, cl, b.ctmp) || !census::census_row(right, y, rrev, b.ctmp) {
            break;
        }
        rrev[..w].reverse();
        let pstride = w + nd + 64;
        if k.uses_planes() {
            for (b, plane) in b.planes.chunks_exact_mut(pstride).enumerate() {
                let n = rrev.len().min(pstride);
                let (head, tail) = plane.split_at_mut(n);
                for (p, &r) in head.iter_mut().zip(&rrev[..n]) {
                    *p = (r >> (8 * b)) as u8;
                }
                tail.fill(0);
            }
        }
        let (Some(cur), Some(out_row)) = (left.row(y), out.get_mut(y * w..(y + 1) * w)) else {
            break;
        };
        let up = left.row(y.saturating_sub(1)).unwrap_or(cur);
        let grad = |a: u8, c: u8| p2t[usize::from(a.abs_diff(c))];

        // Forward sweep: left-to-right, top-left, top, top-right.
        let mut m0 = 0u16;
        let ys = y % w;
        for x in 0..w {
            let Some(rr) = rrev.get(w - 1 - x..w - 1 - x + nd) else {
                break;
            };
            let Some(tot) = b.trow.get_mut(LEAD + x * s..LEAD + x * s + nd) else {
                break;
            };
            let c = cur[x];
            if x == 0 {
                zero_slot(b.l0, 0, s, nd);
                m0 = 0;
            }
            // Slot index of each top path and the neighbour's column in the row above.
            let wrap = |v: usize| if v >= w { v - w } else { v };
            let slots = [wrap(x + w - ys), x, wrap(x + ys)];
            let fresh = [x == 0 || y == 0, y == 0, x + 1 == w || y == 0];
            let nbx = [x.saturating_sub(1), x, (x + 1).min(w - 1)];
            let mut p2 = [cfg.p2; 4];
            if x > 0 {
                p2[0] = grad(c, cur[x - 1]);
            }
            let mut minprev = [m0, 0, 0, 0];
            for i in 0..3 {
                if fresh[i] {
                    zero_slot(b.paths[i], slots[i], s, nd);
                    b.mins[i][slots[i]] = 0;
                }
                minprev[i + 1] = b.mins[i][slots[i]];
                if y > 0 {
                    p2[i + 1] = grad(c, up[nbx[i]]);
                }
            }
            let [pa, pb, pc] = &mut b.paths;
            let st = |i: usize| LEAD + slots[i] * s;
            let (Some(s0), Some(s1), Some(s2), Some(s3)) = (
                b.l0.get_mut(LEAD - 1..LEAD + nd + 1),
                pa.get_mut(st(0) - 1..st(0) + nd + 1),
                pb.get_mut(st(1) - 1..st(1) + nd + 1),
                pc.get_mut(st(2) - 1..st(2) + nd + 1),
            ) else {
                break;
            };
            let planes = Planes {
                bytes: b.planes,
                stride: pstride,
                start: w - 1 - x,
            };
            let m = k.path4(
                nd,
                cl[x],
                rr,
                &planes,
                [s0, s1, s2, s3],
                minprev,
                p1,
                p2,
                tot,
            );
            m0 = m[0];
            for i in 0..3 {
                b.mins[i][slots[i]] = m[i + 1];
            }
        }

        // Backward sweep: right-to-left, then winner-take-all on the totals.
        let mut m4 = 0u16;
        for x in (0..w).rev() {
            let Some(rr) = rrev.get(w - 1 - x..w - 1 - x + nd) else {
                break;
            };
            let Some(tot) = b.trow.get_mut(LEAD + x * s..LEAD + x * s + nd) else {
                break;
            };
            if x + 1 == w {
                zero_slot(b.l4, 0, s, nd);
                m4 = 0;
            }
            let p2 = if x + 1 < w {
                grad(cur[x], cur[x + 1])
            } else {
                cfg.p2
            };
            if let Some(slot) = b.l4.get_mut(LEAD - 1..LEAD + nd + 1) {
                let planes = Planes {
                    bytes: b.planes,
                    stride: pstride,
                    start: w - 1 - x,
                };
                m4 = k.path1(nd, cl[x], rr, &planes, slot, m4, p1, p2, tot);
            }
            let tot = &*tot;
            let (best, d) = k.wta(tot);
            b.dl[x] = d as u16;
            let mut v = if cfg.subpixel {
                refine_lk(k, left, right, x, y, d)
                    .unwrap_or_else(|| subpixel16(tot, d))
                    .clamp(0, ((nd as i32) - 1) << DISP_FRAC_BITS)
            } else {
                (d as i32) << DISP_FRAC_BITS
            } as i16;
            if cfg.uniqueness > 0 {
                let second = k.second_min(tot, d.saturating_sub(1), d + 1);
                if u32::from(second) * (100 - u32::from(cfg.uniqueness)) < u32::from(best) * 100 {
                    v = INVALID_DISPARITY;
                    stats.rejected_unique += 1;
                }
            }
            out_row[x] = v;
        }

        // Left-right consistency from the same totals.
        if cfg.lr_max_diff != u8::MAX {
            k.right_min(b.trow, w, nd, b.dr);
            for (x, (o, &dl)) in out_row.iter_mut().zip(b.dl.iter()).enumerate() {
                if *o < 0 {
                    continue;
                }
                let d = usize::from(dl);
                let ok = x
                    .checked_sub(d)
                    .and_then(|xr| b.dr.get(xr))
                    .is_some_and(|&dr| dr.abs_diff(dl) <= u16::from(cfg.lr_max_diff));
                if !ok {
                    *o = INVALID_DISPARITY;
                    stats.rejected_lr += 1;
                }
            }
        }
        for v in out_row[..band_end].iter_mut() {
            *v = INVALID_DISPARITY;
        }
        if cfg.fill_holes {
            stats.filled += fill_row(&mut out_row[band_end..]);
        }
        stats.valid += out_row.iter().filter(|&&v| v >= 0).count() as u32;
    }
    stats
}

/// Half-width and half-height of the window of [`refine_lk`].
pub(crate) const LK_RX: usize = 3;
pub(crate) const LK_RY: usize = 2;

/// Gradient (Lucas-Kanade) sub-pixel refinement of an integer disparity `d` at `(x, y)`: one
/// Gauss-Newton step of the grey-level SSD between the left window and the linearly
/// interpolated right window (7 x 5), `delta = 2 sum((R - L) gx) / sum(gx^2)` with
/// `gx = R(x' + 1) - R(x' - 1)`. Returns the disparity in 1/16 px, or `None` where the window
/// leaves the image or has too little horizontal texture.
#[allow(clippy::too_many_arguments)]
fn refine_lk(
    k: Kernels,
    left: &Gray8View<'_>,
    right: &Gray8View<'_>,
    x: usize,
    y: usize,
    d: usize,
) -> Option<i32> {
    let w = left.width();
    let xr = x.checked_sub(d)?;
    if xr < LK_RX + 1
        || x + LK_RX >= w
        || xr + LK_RX + 1 >= w
        || y < LK_RY
        || y + LK_RY >= left.height()
    {
        return None;
    }
    let mut lrows: [&[u8]; 2 * LK_RY + 1] = [&[]; 2 * LK_RY + 1];
    let mut rrows: [&[u8]; 2 * LK_RY + 1] = [&[]; 2 * LK_RY + 1];
    for i in 0..=2 * LK_RY {
        lrows[i] = left.row(y - LK_RY + i)?;
        rrows[i] = right.row(y - LK_RY + i)?;
    }
    let (num, den) = k.lk_sums(&lrows, &rrows, x, xr);
    // Too little texture (mean |gx| below 8 grey levels): the step would be noise; keep the
    // parabola.
    if den < 64 * ((2 * LK_RX + 1) * (2 * LK_RY + 1)) as i32 {
        return None;
    }
    let num = i64::from(num) * 32;
    let den = i64::from(den);
    // Rounded to the nearest 1/16 (den > 0).
    let delta = (2 * num + if num >= 0 { den } else { -den }) / (2 * den);
    let delta = delta.clamp(-16, 16) as i32;
    Some(((d as i32) << DISP_FRAC_BITS) + delta)
}

/// Fills each run of invalid pixels with the smaller (farther) of its valid neighbours; a run
/// touching one end of the row takes its only neighbour. Returns the number of pixels filled.
fn fill_row(row: &mut [i16]) -> u32 {
    let n = row.len();
    let mut filled = 0u32;
    let mut x = 0;
    let mut last_valid: Option<i16> = None;
    while x < n {
        if row[x] >= 0 {
            last_valid = Some(row[x]);
            x += 1;
            continue;
        }
        let start = x;
        while x < n && row[x] < 0 {
            x += 1;
        }
        let next = row.get(x).copied();
        let v = match (last_valid, next) {
            (Some(a), Some(b)) => a.min(b),
            (Some(a), None) => a,
            (None, Some(b)) => b,
            (None, None) => return filled,
        };
        for p in row[start..x].iter_mut() {
            *p = v;
        }
        filled += (x - start) as u32;
    }
    filled
}

/// Halves a grey image with a 2 x 2 box filter (rounded). `dst` must be
/// `(width / 2) x (height / 2)` of `src`.
pub fn downsample2(src: &Gray8View<'_>, dst: &mut Gray8Mut<'_>) -> Result<(), StereoError> {
    let needed = (src.width() / 2, src.height() / 2);
    if (dst.width(), dst.height()) != needed {
        return Err(StereoError::DestinationSize {
            needed,
            got: (dst.width(), dst.height()),
        });
    }
    for y in 0..needed.1 {
        let (Some(a), Some(b), Some(o)) = (src.row(2 * y), src.row(2 * y + 1), dst.row_mut(y))
        else {
            break;
        };
        for (i, px) in o.iter_mut().enumerate() {
            let s = u16::from(a[2 * i])
                + u16::from(a[2 * i + 1])
                + u16::from(b[2 * i])
                + u16::from(b[2 * i + 1]);
            *px = ((s + 2) >> 2) as u8;
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests;
