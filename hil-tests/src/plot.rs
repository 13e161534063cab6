//! Small self-written drawing code for the demo: an RGB canvas with lines, circles, arrows and
//! a 5x7 bitmap font, PNG output (png crate), the annotated snapshot and the time plot.

use std::path::Path;

use autoscope_host::image_io::{ImageIoError, save_png_rgb_bytes};
use autoscope_protocol::MessageType;

use crate::scenario::{Snapshot, TraceRow};

/// An RGB8 canvas.
#[derive(Debug, Clone, PartialEq)]
pub struct Canvas {
    /// Width.
    pub width: usize,
    /// Height.
    pub height: usize,
    /// Packed RGB8 pixels.
    pub rgb: Vec<u8>,
}

const GLYPHS: &[(char, [u8; 7])] = &[
    ('A', [0x0E, 0x11, 0x11, 0x1F, 0x11, 0x11, 0x11]),
    ('B', [0x1E, 0x11, 0x11, 0x1E, 0x11, 0x11, 0x1E]),
    ('C', [0x0E, 0x11, 0x10, 0x10, 0x10, 0x11, 0x0E]),
    ('D', [0x1E, 0x11, 0x11, 0x11, 0x11, 0x11, 0x1E]),
    ('E', [0x1F, 0x10, 0x10, 0x1E, 0x10, 0x10, 0x1F]),
    ('F', [0x1F, 0x10, 0x10, 0x1E, 0x10, 0x10, 0x10]),
    ('G', [0x0E, 0x11, 0x10, 0x17, 0x11, 0x11, 0x0F]),
    ('H', [0x11, 0x11, 0x11, 0x1F, 0x11, 0x11, 0x11]),
    ('I', [0x0E, 0x04, 0x04, 0x04, 0x04, 0x04, 0x0E]),
    ('J', [0x07, 0x02, 0x02, 0x02, 0x02, 0x12, 0x0C]),
    ('K', [0x11, 0x12, 0x14, 0x18, 0x14, 0x12, 0x11]),
    ('L', [0x10, 0x10, 0x10, 0x10, 0x10, 0x10, 0x1F]),
    ('M', [0x11, 0x1B, 0x15, 0x15, 0x11, 0x11, 0x11]),
    ('N', [0x11, 0x11, 0x19, 0x15, 0x13, 0x11, 0x11]),
    ('O', [0x0E, 0x11, 0x11, 0x11, 0x11, 0x11, 0x0E]),
    ('P', [0x1E, 0x11, 0x11, 0x1E, 0x10, 0x10, 0x10]),
    ('Q', [0x0E, 0x11, 0x11, 0x11, 0x15, 0x12, 0x0D]),
    ('R', [0x1E, 0x11, 0x11, 0x1E, 0x14, 0x12, 0x11]),
    ('S', [0x0F, 0x10, 0x10, 0x0E, 0x01, 0x01, 0x1E]),
    ('T', [0x1F, 0x04, 0x04, 0x04, 0x04, 0x04, 0x04]),
    ('U', [0x11, 0x11, 0x11, 0x11, 0x11, 0x11, 0x0E]),
    ('V', [0x11, 0x11, 0x11, 0x11, 0x11, 0x0A, 0x04]),
    ('W', [0x11, 0x11, 0x11, 0x15, 0x15, 0x15, 0x0A]),
    ('X', [0x11, 0x11, 0x0A, 0x04, 0x0A, 0x11, 0x11]),
    ('Y', [0x11, 0x11, 0x11, 0x0A, 0x04, 0x04, 0x04]),
    ('Z', [0x1F, 0x01, 0x02, 0x04, 0x08, 0x10, 0x1F]),
    ('0', [0x0E, 0x11, 0x13, 0x15, 0x19, 0x11, 0x0E]),
    ('1', [0x04, 0x0C, 0x04, 0x04, 0x04, 0x04, 0x0E]),
    ('2', [0x0E, 0x11, 0x01, 0x02, 0x04, 0x08, 0x1F]),
    ('3', [0x1F, 0x02, 0x04, 0x02, 0x01, 0x11, 0x0E]),
    ('4', [0x02, 0x06, 0x0A, 0x12, 0x1F, 0x02, 0x02]),
    ('5', [0x1F, 0x10, 0x1E, 0x01, 0x01, 0x11, 0x0E]),
    ('6', [0x06, 0x08, 0x10, 0x1E, 0x11, 0x11, 0x0E]),
    ('7', [0x1F, 0x01, 0x02, 0x04, 0x08, 0x08, 0x08]),
    ('8', [0x0E, 0x11, 0x11, 0x0E, 0x11, 0x11, 0x0E]),
    ('9', [0x0E, 0x11, 0x11, 0x0F, 0x01, 0x02, 0x0C]),
    ('.', [0x00, 0x00, 0x00, 0x00, 0x00, 0x0C, 0x0C]),
    (':', [0x00, 0x0C, 0x0C, 0x00, 0x0C, 0x0C, 0x00]),
    ('-', [0x00, 0x00, 0x00, 0x1F, 0x00, 0x00, 0x00]),
    ('_', [0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x1F]),
    ('/', [0x00, 0x01, 0x02, 0x04, 0x08, 0x10, 0x00]),
    ('=', [0x00, 0x00, 0x1F, 0x00, 0x1F, 0x00, 0x00]),
];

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
}

