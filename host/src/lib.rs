//! Library of the `autoscope` host tools: recordings, the serial console, the frame streamer
//! and the colour tuner. The binary (`src/main.rs`) is a thin clap front end over it, and the
//! tests drive the same code.

pub mod console;
pub mod decision;
pub mod depth_video;
pub mod explain;
pub mod export_mcap;
pub mod export_views;
pub mod fit_potential;
pub mod image_io;
pub mod potential_model;
pub use autoscope_rt::record;
pub mod record_cmd;
pub mod recording_messages;
pub mod replay;
pub mod run_video;
pub mod stream;
pub mod tune;
pub mod video;

use std::fmt;
use std::process::ExitCode;

/// How a command failed; each variant is one documented exit code.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Failure {
    /// The command ran and found a problem (exit code 1), e.g. a damaged recording.
    Found(String),
    /// Bad arguments or input files (exit code 2).
    BadInput(String),
    /// An I/O or device error: a missing, busy or vanished port, a refused connection
    /// (exit code 3).
    Device(String),
}

impl Failure {
    /// The process exit code of this failure.
    pub fn exit_code(&self) -> u8 {
        match self {
            Self::Found(_) => 1,
            Self::BadInput(_) => 2,
            Self::Device(_) => 3,
        }
    }
}

impl fmt::Display for Failure {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::Found(m) | Self::BadInput(m) | Self::Device(m) => f.write_str(m),
        }
    }
}

impl std::error::Error for Failure {}

/// A value that does not parse (a flag's argument, a console line, a threshold): what it is
/// for, the text given and what it must be.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ValueError {
    /// What the value is for (`region`, `threshold`, `parameter`, ...).
    pub what: &'static str,
    /// The text given.
    pub given: String,
    /// What it must be.
    pub expected: String,
}

impl ValueError {
    /// `given` for `what` is not `expected`.
    pub fn new(what: &'static str, given: &str, expected: impl Into<String>) -> Self {
        Self {
            what,
            given: given.to_string(),
            expected: expected.into(),
        }
    }
}

impl fmt::Display for ValueError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "{} {:?}: expected {}",
            self.what, self.given, self.expected
        )
    }
}

impl std::error::Error for ValueError {}

impl From<ValueError> for Failure {
    fn from(e: ValueError) -> Self {
        Self::BadInput(e.to_string())
    }
}

/// `part` as a percentage of `whole` (0 when `whole` is 0: nothing counted, nothing scored).
pub fn percent(part: u64, whole: u64) -> f64 {
    if whole == 0 {
        0.0
    } else {
        100.0 * part as f64 / whole as f64
    }
}

/// Prints the failure to stderr and turns a command's result into the process exit code.
pub fn exit_with(result: Result<(), Failure>) -> ExitCode {
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(f) => {
            eprintln!("autoscope: error: {f}");
            ExitCode::from(f.exit_code())
        }
    }
}

/// The host tools' seeded generator (stream fault injection, torture payloads): the
/// controller's own PCG-32, on a stream of the tools' own.
pub fn seeded_rng(seed: u64) -> rand_pcg::Pcg32 {
    rand_pcg::Pcg32::new(seed, HOST_RNG_STREAM)
}

/// The PCG stream of the host tools' generators (the controller's is
/// `autoscope_firmware::cycle::RNG_STREAM`).
pub const HOST_RNG_STREAM: u64 = 0x4057_7001;

/// A uniform number in `[0, 1)` from `rng`'s next 53 bits.
pub fn unit(rng: &mut impl rand_core::RngCore) -> f64 {
    (rng.next_u64() >> 11) as f64 / (1u64 << 53) as f64
}
