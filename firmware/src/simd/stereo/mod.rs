//! x86-64 SIMD versions of the stereo kernels in `crate::stereo::kernels` (AVX2 and
//! AVX-512), reached only through the tokens of [`super`].
//!
//! Each crate-visible wrapper checks every slice length the raw-pointer loop relies on, and
//! returns the scalar result when a check fails (never reached from the engine, whose buffers
//! are laid out for these sizes). Semantics are those of the scalar kernels, integer for
//! integer: same saturation-free arithmetic (all values stay below `PAD` + 255), same
//! first-minimum tie breaking.

#[cfg(target_arch = "x86_64")]
pub(crate) use x86::*;

#[cfg(target_arch = "x86_64")]
mod x86;
