//! The other direction of [`super::parse_rt_config`]: a controller configuration written out
//! as the runtime's TOML, so that a run made outside `autoscope-rt` (the HIL emulator) can be
//! recorded with a configuration `autoscope replay` rebuilds bit for bit.

use std::format;
use std::path::Path;
use std::string::{String, ToString};
use std::vec::Vec;

use toml::{Table, Value};

use autoscope_firmware::cycle::{ControllerConfig, ViewMode};
use autoscope_firmware::safety::ConsoleLossPolicy;
use autoscope_firmware::track::{ColorClass, InterestRule, Range8};

use super::DEFAULT_MARKER_RADIUS_MM;

/// What [`rt_config_text`] needs besides the controller configuration: the values the
/// runtime derives it from.
#[derive(Debug, Clone, Copy)]
pub struct RenderInputs<'a> {
    /// The largest full-resolution disparity (`view.max_disp`).
    pub max_disp: u16,
    /// The working disparity (`view.working_disp`).
    pub working_disp: f32,
    /// The seed of the attractor noise (`cycle.seed`).
    pub seed: u64,
    /// The text of the potential file applied to the configuration, if any.
    pub potential: Option<&'a str>,
}

/// Why a configuration cannot be written as the runtime's TOML.
#[derive(Debug, Clone, PartialEq)]
pub struct RenderError {
    /// The first line of the configuration (in `{:#?}` form) that the written TOML does not
    /// reproduce, or the parse error of the written text.
    pub detail: String,
}

impl core::fmt::Display for RenderError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        write!(
            f,
            "the controller configuration has no exact autoscope-rt form: {}",
            self.detail
        )
    }
}

fn float(x: f32) -> Value {
    Value::Float(f64::from(x))
}

fn floats(v: &[f32]) -> Value {
    Value::Array(v.iter().map(|&x| float(x)).collect())
}

fn int(x: impl Into<i64>) -> Value {
    Value::Integer(x.into())
}

fn pair(lo: i32, hi: i32) -> Value {
    Value::Array(std::vec![int(lo), int(hi)])
}

fn range8(r: Range8) -> Value {
    Value::Array(std::vec![int(r.lo), int(r.hi)])
}

fn table(entries: Vec<(&str, Value)>) -> Value {
    Value::Table(
        entries
            .into_iter()
            .map(|(k, v)| (k.to_string(), v))
            .collect(),
    )
}

fn class(c: &ColorClass) -> Value {
    table(std::vec![
        ("r", range8(c.r)),
        ("g", range8(c.g)),
        ("b", range8(c.b)),
        ("s", range8(c.s)),
    ])
}

