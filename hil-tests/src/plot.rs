//! The demo's pictures, drawn with plotters on an RGB buffer: the annotated snapshot and the
//! time plot; and the per-frame trace as CSV. Text is set in DejaVu Sans Mono, vendored in
//! `hil-tests/assets` with its licence, so the pictures look the same on every machine.

use std::path::Path;
use std::sync::Once;

use autoscope_host::image_io::{ImageIoError, save_png_rgb_bytes};
use autoscope_protocol::MessageType;
use plotters::coord::types::RangedCoordf64;
use plotters::prelude::*;
use plotters::style::{FontStyle, register_font};

use crate::scenario::{Snapshot, TraceRow};

/// An RGB8 picture.
#[derive(Debug, Clone, PartialEq)]
pub struct Canvas {
    /// Width.
    pub width: usize,
    /// Height.
    pub height: usize,
    /// Packed RGB8 pixels.
    pub rgb: Vec<u8>,
}

impl Canvas {
    /// Writes the picture as an 8-bit RGB PNG (the host tools' one PNG writer).
    pub fn write_png(&self, path: &Path) -> Result<(), ImageIoError> {
        save_png_rgb_bytes(path, self.width, self.height, &self.rgb)
    }
}

/// The font family the pictures' text is set in.
const FONT: &str = "dejavu-mono";

/// Registers the vendored font with plotters once.
fn font() -> &'static str {
    static REGISTER: Once = Once::new();
    REGISTER.call_once(|| {
        // The font is compiled in; a failure here would be a corrupt asset, and plotters then
        // reports every text it cannot set as a drawing error.
        let _ = register_font(
            FONT,
            FontStyle::Normal,
            include_bytes!("../assets/DejaVuSansMono.ttf"),
        );
    });
    FONT
}

/// Colours used by the plots.
pub mod color {
    /// White.
    pub const WHITE: [u8; 3] = [255, 255, 255];
    /// Yellow (desired position).
    pub const YELLOW: [u8; 3] = [255, 220, 0];
    /// Green (tracked tip).
    pub const GREEN: [u8; 3] = [40, 230, 80];
    /// Red.
    pub const RED: [u8; 3] = [240, 40, 40];
    /// Cyan.
    pub const CYAN: [u8; 3] = [0, 220, 230];
    /// Blue.
    pub const BLUE: [u8; 3] = [70, 110, 255];
    /// Magenta.
    pub const MAGENTA: [u8; 3] = [230, 60, 230];
    /// Orange.
    pub const ORANGE: [u8; 3] = [255, 140, 0];
    /// Grey.
    pub const GREY: [u8; 3] = [120, 120, 120];
    /// The wells' dashes.
    pub const WELL: [u8; 3] = [120, 120, 140];
    /// Activity.
    pub const ACTIVITY: [u8; 3] = [80, 220, 230];
    /// The surgeon's discomfort.
    pub const DISCOMFORT: [u8; 3] = [230, 70, 70];
}

fn rgb(c: [u8; 3]) -> RGBColor {
    RGBColor(c[0], c[1], c[2])
}

/// The colour and label of a robot command byte (telemetry's `command`).
pub fn command_style(code: u8) -> ([u8; 3], &'static str) {
    match MessageType::from_code(code) {
        Some(MessageType::MoveLeft) => (color::RED, "LEFT"),
        Some(MessageType::MoveRight) => (color::GREEN, "RIGHT"),
        Some(MessageType::MoveUp) => (color::BLUE, "UP"),
        Some(MessageType::MoveDown) => (color::CYAN, "DOWN"),
        Some(MessageType::MoveForward) => (color::MAGENTA, "FORWARD"),
        Some(MessageType::MoveBack) => (color::ORANGE, "BACK"),
        Some(MessageType::StopManipulation) => (color::WHITE, "STOP"),
        Some(MessageType::Heartbeat) => (color::GREY, "HOLD"),
        Some(MessageType::SetLimit) => (color::YELLOW, "SET_LIMIT"),
        _ => ([0, 0, 0], "NONE"),
    }
}

