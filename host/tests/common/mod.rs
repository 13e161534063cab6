//! Helpers shared by the host's command-line tests.

use std::process::Command;

/// Runs `autoscope SUBCOMMAND ARGS...`; returns the exit code (-1 when killed), stdout, stderr.
pub fn autoscope(subcommand: &str, args: &[&str]) -> (i32, String, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_autoscope"))
        .arg(subcommand)
        .args(args)
        .output()
        .unwrap();
    (
        out.status.code().unwrap_or(-1),
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}
