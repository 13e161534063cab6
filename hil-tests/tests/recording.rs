//! `autoscope-hil run --record`: a HIL run written in `autoscope-rt --record`'s format replays
//! bit for bit with `autoscope replay`, and `autoscope export-views` reads from it the same
//! views the run measured (the recorded surgeries a potential is learned from).

use std::path::Path;

use autoscope_hil::controller::for_scenario_recorded;
use autoscope_hil::scenario::{self, ControllerKind, RunOutput, ScenarioConfig};
use autoscope_hil::study::views_of;
use autoscope_hil::surgeon::ScenarioKind;
use autoscope_host::export_views::{self, ExportViewsArgs, views_of_recording};
use autoscope_host::record::{RecordKind, RecordReader};
use autoscope_host::replay::{ReplayArgs, replay};

fn recorded_run(cfg: &ScenarioConfig, path: &Path) -> RunOutput {
    let mut c = for_scenario_recorded(cfg, Some(path), false).expect("controller and recording");
    scenario::run(cfg, c.as_mut(), None).expect("run")
}

fn replays_bit_for_bit(path: &Path) -> autoscope_host::replay::ReplayReport {
    replay(&ReplayArgs {
        file: path.to_path_buf(),
        config_base: None,
        json: false,
    })
    .expect("a controller recording")
}

#[test]
fn an_assistant_session_replays_bit_for_bit_and_exports_the_views_it_measured() {
    let dir = tempfile::tempdir().expect("tempdir");
    let path = dir.path().join("assistant.aslog");
    let mut cfg = ScenarioConfig::new(ScenarioKind::Procedure, 3);
    // Long enough for the first phase change (surgeon-a's first phase lasts 20 s +- 20 %).
    cfg.seconds = 26.0;
    cfg.controller = ControllerKind::Assistant;
    let out = recorded_run(&cfg, &path);

    // The assistant re-aimed the view after a phase change: the aims are in the recording,
    // and replay must apply them where they were made to reproduce the commands.
    let mut reader = RecordReader::open(&path).expect("open");
    let mut aims = 0;
    while let Some(r) = reader.next_record().expect("read") {
        aims += usize::from(r.kind() == Some(RecordKind::Aim));
    }
    assert!(
        aims >= 2,
        "{aims} aims: the first phase and at least one change"
    );

    let report = replays_bit_for_bit(&path);
    assert!(report.matches, "{report:?}");
    assert_eq!(report.cycles, out.metrics.frames);
    assert!(report.robot_bytes > 0 && report.console_bytes > 0);

    // export-views reads exactly the views the run's trace holds.
    let (rows, summary) = views_of_recording(&path).expect("views");
    let traced = views_of(&out.trace);
    assert!(traced.len() > 300, "{} views", traced.len());
    assert_eq!(rows, traced);
    assert_eq!(summary.telemetry, u64::from(out.metrics.telemetry_frames));
    assert_eq!(summary.damaged_bytes, 0);

    // The command writes the CSV fit-potential reads, every view with its activity.
    let csv = dir.path().join("views.csv");
    let args = ExportViewsArgs {
        files: vec![path.clone(), path.clone()],
        out: csv.clone(),
        json: true,
    };
    export_views::run(&args).expect("export");
    let text = std::fs::read_to_string(&csv).expect("csv");
    assert!(text.starts_with("t,x,y,d,activity\n"));
    let parsed = autoscope_host::fit_potential::parse_views(&text).expect("fit-potential reads it");
    assert_eq!(parsed.len(), 2 * rows.len());
    assert!(parsed.iter().all(|(_, a)| a.is_some()));

    // Not a recording, or no telemetry in it: a clear error, nothing written.
    let junk = dir.path().join("junk.aslog");
    std::fs::write(&junk, b"not a recording").expect("write");
    let err = views_of_recording(&junk).expect_err("refused");
    assert_eq!(err.exit_code(), 2, "{err}");
    let bad_out = ExportViewsArgs {
        files: vec![path.clone()],
        out: dir.path().join("no-such-dir/views.csv"),
        json: false,
    };
    assert_eq!(
        export_views::run(&bad_out)
            .expect_err("refused")
            .exit_code(),
        3
    );
}

