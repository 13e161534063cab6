//! Crash safety: a writer killed with SIGKILL at random moments loses at most the record it
//! was writing; every record whose write had returned is recovered, in order and intact.

use std::io::{BufRead, BufReader};
use std::path::Path;
use std::process::{Command, Stdio};
use std::time::Duration;

use autoscope_host::record::{Damage, RecordReader, recover};
use autoscope_host::record_cmd::torture_payload;
use autoscope_testkit::{Draw, Pcg32, seeded};

const SEED: u64 = 0xA5C0_DE00;

/// Starts a torture writer, lets it write at least `min_records` more records plus a random
/// pause, kills it with SIGKILL and returns the highest index it reported as written.
fn run_and_kill(file: &Path, split: usize, min_records: u64, rng: &mut Pcg32) -> Option<u64> {
    let mut child = Command::new(env!("CARGO_BIN_EXE_autoscope"))
        .args(["record", "torture"])
        .arg(file)
        .args(["--seed", &SEED.to_string(), "--split", &split.to_string()])
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .expect("spawn autoscope record torture");
    let stdout = child.stdout.take().unwrap();
    let mut lines = BufReader::new(stdout).lines();
    let mut last = None;
    let mut seen = 0;
    while seen < min_records {
        match lines.next() {
            Some(Ok(l)) => {
                last = Some(l.trim().parse::<u64>().unwrap());
                seen += 1;
            }
            _ => break,
        }
    }
    // A random pause: the kill lands at an arbitrary point of a write.
    std::thread::sleep(Duration::from_micros(rng.below(3000)));
    child.kill().unwrap();
    child.wait().unwrap();
    // Indices printed after our last read were written too.
    for l in lines.map_while(Result::ok) {
        if let Ok(i) = l.trim().parse::<u64>() {
            last = Some(i);
        }
    }
    last
}

fn check_file(file: &Path, acknowledged: Option<u64>) -> u64 {
    let mut reader = RecordReader::open(file).unwrap();
    let mut n = 0u64;
    while let Some(r) = reader.next_record().unwrap() {
        assert_eq!(r.payload, torture_payload(SEED, n), "record {n} corrupted");
        n += 1;
    }
    for d in reader.damage() {
        assert!(
            matches!(d, Damage::TornTail { bytes, .. } if *bytes < 3100),
            "unexpected damage {d}"
        );
    }
    if let Some(a) = acknowledged {
        assert!(
            n > a,
            "record {a} was acknowledged but only {n} were recovered"
        );
    }
    n
}

#[test]
fn killed_writer_loses_at_most_the_record_being_written() {
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("torture.aslog");
    let mut rng = seeded(SEED, 1);
    let mut total = 0;
    let mut torn = 0;
    for round in 0..8 {
        // Odd rounds tear records on purpose (each record in 3 writes).
        let split = if round % 2 == 1 { 3 } else { 1 };
        let acked = run_and_kill(&file, split, 50 + rng.below(200), &mut rng);
        let n = check_file(&file, acked);
        assert!(
            n >= total,
            "round {round}: records went from {total} to {n}"
        );
        let rec = recover(&file, false).unwrap();
        torn += rec.damage.len();
        total = n;
    }
    assert!(total >= 8 * 50);
    assert!(
        torn > 0,
        "no kill tore a record: the torn-tail path was not exercised"
    );
    // The next writer appends after recovery: the file ends intact and complete.
    let rec = recover(&file, true).unwrap();
    assert_eq!(rec.records, total);
    assert!(recover(&file, false).unwrap().damage.is_empty());
    eprintln!("{total} records over 8 kills, {torn} torn tails seen");
}
