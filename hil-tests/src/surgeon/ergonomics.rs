//! The surgeon's body: the joint angles the ergonomic sensors measure, drawn toward the
//! posture the view asks of them, the discomfort and preference of a view, and the sensor's
//! frames.

use super::*;

/// The surgeon's posture: six joint angles (degrees, protocol order) that follow targets
/// derived from the view quality with a 0.4 s lag, plus sensor noise.
#[derive(Debug, Clone)]
pub struct Ergonomics {
    angles: [f64; JOINTS],
    rng: SplitMix64,
    last_side: f64,
    /// The view this surgeon wants now (procedure scenario), if any.
    preference: Option<Phase>,
}

/// The posture of a surgeon content with the view (procedure scenario), degrees: a little
/// neck and trunk flexion, relaxed arms.
pub const RELAXED_DEG: [f64; JOINTS] = [8.0, 0.0, 3.0, 15.0, 80.0, 4.0];

/// How far the actual view is from a phase's preference: `(ex, ey, ez)` with `ex`, `ey` the
/// tip's offset from the preferred position in fractions of the image height (x scaled by the
/// pixel aspect, so both axes measure the same angle) and `ez = ln(depth / preferred depth)`.
pub fn view_offset(cam: &CameraConfig, v: &InstrumentTruth, pref: &Phase) -> [f64; 3] {
    let h = cam.height as f64;
    [
        (v.x - pref.view[0] * cam.width as f64) * cam.pixel_aspect / h,
        (v.y - pref.view[1] * h) / h,
        (v.depth_mm.max(1.0) / pref.depth_mm).ln(),
    ]
}

/// A depth within this log-ratio of the preferred one counts as preferred (about 10 %).
pub const DEPTH_TOLERANCE_LN: f64 = 0.1;

/// The hidden ground-truth cost of a view for a phase, in `[0, 1]`: 0 while the tip is within
/// the phase's tolerance of its preferred position and within [`DEPTH_TOLERANCE_LN`] of its
/// preferred depth; beyond, it grows with the excess (a quarter of the image height beyond
/// the tolerance, or a depth ratio of 1.5 beyond the depth tolerance, count fully); 1 while
/// the tip is out of view.
pub fn discomfort(cam: &CameraConfig, view: Option<&InstrumentTruth>, pref: &Phase) -> f64 {
    match view.filter(|v| v.in_view) {
        None => 1.0,
        Some(v) => {
            let [ex, ey, ez] = view_offset(cam, v, pref);
            let over = (ex.hypot(ey) - pref.tolerance).max(0.0) / 0.25;
            let over_z = (ez.abs() - DEPTH_TOLERANCE_LN).max(0.0) / 0.4;
            over.hypot(over_z).min(1.0)
        }
    }
}

/// Whether the view lies within the phase's tolerance of its preferred position.
pub fn preferred(cam: &CameraConfig, view: Option<&InstrumentTruth>, pref: &Phase) -> bool {
    view.filter(|v| v.in_view).is_some_and(|v| {
        let [ex, ey, _] = view_offset(cam, v, pref);
        ex.hypot(ey) <= pref.tolerance
    })
}

/// Neutral posture, degrees: neck flexion, neck rotation, trunk flexion, shoulder abduction,
/// elbow flexion, wrist flexion.
pub const NEUTRAL_DEG: [f64; JOINTS] = [15.0, 0.0, 8.0, 20.0, 80.0, 10.0];

impl Ergonomics {
    /// A surgeon in the neutral posture.
    pub fn new(seed: u64) -> Self {
        Self {
            angles: NEUTRAL_DEG,
            rng: SplitMix64::derive(seed, 0xE560),
            last_side: 1.0,
            preference: None,
        }
    }

    /// From now on the posture follows the distance of the view from `phase`'s preferred one
    /// (see [`Ergonomics::target`]).
    pub fn set_preference(&mut self, phase: Option<&Phase>) {
        self.preference = phase.cloned();
    }

