//! The runtime's TOML configuration, validated with errors that name the key, the value and
//! the allowed range.

use std::format;
use std::path::{Path, PathBuf};
use std::string::{String, ToString};

use serde::Deserialize;

use std::vec::Vec;

mod activity;
mod camera;
mod motion;
pub use camera::RigCalibration;
pub mod render;
mod track_file;

use activity::{Activity, apply_activity};
use camera::camera_rig;
use motion::{Control, Safety, apply_control, apply_safety};
pub use track_file::{
    ClassFile, DEFAULT_MARKER_RADIUS_MM, DEFAULT_TIP_CONE_MM, InterestFile, TrackFile,
    apply_track_file,
};

use autoscope_firmware::cycle::{ControllerConfig, ViewMode};
use autoscope_firmware::track::PixelAspect;
use autoscope_firmware::track::end_on::EndOnModel;

/// A configuration that could not be used.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RtConfigError {
    /// The key, e.g. `safety.robot_reply_timeout_ms` (or the file for I/O and syntax errors).
    pub key: String,
    /// The value given.
    pub value: String,
    /// What is allowed.
    pub allowed: String,
}

impl std::fmt::Display for RtConfigError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "config: {} = {} is not allowed ({})",
            self.key, self.value, self.allowed
        )
    }
}

impl std::error::Error for RtConfigError {}

impl RtConfigError {
    /// The same error seen from an enclosing key or file (`track`, `attractor.potential
    /// (p.toml)`): its key is named after `outer`.
    pub fn within(self, outer: &str) -> Self {
        Self {
            key: format!("{outer}: {}", self.key),
            ..self
        }
    }
}

fn err(key: &str, value: impl ToString, allowed: impl ToString) -> RtConfigError {
    RtConfigError {
        key: key.to_string(),
        value: value.to_string(),
        allowed: allowed.to_string(),
    }
}

/// The value named `given` among `choices` (its name in the file, its value); an unknown
/// name is an error that lists the known ones (`"hold" or "continue"`).
fn choice<T: Copy>(key: &str, given: &str, choices: &[(&str, T)]) -> Result<T, RtConfigError> {
    if let Some(&(_, value)) = choices.iter().find(|(name, _)| *name == given) {
        return Ok(value);
    }
    let quoted: Vec<String> = choices.iter().map(|(n, _)| format!("{n:?}")).collect();
    let allowed = match quoted.split_last() {
        Some((last, [])) => last.clone(),
        Some((last, rest)) => format!("{} or {last}", rest.join(", ")),
        None => String::new(),
    };
    Err(err(key, given, allowed))
}

fn range<T: PartialOrd + ToString + Copy>(
    key: &str,
    v: T,
    lo: T,
    hi: T,
) -> Result<T, RtConfigError> {
    if v >= lo && v <= hi {
        Ok(v)
    } else {
        Err(err(
            key,
            v.to_string(),
            format!("{}..={}", lo.to_string(), hi.to_string()),
        ))
    }
}

#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
struct Ports {
    robot: Option<String>,
    console: Option<String>,
    sensor: Option<String>,
    baud: Option<u32>,
}

#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
struct Stream {
    listen: Option<String>,
    allow_remote: Option<bool>,
    key_file: Option<String>,
}

#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
struct Cycle {
    period_us: Option<u64>,
    seed: Option<u64>,
    realtime: Option<bool>,
    priority: Option<u8>,
}

#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
struct View {
    eye_width: Option<usize>,
    eye_height: Option<usize>,
    pixel_aspect: Option<u8>,
    max_disp: Option<u16>,
    working_disp: Option<f32>,
    hfov_deg: Option<f32>,
    focal_px: Option<[f32; 2]>,
    principal_px: Option<[f32; 2]>,
    mode: Option<String>,
    target: Option<[f32; 3]>,
}

#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
struct CameraFile {
    calibration: Option<String>,
    alpha: Option<f64>,
    unit_mm: Option<f64>,
    working_distance_mm: Option<f64>,
    nearest_mm: Option<f64>,
}

