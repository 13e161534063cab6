//! `autoscope export-mcap FILE.aslog [--out FILE.mcap] [--images every|N|none]`: a recording
//! as an MCAP file that Foxglove (or any MCAP reader) opens.
//!
//! Every channel is JSON with a JSON Schema (docs/recording.md, "MCAP export"): the left image
//! as `foxglove.RawImage`, the tip and the desired view drawn on it as
//! `foxglove.ImageAnnotations`, and the controller's decision records, telemetry, events, robot
//! commands and replies, and ergonomic samples each on its own channel with an `autoscope.*`
//! schema. Timestamps are the recording's (the recorder's clock, in ns); an image and its
//! annotations carry the cycle's time so that Foxglove overlays them. The writer is the `mcap`
//! crate (Foxglove's own), without chunk compression, so no C library enters the build.

use std::collections::BTreeMap;
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};

use autoscope_protocol::console::ControllerMessage;
use autoscope_protocol::decision::{DecisionRecord, TipSource};
use autoscope_protocol::robot::{Command, Reply};
use autoscope_protocol::sensor::ErgoSample;
use autoscope_protocol::stream::{FrameHeader, Layout, PixelFormat};
use base64::Engine;
use clap::Args;
use serde_json::{Value, json};

use crate::Failure;
use crate::ValueError;
use crate::console::state::{command_name, event_name, message_json, pose_deg_mm, px};
use crate::decision::{command_text, decision_json};
use crate::recording_messages::{self, Item};

/// Arguments of `autoscope export-mcap`.
#[derive(Args, Debug)]
#[command(
    after_help = "Example:\n  autoscope-hil run --scenario faults --record run.aslog\n  \
                        autoscope export-mcap run.aslog --images 3\n  \
                        (then open run.mcap in Foxglove)\n\n\
                        Exit codes: 0 written; 2 not a recording, or a bad --images; 3 the \
                        output cannot be written."
)]
pub struct ExportMcapArgs {
    /// A recording of `autoscope-rt --record`, `autoscope-hil run --record` or
    /// `autoscope console --record` (the last holds no images or robot traffic).
    #[arg(value_name = "FILE.aslog")]
    pub file: PathBuf,
    /// The MCAP file to write (default: FILE with the extension .mcap).
    #[arg(long, value_name = "FILE.mcap")]
    pub out: Option<PathBuf>,
    /// Which frames' left images to export: `every`, every Nth (`3`), or `none`.
    #[arg(long, default_value = "every", value_parser = parse_images)]
    pub images: Images,
    /// Overwrite an existing output file.
    #[arg(long)]
    pub force: bool,
    /// Print a summary as one JSON object.
    #[arg(long)]
    pub json: bool,
}

/// Which images to export.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Images {
    /// Every Nth frame (1: every frame).
    Every(u32),
    /// None.
    None,
}

fn parse_images(s: &str) -> Result<Images, ValueError> {
    match s {
        "every" => Ok(Images::Every(1)),
        "none" => Ok(Images::None),
        n => match n.parse::<u32>() {
            Ok(n) if n >= 1 => Ok(Images::Every(n)),
            _ => Err(ValueError::new(
                "images",
                n,
                "`every`, `none` or a frame interval of at least 1",
            )),
        },
    }
}

/// Topic, schema name and schema of every channel (docs/recording.md lists them).
pub const CHANNELS: &[(&str, &str, &str)] = &[
    ("/camera/left", "foxglove.RawImage", RAW_IMAGE_SCHEMA),
    (
        "/camera/left/annotations",
        "foxglove.ImageAnnotations",
        IMAGE_ANNOTATIONS_SCHEMA,
    ),
    ("/decision", "autoscope.Decision", DECISION_SCHEMA),
    ("/telemetry", "autoscope.Telemetry", OBJECT_SCHEMA),
    ("/events", "autoscope.Event", OBJECT_SCHEMA),
    (
        "/robot/command",
        "autoscope.RobotCommand",
        ROBOT_COMMAND_SCHEMA,
    ),
    (
        "/robot/status",
        "autoscope.RobotStatus",
        ROBOT_STATUS_SCHEMA,
    ),
    ("/robot/reply", "autoscope.RobotReply", OBJECT_SCHEMA),
    ("/robot/health", "autoscope.RobotHealth", OBJECT_SCHEMA),
    ("/ergonomics", "autoscope.ErgoSample", ERGO_SCHEMA),
    ("/activity", "autoscope.Activity", ACTIVITY_SCHEMA),
];

