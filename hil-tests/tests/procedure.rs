//! Problem II in closed loop: the procedure scenario's surgeon wants each phase's own view and
//! tells nobody. The emulated assistant, who knows, keeps the hidden discomfort low; teach by
//! showing and the fixed centre cannot; the attractor on the potential learned from the
//! assistant's sessions adapts. Every controller stays safe and tracks.

use autoscope_hil::controller::for_scenario;
use autoscope_hil::scenario::{self, ControllerKind, Metrics, RunOutput, ScenarioConfig, check};
use autoscope_hil::surgeon::ScenarioKind;

/// The potential `autoscope-hil learn --profile surgeon-a --seeds 1..10 --seconds 100` wrote.
const LEARNED: &str = include_str!("../profiles/surgeon-a.potential.toml");

fn run(kind: ControllerKind, seed: u64, seconds: f64, potential: Option<&str>) -> RunOutput {
    let mut cfg = ScenarioConfig::new(ScenarioKind::Procedure, seed);
    cfg.seconds = seconds;
    cfg.controller = kind;
    cfg.potential = potential.map(str::to_string);
    let mut c = for_scenario(&cfg).expect("controller configuration");
    scenario::run(&cfg, c.as_mut(), None).expect("run")
}

/// Safe, in view, and tracked: the statistics mode's 320 x 240 eye shows the marker at half
/// the size of the other scenarios', and its tracking is held to 97 % (docs/hil.md), not 99.
fn assert_safe(m: &Metrics) {
    let missed: Vec<String> = check(ScenarioKind::Procedure, m, 2000.0)
        .into_iter()
        .filter(|f| !f.starts_with("tip_tracked_pct") && !f.starts_with("tip_precision_pct"))
        .collect();
    assert!(missed.is_empty(), "{}: {missed:?}\n{m:#?}", m.controller);
    assert_eq!((m.unsafe_commands, m.limit_violations), (0, 0), "{m:#?}");
    assert!(m.tip_in_view_pct >= 95.0, "{m:#?}");
    assert!(m.tip_tracked_pct.is_some_and(|r| r >= 97.0), "{m:#?}");
    assert!(m.tip_precision_pct.is_some_and(|p| p >= 97.0), "{m:#?}");
}

#[test]
fn the_hidden_preference_is_scored_and_only_who_knows_it_meets_it() {
    let seed = 5;
    let assistant = run(ControllerKind::Assistant, seed, 30.0, None).metrics;
    let teach = run(ControllerKind::Teach, seed, 30.0, None);
    let fixed = run(ControllerKind::Fixed, seed, 30.0, None).metrics;
    for m in [&assistant, &teach.metrics, &fixed] {
        assert_safe(m);
        assert_eq!(m.profile.as_deref(), Some("surgeon-a"));
        assert!(m.phase_changes >= 1, "{m:#?}");
        assert!(m.activity_mean.is_some());
    }
    let d = |m: &Metrics| m.discomfort_mean.expect("discomfort");
    let p = |m: &Metrics| m.preferred_view_pct.expect("preferred");
    assert!(
        d(&assistant) + 0.2 < d(&teach.metrics),
        "{assistant:#?}\n{teach:#?}",
        teach = teach.metrics
    );
    assert!(d(&assistant) + 0.2 < d(&fixed));
    assert!(p(&assistant) > p(&teach.metrics) + 20.0);
    // The activity the controller computes from the posture tells the good view apart.
    assert!(assistant.activity_mean > teach.metrics.activity_mean);
    // Teach by showing holds one desired view from the arming on.
    let held: Vec<[f64; 3]> = teach
        .trace
        .iter()
        .filter(|r| r.t_us >= 1_000_000)
        .filter_map(|r| r.desired)
        .collect();
    assert!(held.len() > 500);
    assert!(held.iter().all(|d| *d == held[0]), "the taught view moved");
}

#[test]
fn the_learned_potential_adapts_where_teach_by_showing_cannot() {
    let seeds = [201, 202, 203];
    let mut diffs = Vec::new();
    for seed in seeds {
        let attractor = run(ControllerKind::Attractor, seed, 60.0, Some(LEARNED)).metrics;
        let teach = run(ControllerKind::Teach, seed, 60.0, None).metrics;
        assert_safe(&attractor);
        assert_safe(&teach);
        let (a, t) = (
            attractor.discomfort_mean.expect("discomfort"),
            teach.discomfort_mean.expect("discomfort"),
        );
        println!(
            "seed {seed}: discomfort attractor {a} teach {t}; preferred {:?} vs {:?}",
            attractor.preferred_view_pct, teach.preferred_view_pct
        );
        assert!(attractor.preferred_view_pct > teach.preferred_view_pct);
        diffs.push(a - t);
    }
    let mean = diffs.iter().sum::<f64>() / diffs.len() as f64;
    assert!(mean < -0.1, "attractor minus teach discomfort {diffs:?}");
}

