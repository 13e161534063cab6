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
//!    of the image counts as a flat patch, descriptor 0), computed once a row: the forward sweep
//!    computes a pixel's costs and keeps them (one row, `width x disparities` bytes) for the
//!    backward sweep;
//! 3. semi-global aggregation along 5 paths: left-to-right, top-left, top and top-right in the
//!    forward sweep of the row, right-to-left in a backward sweep of the same row. The three
//!    paths from the row above live in line buffers updated in place, so no cost volume is kept;
//!    path costs are `u8` (they stay <= 255), which the SIMD kernels process 32 (AVX2) or 64
//!    (AVX-512) disparities at a time;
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
mod coarse;
pub(crate) mod kernels;
mod marker_edges;
use crate::simd::stereo as simd;
mod tip;

use crate::image::{Gray8Mut, Gray8View};
pub use census::{CENSUS_BITS, CENSUS_RX, CENSUS_RY};
use kernels::{Kernels, LEAD, PAD, PAD8, SLOT_PAD};
pub use marker_edges::{EDGE_ROWS, MIN_EDGE_ROWS, MarkerEdges, marker_edge_disparity};
pub use tip::{TipConfig, TipDisparity, tip_disparity};

mod engine;
mod error;
mod self_test;
pub use coarse::scratch_len_for;
pub(crate) use coarse::{Coarse, coarse_to_fine, realign};
pub(crate) use engine::*;
pub use error::StereoError;
pub use self_test::{self_test, self_test_scratch_len, verified_backend};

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

/// Implementation of the inner loops. All give bit-identical results.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Backend {
    /// The fastest one this CPU supports (detected with `cpuid` at the first call).
    #[default]
    Auto,
    /// Portable scalar code.
    Scalar,
    /// x86-64 AVX2 (32 disparities per instruction in the path recurrences).
    Avx2,
    /// x86-64 AVX-512 BW + BITALG (64 disparities per instruction).
    Avx512,
}

impl Backend {
    /// Whether this CPU can run the backend (`Auto` and `Scalar` always can).
    pub fn is_supported(self) -> bool {
        self.kernels().is_some()
    }

    /// The concrete backends, fastest first: `Auto` takes the first this CPU supports (and the
    /// self-test the first that also passes).
    pub const FASTEST_FIRST: [Backend; 3] = [Backend::Avx512, Backend::Avx2, Backend::Scalar];