const RAW_IMAGE_SCHEMA: &str = concat!(
    r#"{"title":"foxglove.RawImage","type":"object","properties":{"timestamp":"#,
    r#"{"type":"object","properties":{"sec":{"type":"integer"},"nsec":{"type":"integer"}}},"#,
    r#""frame_id":{"type":"string"},"width":{"type":"integer"},"height":{"type":"integer"},"#,
    r#""encoding":{"type":"string"},"step":{"type":"integer"},"#,
    r#""data":{"type":"string","contentEncoding":"base64"}},"#,
    r#""required":["timestamp","frame_id","width","height","encoding","step","data"]}"#
);

const IMAGE_ANNOTATIONS_SCHEMA: &str = concat!(
    r##"{"title":"foxglove.ImageAnnotations","type":"object","$defs":{"##,
    r##""time":{"type":"object","properties":{"sec":{"type":"integer"},"nsec":{"type":"integer"}}},"##,
    r##""point":{"type":"object","properties":{"x":{"type":"number"},"y":{"type":"number"}}},"##,
    r##""color":{"type":"object","properties":{"r":{"type":"number"},"g":{"type":"number"},"##,
    r##""b":{"type":"number"},"a":{"type":"number"}}}},"properties":{"##,
    r##""circles":{"type":"array","items":{"type":"object","properties":{"##,
    r##""timestamp":{"$ref":"#/$defs/time"},"position":{"$ref":"#/$defs/point"},"##,
    r##""diameter":{"type":"number"},"thickness":{"type":"number"},"##,
    r##""fill_color":{"$ref":"#/$defs/color"},"outline_color":{"$ref":"#/$defs/color"}}}},"##,
    r##""points":{"type":"array","items":{"type":"object"}},"##,
    r##""texts":{"type":"array","items":{"type":"object","properties":{"##,
    r##""timestamp":{"$ref":"#/$defs/time"},"position":{"$ref":"#/$defs/point"},"##,
    r##""text":{"type":"string"},"font_size":{"type":"number"},"##,
    r##""text_color":{"$ref":"#/$defs/color"},"background_color":{"$ref":"#/$defs/color"}}}}},"##,
    r##""required":["circles","points","texts"]}"##
);

const DECISION_SCHEMA: &str = concat!(
    r#"{"title":"autoscope.Decision","type":"object","properties":{"#,
    r#""cycle":{"type":"integer"},"time_us":{"type":"integer"},"state":{"type":"string"},"#,
    r#""tip_valid":{"type":"boolean"},"tip_px":{"type":"array","items":{"type":"number"}},"#,
    r#""tip_source":{"type":"string"},"desired_px":{"type":"array","items":{"type":"number"}},"#,
    r#""well":{"type":["integer","null"]},"activity":{"type":"number"},"#,
    r#""error_px":{"type":"array","items":{"type":"number"}},"#,
    r#""choice":{"type":["string","null"]},"reason":{"type":"string"},"#,
    r#""verdict":{"type":"string"},"command":{"type":"string"},"speed":{"type":"integer"},"#,
    r#""why":{"type":"string"}},"required":["cycle","time_us","command","verdict","why"]}"#
);

const OBJECT_SCHEMA: &str = r#"{"type":"object"}"#;

const ROBOT_COMMAND_SCHEMA: &str = concat!(
    r#"{"title":"autoscope.RobotCommand","type":"object","properties":{"#,
    r#""command":{"type":"string"},"speed":{"type":"integer"},"#,
    r#""between_cycles":{"type":"boolean"}},"required":["command"]}"#
);

