//! What a person reading a recorded run gets: `autoscope explain` names the check behind every
//! stop a fault forced, at the time the fault began (not a later symptom, not a neighbouring
//! fault), and `autoscope export-mcap` writes a file that Foxglove's reference reader of another
//! language opens with every documented channel.

use std::path::PathBuf;
use std::sync::OnceLock;

use autoscope_hil::controller::for_scenario_recorded;
use autoscope_hil::scenario::{self, ControllerKind, RunOutput, ScenarioConfig};
use autoscope_hil::surgeon::ScenarioKind;
use autoscope_host::explain::{Entry, entries_of, explain};
use autoscope_host::export_mcap::{Images, export};
use autoscope_protocol::decision::Verdict;

/// One recorded HIL run with faults, shared by the tests.
struct Recorded {
    _dir: tempfile::TempDir,
    path: PathBuf,
    out: RunOutput,
}

fn recorded() -> &'static Recorded {
    static RUN: OnceLock<Recorded> = OnceLock::new();
    RUN.get_or_init(|| {
        let dir = tempfile::tempdir().expect("tempdir");
        let path = dir.path().join("faults.aslog");
        let mut cfg = ScenarioConfig::new(ScenarioKind::Procedure, 4)
            .with_faults("outage=300@1.5,freeze=400@4,jump@6,estop@8")
            .expect("faults");
        cfg.seconds = 9.5;
        cfg.controller = ControllerKind::Teach;
        let mut controller = for_scenario_recorded(&cfg, Some(&path), false).expect("recording");
        let out = scenario::run(&cfg, controller.as_mut(), None).expect("run");
        Recorded {
            _dir: dir,
            path,
            out,
        }
    })
}

#[test]
fn explain_names_the_check_behind_every_stop_a_fault_forced() {
    let Recorded { path, out, .. } = recorded();
    let entries = entries_of(path).expect("decision records");
    let decisions = entries
        .iter()
        .filter(|e| matches!(e, Entry::Decision(_)))
        .count();
    assert_eq!(
        decisions as u32, out.metrics.frames,
        "one decision per cycle"
    );
    let lines = explain(&entries, f64::NEG_INFINITY, f64::INFINITY);
    let text: Vec<String> = lines.iter().map(|l| l.to_string()).collect();

    let events = &out.metrics.stop_events;
    assert_eq!(events.len(), 4, "{events:?}");
    for e in events {
        // The check each fault must trip, and how soon (its detection time plus two cycles).
        let (checks, text_has, within_s): (&[Verdict], &str, f64) = match e.cause {
            "estop" => (&[Verdict::EmergencyStop], "emergency stop", 0.07),
            "outage" => (&[Verdict::Fault], "robot link silent", 0.40),
            "freeze" => (&[Verdict::FrameStale], "frame stale", 0.17),
            "jump" => (&[Verdict::TrackLost, Verdict::TipInconsistent], "", 0.10),
            other => panic!("unexpected fault {other}"),
        };
        let stop = lines
            .iter()
            .find(|l| l.command == "STOP" && l.time_s >= e.at_s - 1e-3)
            .unwrap_or_else(|| {
                panic!(
                    "no STOP after {} at {} s:\n{}",
                    e.cause,
                    e.at_s,
                    text.join("\n")
                )
            });
        assert!(
            stop.time_s <= e.at_s + within_s
                && checks.contains(&stop.verdict)
                && stop.why.contains(text_has),
            "{} at {:.3} s is explained by\n  {stop}\nin\n{}",
            e.cause,
            e.at_s,
            text.join("\n")
        );
    }
}

#[test]
fn an_exported_run_opens_in_the_reference_mcap_reader_with_every_channel() {
    let Recorded { path, out, .. } = recorded();
    let dir = tempfile::tempdir().expect("tempdir");
    let mcap = dir.path().join("run.mcap");
    let summary = export(path, &mcap, Images::Every(2)).expect("export");
    let frames = u64::from(out.metrics.frames);
    assert_eq!(summary.messages["/decision"], frames);
    assert_eq!(summary.messages["/camera/left"], frames.div_ceil(2));
    let script = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../host/tests/anchors/check_mcap.py"
    );
    let run = std::process::Command::new("python3")
        .arg(script)
        .arg(&mcap)
        .args(["--cycles", &frames.to_string()])
        .output()
        .expect("python3 runs (CI installs the mcap package)");
    let stdout = String::from_utf8_lossy(&run.stdout);
    assert!(
        run.status.success(),
        "the reference reader refused the export: {}{stdout}",
        String::from_utf8_lossy(&run.stderr)
    );
    let report: serde_json::Value = serde_json::from_str(&stdout).expect("JSON summary");
    assert_eq!(report["decisions"], frames);
    assert_eq!(report["images"], frames.div_ceil(2));
    for topic in [
        "/robot/status",
        "/robot/command",
        "/robot/health",
        "/ergonomics",
        "/events",
        "/telemetry",
    ] {
        assert!(
            report["counts"][topic].as_u64() > Some(0),
            "{topic}: {report}"
        );
    }

    // Not a recording: a clear error, and no file left behind.
    let junk = dir.path().join("junk.aslog");
    std::fs::write(&junk, b"not a recording").expect("write");
    let bad = dir.path().join("bad.mcap");
    assert!(export(&junk, &bad, Images::None).is_err());
    assert!(!bad.exists() && !dir.path().join("bad.mcap.partial").exists());
}
