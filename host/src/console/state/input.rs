//! The operator's typed input: a command line or a parameter assignment, parsed.

use super::*;

use crate::ValueError;

/// An operator command typed in line mode or the TUI prompt.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Input {
    /// Send this to the controller.
    Send(ConsoleCommand),
    /// Leave the console.
    Quit,
}

/// Parses `NAME=VALUE` or `ID=VALUE` (or with a space) into a parameter id and value.
pub fn parse_assignment(s: &str) -> Result<(u16, i32), ValueError> {
    let s = s.trim();
    let (id, value) = s
        .split_once('=')
        .or_else(|| s.split_once(char::is_whitespace))
        .ok_or_else(|| ValueError::new("assignment", s, "NAME=VALUE or ID=VALUE"))?;
    let id = parse_param(id)?;
    let value = value.trim();
    let value = value
        .parse::<i32>()
        .map_err(|_| ValueError::new("value", value, "a 32-bit integer"))?;
    Ok((id, value))
}

/// A parameter's name or id; an unknown name lists the known ones, a number passes as it is
/// (the controller answers for ids it does not know).
pub fn parse_param(s: &str) -> Result<u16, ValueError> {
    let s = s.trim();
    if let Some(p) = params::by_name(s) {
        return Ok(p.id);
    }
    s.parse::<u16>().map_err(|_| {
        ValueError::new(
            "unknown parameter",
            s,
            format!("a known name ({}) or an id 0..=65535", param_names()),
        )
    })
}

/// The protocol's parameter names, comma-separated.
pub(crate) fn param_names() -> String {
    params::PARAMS
        .iter()
        .map(|p| p.name)
        .collect::<Vec<_>>()
        .join(", ")
}

/// Parses one line-mode command: `arm`, `disarm`, `estop` (or `stop`, `e`), `set ID=VALUE`,
/// `get ID`, `status`, `quit`. Empty lines give `None`.
pub fn parse_line(line: &str) -> Result<Option<Input>, ValueError> {
    let line = line.trim();
    let (word, rest) = line.split_once(char::is_whitespace).unwrap_or((line, ""));
    let cmd = match word.to_ascii_lowercase().as_str() {
        "" => return Ok(None),
        "arm" | "a" => ConsoleCommand::Arm,
        "disarm" | "d" => ConsoleCommand::Disarm,
        "estop" | "e-stop" | "e" | "stop" => ConsoleCommand::EmergencyStop,
        "status" | "s" => ConsoleCommand::StatusRequest,
        "set" | "p" => {
            let (param, value) = parse_assignment(rest)?;
            ConsoleCommand::SetParam { param, value }
        }
        "get" | "g" => ConsoleCommand::GetParam {
            param: parse_param(rest)?,
        },
        "quit" | "q" | "exit" => return Ok(Some(Input::Quit)),
        other => {
            return Err(ValueError::new(
                "unknown command",
                other,
                "arm, disarm, estop, set ID=VALUE, get ID, status or quit",
            ));
        }
    };
    Ok(Some(Input::Send(cmd)))
}
