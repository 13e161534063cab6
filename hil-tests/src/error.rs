//! The emulator library's error: what was being done, to what, and why.

use std::fmt;
use std::path::PathBuf;

use crate::scenario::RunError;

/// Why an emulator operation failed, naming the operation and what it acted on.
#[derive(Debug)]
pub enum HilError {
    /// A file or directory could not be read, written, created or linked.
    File {
        /// What was being done (`read`, `write`, `create`, `link`, ...).
        op: &'static str,
        /// The file.
        path: PathBuf,
        /// Why.
        why: String,
    },
    /// A value that cannot be used: its key (a flag, a configuration key), the value given
    /// and what is allowed.
    Invalid {
        /// The flag or key.
        key: String,
        /// The value given.
        value: String,
        /// What is allowed.
        expected: String,
    },
    /// A serial port or pseudo-terminal could not be opened or set up, or failed.
    Port {
        /// What was being done.
        op: &'static str,
        /// The port (or the link's name).
        port: String,
        /// Why.
        why: String,
    },
    /// The controller under test could not be configured or stepped.
    Controller {
        /// What was being done.
        op: &'static str,
        /// Why.
        why: String,
    },
    /// A scenario run failed.
    Run(Box<RunError>),
    /// One run of a study failed: which controller on which seed.
    StudyRun {
        /// The controller's name.
        controller: &'static str,
        /// The seed.
        seed: u64,
        /// Why.
        error: Box<HilError>,
    },
}

impl HilError {
    /// A file operation `op` on `path` failed for `why`.
    pub fn file(op: &'static str, path: impl Into<PathBuf>, why: impl fmt::Display) -> Self {
        Self::File {
            op,
            path: path.into(),
            why: why.to_string(),
        }
    }

    /// `value` is not allowed for `key`; `expected` says what is.
    pub fn invalid(
        key: impl Into<String>,
        value: impl fmt::Display,
        expected: impl Into<String>,
    ) -> Self {
        Self::Invalid {
            key: key.into(),
            value: value.to_string(),
            expected: expected.into(),
        }
    }

    /// A port operation `op` on `port` failed for `why`.
    pub fn port(op: &'static str, port: impl Into<String>, why: impl fmt::Display) -> Self {
        Self::Port {
            op,
            port: port.into(),
            why: why.to_string(),
        }
    }

    /// The controller could not `op` for `why`.
    pub fn controller(op: &'static str, why: impl fmt::Display) -> Self {
        Self::Controller {
            op,
            why: why.to_string(),
        }
    }
}

impl fmt::Display for HilError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::File { op, path, why } => write!(f, "cannot {op} {}: {why}", path.display()),
            Self::Invalid {
                key,
                value,
                expected,
            } => write!(f, "{key} {value}: expected {expected}"),
            Self::Port { op, port, why } => write!(f, "cannot {op} {port}: {why}"),
            Self::Controller { op, why } => write!(f, "controller {op}: {why}"),
            Self::Run(e) => e.fmt(f),
            Self::StudyRun {
                controller,
                seed,
                error,
            } => write!(f, "{controller} seed {seed}: {error}"),
        }
    }
}

impl std::error::Error for HilError {}

impl From<RunError> for HilError {
    fn from(e: RunError) -> Self {
        Self::Run(Box::new(e))
    }
}