/// The direction an arrow shows for a motion command (image axes; forward up-right).
fn command_direction(code: u8) -> Option<(f64, f64)> {
    match MessageType::from_code(code) {
        Some(MessageType::MoveLeft) => Some((-1.0, 0.0)),
        Some(MessageType::MoveRight) => Some((1.0, 0.0)),
        Some(MessageType::MoveUp) => Some((0.0, -1.0)),
        Some(MessageType::MoveDown) => Some((0.0, 1.0)),
        Some(MessageType::MoveForward) => Some((0.7, -0.7)),
        Some(MessageType::MoveBack) => Some((-0.7, 0.7)),
        _ => None,
    }
}

type Area<'a> = DrawingArea<BitMapBackend<'a>, plotters::coord::Shift>;
type DrawError = DrawingAreaErrorKind<<BitMapBackend<'static> as DrawingBackend>::ErrorType>;
type DrawResult = Result<(), DrawError>;
type Panel<'a, 'b> =
    ChartContext<'a, BitMapBackend<'b>, Cartesian2d<RangedCoordf64, RangedCoordf64>>;

/// Background of the time plot's panels.
const PANEL_BG: RGBColor = RGBColor(28, 28, 40);

/// Text in the vendored font, white.
fn label(size: u32) -> TextStyle<'static> {
    (font(), size).into_font().color(&WHITE)
}

/// One panel of the time plot on `area`: `0..t_end` s across, `0..y_max` up, its background,
/// mesh and labels drawn.
fn panel<'a, 'b>(
    area: &'a Area<'b>,
    t_end: f64,
    y_max: f64,
    y_desc: &str,
) -> Result<Panel<'a, 'b>, DrawError> {
    let mesh_line = RGBColor(50, 50, 66);
    let mut chart = ChartBuilder::on(area)
        .margin(10)
        .margin_right(20)
        .y_label_area_size(60)
        .x_label_area_size(24)
        .build_cartesian_2d(0.0..t_end, 0.0..y_max)?;
    chart.plotting_area().fill(&PANEL_BG)?;
    chart
        .configure_mesh()
        .light_line_style(mesh_line)
        .bold_line_style(mesh_line)
        .axis_style(WHITE.mix(0.6))
        .label_style(label(13))
        .y_desc(y_desc)
        .x_labels(10)
        .draw()?;
    Ok(chart)
}

/// A cross of half-size `r` at `(x, y)`.
fn cross(area: &Area<'_>, x: f64, y: f64, r: f64, c: [u8; 3]) -> DrawResult {
    let style = rgb(c).stroke_width(2);
    let p = |dx: f64, dy: f64| ((x + dx).round() as i32, (y + dy).round() as i32);
    area.draw(&PathElement::new(vec![p(-r, 0.0), p(r, 0.0)], style))?;
    area.draw(&PathElement::new(vec![p(0.0, -r), p(0.0, r)], style))
}

/// An arrow from `from` to `to` with a 12 px head.
fn arrow(area: &Area<'_>, from: (f64, f64), to: (f64, f64), c: [u8; 3]) -> DrawResult {
    let style = rgb(c).stroke_width(3);
    let p = |x: f64, y: f64| (x.round() as i32, y.round() as i32);
    area.draw(&PathElement::new(
        vec![p(from.0, from.1), p(to.0, to.1)],
        style,
    ))?;
    let (dx, dy) = (to.0 - from.0, to.1 - from.1);
    let l = dx.hypot(dy).max(1e-9);
    let (ux, uy) = (dx / l, dy / l);
    let h = 12.0;
    for s in [-1.0, 1.0] {
        let (px, py) = (-uy * s, ux * s);
        let tip = p(to.0 - h * ux + 0.6 * h * px, to.1 - h * uy + 0.6 * h * py);
        area.draw(&PathElement::new(vec![p(to.0, to.1), tip], style))?;
    }
    Ok(())
}