/// The controller's memory for `cfg`, with the rig's rectifier when it is calibrated (the
/// runtime and replay both build it here, so a replay rectifies as the run did).
pub fn controller_memory(cfg: &RtConfig) -> autoscope_firmware::cycle::ControllerMemory<'static> {
    let mut mem = autoscope_firmware::heap::leak_memory(&cfg.controller);
    if let Some(rig) = &cfg.calibration {
        mem.rectify = Some(autoscope_firmware::heap::leak_rectifier(
            &cfg.controller,
            rig.remap_tables(),
        ));
    }
    mem
}

#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
struct PotentialRef {
    file: Option<String>,
}

#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
struct AttractorRef {
    potential: Option<String>,
    /// The potential file's text itself (a recording carries its potential this way, so that
    /// it replays without the file).
    potential_toml: Option<String>,
}

#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
struct File {
    attractor: Option<AttractorRef>,
    activity: Option<Activity>,
    camera: Option<CameraFile>,
    ports: Option<Ports>,
    stream: Option<Stream>,
    cycle: Option<Cycle>,
    view: Option<View>,
    control: Option<Control>,
    safety: Option<Safety>,
    potential: Option<PotentialRef>,
    track: Option<TrackFile>,
}

/// The validated runtime configuration.
#[derive(Debug, Clone)]
pub struct RtConfig {
    /// Robot serial port.
    pub robot_port: String,
    /// Console serial port.
    pub console_port: String,
    /// Ergonomic sensor serial port, if any.
    pub sensor_port: Option<String>,
    /// Baud rate of every port.
    pub baud: u32,
    /// Where the frame stream server listens (loopback unless given explicitly).
    pub listen: String,
    /// Accept a non-loopback listen address (needs a key).
    pub stream_allow_remote: bool,
    /// The frame stream's pre-shared key file (resolved against the configuration's
    /// directory), if any.
    pub stream_key_file: Option<PathBuf>,
    /// Cycle period, us.
    pub period_us: u64,
    /// Seed of the attractor noise.
    pub seed: u64,
    /// Try mlockall and SCHED_FIFO.
    pub realtime: bool,
    /// SCHED_FIFO priority.
    pub priority: u8,
    /// The controller's configuration.
    pub controller: ControllerConfig,
    /// The rig's calibration (`[camera] calibration`), if the views arrive raw.
    pub calibration: Option<RigCalibration>,
}

/// Loads a potential file's wells, `[explorer]` parameters and `[habituation]` (none when the
/// file has none) into `c`, then checks that the
/// explorer integrates it stably ([`autoscope_firmware::attractor::ExplorerConfig::check_stability`]) and
/// that every well's centre lies inside the eye and the disparity range. On error (a message
/// saying why) `c` is unchanged.
pub fn apply_potential_file(c: &mut ControllerConfig, text: &str) -> Result<(), RtConfigError> {
    use autoscope_firmware::attractor::{MAX_WELLS, Potential, toml_config};
    let file = toml_config::parse_potential_file::<MAX_WELLS>(text)
        .map_err(|e| err("potential", e, "a potential file (docs/attractor.md)"))?;
    let explorer = match &file.explorer {
        Some(p) => p
            .apply(&c.explorer)
            .map_err(|e| err("explorer", e, "a valid [explorer] table"))?,
        None => c.explorer,
    };
    let potential = Potential::<MAX_WELLS>::new(&file.wells)
        .map_err(|e| err("well", e, "wells within their ranges"))?;
    explorer.check_stability(&potential).map_err(|e| {
        err(
            "explorer",
            e,
            "parameters that integrate the potential stably",
        )
    })?;
    // Habituation deepens the well expected next up to `expected_depth` times: it must still
    // integrate stably then.
    if let Some(h) = &file.habituation {
        explorer
            .check_stability_deepened(&potential, h.expected_depth)
            .map_err(|e| {
                err(
                    "habituation.expected_depth",
                    h.expected_depth,
                    format!("a depth whose deepened well the explorer integrates stably ({e})"),
                )
            })?;
    }
    let b = explorer.bounds;
    for (i, w) in file.wells.iter().enumerate() {
        let [x, y, d] = w.center;
        if !(x >= 0.0 && x <= b.width && y >= 0.0 && y <= b.height && d >= 0.0 && d <= b.max_disp) {
            return Err(err(
                &format!("well[{i}].center"),
                format!("[{x}, {y}, {d}]"),
                format!(
                    "inside the view ({} x {} px, disparities 0..={})",
                    b.width, b.height, b.max_disp
                ),
            ));
        }
    }
    c.wells = file.wells;
    c.explorer = explorer;
    c.habituation = file.habituation;
    Ok(())
}

