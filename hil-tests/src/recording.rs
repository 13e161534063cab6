//! `autoscope-hil run --record FILE.aslog`: the run written in `autoscope-rt --record`'s format
//! (docs/recording.md), so that `autoscope replay` re-runs it bit for bit and `autoscope
//! export-views` reads the views the controller measured.
//!
//! The configuration record is the run's controller configuration written as the runtime's
//! TOML ([`rt_config_text`], checked to read back exactly, the potential's text inline); the
//! seed record is the scenario's seed (the controller's PCG32 stream is the runtime's). Per
//! 1 ms tick the poll is recorded as the runtime records it (`Poll`, the bytes each link
//! delivered, the STOP it sent); per frame the cycle (`Cycle`, the frame as a `Separate`
//! RGB8 frame, the robot and console bytes). An aim of the emulated assistant is an `Aim`
//! record: an input from outside the links, which replay applies in the same place.

use std::path::Path;

use autoscope_protocol::stream::{FrameHeader, Layout, PixelFormat};
use autoscope_rt::config::render::{RenderInputs, rt_config_text};
use autoscope_rt::record::{RecordError, RecordKind, RecordWriter, Role, aim_payload};
use autoscope_rt::{CycleRecord, PollRecord};

use crate::HilError;
use crate::controller::{HIL_HORIZON_US, disparity_range, firmware_config};
use crate::scenario::{ControllerKind, ScenarioConfig, StereoFrame};

/// An open recording of one HIL run.
pub struct HilRecording {
    writer: RecordWriter,
    cycles: u32,
    /// The first write that failed: the run goes on, and the run reports it at its end.
    error: Option<RecordError>,
}

/// The run's controller configuration as `autoscope-rt`'s TOML (ports named `hil:robot`,
/// `hil:console`, `hil:sensor`), checked to read back exactly; the potential's text inline.
pub fn runtime_config_text(cfg: &ScenarioConfig) -> Result<String, HilError> {
    let (max_disp, working_disp) = disparity_range(cfg);
    let potential = match cfg.controller {
        ControllerKind::Attractor => cfg.potential.as_deref(),
        _ => None,
    };
    rt_config_text(
        &firmware_config(cfg),
        RenderInputs {
            max_disp,
            working_disp,
            seed: cfg.seed,
            potential,
        },
    )
    .map_err(|e| HilError::controller("render as a runtime configuration", e))
}

impl HilRecording {
    /// Creates `path` and writes the preamble for the run `cfg`. Refused (a sentence saying
    /// why) when `path` exists and `overwrite` is off (a recording is never lost silently), or
    /// when the run's controller cannot be rebuilt from a runtime configuration: a lensed
    /// camera (the runtime would need the calibration file).
    pub fn create(path: &Path, cfg: &ScenarioConfig, overwrite: bool) -> Result<Self, HilError> {
        if !overwrite && path.exists() {
            return Err(HilError::invalid(
                "--record",
                path.display(),
                "a file that does not exist yet (--force overwrites it)",
            ));
        }
        if cfg.camera.lens.is_some() {
            return Err(HilError::invalid(
                "--record with --calibration",
                path.display(),
                "an ideal-camera run: the recording cannot carry the calibration file yet",
            ));
        }
        let text = runtime_config_text(cfg)?;
        let open = |e: RecordError| HilError::file("write the recording", path, e);
        let mut writer = RecordWriter::create(path, Role::Controller).map_err(open)?;
        let note = format!(
            "autoscope-hil run --scenario {} --seed {} --seconds {} --controller {}{}",
            cfg.kind.name(),
            cfg.seed,
            cfg.seconds,
            cfg.controller.name(),
            cfg.profile
                .as_ref()
                .map_or(String::new(), |p| format!(" --profile {}", p.name)),
        );
        // Record times are the run's virtual time, from 0.
        for (kind, payload) in [
            (RecordKind::Config, text.as_bytes()),
            (RecordKind::Seed, &cfg.seed.to_le_bytes()[..]),
            (RecordKind::Note, note.as_bytes()),
        ] {
            writer.write_at(kind as u8, 0, payload).map_err(open)?;
        }
        Ok(Self {
            writer,
            cycles: 0,
            error: None,
        })
    }

    fn put(&mut self, kind: RecordKind, now_us: u64, parts: &[&[u8]]) {
        if self.error.is_none()
            && let Err(e) = self.writer.write_parts_at(kind as u8, now_us, parts)
        {
            self.error = Some(e);
        }
    }

    /// Records a poll: its time, the bytes each link delivered, what it sent the robot.
    pub fn poll(&mut self, now_us: u64, rx: [&[u8]; 3], robot_tx: &[u8]) {
        let rec = PollRecord {
            now_us,
            horizon_us: HIL_HORIZON_US,
        }
        .to_bytes();
        self.put(RecordKind::Poll, now_us, &[&rec]);
        let kinds = [
            RecordKind::RobotRx,
            RecordKind::SensorRx,
            RecordKind::ConsoleRx,
        ];
        for (kind, bytes) in kinds.into_iter().zip(rx) {
            if !bytes.is_empty() {
                self.put(kind, now_us, &[bytes]);
            }
        }
        self.put(RecordKind::RobotTx, now_us, &[robot_tx]);
    }

    /// Records a cycle: its time, the frame given to it, what it sent.
    pub fn cycle(
        &mut self,
        now_us: u64,
        frame: Option<&StereoFrame>,
        robot_tx: &[u8],
        console_tx: &[u8],
    ) {
        let rec = CycleRecord {
            cycle: self.cycles,
            now_us,
            cycle_us: 0,
            deadline_misses: 0,
            frames_dropped: 0,
            frame_us: frame.map(|f| f.timestamp_us),
            horizon_us: HIL_HORIZON_US,
        }
        .to_bytes();
        self.cycles = self.cycles.wrapping_add(1);
        self.put(RecordKind::Cycle, now_us, &[&rec]);
        if let Some(f) = frame {
            match (u16::try_from(f.width), u16::try_from(f.height)) {
                (Ok(width), Ok(height)) => {
                    let header = FrameHeader {
                        frame_id: f.frame_id,
                        width,
                        height,
                        layout: Layout::Separate,
                        pixel_format: PixelFormat::Rgb8,
                        timestamp_us: f.timestamp_us,
                    };
                    self.put(
                        RecordKind::Frame,
                        now_us,
                        &[&header.to_bytes(), &f.left, &f.right],
                    );
                }
                // Never reached by the emulator's cameras (at most 1920 x 1080).
                _ => {
                    self.error.get_or_insert(RecordError::Io {
                        path: self.writer.path().to_path_buf(),
                        error: std::io::Error::other("a frame larger than 65535 pixels"),
                    });
                }
            }
        }
        self.put(RecordKind::RobotTx, now_us, &[robot_tx]);
        self.put(RecordKind::ConsoleTx, now_us, &[console_tx]);
    }

    /// Records an aim applied at `now_us` (after the record before it).
    pub fn aim(&mut self, now_us: u64, target: [f32; 3]) {
        self.put(RecordKind::Aim, now_us, &[&aim_payload(target)]);
    }

    /// Syncs the file; the first write error of the run, if any.
    pub fn finish(&mut self) -> Result<(), HilError> {
        let path = self.writer.path().to_path_buf();
        if let Some(e) = self.error.take() {
            return Err(HilError::file("write the recording (it stopped)", path, e));
        }
        self.writer
            .sync()
            .map_err(|e| HilError::file("sync the recording", path, e))
    }
}