/// The annotated left view of a snapshot: ground-truth tip (white circle), tracked tip (green
/// cross), desired position (yellow circle), the command as an arrow from the image centre
/// (colour and label per [`command_style`], length by speed) and the frame number.
pub fn snapshot_canvas(s: &Snapshot) -> Canvas {
    let (w, h) = (s.width, s.height);
    let mut buf = if s.left.len() == w * h * 3 {
        s.left.clone()
    } else {
        vec![0; w * h * 3]
    };
    // A drawing error leaves what was drawn before it: the picture is a by-product.
    let _ = draw_snapshot(&mut buf, s);
    Canvas {
        width: w,
        height: h,
        rgb: buf,
    }
}

fn draw_snapshot(buf: &mut [u8], s: &Snapshot) -> DrawResult {
    let area =
        BitMapBackend::with_buffer(buf, (s.width as u32, s.height as u32)).into_drawing_area();
    let (cx, cy) = ((s.width as f64 - 1.0) / 2.0, (s.height as f64 - 1.0) / 2.0);
    let at = |x: f64, y: f64| (x.round() as i32, y.round() as i32);
    cross(&area, cx, cy, 6.0, color::GREY)?;
    if let Some(g) = s.gt {
        area.draw(&Circle::new(
            at(g.x, g.y),
            14,
            rgb(color::WHITE).stroke_width(2),
        ))?;
    }
    let mut caption = format!("frame {}", s.frame_id);
    if let Some(t) = s.telemetry {
        use autoscope_protocol::console::TelemetryFlags as F;
        let px = |v: i32| f64::from(v) / 16.0;
        if t.flags.contains(F::TIP_VALID) {
            cross(&area, px(t.tip[0]), px(t.tip[1]), 10.0, color::GREEN)?;
        }
        if t.flags.contains(F::DESIRED_VALID) {
            let d = at(px(t.desired[0]), px(t.desired[1]));
            area.draw(&Circle::new(d, 9, rgb(color::YELLOW).stroke_width(2)))?;
        }
        let code = t.command.map_or(0, |m| m as u8);
        let (col, name) = command_style(code);
        if let Some((ux, uy)) = command_direction(code) {
            let len = 30.0 + 90.0 * f64::from(t.speed) / 1000.0;
            arrow(&area, (cx, cy), (cx + ux * len, cy + uy * len), col)?;
        }
        caption = format!("{caption}  command {name} {}", t.speed);
    }
    area.draw(&Rectangle::new(
        [(0, 0), (s.width as i32, 22)],
        BLACK.filled(),
    ))?;
    area.draw(&Text::new(caption, (6, 3), label(16)))?;
    area.present()
}

/// Writes [`snapshot_canvas`] as PNG.
pub fn write_snapshot(path: &Path, s: &Snapshot) -> Result<(), ImageIoError> {
    snapshot_canvas(s).write_png(path)
}

/// The runs of `trace` where `get` has a value, as (t s, value) points: a gap ends a run.
fn runs(trace: &[TraceRow], get: impl Fn(&TraceRow) -> Option<f64>) -> Vec<Vec<(f64, f64)>> {
    let mut out: Vec<Vec<(f64, f64)>> = Vec::new();
    let mut open = false;
    for r in trace {
        match get(r) {
            Some(v) => {
                if !open {
                    out.push(Vec::new());
                    open = true;
                }
                if let Some(run) = out.last_mut() {
                    run.push((r.t_us as f64 / 1e6, v));
                }
            }
            None => open = false,
        }
    }
    out
}