/// Writes `c` as an `autoscope-rt` configuration (ports named `hil:robot`, `hil:console`,
/// `hil:sensor`; real-time set-up off), then parses the text back and checks that it gives
/// `c` exactly. A field the runtime's TOML cannot express (or expresses only approximately)
/// is an error naming it, never a configuration that replays differently.
pub fn rt_config_text(
    c: &ControllerConfig,
    inputs: RenderInputs<'_>,
) -> Result<String, RenderError> {
    let t = &c.track;
    let mode = match c.mode {
        ViewMode::Attractor => "attractor",
        ViewMode::Fixed(_) => "fixed",
        ViewMode::Teach => "teach",
    };
    let mut view = std::vec![
        ("eye_width", int(c.eye_width as i64)),
        ("eye_height", int(c.eye_height as i64)),
        ("pixel_aspect", int(c.pixel_aspect.get())),
        ("max_disp", int(inputs.max_disp)),
        ("working_disp", float(inputs.working_disp)),
        ("mode", Value::String(mode.into())),
    ];
    if let ViewMode::Fixed(target) = c.mode {
        view.push(("target", floats(&target)));
    }
    // The end-on rule's intrinsics exactly, and the marker's shape (a zero cone: off).
    let (marker_radius, tip_cone) = match &t.end_on {
        Some(m) => {
            view.push(("focal_px", floats(&m.focal)));
            view.push(("principal_px", floats(&m.principal)));
            (m.radius_mm, m.cone_mm)
        }
        None => (DEFAULT_MARKER_RADIUS_MM, 0.0),
    };
    let interest = match t.interest {
        InterestRule::LastMoved => Value::String("last-moved".into()),
        InterestRule::Class(k) => int(k),
    };
    let classes = t.classes[..usize::from(t.n_classes)]
        .iter()
        .map(class)
        .collect();
    let track = table(std::vec![
        ("class", Value::Array(classes)),
        ("dilations", int(t.dilations)),
        ("erosions", int(t.erosions)),
        ("min_area_ppm", int(t.min_area_ppm)),
        ("min_area_floor", int(t.min_area_floor)),
        ("max_area_ppm", int(t.max_area_ppm)),
        ("min_elongation", float(t.min_elongation)),
        ("gate_px", float(t.gate_px)),
        ("max_missed", int(t.max_missed)),
        ("confidence_gain", float(t.confidence_gain)),
        ("confidence_decay", float(t.confidence_decay)),
        ("move_threshold_px", float(t.move_threshold_px)),
        ("interest", interest),
        ("marker_radius_mm", float(marker_radius)),
        ("tip_cone_mm", float(tip_cone)),
    ]);
    let k = &c.control;
    let control = table(std::vec![
        ("dead_band_px", float(k.dead_band_px)),
        ("dead_band_disp", float(k.dead_band_disp)),
        ("min_speed", int(k.min_speed)),
        ("max_speed", int(k.max_speed)),
        (
            "min_reverse_dwell_ms",
            int((k.min_reverse_dwell_us / 1000) as i64)
        ),
        ("hysteresis", float(k.hysteresis)),
        ("stop_fraction", float(k.stop_fraction)),
        ("switch_ratio", float(k.switch_ratio)),
        ("full_speed_at", float(k.full_speed_at)),
    ]);
    let a = &c.activity;
    let activity = table(std::vec![
        ("stale_after_ms", int((a.stale_after_us / 1000) as i64)),
        ("depth_band", floats(&a.depth_band)),
        ("depth_falloff", float(a.depth_falloff)),
        ("central_zone", float(a.central_zone)),
        ("smoothing_tau_ms", int((a.smoothing_tau_us / 1000) as i64)),
        ("weights", floats(&a.weights)),
        ("fallback_posture_score", float(a.fallback_posture_score)),
        ("fallback_activity", float(a.fallback_activity)),
    ]);
    let s = &c.safety;
    let ms = |us: u64| int((us / 1000) as i64);
    let safety = table(std::vec![
        ("robot_reply_timeout_ms", ms(s.robot_reply_timeout_us)),
        ("max_frame_age_periods", int(s.max_frame_age_periods)),
        ("resume_frames", int(s.resume_frames)),
        ("max_move_ms", ms(s.max_move_us)),
        ("move_rest_ms", ms(s.move_rest_us)),
        ("stop_ack_timeout_ms", ms(s.stop_ack_timeout_us)),
        ("console_timeout_ms", ms(s.console_timeout_us)),
        (
            "console_loss",
            Value::String(
                match s.console_loss {
                    ConsoleLossPolicy::Hold => "hold",
                    ConsoleLossPolicy::Continue => "continue",
                }
                .into(),
            ),
        ),
        ("settle_ms", ms(s.settle_us)),
        ("drift_tolerance", int(s.drift_tolerance)),
        (
            "limits",
            table(std::vec![
                ("pan_mdeg", pair(s.limits.pan_mdeg.0, s.limits.pan_mdeg.1)),
                (
                    "tilt_mdeg",
                    pair(s.limits.tilt_mdeg.0, s.limits.tilt_mdeg.1)
                ),
                (
                    "insertion_um",
                    pair(s.limits.insertion_um.0, s.limits.insertion_um.1),
                ),
            ]),
        ),
    ]);
    // TOML integers are i64, and so is every seed the runtime can be given.
    let seed = i64::try_from(inputs.seed).map_err(|_| RenderError {
        detail: format!(
            "cycle.seed = {} is above {} (TOML integers are i64)",
            inputs.seed,
            i64::MAX
        ),
    })?;
    let mut root = Table::new();
    let mut put = |k: &str, v: Value| {
        root.insert(k.to_string(), v);
    };
    put(
        "ports",
        table(std::vec![
            ("robot", Value::String("hil:robot".into())),
            ("console", Value::String("hil:console".into())),
            ("sensor", Value::String("hil:sensor".into())),
        ]),
    );
    put(
        "cycle",
        table(std::vec![
            ("period_us", int(s.frame_period_us as i64)),
            ("seed", int(seed)),
            ("realtime", Value::Boolean(false)),
        ]),
    );
    put("view", table(view));
    put("track", track);
    put("control", control);
    put("activity", activity);
    put("safety", safety);
    if let Some(p) = inputs.potential {
        put(
            "attractor",
            table(std::vec![("potential_toml", Value::String(p.into()))]),
        );
    }
    let text = toml::to_string(&root).map_err(|e| RenderError {
        detail: e.to_string(),
    })?;
    check_round_trip(c, &text)?;
    Ok(text)
}

/// Parses `text` and compares the result with `c`, field by field in `{:#?}` form (f32 debug
/// output is the shortest text that reads back to the same bits).
fn check_round_trip(c: &ControllerConfig, text: &str) -> Result<(), RenderError> {
    let back = super::parse_rt_config(text, Path::new(".")).map_err(|e| RenderError {
        detail: format!("the written text does not parse: {e}"),
    })?;
    let (want, got) = (format!("{c:#?}"), format!("{:#?}", back.controller));
    let want_lines: Vec<&str> = want.lines().collect();
    match want_lines
        .iter()
        .zip(got.lines())
        .position(|(a, b)| *a != b)
    {
        None if want.len() == got.len() => Ok(()),
        None => Err(RenderError {
            detail: "the configurations differ in length".into(),
        }),
        Some(i) => {
            let got_line = got.lines().nth(i).unwrap_or("");
            Err(RenderError {
                detail: format!(
                    "{} = `{}` reads back as `{}`",
                    field_path(&want_lines, i),
                    value_of(want_lines[i]),
                    value_of(got_line)
                ),
            })
        }
    }
}

fn indent(line: &str) -> usize {
    line.len() - line.trim_start().len()
}

fn value_of(line: &str) -> &str {
    let l = line.trim().trim_end_matches(',');
    l.split_once(": ").map_or(l, |(_, v)| v)
}

/// The dotted field path of line `i` of a `{:#?}` dump: its own name and those of the
/// structs that enclose it (`safety.max_speed`).
fn field_path(lines: &[&str], i: usize) -> String {
    let name = |l: &str| l.trim().split(':').next().unwrap_or("").to_string();
    let mut path = std::vec![name(lines[i])];
    let mut level = indent(lines[i]);
    for l in lines[..i].iter().rev() {
        if indent(l) < level && l.trim_end().ends_with('{') && l.contains(':') {
            path.push(name(l));
            level = indent(l);
        }
    }
    path.reverse();
    path.join(".")
}