/// Parses and validates a configuration; `base` resolves the potential file's path.
pub fn parse_rt_config(text: &str, base: &Path) -> Result<RtConfig, RtConfigError> {
    let file: File = toml::from_str(text).map_err(|e| RtConfigError {
        key: "<syntax>".into(),
        value: e.message().into(),
        allowed: e
            .span()
            .map(|s| {
                let line = text[..s.start.min(text.len())].lines().count().max(1);
                format!("valid TOML; see line {line}")
            })
            .unwrap_or_else(|| "valid TOML".into()),
    })?;
    let ports = file.ports.unwrap_or_default();
    let robot_port = ports
        .robot
        .ok_or_else(|| err("ports.robot", "<missing>", "a serial device path"))?;
    let console_port = ports
        .console
        .ok_or_else(|| err("ports.console", "<missing>", "a serial device path"))?;
    let baud = range(
        "ports.baud",
        ports.baud.unwrap_or(115_200),
        9_600,
        4_000_000,
    )?;
    let stream = file.stream.unwrap_or_default();
    let stream_allow_remote = stream.allow_remote.unwrap_or(false);
    let stream_key_file = stream.key_file.map(|f| base.join(f));
    let listen = stream.listen.unwrap_or_else(|| "127.0.0.1:7700".into());
    if listen.parse::<std::net::SocketAddr>().is_err() {
        return Err(err(
            "stream.listen",
            &listen,
            "an address like 127.0.0.1:7700",
        ));
    }
    let cycle = file.cycle.unwrap_or_default();
    let period_us = range(
        "cycle.period_us",
        cycle.period_us.unwrap_or(33_333),
        5_000,
        200_000,
    )?;
    let priority = range("cycle.priority", cycle.priority.unwrap_or(80), 1, 99)?;

    let v = file.view.unwrap_or_default();
    let rig = camera_rig(file.camera.unwrap_or_default(), &v, base)?;
    // A calibration fixes the eye's size; without one the view gives it.
    let (eye_width, eye_height) = match rig.as_ref().map(|r| r.calibration.size) {
        Some(size) => size,
        None => (v.eye_width.unwrap_or(960), v.eye_height.unwrap_or(1080)),
    };
    let eye_width = range("view.eye_width", eye_width, 16, 1920)?;
    let eye_height = range("view.eye_height", eye_height, 16, 1080)?;
    let aspect = range("view.pixel_aspect", v.pixel_aspect.unwrap_or(2), 1, 4)?;
    let max_disp = match &rig {
        Some(r) => (r.nearest_disp.ceil() as u16).div_ceil(16).clamp(1, 32) * 16,
        None => range("view.max_disp", v.max_disp.unwrap_or(64), 16, 512)?,
    };
    let working = match &rig {
        Some(r) => r.working_disp,
        None => range(
            "view.working_disp",
            v.working_disp.unwrap_or(32.0),
            1.0,
            f32::from(max_disp),
        )?,
    };
    let pixel_aspect =
        PixelAspect::new(aspect).ok_or_else(|| err("view.pixel_aspect", aspect, "1..=4"))?;
    let mut c = ControllerConfig::for_eye(eye_width, eye_height, pixel_aspect, max_disp, working);
    let marker = TrackFile::marker_shape(file.track.as_ref()).map_err(|e| e.within("track"))?;
    if (rig.is_some() || v.focal_px.is_some()) && v.hfov_deg.is_some() {
        return Err(err(
            "view.hfov_deg",
            "set",
            "not with camera.calibration or view.focal_px: they give the focal length",
        ));
    }
    if v.principal_px.is_some() && v.focal_px.is_none() {
        return Err(err("view.principal_px", "set", "only with view.focal_px"));
    }
    let hfov = range("view.hfov_deg", v.hfov_deg.unwrap_or(70.0), 10.0, 170.0)?;
    let centre = [
        (eye_width as f32 - 1.0) * 0.5,
        (eye_height as f32 - 1.0) * 0.5,
    ];
    c.track.end_on = marker.map(|shape| {
        // The exact intrinsics (a recording writes them), the calibration's, or the field
        // of view's.
        let (radius_mm, cone_mm) = shape;
        match (v.focal_px, &rig) {
            (Some(focal), _) => EndOnModel {
                focal,
                principal: v.principal_px.unwrap_or(centre),
                radius_mm,
                cone_mm,
            },
            (None, Some(r)) => {
                let p1 = &r.rectification.p1;
                EndOnModel {
                    focal: [p1[(0, 0)] as f32, p1[(1, 1)] as f32],
                    principal: [p1[(0, 2)] as f32, p1[(1, 2)] as f32],
                    radius_mm,
                    cone_mm,
                }
            }
            (None, None) => {
                EndOnModel::for_view((eye_width, eye_height), f32::from(aspect), hfov, shape)
            }
        }
    });
    if let Some(t) = file.track {
        apply_track_file(&mut c.track, t).map_err(|e| e.within("track"))?;
    }
    c.track
        .validate()
        .map_err(|e| err("track", e, "see docs/tracking.md"))?;
    c.mode = choice(
        "view.mode",
        v.mode.as_deref().unwrap_or("attractor"),
        &[
            ("attractor", ViewMode::Attractor),
            ("fixed", ViewMode::Fixed(c.centre_target())),
            ("teach", ViewMode::Teach),
        ],
    )?;
    if let Some(target) = v.target {
        if !matches!(c.mode, ViewMode::Fixed(_)) {
            return Err(err(
                "view.target",
                format!("{target:?}"),
                "only with view.mode = \"fixed\"",
            ));
        }
        // The fixed target must lie in the view and the disparity range (the check
        // `Controller::set_fixed_target` makes).
        let upper = [
            eye_width as f32 - 1.0,
            eye_height as f32 - 1.0,
            f32::from(max_disp),
        ];
        for (i, (&t, &hi)) in target.iter().zip(&upper).enumerate() {
            range(&format!("view.target[{i}]"), t, 0.0, hi)?;
        }
        c.mode = ViewMode::Fixed(target);
    }
    if let Some(a) = file.activity {
        apply_activity(&mut c.activity, a)?;
    }
    if let Some(ctl) = file.control {
        apply_control(&mut c.control, ctl)?;
    }
    c.safety.frame_period_us = period_us;
    if let Some(s) = file.safety {
        apply_safety(&mut c.safety, s)?;
    }
    let attractor = file.attractor.unwrap_or_default();
    if let Some(text) = &attractor.potential_toml {
        if attractor.potential.is_some() || file.potential.is_some() {
            return Err(err(
                "attractor.potential_toml",
                "<text>",
                "either a potential file or its text, not both",
            ));
        }
        apply_potential_file(&mut c, text).map_err(|e| e.within("attractor.potential_toml"))?;
    }
    let potential_file = attractor
        .potential
        .map(|f| ("attractor.potential", f))
        .or_else(|| {
            file.potential
                .and_then(|p| p.file)
                .map(|f| ("potential.file", f))
        });
    if let Some((key, file)) = potential_file {
        let path: PathBuf = base.join(&file);
        let text = std::fs::read_to_string(&path)
            .map_err(|e| err(key, path.display(), format!("a readable file ({e})")))?;
        apply_potential_file(&mut c, &text)
            .map_err(|e| e.within(&format!("{key} ({})", path.display())))?;
    }
    // The supervisor caps every move at the configured maximum speed.
    c.safety.max_speed = c.control.max_speed;
    c.control
        .validate()
        .map_err(|e| err(e.key, e.value, format!("{}..={}", e.min, e.max)))?;
    c.safety
        .validate()
        .map_err(|e| err(e.key, e.value, format!("{}..={}", e.min, e.max)))?;
    Ok(RtConfig {
        robot_port,
        console_port,
        sensor_port: ports.sensor,
        baud,
        listen,
        stream_allow_remote,
        stream_key_file,
        period_us,
        seed: cycle.seed.unwrap_or(1),
        realtime: cycle.realtime.unwrap_or(true),
        priority,
        controller: c,
        calibration: rig,
    })
}