/// The time plot: x (top panel) and y (second panel) of the ground-truth tip (white), the
/// tracked tip (green) and the desired position (yellow) over time, with the attractor's well
/// centres as grey dashes; the activity (cyan) and, in the procedure scenario, the surgeon's
/// hidden discomfort (red) and the phase changes (third panel); and the command of every cycle
/// as a coloured band (bottom) with a legend.
pub fn time_plot(trace: &[TraceRow], img_w: usize, img_h: usize, wells: &[[f64; 2]]) -> Canvas {
    let (w, h) = (1200usize, 820usize);
    let mut buf = vec![0u8; w * h * 3];
    // A drawing error leaves what was drawn before it: the plot is a by-product.
    let _ = draw_time_plot(&mut buf, (w, h), trace, (img_w, img_h), wells);
    Canvas {
        width: w,
        height: h,
        rgb: buf,
    }
}

fn draw_time_plot(
    buf: &mut [u8],
    (w, h): (usize, usize),
    trace: &[TraceRow],
    (img_w, img_h): (usize, usize),
    wells: &[[f64; 2]],
) -> DrawResult {
    let root = BitMapBackend::with_buffer(buf, (w as u32, h as u32)).into_drawing_area();
    root.fill(&RGBColor(16, 16, 24))?;
    let t_end = trace.last().map_or(1.0, |r| r.t_us as f64 / 1e6).max(1e-3);
    // Panels at fixed heights: x, y, activity, command band, then the legends.
    let (upper, rest) = root.split_vertically(250);
    let (middle, rest) = rest.split_vertically(240);
    let (lower, rest) = rest.split_vertically(180);
    let (band, legend) = rest.split_vertically(90);
    for (pi, (area, range, name)) in [(&upper, img_w, "x (px)"), (&middle, img_h, "y (px)")]
        .into_iter()
        .enumerate()
    {
        let mut chart = panel(area, t_end, range as f64, name)?;
        for well in wells {
            chart.draw_series(DashedLineSeries::new(
                [(0.0, well[pi]), (t_end, well[pi])],
                6,
                6,
                rgb(color::WELL).into(),
            ))?;
        }
        type Pick = fn(&TraceRow) -> Option<[f64; 3]>;
        let series: [(Pick, [u8; 3], &str); 3] = [
            (|r| r.gt.filter(|_| r.in_view), color::WHITE, "true tip"),
            (|r| r.tip, color::GREEN, "tracked tip"),
            (|r| r.desired, color::YELLOW, "desired"),
        ];
        for (get, col, label) in series {
            for (k, run) in runs(trace, |r| get(r).map(|v| v[pi]))
                .into_iter()
                .enumerate()
            {
                let drawn = chart.draw_series(LineSeries::new(run, rgb(col).stroke_width(2)))?;
                if pi == 0 && k == 0 {
                    drawn.label(label).legend(move |(x, y)| {
                        Rectangle::new([(x, y - 4), (x + 14, y + 4)], rgb(col).filled())
                    });
                }
            }
        }
        if pi == 0 {
            chart
                .configure_series_labels()
                .position(SeriesLabelPosition::UpperRight)
                .background_style(PANEL_BG.mix(0.8))
                .border_style(WHITE.mix(0.3))
                .label_font(label(13))
                .draw()?;
        }
    }
    // Activity and discomfort, 0..1, with the phase changes.
    let mut chart = panel(&lower, t_end, 1.0, "0..1")?;
    for pair in trace.windows(2) {
        if pair[1].phase != pair[0].phase {
            let t = pair[1].t_us as f64 / 1e6;
            chart.draw_series(LineSeries::new(
                [(t, 0.0), (t, 1.0)],
                RGBColor(150, 150, 170),
            ))?;
        }
    }
    type PickOne = fn(&TraceRow) -> Option<f64>;
    let series: [(PickOne, [u8; 3]); 2] = [
        (|r| r.activity, color::ACTIVITY),
        (|r| r.discomfort, color::DISCOMFORT),
    ];
    for (get, col) in series {
        for run in runs(trace, |r| get(r).map(|v| v.clamp(0.0, 1.0))) {
            chart.draw_series(LineSeries::new(run, rgb(col).stroke_width(2)))?;
        }
    }
    // The command band: one rectangle per run of the same command.
    let mut chart = ChartBuilder::on(&band)
        .margin(10)
        .margin_right(20)
        .y_label_area_size(60)
        .x_label_area_size(30)
        .build_cartesian_2d(0.0..t_end, 0.0..1.0)?;
    chart
        .configure_mesh()
        .disable_y_mesh()
        .disable_x_mesh()
        .y_labels(0)
        .axis_style(WHITE.mix(0.6))
        .label_style(label(13))
        .x_desc("t (s)")
        .y_desc("cmd")
        .draw()?;
    let mut i = 0;
    while i < trace.len() {
        let code = trace[i].command;
        let mut j = i + 1;
        while j < trace.len() && trace[j].command == code {
            j += 1;
        }
        let t0 = trace[i].t_us as f64 / 1e6;
        let t1 = trace.get(j).map_or(t_end, |r| r.t_us as f64 / 1e6);
        let (col, _) = command_style(code);
        chart.draw_series(std::iter::once(Rectangle::new(
            [(t0, 0.0), (t1, 1.0)],
            rgb(col).filled(),
        )))?;
        i = j;
    }
    // The legends: the activity panel's lines, then the commands.
    let rows: [Vec<([u8; 3], &str)>; 2] = [
        vec![
            (color::WELL, "wells"),
            (color::ACTIVITY, "activity"),
            (color::DISCOMFORT, "discomfort"),
        ],
        [0x10u8, 0x11, 0x12, 0x13, 0x14, 0x15, 0x16, 0x18]
            .iter()
            .map(|&c| command_style(c))
            .collect(),
    ];
    for (row, items) in rows.iter().enumerate() {
        let y = 12 + 26 * row as i32;
        for (k, (col, name)) in items.iter().enumerate() {
            let x = 70 + 135 * k as i32;
            legend.draw(&Rectangle::new(
                [(x, y), (x + 14, y + 10)],
                rgb(*col).filled(),
            ))?;
            legend.draw(&Text::new(name.to_string(), (x + 20, y - 2), label(13)))?;
        }
    }
    root.present()
}

