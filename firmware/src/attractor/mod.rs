//! Attractor selection of the desired view.
//!
//! The desired tip position `x = (xL, yL, d)` (left-image pixels and disparity) explores a
//! potential landscape `U` with a few attractor wells:
//!
//! ```text
//! dx/dt = f(x) * activity + eta(t),   f = -dU/dx,   eta ~ white noise of intensity sigma
//! ```
//!
//! With a high `activity` (a good field of view) `x` settles in the nearest well and stays
//! there despite the noise; with a low one the landscape flattens and `x` random-walks away.
//! The long-run density is the Boltzmann density `exp(-2 activity U(x) / sigma^2)`.
//!
//! * [`Well`] and [`Potential`]: up to `K` Gaussian wells
//!   `U(x) = -sum_i a_i exp(-1/2 sum_k ((x_k - mu_ik) / s_ik)^2)` with the analytic gradient.
//! * [`ExplorerConfig`] and [`Explorer`]: the bounded Euler-Maruyama integrator, a fixed number
//!   of virtual-time sub-steps per frame, the noise drawn from a caller-provided
//!   [`rand_core::RngCore`] (Box-Muller with `libm`, so the same seed gives the same trajectory
//!   bit for bit on every platform).
//! * `toml_config` (feature `std`): the potential file written by `autoscope fit-potential`.
//!
//! Everything here is `no_std`, allocation-free, and each call does the same amount of work
//! (the gradient loop always runs over all `K` slots; unused slots have zero depth). See
//! `docs/attractor.md` for the model, the bounds and the parameter ranges.

use core::fmt;

use nalgebra::Vector3;
use rand_core::RngCore;

pub mod habituation;

mod explorer;
pub use explorer::*;

#[cfg(feature = "std")]
pub mod toml_config;

pub use habituation::{Habituation, HabituationConfig};

/// Suggested well capacity for configurations (`Potential<MAX_WELLS>`); `fit-potential`
/// accepts at most this many wells.
pub const MAX_WELLS: usize = 8;
/// Largest allowed magnitude of a well centre coordinate (pixels or disparity). Centres may lie
/// outside the image (the state is clamped anyway), but not absurdly far.
pub const MAX_CENTER_ABS: f32 = 1.0e5;
/// Smallest allowed well depth (exclusive lower bound is 0; this is the inclusive minimum).
pub const MIN_DEPTH: f32 = 1.0e-6;
/// Largest allowed well depth.
pub const MAX_DEPTH: f32 = 1.0e6;
/// Smallest allowed well width (standard deviation along one axis).
pub const MIN_WIDTH: f32 = 0.1;
/// Largest allowed well width.
pub const MAX_WIDTH: f32 = 1.0e5;
/// Smallest allowed virtual-time sub-step.
pub const MIN_DT: f32 = 1.0e-6;
/// Largest allowed virtual-time sub-step.
pub const MAX_DT: f32 = 1.0e4;
/// Largest number of sub-steps per frame (bounds the work of one [`Explorer::step`]).
pub const MAX_STEPS_PER_FRAME: u32 = 1024;
/// Largest noise intensity per axis (image units per square root of virtual time).
pub const MAX_SIGMA: f32 = 100.0;
/// Smallest allowed drift cap per sub-step.
pub const MIN_MAX_STEP: f32 = 1.0e-3;
/// Largest allowed drift cap per sub-step.
pub const MAX_MAX_STEP: f32 = 1.0e4;
/// Largest image width or height, pixels.
pub const MAX_IMAGE_SIZE: f32 = 16384.0;
/// Largest disparity range.
pub const MAX_DISPARITY: f32 = 4096.0;
/// Largest `dt * depth / width^2` accepted by [`ExplorerConfig::check_stability`]: the explicit
/// Euler step overshoots the bottom of a well beyond 1 and diverges beyond 2.
pub const MAX_STIFFNESS: f32 = 1.0;

const CENTER_FIELDS: [&str; 3] = ["center[0]", "center[1]", "center[2]"];
const WIDTH_FIELDS: [&str; 3] = ["width[0]", "width[1]", "width[2]"];
const SIGMA_FIELDS: [&str; 3] = ["sigma[0]", "sigma[1]", "sigma[2]"];

