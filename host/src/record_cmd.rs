//! `autoscope record`: check, repair and print recordings (see docs/recording.md).

use std::io::Write;
use std::path::{Path, PathBuf};

use autoscope_protocol::{FrameDecoder, MAX_ENCODED_LEN, Message};
use clap::{Args, Subcommand};

use crate::Failure;
use crate::record::{
    Damage, Record, RecordError, RecordKind, RecordReader, RecordWriter, Role, recover,
};

/// Arguments of `autoscope record`.
#[derive(Args, Debug)]
#[command(
    after_help = "Examples:\n  autoscope record check session.aslog --truncate\n  \
                        autoscope record dump session.aslog --json | head"
)]
pub struct RecordArgs {
    #[command(subcommand)]
    command: RecordCommand,
}

#[derive(Subcommand, Debug)]
enum RecordCommand {
    /// Verify a recording: count its records, report a torn tail or corrupt regions.
    ///
    /// Exit code 0: intact (or its torn tail was truncated with --truncate); 1: damaged.
    Check {
        /// The recording.
        file: PathBuf,
        /// Cut a torn tail off the file in place.
        #[arg(long)]
        truncate: bool,
    },
    /// Print every record; wire frames in link records are decoded.
    Dump {
        /// The recording.
        file: PathBuf,
        /// One JSON object per line.
        #[arg(long)]
        json: bool,
    },
    /// Test helper: append deterministic records in a loop, printing each index once its
    /// write returned (used by the crash tests, killed with SIGKILL).
    #[command(hide = true)]
    Torture {
        /// The recording (appended to, after recovery).
        file: PathBuf,
        /// Seed of the payloads.
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// Write each record in this many pieces (so a kill can tear one).
        #[arg(long, default_value_t = 1)]
        split: usize,
        /// Stop after this record index.
        #[arg(long, default_value_t = 1_000_000)]
        max: u64,
    },
}

fn record_failure(path: &Path, e: RecordError) -> Failure {
    match e {
        RecordError::Io { error, .. } if error.kind() != std::io::ErrorKind::NotFound => {
            Failure::Device(format!("{}: {error}", path.display()))
        }
        RecordError::Io { error, .. } => Failure::BadInput(format!("{}: {error}", path.display())),
        e => Failure::BadInput(format!("{}: {e}", path.display())),
    }
}

/// The deterministic payload of record `index` in a torture run: the index (u64 LE) then
/// pseudo-random bytes (0..3000 of them).
pub fn torture_payload(seed: u64, index: u64) -> Vec<u8> {
    use rand_core::RngCore;
    let mut rng = crate::seeded_rng(seed ^ index.wrapping_mul(0x9E37_79B9_7F4A_7C15));
    let len = rng.next_u64() % 3000;
    let mut out = index.to_le_bytes().to_vec();
    out.extend((0..len).map(|_| rng.next_u32() as u8));
    out
}

/// Runs `autoscope record`.
pub fn run(args: RecordArgs) -> Result<(), Failure> {
    match args.command {
        RecordCommand::Check { file, truncate } => check(&file, truncate),
        RecordCommand::Dump { file, json } => dump(&file, json),
        RecordCommand::Torture {
            file,
            seed,
            split,
            max,
        } => torture(&file, seed, split, max),
    }
}

fn check(file: &Path, truncate: bool) -> Result<(), Failure> {
    let rec = recover(file, truncate).map_err(|e| record_failure(file, e))?;
    println!("{}: {} complete records", file.display(), rec.records);
    for d in &rec.damage {
        match d {
            Damage::TornTail { .. } if rec.truncated => println!("{}: {d}", file.display()),
            Damage::TornTail { offset, bytes } => println!(
                "{}: torn record of {bytes} bytes at offset {offset} (run with --truncate to cut it off)",
                file.display()
            ),
            Damage::Corrupt { .. } => println!("{}: {d}", file.display()),
        }
    }
    let unrepaired = rec
        .damage
        .iter()
        .filter(|d| !(rec.truncated && matches!(d, Damage::TornTail { .. })))
        .count();
    if unrepaired > 0 {
        return Err(Failure::Found(format!(
            "{}: {unrepaired} damaged region(s)",
            file.display()
        )));
    }
    Ok(())
}