    /// The posture the view induces: off-centre tips rotate and flex the neck, tips too close
    /// (< 35 mm) or too far (> 80 mm) flex the trunk; a tip out of view is worst.
    ///
    /// With a preference (procedure scenario) the surgeon starts from [`RELAXED_DEG`] and
    /// strains toward where the view should be, in units of the phase's tolerance
    /// (`rx = ex / tol`, `ry = ey / tol`, `r = |(rx, ry)|`): the neck turns 25 deg per
    /// tolerance of horizontal offset (at most 60), flexes 15 deg per tolerance down (extends
    /// up, at most 40), the shoulder abducts 20 deg per tolerance, the wrist flexes 10; a tip too
    /// near or too far bends the trunk 60 deg per unit of `|ln(depth / preferred)|` and moves
    /// the elbow 40 deg per unit. A tip out of view turns the neck 50 deg and bends the trunk
    /// 25. This mapping is the surgeon's own, not the activity estimator's.
    pub fn target(&mut self, cam: &CameraConfig, view: Option<&InstrumentTruth>) -> [f64; JOINTS] {
        // Taken out and put back: no copy of the phase per sensor sample.
        if let Some(pref) = self.preference.take() {
            let a = self.target_for(cam, view, &pref);
            self.preference = Some(pref);
            return a;
        }
        let mut a = NEUTRAL_DEG;
        match view.filter(|v| v.in_view) {
            Some(v) => {
                let ex = ((v.x - cam.cx()) / cam.cx()).clamp(-1.0, 1.0);
                let ey = ((v.y - cam.cy()) / cam.cy()).clamp(-1.0, 1.0);
                if ex != 0.0 {
                    self.last_side = ex.signum();
                }
                let close = ((35.0 - v.depth_mm) / 15.0).clamp(0.0, 1.0);
                let far = ((v.depth_mm - 80.0) / 40.0).clamp(0.0, 1.0);
                a[0] += 15.0 * ey + 10.0 * ey.abs() + 8.0 * far;
                a[1] += 30.0 * ex;
                a[2] += 25.0 * close + 15.0 * far;
                a[3] += 15.0 * ex.abs();
                a[4] += 10.0 * ey.abs();
                a[5] += 10.0 * ey.abs();
            }
            None => {
                a[0] += 25.0;
                a[1] += 35.0 * self.last_side;
                a[2] += 20.0;
                a[3] += 15.0;
            }
        }
        a
    }

    fn target_for(
        &mut self,
        cam: &CameraConfig,
        view: Option<&InstrumentTruth>,
        pref: &Phase,
    ) -> [f64; JOINTS] {
        let mut a = RELAXED_DEG;
        match view.filter(|v| v.in_view) {
            Some(v) => {
                let [ex, ey, ez] = view_offset(cam, v, pref);
                let (rx, ry) = (ex / pref.tolerance, ey / pref.tolerance);
                if rx != 0.0 {
                    self.last_side = rx.signum();
                }
                let r = rx.hypot(ry);
                a[1] += (25.0 * rx).clamp(-60.0, 60.0);
                a[0] += (15.0 * ry).clamp(-40.0, 40.0);
                a[3] += (20.0 * r).min(80.0);
                a[5] += (10.0 * r).min(30.0);
                a[2] += (60.0 * ez.abs()).min(60.0);
                a[4] += (40.0 * ez).clamp(-50.0, 50.0);
            }
            None => {
                a[1] += 50.0 * self.last_side;
                a[0] += 15.0;
                a[2] += 25.0;
                a[3] += 20.0;
            }
        }
        a
    }

    /// Advances by `dt` seconds toward the posture for `view`; returns the measured angles.
    pub fn update(
        &mut self,
        dt: f64,
        cam: &CameraConfig,
        view: Option<&InstrumentTruth>,
    ) -> [f64; JOINTS] {
        let target = self.target(cam, view);
        let k = 1.0 - (-dt / 0.4).exp();
        let mut out = [0.0; JOINTS];
        for i in 0..JOINTS {
            self.angles[i] += (target[i] - self.angles[i]) * k;
            out[i] = self.angles[i] + 0.3 * self.rng.gauss();
        }
        out
    }
}

/// An ERGO_SAMPLE wire frame for these angles (degrees) at sensor time `timestamp_us`.
pub fn ergo_frame(seq: u16, timestamp_us: u64, angles_deg: &[f64; JOINTS]) -> Vec<u8> {
    let mut cdeg = [0i16; JOINTS];
    for (c, a) in cdeg.iter_mut().zip(angles_deg) {
        *c = (a * 100.0).round().clamp(-18_000.0, 18_000.0) as i16;
    }
    let msg = Message::Sensor(ErgoSample {
        sensor_id: 1,
        valid_mask: 0x3F,
        timestamp_us,
        angles_cdeg: cdeg,
    });
    let mut b = [0u8; MAX_WIRE_LEN];
    match encode(&msg, seq, &mut b) {
        Ok(n) => b[..n].to_vec(),
        Err(_) => Vec::new(),
    }
}

/// A well-framed ERGO_SAMPLE (valid CRC) whose angles are garbage: every angle is
/// `i16::MIN` (-327.68 degrees, the sensor's "not a number"), outside the protocol's range,
/// with every valid bit set. Receivers must reject it (ParseError::InvalidField).
pub fn garbage_ergo_frame(seq: u16, timestamp_us: u64) -> Vec<u8> {
    let mut raw = Vec::with_capacity(4 + ErgoSample::LEN + 4);
    raw.push(VERSION);
    raw.push(MessageType::ErgoSample as u8);
    raw.extend_from_slice(&seq.to_le_bytes());
    raw.push(1);
    raw.push(0x3F);
    raw.extend_from_slice(&timestamp_us.to_le_bytes());
    for _ in 0..JOINTS {
        raw.extend_from_slice(&i16::MIN.to_le_bytes());
    }
    let crc = CRC32C.checksum(&raw);
    raw.extend_from_slice(&crc.to_le_bytes());
    let mut out = vec![0u8; cobs::max_encoded_len(raw.len()) + 1];
    match cobs::encode(&raw, &mut out) {
        Some(n) => {
            out.truncate(n);
            out.push(0);
            out
        }
        None => Vec::new(),
    }
}