#[test]
fn the_learned_memory_knows_the_phases_order_it_was_never_told() {
    use autoscope_firmware::attractor::{MAX_WELLS, toml_config::parse_potential_file};
    use autoscope_hil::profile::Profile;
    let file = parse_potential_file::<MAX_WELLS>(LEARNED).expect("the learned file");
    let memory = file.habituation.expect("a [habituation] table");
    let profile = Profile::builtin("surgeon-a").expect("built in");
    // Each phase's well: the one nearest its preferred view (the procedure's 320 x 240 eye).
    let well_of = |phase: usize| {
        let v = profile.phases[phase].view;
        let (x, y) = (v[0] * 320.0, v[1] * 240.0);
        (0..file.wells.len())
            .min_by(|&i, &j| {
                let d = |k: usize| {
                    let c = file.wells[k].center;
                    (f64::from(c[0]) - x).hypot(f64::from(c[1]) - y)
                };
                d(i).total_cmp(&d(j))
            })
            .expect("wells")
    };
    let n = profile.phases.len();
    assert_eq!(file.wells.len(), n);
    for phase in 0..n {
        let (from, to) = (well_of(phase), well_of((phase + 1) % n));
        let row = &memory.next[from][..n];
        let best = (0..n)
            .max_by(|&i, &j| row[i].total_cmp(&row[j]))
            .expect("a row");
        assert_eq!(best, to, "phase {phase}: well {from} -> {to}, next {row:?}");
        assert!(row[to] > 0.8, "{row:?}");
    }
}

#[test]
fn a_potential_the_view_cannot_hold_is_refused() {
    let mut cfg = ScenarioConfig::new(ScenarioKind::Procedure, 1);
    // The first well's x 900 px further right (a 320 px wide eye), whatever the learned
    // file says it is.
    let at = LEARNED.find("center = [").expect("a well") + "center = [".len();
    let end = at + LEARNED[at..].find(',').expect("a centre");
    let x: f64 = LEARNED[at..end].trim().parse().expect("a number");
    cfg.potential = Some(format!(
        "{}{}{}",
        &LEARNED[..at],
        x + 900.0,
        &LEARNED[end..]
    ));
    let e = cfg.check().unwrap_err().to_string();
    assert!(
        e.contains("well[0].center") && e.contains("inside the view"),
        "{e}"
    );
    // The first well 100 times deeper: too stiff for the explicit Euler step.
    let at = LEARNED.find("\ndepth = ").expect("a depth") + 1;
    let end = at + LEARNED[at..].find('\n').expect("a line");
    let depth: f64 = LEARNED[at + 8..end].trim().parse().expect("a number");
    let deep = format!(
        "{}depth = {}{}",
        &LEARNED[..at],
        depth * 100.0,
        &LEARNED[end..]
    );
    cfg.potential = Some(deep);
    let e = cfg.check().unwrap_err().to_string();
    assert!(e.contains("stably"), "{e}");
    cfg.potential = Some(LEARNED.to_string());
    assert!(cfg.check().is_ok());
    cfg.profile = None;
    assert!(cfg.check().is_err(), "a procedure without a profile");
}

/// Found on surgeon-b, seed 104, with the assistant: while closing (35 mm) the instrument comes
/// within 20 mm of the lens and its tip leaves the view at the bottom with the marker still in
/// it. The tracker had put the tip at the marker's entry end, 37 to 100 px off, and the holder
/// followed that point for 8 frames with the tip out of view (5 unsafe commands); the tip's
/// precision was 62 %. Then the tip's census window, inside a marker wider than it, matched
/// noise and the dense map the tissue behind: the disparity read 22 for a true 40, and the
/// holder moved in on it (95th percentile of the disparity error 18 px; the marker's outline
/// in both views measures it).
#[test]
fn a_tip_that_leaves_the_view_close_to_the_lens_is_not_followed() {
    let mut cfg = ScenarioConfig::new(ScenarioKind::Procedure, 104);
    cfg.seconds = 60.0;
    cfg.controller = ControllerKind::Assistant;
    cfg.profile = Some(autoscope_hil::profile::Profile::builtin("surgeon-b").expect("built in"));
    let mut c = for_scenario(&cfg).expect("controller configuration");
    let m = scenario::run(&cfg, c.as_mut(), None).expect("run").metrics;
    assert_safe(&m);
    let depth = m.tip_disparity_error_px.expect("a disparity error");
    assert!(depth.p95 <= 4.0, "{depth:?}\n{m:#?}");
}
