//! `autoscope replay FILE`: re-runs the controller on an `autoscope-rt --record` recording and
//! reports whether its outputs match the recorded ones bit for bit.
//!
//! The recording holds the configuration text, the directory its relative paths were resolved
//! against, the seed, and per cycle the time, the timing figures the node reported, the bytes
//! read from each link, the frame taken and the bytes written (docs/recording.md). Replay
//! builds the same controller (configuration, memory, PCG32 seeded the same way), feeds it the
//! same inputs in the same order, and compares each cycle's robot and console bytes.

use std::path::PathBuf;

use autoscope_firmware::cycle::{Controller, CycleTiming, frame_views};
use autoscope_firmware::node::{CONSOLE_TX_LEN, LinkBytes, Node, ROBOT_TX_LEN};
use autoscope_protocol::MAX_WIRE_LEN;
use autoscope_protocol::stream::FrameHeader;
use autoscope_rt::config::parse_rt_config;
use autoscope_rt::{CONFIG_BASE_NOTE, CycleRecord, PollRecord, RNG_STREAM};
use clap::Args;
use rand_pcg::Pcg32;

use crate::Failure;
use crate::record::{Damage, Record, RecordKind, RecordReader, Role};

/// Arguments of `autoscope replay`.
#[derive(Args, Debug)]
#[command(
    after_help = "Example:\n  autoscope-rt --config rt.toml --record session.aslog\n  \
                        autoscope replay session.aslog --json\n\n\
                        Exit codes: 0 every cycle matches; 1 a cycle differs or the recording \
                        is damaged in the middle; 2 not a controller recording, or its \
                        configuration is invalid."
)]
pub struct ReplayArgs {
    /// A recording written by `autoscope-rt --record`.
    pub file: PathBuf,
    /// Resolve the configuration's relative paths against this directory instead of the
    /// recorded one (when the recording moved to another machine).
    #[arg(long)]
    pub config_base: Option<PathBuf>,
    /// Print one JSON object instead of a sentence.
    #[arg(long)]
    pub json: bool,
}

/// Where replay and recording first disagree.
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize)]
pub struct Mismatch {
    /// Cycle number.
    pub cycle: u32,
    /// `robot`, `console`, or `robot (poll)` (the STOP of a poll before that cycle).
    pub link: &'static str,
    /// Bytes recorded.
    pub recorded_len: usize,
    /// Bytes the replay produced.
    pub replayed_len: usize,
    /// First differing byte index.
    pub first_difference: usize,
}

/// The outcome of a replay.
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize)]
pub struct ReplayReport {
    /// The recording.
    pub file: String,
    /// Cycles replayed.
    pub cycles: u32,
    /// Of which with a frame.
    pub frames: u32,
    /// Robot bytes compared.
    pub robot_bytes: u64,
    /// Console bytes compared.
    pub console_bytes: u64,
    /// Whether every cycle matched.
    #[serde(rename = "match")]
    pub matches: bool,
    /// The first difference, if any.
    pub first_mismatch: Option<Mismatch>,
    /// The recording ended inside a record (the writer was killed); the cycles before it were
    /// replayed.
    pub torn_tail: bool,
}

/// One cycle's records.
#[derive(Default)]
struct CycleInputs {
    cycle: Option<CycleRecord>,
    /// A poll between cycles (then `cycle` is `None` and only `robot_tx` is compared).
    poll: Option<PollRecord>,
    robot_rx: Vec<u8>,
    sensor_rx: Vec<u8>,
    console_rx: Vec<u8>,
    frame: Option<Vec<u8>>,
    robot_tx: Option<Vec<u8>>,
    console_tx: Option<Vec<u8>>,
    /// Aims recorded after this poll or cycle (`Aim` records: the HIL's emulated assistant).
    aims: Vec<[f32; 3]>,
    /// The previous group's aims, applied before this group runs.
    aims_before: Vec<[f32; 3]>,
}

impl CycleInputs {
    /// Ends this group: returns it and starts the next, which applies its aims first.
    fn close(&mut self) -> CycleInputs {
        let mut done = std::mem::take(self);
        self.aims_before = std::mem::take(&mut done.aims);
        done
    }
}

fn bad(m: impl Into<String>) -> Failure {
    Failure::BadInput(m.into())
}

fn first_difference(a: &[u8], b: &[u8]) -> Option<usize> {
    (0..a.len().max(b.len())).find(|&i| a.get(i) != b.get(i))
}