const ROBOT_STATUS_SCHEMA: &str = concat!(
    r#"{"title":"autoscope.RobotStatus","type":"object","properties":{"#,
    r#""pan_deg":{"type":"number"},"tilt_deg":{"type":"number"},"#,
    r#""insertion_mm":{"type":"number"},"moving":{"type":"boolean"},"#,
    r#""limits_reached":{"type":"integer"},"faults":{"type":"integer"}}}"#
);

const ERGO_SCHEMA: &str = concat!(
    r#"{"title":"autoscope.ErgoSample","type":"object","properties":{"#,
    r#""sensor_id":{"type":"integer"},"valid_mask":{"type":"integer"},"#,
    r#""angles_deg":{"type":"object"}}}"#
);

const ACTIVITY_SCHEMA: &str = concat!(
    r#"{"title":"autoscope.Activity","type":"object","properties":{"#,
    r#""activity":{"type":"number"},"posture_score":{"type":"number"},"#,
    r#""depth_score":{"type":"number"},"tracking_score":{"type":"number"}}}"#
);

/// What an export wrote.
#[derive(Debug, Clone, Default, PartialEq, Eq, serde::Serialize)]
pub struct ExportSummary {
    /// The file written.
    pub out: String,
    /// Messages per topic.
    pub messages: BTreeMap<String, u64>,
    /// Bytes of the recording skipped as damaged.
    pub damaged_bytes: u64,
}

struct McapOut {
    writer: mcap::Writer<BufWriter<File>>,
    channels: BTreeMap<&'static str, u16>,
    summary: ExportSummary,
    sequence: u32,
    error: Option<String>,
}

impl McapOut {
    fn write(&mut self, topic: &'static str, time_us: u64, value: &Value) {
        if self.error.is_some() {
            return;
        }
        let Some(&channel_id) = self.channels.get(topic) else {
            return;
        };
        self.sequence = self.sequence.wrapping_add(1);
        let ns = time_us.saturating_mul(1000);
        let header = mcap::records::MessageHeader {
            channel_id,
            sequence: self.sequence,
            log_time: ns,
            publish_time: ns,
        };
        let data = value.to_string();
        match self.writer.write_to_known_channel(&header, data.as_bytes()) {
            Ok(()) => *self.summary.messages.entry(topic.to_string()).or_default() += 1,
            Err(e) => self.error = Some(e.to_string()),
        }
    }
}

fn stamp(time_us: u64) -> Value {
    json!({"sec": time_us / 1_000_000, "nsec": (time_us % 1_000_000) * 1000})
}

fn color(r: f64, g: f64, b: f64, a: f64) -> Value {
    json!({"r": r, "g": g, "b": b, "a": a})
}

/// The tip (green) and the desired view (cyan) of `d` on the left image, with the command.
fn annotations(d: &DecisionRecord) -> Value {
    let t = stamp(d.time_us);
    let point = |v: [i32; 3]| json!({"x": px(v[0]), "y": px(v[1])});
    let circle = |v: [i32; 3], c: Value, diameter: f64| {
        json!({"timestamp": t, "position": point(v), "diameter": diameter, "thickness": 2.0,
               "fill_color": color(0.0, 0.0, 0.0, 0.0), "outline_color": c})
    };
    let mut circles = vec![circle(d.desired, color(0.0, 0.9, 0.9, 1.0), 24.0)];
    if d.tip_source != TipSource::None {
        circles.push(circle(d.tip, color(0.1, 1.0, 0.1, 1.0), 10.0));
    }
    json!({
        "circles": circles,
        "points": [],
        "texts": [{
            "timestamp": t, "position": {"x": 4.0, "y": 16.0}, "text": command_text(d),
            "font_size": 14.0, "text_color": color(1.0, 1.0, 0.0, 1.0),
            "background_color": color(0.0, 0.0, 0.0, 0.6),
        }],
    })
}