    /// The backend `Auto` resolves to on this CPU.
    pub fn best() -> Backend {
        Self::FASTEST_FIRST
            .into_iter()
            .find(|b| b.is_supported())
            .unwrap_or(Backend::Scalar)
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

/// Parameters of [`compute_disparity`]. `Default` gives the defaults of docs/stereo.md, section 2.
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
    /// Coarse-to-fine search: 0 searches the whole range at every pixel; `n` (a multiple of 16
    /// below `max_disp`) first matches the halved pair over half the range, then searches only
    /// `n` disparities a pixel at full resolution, a window placed on the pixel's coarse
    /// disparity (docs/stereo.md, section 6).
    pub search_window: u16,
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
            search_window: 0,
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
        if self.search_window != 0 {
            let max = u32::from(self.max_disp).saturating_sub(u32::from(DISP_STEP));
            range(
                "search_window",
                self.search_window.into(),
                DISP_STEP.into(),
                max,
            )?;
            if !self.search_window.is_multiple_of(DISP_STEP) {
                return Err(StereoError::WindowNotMultiple {
                    search_window: self.search_window,
                });
            }
        }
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
pub(crate) struct Layout {
    cl: usize,
    rrev: usize,
    trow: usize,
    mins: usize,
    small: usize,
    ctmp: usize,
    path: usize,
    single: usize,
    costs: usize,
    offs: usize,
}

impl Layout {
    /// `nd` disparities searched a pixel, out of a range of `range` (`nd < range` in the fine
    /// pass of the coarse-to-fine search).
    const fn new(width: usize, nd: usize, range: usize) -> Self {
        let s = nd + SLOT_PAD;
        Self {
            cl: width,
            rrev: width + range + 8,
            trow: LEAD + width * s + SLOT_PAD,
            mins: width,
            small: width + 32,
            ctmp: census::census_tmp_len(width),
            path: LEAD + width * s + SLOT_PAD,
            single: LEAD + s + SLOT_PAD,
            costs: width * nd,
            offs: width,
        }
    }

    const fn u64_words(&self) -> usize {
        self.cl + self.rrev
    }

    /// u16 entries.
    const fn u16_len(&self) -> usize {
        self.trow + 3 * self.mins + 2 * self.small + 5 * self.offs
    }

    /// u8 entries.
    const fn u8_len(&self) -> usize {
        self.ctmp + 3 * self.path + 2 * self.single + self.costs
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
    let l = Layout::new(width, nd, nd);
    // + 8 bytes so that the u64 words can be aligned inside any byte buffer.
    l.total_words() * 8 + 8
}

/// The size of a stereo pair whose two views are the same size.
pub(crate) fn same_size(
    left: &Gray8View<'_>,
    right: &Gray8View<'_>,
) -> Result<(usize, usize), StereoError> {
    let (w, h) = (left.width(), left.height());
    if (w, h) == (right.width(), right.height()) {
        Ok((w, h))
    } else {
        Err(StereoError::SizeMismatch {
            left: (w, h),
            right: (right.width(), right.height()),
        })
    }
}

/// Dense disparity map of the left image.
///
/// `out` has `width * height` entries, row-major: disparity in 1/16 px or
/// [`INVALID_DISPARITY`]. `scratch` has at least [`scratch_len_for`] bytes ([`scratch_len`]
/// for a full search). Work is bounded by `width * height * max_disp`, and by about
/// `width * height * (max_disp / 8 + search_window)` in a coarse-to-fine search.
pub fn compute_disparity(
    left: &Gray8View<'_>,
    right: &Gray8View<'_>,
    cfg: &StereoConfig,
    out: &mut [i16],
    scratch: &mut [u8],
) -> Result<StereoStats, StereoError> {
    cfg.validate()?;
    let (w, h) = same_size(left, right)?;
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
    let needed = scratch_len_for(w, h, cfg);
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
    if !coarse_to_fine(w, h, cfg) {
        return engine_on(left, right, cfg, kernels, out, scratch, None);
    }
    coarse::compute(left, right, cfg, kernels, out, scratch, needed)
}

/// One run of the engine on a pair already checked, its line buffers carved from `scratch`;
/// `coarse` places the windows of the fine pass of a coarse-to-fine search.
pub(crate) fn engine_on(
    left: &Gray8View<'_>,
    right: &Gray8View<'_>,
    cfg: &StereoConfig,
    kernels: Kernels,
    out: &mut [i16],
    scratch: &mut [u8],
    coarse: Option<Coarse<'_>>,
) -> Result<StereoStats, StereoError> {
    let w = left.width();
    let range = cfg.max_disp as usize;
    let nd = coarse.map_or(range, |c| c.window);
    let layout = Layout::new(w, nd, range);
    let got = scratch.len();
    let (_, words, _) = bytemuck::pod_align_to_mut::<u8, u64>(scratch);
    let Some(words) = words.get_mut(..layout.total_words()) else {
        return Err(StereoError::ScratchTooSmall {
            needed: layout.total_words() * 8 + 8,
            got,
        });
    };
    let (w64, rest) = words.split_at_mut(layout.u64_words());
    let (w16, w8) = rest.split_at_mut(layout.u16_len().div_ceil(4));
    let (cl, rrev) = w64.split_at_mut(layout.cl);
    let bufs = Buffers::split(
        bytemuck::cast_slice_mut(w16),
        bytemuck::cast_slice_mut(w8),
        &layout,
    );
    let job = Job {
        left,
        right,
        cfg,
        out,
        cl,
        rrev,
        bufs,
        coarse,
    };
    Ok(run(kernels, job))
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