/// Why a potential or an explorer configuration was rejected.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum AttractorError {
    /// More wells than the potential's capacity `K`.
    TooManyWells {
        /// Wells given.
        given: usize,
        /// Capacity of the potential.
        capacity: usize,
    },
    /// A field of a well is non-finite or outside its range.
    WellOutOfRange {
        /// Index of the well.
        well: usize,
        /// The field, e.g. `"width[2]"`.
        field: &'static str,
        /// The value given.
        value: f32,
        /// Smallest allowed value.
        min: f32,
        /// Largest allowed value.
        max: f32,
    },
    /// A field of the explorer configuration is non-finite or outside its range.
    ConfigOutOfRange {
        /// The field, e.g. `"dt"` or `"sigma[1]"`.
        field: &'static str,
        /// The value given.
        value: f32,
        /// Smallest allowed value.
        min: f32,
        /// Largest allowed value.
        max: f32,
    },
    /// `dt * depth / width^2` of a well is too large for a stable explicit Euler step.
    TooStiff {
        /// Index of the well.
        well: usize,
        /// Axis (0 = x, 1 = y, 2 = disparity).
        axis: usize,
        /// `dt * depth / width[axis]^2`.
        stiffness: f32,
        /// Largest accepted value ([`MAX_STIFFNESS`]).
        max: f32,
    },
}

impl fmt::Display for AttractorError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::TooManyWells { given, capacity } => {
                write!(
                    f,
                    "{given} wells given, the potential holds at most {capacity}"
                )
            }
            Self::WellOutOfRange {
                well,
                field,
                value,
                min,
                max,
            } => write!(
                f,
                "well[{well}].{field} = {value} is outside the allowed range [{min}, {max}]"
            ),
            Self::ConfigOutOfRange {
                field,
                value,
                min,
                max,
            } => {
                // The habituation's fields carry their table's name.
                let table = if field.starts_with("habituation.") {
                    ""
                } else {
                    "explorer config: "
                };
                write!(
                    f,
                    "{table}{field} = {value} is outside the allowed range [{min}, {max}]"
                )
            }
            Self::TooStiff {
                well,
                axis,
                stiffness,
                max,
            } => write!(
                f,
                "well[{well}] axis {axis}: dt * depth / width^2 = {stiffness} exceeds {max}; \
                 lower dt or widen the well"
            ),
        }
    }
}

impl core::error::Error for AttractorError {}

/// `Ok` when `min <= value <= max` (so NaN is rejected).
fn in_range(value: f32, min: f32, max: f32) -> bool {
    value >= min && value <= max
}

/// [`AttractorError::ConfigOutOfRange`] naming `field` unless `min <= value <= max`.
fn check_config(field: &'static str, value: f32, min: f32, max: f32) -> Result<(), AttractorError> {
    if in_range(value, min, max) {
        Ok(())
    } else {
        Err(AttractorError::ConfigOutOfRange {
            field,
            value,
            min,
            max,
        })
    }
}

/// The slot of the largest of `membership` and its value, if any is positive (NaN never wins).
fn strongest<const K: usize>(membership: &[f32; K]) -> Option<(usize, f32)> {
    let mut best: Option<(usize, f32)> = None;
    for (i, &v) in membership.iter().enumerate() {
        if v > 0.0 && best.is_none_or(|(_, b)| v > b) {
            best = Some((i, v));
        }
    }
    best
}

/// One Gaussian attractor well, in image units (pixels for x and y, disparity for d).
#[derive(Debug, Clone, Copy, PartialEq)]
#[cfg_attr(feature = "std", derive(serde::Serialize, serde::Deserialize))]
pub struct Well {
    /// Centre `mu = (x, y, d)`.
    pub center: [f32; 3],
    /// Depth `a > 0`: the potential at the centre is `-a` (for an isolated well).
    pub depth: f32,
    /// Widths `s = (sx, sy, sd)`: the standard deviations of the Gaussian along each axis.
    pub width: [f32; 3],
}