/// The left view of a recorded frame as a RawImage (`None` if the payload is short).
fn left_image(time_us: u64, h: &FrameHeader, pixels: &[u8]) -> Option<Value> {
    let bpp = h.pixel_format.bytes_per_pixel();
    let (width, height) = (usize::from(h.width), usize::from(h.height));
    let eye_width = if h.layout == Layout::SideBySide {
        width / 2
    } else {
        width
    };
    let step = eye_width * bpp;
    let row_stride = width * bpp;
    let mut data = Vec::with_capacity(step * height);
    for y in 0..height {
        data.extend_from_slice(pixels.get(y * row_stride..y * row_stride + step)?);
    }
    let encoding = match h.pixel_format {
        PixelFormat::Rgb8 => "rgb8",
        PixelFormat::Gray8 => "mono8",
    };
    Some(json!({
        "timestamp": stamp(time_us),
        "frame_id": "camera_left",
        "width": eye_width,
        "height": height,
        "encoding": encoding,
        "step": step,
        "data": base64::engine::general_purpose::STANDARD.encode(&data),
    }))
}

fn command_json(c: &Command, between_cycles: bool) -> Value {
    let speed = match c {
        Command::Move { speed, .. } => *speed,
        _ => 0,
    };
    let mut j = json!({
        "command": command_name(c.msg_type()),
        "speed": speed,
        "between_cycles": between_cycles,
    });
    if let Command::SetLimit(l) = c {
        j["limits"] = json!({
            "pan_mdeg": [l.pan_mdeg.0, l.pan_mdeg.1],
            "tilt_mdeg": [l.tilt_mdeg.0, l.tilt_mdeg.1],
            "insertion_um": [l.insertion_um.0, l.insertion_um.1],
        });
    }
    j
}

fn ergo_json(s: &ErgoSample) -> Value {
    use autoscope_protocol::sensor::Joint;
    let names = [
        (Joint::NeckFlexion, "neck_flexion"),
        (Joint::NeckRotation, "neck_rotation"),
        (Joint::TrunkFlexion, "trunk_flexion"),
        (Joint::ShoulderAbduction, "shoulder_abduction"),
        (Joint::ElbowFlexion, "elbow_flexion"),
        (Joint::WristFlexion, "wrist_flexion"),
    ];
    let angles: serde_json::Map<String, Value> = names
        .iter()
        .map(|&(j, name)| (name.to_string(), json!(s.angle_deg(j))))
        .collect();
    json!({
        "sensor_id": s.sensor_id,
        "valid_mask": s.valid_mask,
        "timestamp_us": s.timestamp_us,
        "angles_deg": angles,
    })
}

/// Exports `path` to `out` (see the module doc). The file is written next to `out` and
/// renamed when complete: a failed export leaves nothing behind.
pub fn export(path: &Path, out: &Path, images: Images) -> Result<ExportSummary, Failure> {
    let partial = out.with_extension("mcap.partial");
    let result = export_to(path, &partial, images);
    match result {
        Ok(mut summary) => {
            std::fs::rename(&partial, out)
                .map_err(|e| Failure::Device(format!("{}: {e}", out.display())))?;
            summary.out = out.display().to_string();
            Ok(summary)
        }
        Err(e) => {
            let _ = std::fs::remove_file(&partial);
            Err(e)
        }
    }
}

