//! The only `unsafe` code of the core: x86-64 SIMD kernels, each bit-identical to its scalar
//! version, for the stereo engine ([`stereo`]: AVX2 and AVX-512) and the colour binarization
//! ([`binarize`]: AVX2). Everything else is plain (auto-vectorised) Rust under
//! `#![deny(unsafe_code)]`.
//!
//! Soundness rests on two things:
//! 1. A kernel can only be reached through a token ([`Avx2`], [`Avx512`]) whose only
//!    constructor checks that the CPU and the OS support the instruction set: the
//!    `cpufeatures` crate's probe (CPUID, and XGETBV for the OS's saving of the YMM / ZMM
//!    state), run once and cached. Calling a `#[target_feature]` function is sound exactly then.
//! 2. Each crate-visible wrapper checks every slice length its raw-pointer loop relies on, and
//!    takes the scalar path when a check fails.
#![allow(unsafe_code)]

pub(crate) mod binarize;
pub(crate) mod stereo;

#[cfg(target_arch = "x86_64")]
cpufeatures::new!(cpu_avx2, "avx2");
#[cfg(target_arch = "x86_64")]
cpufeatures::new!(
    cpu_avx512,
    "avx2",
    "avx512f",
    "avx512bw",
    "avx512vl",
    "avx512bitalg"
);

/// Proof that the CPU runs AVX2 (only built by [`Avx2::detect`]).
#[cfg(target_arch = "x86_64")]
#[derive(Clone, Copy, Debug)]
pub(crate) struct Avx2(());

/// Proof that the CPU runs AVX-512 F/BW/VL/BITALG and AVX2 (only built by
/// [`Avx512::detect`]).
#[cfg(target_arch = "x86_64")]
#[derive(Clone, Copy, Debug)]
pub(crate) struct Avx512(());

#[cfg(target_arch = "x86_64")]
impl Avx2 {
    /// The token, if this CPU and OS support AVX2.
    pub(crate) fn detect() -> Option<Self> {
        cpu_avx2::get().then_some(Self(()))
    }
}

#[cfg(target_arch = "x86_64")]
impl Avx512 {
    /// The token, if this CPU and OS support the AVX-512 subset used here.
    pub(crate) fn detect() -> Option<Self> {
        cpu_avx512::get().then_some(Self(()))
    }

    /// AVX-512 here implies AVX2.
    pub(crate) fn avx2(self) -> Avx2 {
        Avx2(())
    }
}

/// Whether the AVX2 paths may run on this CPU (never off x86-64).
pub fn avx2_available() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        Avx2::detect().is_some()
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        false
    }
}