/// The colour and label of a robot command byte (telemetry's `command`).
pub fn command_style(code: u8) -> ([u8; 3], &'static str) {
    match MessageType::from_u8(code) {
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

impl Canvas {
    /// A canvas filled with `bg`.
    pub fn new(width: usize, height: usize, bg: [u8; 3]) -> Self {
        let mut rgb = Vec::with_capacity(width * height * 3);
        for _ in 0..width * height {
            rgb.extend_from_slice(&bg);
        }
        Self { width, height, rgb }
    }

    /// A canvas holding a copy of an RGB8 image (black if `rgb` has the wrong size).
    pub fn from_rgb(width: usize, height: usize, rgb: &[u8]) -> Self {
        if rgb.len() == width * height * 3 {
            Self {
                width,
                height,
                rgb: rgb.to_vec(),
            }
        } else {
            Self::new(width, height, [0, 0, 0])
        }
    }

    /// Sets one pixel (ignored outside).
    pub fn put(&mut self, x: i64, y: i64, c: [u8; 3]) {
        if x >= 0 && y >= 0 && (x as usize) < self.width && (y as usize) < self.height {
            let i = (y as usize * self.width + x as usize) * 3;
            self.rgb[i..i + 3].copy_from_slice(&c);
        }
    }

    /// A filled rectangle.
    pub fn rect(&mut self, x: i64, y: i64, w: i64, h: i64, c: [u8; 3]) {
        for yy in y..y + h {
            for xx in x..x + w {
                self.put(xx, yy, c);
            }
        }
    }

    /// A line `thick` pixels wide.
    pub fn line(&mut self, x0: f64, y0: f64, x1: f64, y1: f64, thick: i64, c: [u8; 3]) {
        let n = ((x1 - x0).abs().max((y1 - y0).abs()).ceil() as i64).clamp(1, 100_000);
        for k in 0..=n {
            let s = k as f64 / n as f64;
            let (x, y) = (x0 + (x1 - x0) * s, y0 + (y1 - y0) * s);
            let r = thick / 2;
            self.rect(x.round() as i64 - r, y.round() as i64 - r, thick, thick, c);
        }
    }

    /// A circle outline.
    pub fn circle(&mut self, cx: f64, cy: f64, r: f64, c: [u8; 3]) {
        let n = (r * 8.0).clamp(16.0, 2000.0) as i64;
        for k in 0..n {
            let a = k as f64 / n as f64 * std::f64::consts::TAU;
            let (x, y) = (cx + r * a.cos(), cy + r * a.sin());
            self.rect(x.round() as i64, y.round() as i64, 2, 2, c);
        }
    }

    /// A cross.
    pub fn cross(&mut self, x: f64, y: f64, r: f64, c: [u8; 3]) {
        self.line(x - r, y, x + r, y, 2, c);
        self.line(x, y - r, x, y + r, 2, c);
    }

    /// An arrow from (x0, y0) to (x1, y1).
    pub fn arrow(&mut self, x0: f64, y0: f64, x1: f64, y1: f64, c: [u8; 3]) {
        self.line(x0, y0, x1, y1, 3, c);
        let (dx, dy) = (x1 - x0, y1 - y0);
        let l = (dx * dx + dy * dy).sqrt().max(1e-9);
        let (ux, uy) = (dx / l, dy / l);
        let h = 12.0;
        for s in [-1.0, 1.0] {
            let (px, py) = (-uy * s, ux * s);
            self.line(
                x1,
                y1,
                x1 - h * ux + 0.6 * h * px,
                y1 - h * uy + 0.6 * h * py,
                3,
                c,
            );
        }
    }

    /// Text in the 5x7 font (upper case, digits, `. : - _ / =`), `scale` pixels per dot.
    pub fn text(&mut self, x: i64, y: i64, s: &str, scale: i64, c: [u8; 3]) {
        let mut cx = x;
        for ch in s.chars() {
            let ch = ch.to_ascii_uppercase();
            if let Some((_, rows)) = GLYPHS.iter().find(|(g, _)| *g == ch) {
                for (j, row) in rows.iter().enumerate() {
                    for i in 0..5 {
                        if row & (0x10 >> i) != 0 {
                            self.rect(cx + i * scale, y + j as i64 * scale, scale, scale, c);
                        }
                    }
                }
            }
            cx += 6 * scale;
        }
    }

    /// Writes the canvas as an 8-bit RGB PNG (the host tools' one PNG writer).
    pub fn write_png(&self, path: &Path) -> Result<(), ImageIoError> {
        save_png_rgb_bytes(path, self.width, self.height, &self.rgb)
    }
}

/// The annotated left view of a snapshot: ground-truth tip (white circle), tracked tip (green
/// cross), desired position (yellow circle), the command as an arrow from the image centre
/// (colour and label per [`command_style`], length by speed) and the frame number.
pub fn snapshot_canvas(s: &Snapshot) -> Canvas {
    let mut c = Canvas::from_rgb(s.width, s.height, &s.left);
    let (cx, cy) = ((s.width as f64 - 1.0) / 2.0, (s.height as f64 - 1.0) / 2.0);
    c.cross(cx, cy, 6.0, color::GREY);
    if let Some(g) = s.gt {
        c.circle(g.x, g.y, 14.0, color::WHITE);
    }
    let mut label = format!("FRAME {}", s.frame_id);
    if let Some(t) = s.telemetry {
        use autoscope_protocol::console::TelemetryFlags as F;
        if t.flags.contains(F::TIP_VALID) {
            c.cross(
                f64::from(t.tip[0]) / 16.0,
                f64::from(t.tip[1]) / 16.0,
                10.0,
                color::GREEN,
            );
        }
        if t.flags.contains(F::DESIRED_VALID) {
            let (dx, dy) = (
                f64::from(t.desired[0]) / 16.0,
                f64::from(t.desired[1]) / 16.0,
            );
            c.circle(dx, dy, 9.0, color::YELLOW);
        }
        let code = t.command.map_or(0, |m| m as u8);
        let (col, name) = command_style(code);
        let len = 30.0 + 90.0 * f64::from(t.speed) / 1000.0;
        let dir = match MessageType::from_u8(code) {
            Some(MessageType::MoveLeft) => Some((-1.0, 0.0)),
            Some(MessageType::MoveRight) => Some((1.0, 0.0)),
            Some(MessageType::MoveUp) => Some((0.0, -1.0)),
            Some(MessageType::MoveDown) => Some((0.0, 1.0)),
            Some(MessageType::MoveForward) => Some((0.7, -0.7)),
            Some(MessageType::MoveBack) => Some((-0.7, 0.7)),
            _ => None,
        };
        if let Some((ux, uy)) = dir {
            c.arrow(cx, cy, cx + ux * len, cy + uy * len, col);
        }
        label = format!("{label} CMD {name} {}", t.speed);
    }
    c.rect(0, 0, s.width as i64, 22, [0, 0, 0]);
    c.text(6, 4, &label, 2, color::WHITE);
    c
}

/// Writes [`snapshot_canvas`] as PNG.
pub fn write_snapshot(path: &Path, s: &Snapshot) -> Result<(), ImageIoError> {
    snapshot_canvas(s).write_png(path)
}

/// The time plot: x (top panel) and y (second panel) of the ground-truth tip (white), the
/// tracked tip (green) and the desired position (yellow) over time, with the attractor's well
/// centres as grey lines; the activity (cyan) and, in the procedure scenario, the surgeon's
/// hidden discomfort (red) and the phase changes (third panel); and the command of every cycle
/// as a coloured band (bottom) with a legend.
pub fn time_plot(trace: &[TraceRow], img_w: usize, img_h: usize, wells: &[[f64; 2]]) -> Canvas {
    let (w, h) = (1200usize, 820usize);
    let mut c = Canvas::new(w, h, [16, 16, 24]);
    let (left, right) = (60.0, w as f64 - 20.0);
    let panels = [
        (30.0, 230.0, img_w as f64, "X PX"),
        (270.0, 470.0, img_h as f64, "Y PX"),
    ];
    let t_end = trace.last().map_or(1.0, |r| r.t_us as f64).max(1.0);
    let tx = |t: u64| left + (right - left) * t as f64 / t_end;
    for (pi, &(top, bot, range, name)) in panels.iter().enumerate() {
        c.rect(
            left as i64,
            top as i64,
            (right - left) as i64,
            (bot - top) as i64,
            [28, 28, 40],
        );
        let vy = |v: f64| bot - (bot - top) * (v / range).clamp(-0.05, 1.05);
        c.line(
            left,
            vy(range / 2.0),
            right,
            vy(range / 2.0),
            1,
            [70, 70, 90],
        );
        c.text(4, top as i64, name, 1, color::WHITE);
        c.text(
            4,
            top as i64 + 12,
            &format!("{}", range as i64),
            1,
            color::GREY,
        );
        c.text(4, bot as i64 - 8, "0", 1, color::GREY);
        for well in wells {
            let y = vy(well[pi]);
            let mut x = left;
            while x < right {
                c.line(x, y, (x + 6.0).min(right), y, 1, [120, 120, 140]);
                x += 12.0;
            }
        }
        type Series = (fn(&TraceRow) -> Option<[f64; 3]>, [u8; 3]);
        let series: [Series; 3] = [
            (|r| r.gt.filter(|_| r.in_view), color::WHITE),
            (|r| r.tip, color::GREEN),
            (|r| r.desired, color::YELLOW),
        ];
        for (get, col) in series {
            let mut prev: Option<(f64, f64)> = None;
            for r in trace {
                match get(r) {
                    Some(v) => {
                        let p = (tx(r.t_us), vy(v[pi]));
                        if let Some(q) = prev {
                            c.line(q.0, q.1, p.0, p.1, 2, col);
                        }
                        prev = Some(p);
                    }
                    None => prev = None,
                }
            }
        }
    }
    // Activity and discomfort, 0..1.
    let (top, bot) = (510.0, 650.0);
    c.rect(
        left as i64,
        top as i64,
        (right - left) as i64,
        (bot - top) as i64,
        [28, 28, 40],
    );
    c.text(4, top as i64, "0..1", 1, color::WHITE);
    let vy = |v: f64| bot - (bot - top) * v.clamp(0.0, 1.0);
    for (i, r) in trace.iter().enumerate().skip(1) {
        let p = &trace[i - 1];
        if r.phase != p.phase {
            c.line(tx(r.t_us), top, tx(r.t_us), bot, 1, [150, 150, 170]);
        }
        type Pick = fn(&TraceRow) -> Option<f64>;
        let series: [(Pick, [u8; 3]); 2] = [
            (|r| r.activity, [80, 220, 230]),
            (|r| r.discomfort, [230, 70, 70]),
        ];
        for (get, col) in series {
            if let (Some(a), Some(b)) = (get(p), get(r)) {
                c.line(tx(p.t_us), vy(a), tx(r.t_us), vy(b), 2, col);
            }
        }
    }
    // Command band.
    let (band_top, band_h) = (680.0, 40.0);
    c.text(4, band_top as i64 + 14, "CMD", 1, color::WHITE);
    for (i, r) in trace.iter().enumerate() {
        let x0 = tx(r.t_us);
        let x1 = trace.get(i + 1).map_or(right, |n| tx(n.t_us));
        let (col, _) = command_style(r.command);
        c.rect(
            x0 as i64,
            band_top as i64,
            (x1 - x0).ceil().max(1.0) as i64,
            band_h as i64,
            col,
        );
    }
    // Legend and time axis.
    c.text(left as i64, 728, "0 S", 1, color::GREY);
    c.text(
        right as i64 - 60,
        728,
        &format!("{:.1} S", t_end / 1e6),
        1,
        color::GREY,
    );
    let mut x = left as i64;
    for (col, name) in [
        (color::WHITE, "TRUE TIP"),
        (color::GREEN, "TRACKED TIP"),
        (color::YELLOW, "DESIRED"),
        ([120, 120, 140], "WELLS"),
        ([80, 220, 230], "ACTIVITY"),
        ([230, 70, 70], "DISCOMFORT"),
    ] {
        c.rect(x, 750, 14, 8, col);
        c.text(x + 18, 750, name, 1, color::WHITE);
        x += 140;
    }
    let mut x = left as i64;
    for code in [0x10u8, 0x11, 0x12, 0x13, 0x14, 0x15, 0x16, 0x18] {
        let (col, name) = command_style(code);
        c.rect(x, 780, 14, 8, col);
        c.text(x + 18, 780, name, 1, color::WHITE);
        x += 130;
    }
    c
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

    #[test]
    fn text_and_png_round_trip() {
        let mut c = Canvas::new(80, 20, [0, 0, 0]);
        c.text(1, 1, "TIP 12", 1, color::WHITE);
        let lit = c.rgb.chunks(3).filter(|p| p[0] == 255).count();
        assert!(lit > 30, "{lit}");
        let dir = std::env::temp_dir().join(format!("hil-plot-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let p = dir.join("t.png");
        c.write_png(&p).unwrap();
        let dec = png::Decoder::new(std::io::BufReader::new(std::fs::File::open(&p).unwrap()));
        let mut r = dec.read_info().unwrap();
        let mut buf = vec![0; r.output_buffer_size().unwrap()];
        let info = r.next_frame(&mut buf).unwrap();
        assert_eq!((info.width, info.height), (80, 20));
        assert_eq!(&buf[..info.buffer_size()], &c.rgb[..]);
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