/// Replays `args.file`.
pub fn replay(args: &ReplayArgs) -> Result<ReplayReport, Failure> {
    let path = &args.file;
    let mut reader = RecordReader::open(path).map_err(|e| bad(e.to_string()))?;
    if reader.header().role != Role::Controller {
        return Err(bad(format!(
            "{}: written by {:?}, not by autoscope-rt --record",
            path.display(),
            reader.header().role
        )));
    }
    let next = |reader: &mut RecordReader<std::fs::File>| -> Result<Option<Record>, Failure> {
        let r = reader
            .next_record()
            .map_err(|e| bad(format!("{}: {e}", path.display())))?;
        if let Some(Damage::Corrupt { offset, bytes }) = reader
            .damage()
            .iter()
            .find(|d| matches!(d, Damage::Corrupt { .. }))
        {
            return Err(Failure::Found(format!(
                "{}: {bytes} corrupt bytes at offset {offset}: the cycles after them cannot be \
                 replayed in order",
                path.display()
            )));
        }
        Ok(r)
    };

    // Preamble: configuration, its base directory, the seed.
    let (mut config_text, mut base, mut seed) = (None, None, None);
    let mut pending = None;
    while let Some(r) = next(&mut reader)? {
        match r.kind() {
            Some(RecordKind::Config) => {
                config_text = Some(
                    String::from_utf8(r.payload)
                        .map_err(|_| bad("the configuration record is not UTF-8"))?,
                )
            }
            Some(RecordKind::Note) => {
                if let Some(b) = String::from_utf8_lossy(&r.payload).strip_prefix(CONFIG_BASE_NOTE)
                {
                    base = Some(PathBuf::from(b));
                }
            }
            Some(RecordKind::Seed) => {
                let b: [u8; 8] = r
                    .payload
                    .as_slice()
                    .try_into()
                    .map_err(|_| bad("the seed record is not 8 bytes"))?;
                seed = Some(u64::from_le_bytes(b));
            }
            _ => {
                pending = Some(r);
                break;
            }
        }
    }
    let text = config_text.ok_or_else(|| bad("the recording has no configuration record"))?;
    let seed = seed.ok_or_else(|| bad("the recording has no seed record"))?;
    let base = args
        .config_base
        .clone()
        .or(base)
        .unwrap_or_else(|| PathBuf::from("."));
    let cfg = parse_rt_config(&text, &base).map_err(|e| {
        bad(format!(
            "recorded configuration (base {}): {e}",
            base.display()
        ))
    })?;
    let mem = autoscope_rt::config::controller_memory(&cfg);
    let c = cfg.controller;
    let (w, h) = (c.eye_width, c.eye_height);
    let controller = Controller::new(c, mem, Pcg32::new(seed, RNG_STREAM))
        .map_err(|e| bad(format!("recorded configuration: {e}")))?;
    let mut node = Node::new(controller);
    let mut depth = vec![0u16; w * h];
    let mut robot_buf = vec![0u8; ROBOT_TX_LEN.max(MAX_WIRE_LEN)];
    let mut console_buf = vec![0u8; CONSOLE_TX_LEN];

    let mut report = ReplayReport {
        file: path.display().to_string(),
        cycles: 0,
        frames: 0,
        robot_bytes: 0,
        console_bytes: 0,
        matches: true,
        first_mismatch: None,
        torn_tail: false,
    };
    let mut run_cycle = |inp: CycleInputs, report: &mut ReplayReport| -> Result<(), Failure> {
        // Aims recorded after the previous poll or cycle take effect before this one.
        for &target in &inp.aims_before {
            node.controller.set_fixed_target(target).map_err(|e| {
                bad(format!(
                    "an aim before cycle {} is outside the view: {e}",
                    report.cycles
                ))
            })?;
        }
        if let (Some(pr), Some(rtx)) = (inp.poll, inp.robot_tx.as_ref()) {
            let n = node.poll(
                pr.now_us,
                LinkBytes {
                    robot: &inp.robot_rx,
                    sensor: &inp.sensor_rx,
                    console: &inp.console_rx,
                },
                pr.horizon_us,
                &mut robot_buf,
            );
            report.robot_bytes += rtx.len() as u64;
            if report.matches
                && let Some(i) = first_difference(rtx, &robot_buf[..n])
            {
                report.matches = false;
                report.first_mismatch = Some(Mismatch {
                    cycle: report.cycles,
                    link: "robot (poll)",
                    recorded_len: rtx.len(),
                    replayed_len: n,
                    first_difference: i,
                });
            }
            return Ok(());
        }
        let (Some(cr), Some(rtx), Some(ctx)) = (inp.cycle, inp.robot_tx, inp.console_tx) else {
            // The writer stopped inside this cycle: nothing to compare.
            return Ok(());
        };
        node.set_timing(CycleTiming {
            cycle_us: cr.cycle_us,
            deadline_misses: cr.deadline_misses,
            frames_dropped: cr.frames_dropped,
        });
        let mut frame = None;
        let mut header = None;
        if let Some(f) = &inp.frame {
            let hdr = FrameHeader::from_bytes(f.get(..FrameHeader::LEN).unwrap_or(&[]))
                .map_err(|e| bad(format!("cycle {}: frame header: {e}", cr.cycle)))?;
            header = Some(hdr);
            let pixels = &f[FrameHeader::LEN..];
            frame = frame_views(&hdr, pixels, &mut depth, w, h, cr.frame_us.unwrap_or(0));
        }
        if header.is_some() {
            report.frames += 1;
        }
        let out = node.cycle(
            cr.now_us,
            frame,
            LinkBytes {
                robot: &inp.robot_rx,
                sensor: &inp.sensor_rx,
                console: &inp.console_rx,
            },
            cr.horizon_us,
            &mut robot_buf,
            &mut console_buf,
        );
        report.cycles += 1;
        report.robot_bytes += rtx.len() as u64;
        report.console_bytes += ctx.len() as u64;
        for (link, recorded, replayed) in [
            ("robot", &rtx[..], &robot_buf[..out.robot_len]),
            ("console", &ctx[..], &console_buf[..out.console_len]),
        ] {
            if report.matches
                && let Some(i) = first_difference(recorded, replayed)
            {
                report.matches = false;
                report.first_mismatch = Some(Mismatch {
                    cycle: cr.cycle,
                    link,
                    recorded_len: recorded.len(),
                    replayed_len: replayed.len(),
                    first_difference: i,
                });
            }
        }
        Ok(())
    };

    let mut cur = CycleInputs::default();
    let mut record = pending;
    while let Some(r) = record.take() {
        match r.kind() {
            Some(RecordKind::Cycle) => {
                let cr = CycleRecord::from_bytes(&r.payload).ok_or_else(|| {
                    bad(format!("cycle record at offset {} is malformed", r.offset))
                })?;
                run_cycle(cur.close(), &mut report)?;
                cur.cycle = Some(cr);
            }
            Some(RecordKind::Poll) => {
                let pr = PollRecord::from_bytes(&r.payload).ok_or_else(|| {
                    bad(format!("poll record at offset {} is malformed", r.offset))
                })?;
                run_cycle(cur.close(), &mut report)?;
                cur.poll = Some(pr);
            }
            Some(RecordKind::RobotRx) => cur.robot_rx.extend_from_slice(&r.payload),
            Some(RecordKind::SensorRx) => cur.sensor_rx.extend_from_slice(&r.payload),
            Some(RecordKind::ConsoleRx) => cur.console_rx.extend_from_slice(&r.payload),
            Some(RecordKind::Frame) => cur.frame = Some(r.payload),
            Some(RecordKind::RobotTx) => cur.robot_tx = Some(r.payload),
            Some(RecordKind::ConsoleTx) => cur.console_tx = Some(r.payload),
            Some(RecordKind::Aim) => {
                let target = crate::record::parse_aim(&r.payload).ok_or_else(|| {
                    bad(format!("aim record at offset {} is malformed", r.offset))
                })?;
                cur.aims.push(target);
            }
            _ => {}
        }
        record = next(&mut reader)?;
    }
    run_cycle(cur, &mut report)?;
    report.torn_tail = reader
        .damage()
        .iter()
        .any(|d| matches!(d, Damage::TornTail { .. }));
    Ok(report)
}

/// `autoscope replay`: prints the report; exit code 1 on a mismatch.
pub fn run(args: ReplayArgs) -> Result<(), Failure> {
    let r = replay(&args)?;
    if args.json {
        println!(
            "{}",
            serde_json::to_string(&r).map_err(|e| Failure::Found(e.to_string()))?
        );
    } else {
        println!(
            "{}: {} cycles ({} with a frame), {} robot and {} console bytes: {}{}",
            r.file,
            r.cycles,
            r.frames,
            r.robot_bytes,
            r.console_bytes,
            if r.matches {
                "outputs match bit for bit".to_string()
            } else {
                format!("MISMATCH {:?}", r.first_mismatch)
            },
            if r.torn_tail {
                " (the recording ends in a torn record; the cycles before it were replayed)"
            } else {
                ""
            }
        );
    }
    if r.matches {
        Ok(())
    } else {
        Err(Failure::Found(format!(
            "replay differs from the recording: {:?}",
            r.first_mismatch
        )))
    }
}
