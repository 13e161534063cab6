//! Sensor link: ergonomic joint-angle samples from the surgeon's wearable sensors.

use crate::InvalidField;
use crate::MessageType;
use crate::error::ParseError;
use crate::robot::{bad_len, finish};
use crate::wire::{Reader, Writer};

/// Number of joints in a sample.
pub const JOINTS: usize = 6;

crate::code_enum! {
    /// Joint order of [`ErgoSample::angles_cdeg`].
    Joint: u8 {
        /// Neck flexion (+) / extension (-).
        NeckFlexion = 0,
        /// Neck rotation, either side.
        NeckRotation = 1,
        /// Trunk flexion (+) / extension (-).
        TrunkFlexion = 2,
        /// Shoulder (upper arm) abduction.
        ShoulderAbduction = 3,
        /// Elbow flexion.
        ElbowFlexion = 4,
        /// Wrist flexion (+) / extension (-).
        WristFlexion = 5,
    }
}

/// Largest magnitude of a valid angle, centidegrees (180 degrees).
pub const MAX_ANGLE_CDEG: i16 = 18_000;

/// One sample of the surgeon's joint angles.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct ErgoSample {
    /// Which sensor unit sent it.
    pub sensor_id: u8,
    /// Bit `i` set: `angles_cdeg[i]` was measured (see [`Joint`]); bits 6 and 7 must be 0.
    pub valid_mask: u8,
    /// The sensor's own timestamp, microseconds.
    pub timestamp_us: u64,
    /// Joint angles in centidegrees, in [`Joint`] order, each within +-[`MAX_ANGLE_CDEG`].
    pub angles_cdeg: [i16; JOINTS],
}

impl ErgoSample {
    /// Payload length.
    pub const LEN: usize = 2 + 8 + 2 * JOINTS;

    /// The angle of `joint` in degrees, if measured.
    pub fn angle_deg(&self, joint: Joint) -> Option<f32> {
        let i = joint as usize;
        (self.valid_mask & (1 << i) != 0).then(|| f32::from(self.angles_cdeg[i]) / 100.0)
    }

    pub(crate) fn check(&self) -> Result<(), InvalidField> {
        if self.valid_mask & !0x3F != 0 {
            return Err(InvalidField::new("valid_mask", i64::from(self.valid_mask)));
        }
        for a in self.angles_cdeg {
            if a.unsigned_abs() > MAX_ANGLE_CDEG as u16 {
                return Err(InvalidField::new("angle", i64::from(a)));
            }
        }
        Ok(())
    }

    pub(crate) fn emit(&self, w: &mut Writer<'_>) {
        w.u8(self.sensor_id);
        w.u8(self.valid_mask);
        w.u64(self.timestamp_us);
        for a in self.angles_cdeg {
            w.i16(a);
        }
    }

    pub(crate) fn parse(msg_type: MessageType, payload: &[u8]) -> Result<Self, ParseError> {
        if msg_type != MessageType::ErgoSample {
            return Err(ParseError::WrongLink { msg_type });
        }
        let short = || bad_len(msg_type, Self::LEN, payload);
        let mut r = Reader::new(payload);
        let sensor_id = r.u8().ok_or_else(short)?;
        let valid_mask = r.u8().ok_or_else(short)?;
        let timestamp_us = r.u64().ok_or_else(short)?;
        let mut angles_cdeg = [0i16; JOINTS];
        for a in angles_cdeg.iter_mut() {
            *a = r.i16().ok_or_else(short)?;
        }
        finish(msg_type, Self::LEN, payload, &r)?;
        let s = Self {
            sensor_id,
            valid_mask,
            timestamp_us,
            angles_cdeg,
        };
        s.check()
            .map_err(|InvalidField { field, value }| ParseError::InvalidField {
                msg_type,
                field,
                value,
            })?;
        Ok(s)
    }
}