impl Well {
    /// A well at `center`, `depth` deep, with the Gaussian widths `width` (not validated:
    /// [`Potential::new`] checks its wells).
    pub const fn new(center: [f32; 3], depth: f32, width: [f32; 3]) -> Self {
        Self {
            center,
            depth,
            width,
        }
    }

    /// The default well for a 960x1080 eye: centred in the image at a comfortable working
    /// disparity of 48, a quarter of the image wide and 24 disparities deep.
    pub const DEFAULT_VIEW: Well = Well {
        center: [480.0, 540.0, 48.0],
        depth: 1.0,
        width: [240.0, 270.0, 24.0],
    };

    /// Checks every field against its range; `index` names the well in the error.
    pub fn validate(&self, index: usize) -> Result<(), AttractorError> {
        for (k, &c) in self.center.iter().enumerate() {
            if !in_range(c, -MAX_CENTER_ABS, MAX_CENTER_ABS) {
                return Err(AttractorError::WellOutOfRange {
                    well: index,
                    field: CENTER_FIELDS[k],
                    value: c,
                    min: -MAX_CENTER_ABS,
                    max: MAX_CENTER_ABS,
                });
            }
        }
        if !in_range(self.depth, MIN_DEPTH, MAX_DEPTH) {
            return Err(AttractorError::WellOutOfRange {
                well: index,
                field: "depth",
                value: self.depth,
                min: MIN_DEPTH,
                max: MAX_DEPTH,
            });
        }
        for (k, &s) in self.width.iter().enumerate() {
            if !in_range(s, MIN_WIDTH, MAX_WIDTH) {
                return Err(AttractorError::WellOutOfRange {
                    well: index,
                    field: WIDTH_FIELDS[k],
                    value: s,
                    min: MIN_WIDTH,
                    max: MAX_WIDTH,
                });
            }
        }
        Ok(())
    }
}

/// Precomputed form of one well slot: unused slots have `depth = 0` and contribute nothing.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Slot {
    center: [f32; 3],
    depth: f32,
    /// `1 / s_k^2`.
    inv_var: [f32; 3],
}

impl Slot {
    const UNUSED: Slot = Slot {
        center: [0.0; 3],
        depth: 0.0,
        inv_var: [0.0; 3],
    };
}

/// A potential of up to `K` Gaussian wells,
/// `U(x) = -sum_i a_i exp(-1/2 sum_k ((x_k - mu_ik) / s_ik)^2)`.
///
/// Built only through [`Potential::new`], which validates every well, so [`Potential::gradient`]
/// is finite for every finite `x`. An empty potential is flat (`U = 0`).
#[derive(Debug, Clone, PartialEq)]
pub struct Potential<const K: usize> {
    wells: [Well; K],
    slots: [Slot; K],
    len: usize,
}

impl<const K: usize> Potential<K> {
    /// A potential from `wells` (at most `K`), each validated with [`Well::validate`].
    pub fn new(wells: &[Well]) -> Result<Self, AttractorError> {
        if wells.len() > K {
            return Err(AttractorError::TooManyWells {
                given: wells.len(),
                capacity: K,
            });
        }
        let mut p = Self::flat();
        for (i, w) in wells.iter().enumerate() {
            w.validate(i)?;
            if let (Some(dst), Some(slot)) = (p.wells.get_mut(i), p.slots.get_mut(i)) {
                *dst = *w;
                *slot = Slot {
                    center: w.center,
                    depth: w.depth,
                    inv_var: [
                        1.0 / (w.width[0] * w.width[0]),
                        1.0 / (w.width[1] * w.width[1]),
                        1.0 / (w.width[2] * w.width[2]),
                    ],
                };
            }
        }
        p.len = wells.len();
        Ok(p)
    }

    /// The flat potential (no wells): the explorer then only diffuses.
    pub fn flat() -> Self {
        Self {
            wells: [Well::DEFAULT_VIEW; K],
            slots: [Slot::UNUSED; K],
            len: 0,
        }
    }

    /// The default potential: one [`Well::DEFAULT_VIEW`] (flat when `K = 0`).
    pub fn default_view() -> Self {
        Self::new(&[Well::DEFAULT_VIEW]).unwrap_or_else(|_| Self::flat())
    }

