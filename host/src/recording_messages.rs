//! The typed messages of a recording, link by link, in recording order: what `export-views`,
//! `explain` and `export-mcap` read.
//!
//! Each link's bytes are decoded as the stream they were on the wire (a frame may span
//! records); after a damaged region every decoder starts afresh, so no frame is stitched
//! together across it. Controller messages are read where each recorder sees them: the console
//! bytes a controller wrote (`autoscope-rt --record`, `autoscope-hil run --record`) or those a
//! console read (`autoscope console --record`).

use std::path::Path;

use autoscope_protocol::console::ControllerMessage;
use autoscope_protocol::robot::{Command, Reply};
use autoscope_protocol::sensor::ErgoSample;
use autoscope_protocol::stream::FrameHeader;
use autoscope_protocol::{FrameDecoder, MAX_ENCODED_LEN, Message};

use crate::Failure;
use crate::record::{Damage, RecordKind, RecordReader, Role};

/// One typed item of a recording, with the record's time (us, the recorder's clock).
#[derive(Debug, Clone, Copy)]
pub enum Item<'a> {
    /// A controller -> console message and its sequence number.
    Controller(u64, u16, ControllerMessage),
    /// A command the controller sent the robot (controller recordings only); `true` when a
    /// poll of the links sent it between cycles (a STOP the supervisor could not defer).
    RobotCommand(u64, Command, bool),
    /// A robot reply the controller read (controller recordings only).
    RobotReply(u64, Reply),
    /// An ergonomic sample the controller read (controller recordings only).
    Sensor(u64, ErgoSample),
    /// A verified camera frame: its header and pixels.
    Frame(u64, FrameHeader, &'a [u8]),
}

/// What a pass over a recording read.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Summary {
    /// Who wrote it.
    pub controller_role: bool,
    /// Controller -> console messages read.
    pub controller_messages: u64,
    /// Bytes skipped as damaged (a corrupt region or a torn tail).
    pub damaged_bytes: u64,
}

/// Reads `path` and hands every typed item to `on`, in recording order.
pub fn read(path: &Path, mut on: impl FnMut(Item<'_>)) -> Result<Summary, Failure> {
    let name = path.display().to_string();
    let bad = |m: String| Failure::BadInput(format!("{name}: {m}"));
    let mut reader = RecordReader::open(path).map_err(|e| bad(e.to_string()))?;
    let role = reader.header().role;
    // Telemetry travels controller -> console: the controller's TX, the console's RX.
    let console_kind = match role {
        Role::Controller => RecordKind::ConsoleTx,
        Role::Console => RecordKind::ConsoleRx,
        other => {
            return Err(bad(format!(
                "written by {other:?}: controller messages come from a controller or console \
                 recording"
            )));
        }
    };
    let mut console = FrameDecoder::<MAX_ENCODED_LEN>::new();
    let mut robot_tx = FrameDecoder::<MAX_ENCODED_LEN>::new();
    let mut robot_rx = FrameDecoder::<MAX_ENCODED_LEN>::new();
    let mut sensor = FrameDecoder::<MAX_ENCODED_LEN>::new();
    let mut summary = Summary {
        controller_role: role == Role::Controller,
        ..Summary::default()
    };
    let mut damage_seen = 0;
    // Whether the records being read belong to a poll (not a cycle).
    let mut in_poll = false;
    while let Some(record) = reader.next_record().map_err(|e| bad(e.to_string()))? {
        // Bytes on either side of a damaged region do not belong to one frame.
        if reader.damage().len() > damage_seen {
            damage_seen = reader.damage().len();
            for d in [&mut console, &mut robot_tx, &mut robot_rx, &mut sensor] {
                d.reset();
            }
        }
        let t = record.time_us;
        let Some(kind) = record.kind() else { continue };
        match kind {
            RecordKind::Poll => in_poll = true,
            RecordKind::Cycle => in_poll = false,
            _ => {}
        }
        let decoder = match kind {
            k if k == console_kind => &mut console,
            RecordKind::RobotTx if summary.controller_role => &mut robot_tx,
            RecordKind::RobotRx if summary.controller_role => &mut robot_rx,
            RecordKind::SensorRx if summary.controller_role => &mut sensor,
            RecordKind::Frame => {
                if let Some(h) = record
                    .payload
                    .get(..FrameHeader::LEN)
                    .and_then(|b| FrameHeader::from_bytes(b).ok())
                {
                    on(Item::Frame(t, h, &record.payload[FrameHeader::LEN..]));
                }
                continue;
            }
            _ => continue,
        };
        decoder.for_each_frame(&record.payload, |frame| {
            let Ok(frame) = frame else { return };
            match Message::parse(&frame) {
                Ok(Message::Controller(m)) if kind == console_kind => {
                    summary.controller_messages += 1;
                    on(Item::Controller(t, frame.seq, m));
                }
                Ok(Message::RobotCommand(c)) => on(Item::RobotCommand(t, c, in_poll)),
                Ok(Message::RobotReply(r)) => on(Item::RobotReply(t, r)),
                Ok(Message::Sensor(s)) => on(Item::Sensor(t, s)),
                _ => {}
            }
        });
    }
    summary.damaged_bytes = reader
        .damage()
        .iter()
        .map(|d| match d {
            Damage::Corrupt { bytes, .. } => *bytes,
            Damage::TornTail { bytes, .. } => *bytes,
        })
        .sum();
    Ok(summary)
}
