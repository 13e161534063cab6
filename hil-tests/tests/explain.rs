//! `autoscope explain` on a recorded HIL run with faults: every stop the faults force is
//! explained by the check that made it, at the time the fault began (not by a later symptom,
//! and not by a neighbouring fault).

use autoscope_hil::controller::for_scenario_recorded;
use autoscope_hil::scenario::{self, ControllerKind, ScenarioConfig};
use autoscope_hil::surgeon::ScenarioKind;
use autoscope_host::explain::{Entry, entries_of, explain};
use autoscope_protocol::decision::Verdict;

#[test]
fn explain_names_the_check_behind_every_stop_a_fault_forced() {
    let dir = tempfile::tempdir().expect("tempdir");
    let path = dir.path().join("faults.aslog");
    let mut cfg = ScenarioConfig::new(ScenarioKind::Procedure, 4)
        .with_faults("outage=300@1.5,freeze=400@4,jump@6,estop@8")
        .expect("faults");
    cfg.seconds = 9.5;
    cfg.controller = ControllerKind::Teach;
    let mut controller = for_scenario_recorded(&cfg, Some(&path), false).expect("recording");
    let out = scenario::run(&cfg, controller.as_mut(), None).expect("run");

    let entries = entries_of(&path).expect("decision records");
    let decisions = entries
        .iter()
        .filter(|e| matches!(e, Entry::Decision(_)))
        .count();
    assert_eq!(decisions as u32, out.metrics.frames, "one decision per cycle");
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
            "jump" => (
                &[Verdict::TrackLost, Verdict::TipInconsistent],
                "",
                0.10,
            ),
            other => panic!("unexpected fault {other}"),
        };
        let stop = lines
            .iter()
            .find(|l| l.command == "STOP" && l.time_s >= e.at_s - 1e-3)
            .unwrap_or_else(|| panic!("no STOP after {} at {} s:\n{}", e.cause, e.at_s, text.join("\n")));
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