/// Decodes the wire frames in a link record's bytes into short descriptions.
fn describe_frames(decoder: &mut FrameDecoder<MAX_ENCODED_LEN>, bytes: &[u8]) -> Vec<String> {
    let mut out = Vec::new();
    decoder.for_each_frame(bytes, |r| {
        out.push(match r {
            Ok(frame) => match Message::parse(&frame) {
                Ok(m) => format!("seq={} {m:?}", frame.seq),
                Err(e) => format!("seq={} unparsable: {e}", frame.seq),
            },
            Err(error) => format!("bad frame: {error}"),
        })
    });
    out
}

fn dump(file: &Path, json: bool) -> Result<(), Failure> {
    let mut reader = RecordReader::open(file).map_err(|e| record_failure(file, e))?;
    let mut decoders: Vec<FrameDecoder<MAX_ENCODED_LEN>> =
        (0..256).map(|_| FrameDecoder::new()).collect();
    let stdout = std::io::stdout();
    let mut out = stdout.lock();
    let h = *reader.header();
    if !json {
        let _ = writeln!(
            out,
            "# format {} written by {:?}, created {} us after the Unix epoch",
            h.version, h.role, h.created_unix_us
        );
    }
    while let Some(r) = reader
        .next_record()
        .map_err(|e| Failure::Device(format!("{}: {e}", file.display())))?
    {
        let frames = match r.kind() {
            Some(
                RecordKind::ConsoleRx
                | RecordKind::ConsoleTx
                | RecordKind::RobotRx
                | RecordKind::RobotTx
                | RecordKind::SensorRx
                | RecordKind::StreamRx,
            ) => describe_frames(&mut decoders[r.kind as usize], &r.payload),
            _ => Vec::new(),
        };
        let line = if json {
            record_json(&r, &frames).to_string()
        } else {
            record_text(&r, &frames)
        };
        if writeln!(out, "{line}").is_err() {
            return Ok(()); // stdout closed (e.g. piped into head)
        }
    }
    for d in reader.damage() {
        eprintln!("{}: {d}", file.display());
    }
    Ok(())
}

fn label(r: &Record) -> String {
    r.kind()
        .map_or_else(|| format!("kind-{:#04x}", r.kind), |k| k.name().to_string())
}

fn record_text(r: &Record, frames: &[String]) -> String {
    let mut s = format!(
        "{:>10} {}.{:06} {} {} bytes",
        r.offset,
        r.time_us / 1_000_000,
        r.time_us % 1_000_000,
        label(r),
        r.payload.len()
    );
    match r.kind() {
        Some(RecordKind::Note | RecordKind::Config) => {
            s.push_str(": ");
            s.push_str(&String::from_utf8_lossy(&r.payload));
        }
        Some(RecordKind::Link) if r.payload.len() >= 2 => {
            s.push_str(&format!(
                ": link {:#04x} {} {}",
                r.payload[0],
                if r.payload[1] != 0 { "up" } else { "down" },
                String::from_utf8_lossy(&r.payload[2..])
            ));
        }
        _ => {}
    }
    for f in frames {
        s.push_str("\n           ");
        s.push_str(f);
    }
    s
}

fn record_json(r: &Record, frames: &[String]) -> serde_json::Value {
    let mut v = serde_json::json!({
        "offset": r.offset,
        "kind": label(r),
        "time_us": r.time_us,
        "len": r.payload.len(),
    });
    if matches!(r.kind(), Some(RecordKind::Note | RecordKind::Config)) {
        v["text"] = String::from_utf8_lossy(&r.payload).into();
    }
    if !frames.is_empty() {
        v["frames"] = frames.into();
    }
    v
}

fn torture(file: &Path, seed: u64, split: usize, max: u64) -> Result<(), Failure> {
    let (mut w, rec) =
        RecordWriter::append(file, Role::Test).map_err(|e| record_failure(file, e))?;
    for d in &rec.damage {
        eprintln!("{}: {d}", file.display());
    }
    w.set_split_writes(split, std::time::Duration::from_micros(200));
    let mut next = rec.records;
    let stdout = std::io::stdout();
    while next <= max {
        let payload = torture_payload(seed, next);
        w.write_at(RecordKind::Note as u8, next, &payload)
            .map_err(|e| record_failure(file, e))?;
        let mut out = stdout.lock();
        let _ = writeln!(out, "{next}");
        let _ = out.flush();
        next += 1;
    }
    Ok(())
}