    /// The wells, in the order given.
    pub fn wells(&self) -> &[Well] {
        self.wells.get(..self.len).unwrap_or(&[])
    }

    /// Number of wells.
    pub fn len(&self) -> usize {
        self.len
    }

    /// `true` for the flat potential.
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// `U(x)`. Finite for finite `x`.
    pub fn potential(&self, x: [f32; 3]) -> f32 {
        let mut u = 0.0f32;
        for s in &self.slots {
            let (e, _) = s.eval(x);
            u -= s.depth * e;
        }
        u
    }

    /// `dU/dx` (the force is its negative). Finite for finite `x`: every term is bounded by
    /// `depth * |x_k - mu_k| / s_k^2`.
    pub fn gradient(&self, x: [f32; 3]) -> [f32; 3] {
        let g = self.gradient_v(&Vector3::from(x));
        [g.x, g.y, g.z]
    }

    /// `exp(-q_i / 2)` of each well slot at `x`, in `[0, 1]` (1 at the centre; 0 for unused
    /// slots): how much `x` lies in each well.
    pub fn membership(&self, x: [f32; 3]) -> [f32; K] {
        let mut m = [0.0; K];
        for (out, s) in m.iter_mut().zip(&self.slots) {
            if s.depth > 0.0 {
                *out = s.eval(x).0;
            }
        }
        m
    }

    /// The well `x` lies in most (largest [`membership`](Self::membership)) and that
    /// membership, if any is positive.
    pub fn strongest_well(&self, x: [f32; 3]) -> Option<(usize, f32)> {
        strongest(&self.membership(x))
    }

    /// The gradient on nalgebra vectors with each slot's depth multiplied by `scale`; runs
    /// over all `K` slots (constant work). A scale of exactly 1 gives the unscaled gradient bit
    /// for bit.
    fn gradient_scaled(&self, x: &Vector3<f32>, scale: &[f32; K]) -> Vector3<f32> {
        let mut g = Vector3::zeros();
        for (s, &k) in self.slots.iter().zip(scale) {
            let (e, dz) = s.eval([x.x, x.y, x.z]);
            // d/dx_k of -a exp(-q/2) = a exp(-q/2) (x_k - mu_k) / s_k^2.
            g += dz * ((s.depth * k) * e);
        }
        g
    }

    fn gradient_v(&self, x: &Vector3<f32>) -> Vector3<f32> {
        self.gradient_scaled(x, &[1.0; K])
    }
}

impl Slot {
    /// `(exp(-q/2), ((x_k - mu_k) / s_k^2)_k)` for this slot.
    fn eval(&self, x: [f32; 3]) -> (f32, Vector3<f32>) {
        let d = Vector3::new(
            x[0] - self.center[0],
            x[1] - self.center[1],
            x[2] - self.center[2],
        );
        let w = Vector3::from(self.inv_var);
        let dz = d.component_mul(&w);
        let q = d.dot(&dz);
        (libm::expf(-0.5 * q), dz)
    }
}

impl<const K: usize> Default for Potential<K> {
    fn default() -> Self {
        Self::default_view()
    }
}

/// The box the state is clamped to: `x` in `[0, width]`, `y` in `[0, height]`, `d` in
/// `[0, max_disp]`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Bounds {
    /// Image width, pixels.
    pub width: f32,
    /// Image height, pixels.
    pub height: f32,
    /// Largest disparity.
    pub max_disp: f32,
}

impl Bounds {
    /// The box `[0, width] x [0, height] x [0, max_disp]`.
    pub const fn new(width: f32, height: f32, max_disp: f32) -> Self {
        Self {
            width,
            height,
            max_disp,
        }
    }

    /// One eye of the default 1920x1080 side-by-side frame, disparities 0..128.
    pub const DEFAULT_EYE: Bounds = Bounds {
        width: 960.0,
        height: 1080.0,
        max_disp: 128.0,
    };

    fn upper(&self) -> [f32; 3] {
        [self.width, self.height, self.max_disp]
    }

    /// The centre of the box (the fallback for a non-finite state).
    pub fn center(&self) -> [f32; 3] {
        [0.5 * self.width, 0.5 * self.height, 0.5 * self.max_disp]
    }
}

#[cfg(test)]
mod tests;