fn export_to(path: &Path, out: &Path, images: Images) -> Result<ExportSummary, Failure> {
    // Not a recording: say so before anything is written.
    crate::record::RecordReader::open(path)
        .map_err(|e| Failure::BadInput(format!("{}: {e}", path.display())))?;
    let device = |e: String| Failure::Device(format!("{}: {e}", out.display()));
    let file = File::create(out).map_err(|e| device(e.to_string()))?;
    let options = mcap::WriteOptions::new()
        .compression(None)
        .profile("")
        .library(concat!("autoscope ", env!("CARGO_PKG_VERSION")));
    let mut writer = options
        .create(BufWriter::new(file))
        .map_err(|e| device(e.to_string()))?;
    let mut channels = BTreeMap::new();
    for &(topic, schema_name, schema) in CHANNELS {
        let schema_id = writer
            .add_schema(schema_name, "jsonschema", schema.as_bytes())
            .map_err(|e| device(e.to_string()))?;
        let id = writer
            .add_channel(schema_id, topic, "json", &BTreeMap::new())
            .map_err(|e| device(e.to_string()))?;
        channels.insert(topic, id);
    }
    let mut m = McapOut {
        writer,
        channels,
        summary: ExportSummary {
            out: out.display().to_string(),
            ..ExportSummary::default()
        },
        sequence: 0,
        error: None,
    };
    let mut frames = 0u64;
    let read = recording_messages::read(path, |item| match item {
        Item::Frame(t, h, pixels) => {
            frames += 1;
            if let Images::Every(n) = images
                && (frames - 1).is_multiple_of(u64::from(n))
                && let Some(img) = left_image(t, &h, pixels)
            {
                m.write("/camera/left", t, &img);
            }
        }
        Item::Controller(t, seq, msg) => match msg {
            ControllerMessage::Decision(d) => {
                let j = decision_json(&d);
                m.write("/decision", t, &j);
                m.write("/camera/left/annotations", t, &annotations(&d));
                m.write(
                    "/activity",
                    t,
                    &json!({
                        "activity": j["activity"],
                        "posture_score": j["posture_score"],
                        "depth_score": j["depth_score"],
                        "tracking_score": j["tracking_score"],
                    }),
                );
            }
            ControllerMessage::Telemetry(_) => m.write("/telemetry", t, &message_json(seq, &msg)),
            ControllerMessage::RobotHealth(_) => {
                m.write("/robot/health", t, &message_json(seq, &msg))
            }
            ControllerMessage::Event(e) => m.write(
                "/events",
                t,
                &json!({"time_us": e.time_us, "event": event_name(e.code), "value": e.value}),
            ),
            _ => {}
        },
        Item::RobotCommand(t, c, between) => {
            m.write("/robot/command", t, &command_json(&c, between))
        }
        Item::RobotReply(t, Reply::Status(s)) => {
            let [pan, tilt, insertion] = pose_deg_mm(&s);
            m.write(
                "/robot/status",
                t,
                &json!({
                    "pan_deg": pan,
                    "tilt_deg": tilt,
                    "insertion_mm": insertion,
                    "moving": s.moving,
                    "limits_reached": s.limits_reached.bits(),
                    "faults": s.faults.bits(),
                }),
            )
        }
        Item::RobotReply(t, r) => {
            let j = match r {
                Reply::Ack { seq, acked } => {
                    json!({"reply": "ACK", "seq": seq, "acked": command_name(acked)})
                }
                Reply::Nack { seq, acked, reason } => json!({
                    "reply": "NACK", "seq": seq, "acked": command_name(acked),
                    "reason": format!("{reason:?}"),
                }),
                Reply::Status(_) => return,
            };
            m.write("/robot/reply", t, &j);
        }
        Item::Sensor(t, s) => m.write("/ergonomics", t, &ergo_json(&s)),
    })?;
    if let Some(e) = m.error {
        return Err(device(e));
    }
    m.writer.finish().map_err(|e| device(e.to_string()))?;
    let mut summary = m.summary;
    summary.damaged_bytes = read.damaged_bytes;
    Ok(summary)
}

/// `autoscope export-mcap`.
pub fn run(args: &ExportMcapArgs) -> Result<(), Failure> {
    let out = args
        .out
        .clone()
        .unwrap_or_else(|| args.file.with_extension("mcap"));
    if out == args.file {
        return Err(Failure::BadInput(format!(
            "{}: the output would overwrite the recording",
            out.display()
        )));
    }
    if out.exists() && !args.force {
        return Err(Failure::BadInput(format!(
            "{} exists (use --force to overwrite it)",
            out.display()
        )));
    }
    let summary = export(&args.file, &out, args.images)?;
    if args.json {
        println!("{}", serde_json::to_string(&summary).unwrap_or_default());
    } else {
        for (topic, n) in &summary.messages {
            eprintln!("{topic:<26} {n}");
        }
        println!("{}", summary.out);
    }
    Ok(())
}