#[test]
fn an_attractor_run_carries_its_potential_and_replays_without_the_file() {
    let dir = tempfile::tempdir().expect("tempdir");
    let path = dir.path().join("attractor.aslog");
    let mut cfg = ScenarioConfig::new(ScenarioKind::Procedure, 8);
    cfg.seconds = 6.0;
    cfg.controller = ControllerKind::Attractor;
    cfg.potential = Some(include_str!("../profiles/surgeon-a.potential.toml").to_string());
    recorded_run(&cfg, &path);
    let report = replays_bit_for_bit(&path);
    assert!(report.matches, "{report:?}");

    // A recording whose inline potential has one well moved replays differently: the
    // comparison can fail, and the potential in the recording is the one that ran.
    let mut reader = RecordReader::open(&path).expect("open");
    let broken = dir.path().join("no-potential.aslog");
    let mut w = autoscope_host::record::RecordWriter::create(
        &broken,
        autoscope_host::record::Role::Controller,
    )
    .expect("create");
    while let Some(r) = reader.next_record().expect("read") {
        let mut payload = r.payload.clone();
        if r.kind() == Some(RecordKind::Config) {
            let text = String::from_utf8(payload).expect("utf-8");
            assert!(text.contains("potential_toml"), "the potential is inline");
            // The first well's x, whatever the learned file says it is.
            let at = text.find("center = [").expect("a well") + "center = [".len();
            let end = at + text[at..].find(',').expect("a centre");
            let moved = format!("{}150.0{}", &text[..at], &text[end..]);
            assert_ne!(moved, text);
            payload = moved.into_bytes();
        }
        w.write_at(r.kind, r.time_us, &payload).expect("write");
    }
    drop(w);
    assert!(!replays_bit_for_bit(&broken).matches);
}

#[test]
fn a_faulty_run_replays_bit_for_bit() {
    let dir = tempfile::tempdir().expect("tempdir");
    let path = dir.path().join("faults.aslog");
    let mut cfg = ScenarioConfig::new(ScenarioKind::Procedure, 2)
        .with_faults("corrupt=0.002,outage=300@2,estop@3.5,freeze=400@1.5")
        .expect("faults");
    cfg.seconds = 5.0;
    cfg.controller = ControllerKind::Teach;
    let out = recorded_run(&cfg, &path);
    assert!(out.metrics.bytes_corrupted > 0, "{:#?}", out.metrics);
    let report = replays_bit_for_bit(&path);
    assert!(report.matches, "{report:?}");
}

#[test]
fn a_lensed_run_is_refused_with_a_reason() {
    let mut cfg = ScenarioConfig::new(ScenarioKind::TwoTools, 1);
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/calib/test-distorted.yml");
    let cal = autoscope_firmware::calib::StereoCalibration::load(Path::new(path), None)
        .expect("calibration");
    cfg.camera = autoscope_hil::lens::calibrated(&cfg.camera, cal).expect("lens");
    let dir = tempfile::tempdir().expect("tempdir");
    let err = for_scenario_recorded(&cfg, Some(&dir.path().join("x.aslog")), false)
        .err()
        .expect("refused");
    assert!(
        matches!(&err, autoscope_hil::HilError::Invalid { key, .. } if key.contains("--calibration")),
        "{err}"
    );
    // An existing recording is never overwritten without being asked to.
    let existing = dir.path().join("kept.aslog");
    std::fs::write(&existing, b"an earlier session").expect("write");
    let plain = ScenarioConfig::new(ScenarioKind::TwoTools, 1);
    let err = for_scenario_recorded(&plain, Some(&existing), false)
        .err()
        .expect("refused");
    assert!(
        matches!(&err, autoscope_hil::HilError::Invalid { key, expected, .. }
            if key == "--record" && expected.contains("--force")),
        "{err}"
    );
    assert_eq!(
        std::fs::read(&existing).expect("read"),
        b"an earlier session"
    );
    assert!(for_scenario_recorded(&plain, Some(&existing), true).is_ok());
}