/// Writes [`time_plot`] as PNG.
pub fn write_time_plot(
    path: &Path,
    trace: &[TraceRow],
    img_w: usize,
    img_h: usize,
    wells: &[[f64; 2]],
) -> Result<(), ImageIoError> {
    time_plot(trace, img_w, img_h, wells).write_png(path)
}

/// Writes the per-frame trace as CSV: time, truth, telemetry tip and desired position,
/// command, speed, supervisor state code, robot pose, whether the tip was visible, the
/// reported activity, and (procedure scenario) the surgeon's discomfort and phase.
pub fn write_trace_csv(path: &Path, trace: &[TraceRow]) -> csv::Result<()> {
    let mut w = csv::Writer::from_path(path)?;
    w.write_record(
        "t_ms,gt_x,gt_y,gt_d,in_view,tip_x,tip_y,tip_d,des_x,des_y,des_d,command,speed,state,\
         pan_deg,tilt_deg,insertion_mm,tip_visible,activity,discomfort,phase"
            .split(','),
    )?;
    let v3 = |v: Option<[f64; 3]>| match v {
        Some(v) => v.map(|c| format!("{c:.2}")),
        None => [String::new(), String::new(), String::new()],
    };
    let opt = |v: Option<String>| v.unwrap_or_default();
    for r in trace {
        let mut row = vec![format!("{:.1}", r.t_us as f64 / 1e3)];
        row.extend(v3(r.gt));
        row.push(u8::from(r.in_view).to_string());
        row.extend(v3(r.tip));
        row.extend(v3(r.desired));
        row.extend([
            r.command.to_string(),
            r.speed.to_string(),
            opt(r.state.map(|s| s.to_string())),
            format!("{:.3}", r.pose[0]),
            format!("{:.3}", r.pose[1]),
            format!("{:.2}", r.pose[2]),
            u8::from(r.tip_visible).to_string(),
            opt(r.activity.map(|a| format!("{a:.4}"))),
            opt(r.discomfort.map(|d| format!("{d:.4}"))),
            opt(r.phase.map(|p| p.to_string())),
        ]);
        w.write_record(&row)?;
    }
    Ok(w.flush()?)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::camera::InstrumentTruth;

    fn count(c: &Canvas, col: [u8; 3]) -> usize {
        c.rgb.chunks_exact(3).filter(|p| *p == col).count()
    }

    fn row(t_us: u64, x: f64, command: u8) -> TraceRow {
        TraceRow {
            t_us,
            gt: Some([x, 240.0, 20.0]),
            in_view: true,
            tip: Some([x + 1.0, 241.0, 20.0]),
            desired: Some([320.0, 240.0, 20.0]),
            command,
            speed: 300,
            state: Some(2),
            pose: [0.0; 3],
            tip_visible: true,
            activity: Some(0.5),
            discomfort: None,
            phase: None,
        }
    }

    #[test]
    fn the_time_plot_draws_every_series_and_the_command_band() {
        let trace: Vec<TraceRow> = (0..90)
            // LEFT (red) then DOWN (cyan): no series is drawn in these colours.
            .map(|i| {
                row(
                    i * 33_333,
                    100.0 + 4.0 * i as f64,
                    if i < 45 { 0x10 } else { 0x13 },
                )
            })
            .collect();
        let c = time_plot(&trace, 640, 480, &[[320.0, 240.0]]);
        assert_eq!(
            (c.width, c.height, c.rgb.len()),
            (1200, 820, 1200 * 820 * 3)
        );
        // The tracked tip, the desired view, the activity and both commands' band colours.
        for col in [
            color::GREEN,
            color::YELLOW,
            color::ACTIVITY,
            color::RED,
            color::CYAN,
        ] {
            assert!(count(&c, col) > 500, "{col:?}: {}", count(&c, col));
        }
        // Text is set: the legend's labels put white on the background.
        let empty = time_plot(&[], 640, 480, &[]);
        assert!(count(&empty, color::WHITE) > 50, "labels");
    }

    #[test]
    fn a_snapshot_marks_the_truth_the_tip_and_the_command() {
        use autoscope_protocol::console::{SupervisorState, Telemetry, TelemetryFlags};
        let (w, h) = (320, 240);
        let s = Snapshot {
            frame_id: 7,
            width: w,
            height: h,
            left: vec![40; w * h * 3],
            gt: Some(InstrumentTruth {
                x: 100.0,
                y: 120.0,
                disparity: 20.0,
                depth_mm: 90.0,
                in_view: true,
            }),
            telemetry: Some(Telemetry {
                tip: [100 * 16, 120 * 16, 20 * 16],
                desired: [160 * 16, 120 * 16, 20 * 16],
                flags: TelemetryFlags::TIP_VALID | TelemetryFlags::DESIRED_VALID,
                command: Some(MessageType::MoveLeft),
                speed: 500,
                state: SupervisorState::Tracking,
                cycle: 7,
                time_us: 0,
                activity: 5_000,
                instruments: 1,
                cycle_us: 0,
                deadline_misses: 0,
                frames_dropped: 0,
            }),
        };
        let c = snapshot_canvas(&s);
        assert_eq!(c.rgb.len(), w * h * 3);
        // The tip's cross (green), the desired view (yellow), the truth's circle and the caption
        // (white), the LEFT arrow (red).
        for col in [color::GREEN, color::YELLOW, color::WHITE, color::RED] {
            assert!(count(&c, col) > 20, "{col:?}: {}", count(&c, col));
        }
        // The image under the marks is kept.
        assert!(count(&c, [40, 40, 40]) > w * h / 2);
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("s.png");
        c.write_png(&p).unwrap();
        let back = autoscope_host::image_io::load_rgb(&p).unwrap();
        assert_eq!(back.data, c.rgb);
    }
}
