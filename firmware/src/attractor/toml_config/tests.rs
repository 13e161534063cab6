//! The potential file's parser tests: valid files, and each malformed key's error.

use super::*;

const GOOD: &str = "[[well]]\ncenter = [480.0, 540, 48.5]\ndepth = 1.0\nwidth = [240.0, 270.0, 24.0]\n\n[[well]]\ncenter = [100.0, 200.0, 30.0]\ndepth = 0.25\nwidth = [50.0, 60.0, 5.0]\n";

#[test]
fn parses_good_file() {
    let w = parse_potential_toml::<4>(GOOD).unwrap();
    assert_eq!(w.len(), 2);
    assert_eq!(w[0].center, [480.0, 540.0, 48.5]);
    assert_eq!(w[1].depth, 0.25);
    assert_eq!(w[1].width, [50.0, 60.0, 5.0]);
    let p = load_potential::<4>(GOOD).unwrap();
    assert_eq!(p.len(), 2);
}

#[test]
fn round_trip_is_exact() {
    let wells = [
        Well {
            center: [480.123_46, -3.0e-3, 48.0],
            depth: 1.0,
            width: [240.0, 0.1, 1.0e5],
        },
        Well {
            center: [1.0e5, 7.0, 0.0],
            depth: 1.0e-6,
            width: [3.333_333_3, 2.0, 16.5],
        },
    ];
    let text = write_potential_toml(&wells);
    let back = parse_potential_toml::<8>(&text).unwrap();
    assert_eq!(back.as_slice(), &wells);
    let e = ExplorerParams {
        dt: 1.0,
        steps_per_frame: 8,
        sigma: [3.25, 3.0, 0.4],
        max_step: 24.0,
        margin: 0.1,
    };
    let text = write_potential_file(&wells, Some(&e), None);
    let back = parse_potential_file::<8>(&text).unwrap();
    assert_eq!(back.wells.as_slice(), &wells);
    assert_eq!(back.explorer, Some(e));
    assert_eq!(back.habituation, None);
    let h = HabituationConfig {
        fatigue_s: 1.5,
        recover_s: 8.25,
        good_activity: 0.6,
        max_fatigue: 0.9,
        unexpected_depth: 0.25,
        lead_s: 0.75,
        expected_depth: 1.0,
        next: {
            let mut n = [[0.0; MAX_WELLS]; MAX_WELLS];
            n[0][1] = 1.0;
            n[1][0] = 0.75;
            n[1][1] = 0.125;
            n
        },
    };
    let text = write_potential_file(&wells, Some(&e), Some(&h));
    let back = parse_potential_file::<8>(&text).unwrap();
    assert_eq!(back.explorer, Some(e));
    assert_eq!(back.habituation, Some(h));
}

#[test]
fn habituation_errors_name_the_key() {
    let well = "[[well]]\ncenter = [1.0, 2.0, 3.0]\ndepth = 1.0\nwidth = [1.0, 1.0, 1.0]\n";
    let ok = "fatigue_s = 1.5\nrecover_s = 8\ngood_activity = 0.6\nmax_fatigue = 0.9\n\
              unexpected_depth = 0.3\nnext = [[0]]";
    let parse =
        |body: &str| parse_potential_file::<2>(&std::format!("[habituation]\n{body}\n{well}"));
    assert_eq!(parse(ok).unwrap().habituation.unwrap().recover_s, 8.0);
    let ex = |body: &str| parse(body).unwrap_err().to_string();
    // The lead is optional (files older than it have none) and range-checked.
    assert_eq!(parse(ok).unwrap().habituation.unwrap().lead_s, 0.0);
    let led = std::format!("{ok}\nlead_s = 0.5");
    assert_eq!(parse(&led).unwrap().habituation.unwrap().lead_s, 0.5);
    assert!(ex(&std::format!("{ok}\nlead_s = 20")).contains("habituation.lead_s"));
    assert!(ex(&ok.replace("recover_s = 8\n", "")).contains("missing key `recover_s`"));
    assert!(ex(&std::format!("{ok}\nrate = 3")).contains("unknown key `rate`"));
    assert!(
        ex(&ok.replace("good_activity = 0.6", "good_activity = 0"))
            .contains("habituation.good_activity = 0")
    );
    assert!(
        ex(&ok.replace("max_fatigue = 0.9", "max_fatigue = 1.0"))
            .contains("habituation.max_fatigue")
    );
    assert!(ex(&ok.replace("fatigue_s = 1.5", "fatigue_s = \"x\"")).contains("fatigue_s"));
    assert!(ex(&ok.replace("[[0]]", "[[0], [1]]")).contains("expected 1 rows"));
    assert!(ex(&ok.replace("[[0]]", "[[0, 1]]")).contains("next[0]: expected 1 numbers"));
    assert!(ex(&ok.replace("[[0]]", "[[2]]")).contains("habituation.next = 2"));
    assert!(ex(&ok.replace("\nnext = [[0]]", "")).contains("missing key `next`"));
}

#[test]
fn explorer_errors_name_the_key() {
    let well = "[[well]]\ncenter = [1.0, 2.0, 3.0]\ndepth = 1.0\nwidth = [1.0, 1.0, 1.0]\n";
    let ex = |body: &str| {
        parse_potential_file::<2>(&std::format!("[explorer]\n{body}\n{well}"))
            .unwrap_err()
            .to_string()
    };
    let ok = "dt = 1.0\nsteps_per_frame = 8\nsigma = [3.0, 3.0, 0.4]\nmax_step = 24.0";
    assert!(parse_potential_file::<2>(&std::format!("[explorer]\n{ok}\n{well}")).is_ok());
    assert!(ex(&ok.replace("dt = 1.0\n", "")).contains("missing key `dt`"));
    assert!(ex(&std::format!("{ok}\nseed = 3")).contains("unknown key `seed`"));
    assert!(
        ex(&ok.replace("steps_per_frame = 8", "steps_per_frame = 0")).contains("steps_per_frame")
    );
    assert!(
        ex(&ok.replace("sigma = [3.0, 3.0, 0.4]", "sigma = [3.0, 300.0, 0.4]")).contains("sigma")
    );
    assert!(ex(&ok.replace("sigma = [3.0, 3.0, 0.4]", "sigma = 3")).contains("sigma"));
}

fn err(text: &str) -> String {
    parse_potential_toml::<2>(text).unwrap_err().to_string()
}

#[test]
fn errors_name_the_well_and_key() {
    let missing = "[[well]]\ncenter = [1.0, 2.0, 3.0]\ndepth = 1.0\nwidth = [1.0, 1.0, 1.0]\n[[well]]\ncenter = [1.0, 2.0, 3.0]\ndepth = 1.0\n";
    assert_eq!(err(missing), "well[1]: missing key `width`");
    let short = "[[well]]\ncenter = [1.0, 2.0]\ndepth = 1.0\nwidth = [1.0, 1.0, 1.0]\n";
    assert_eq!(
        err(short),
        "well[0].center: expected an array of 3 numbers, found an array of 2 elements"
    );
    let text_depth =
        "[[well]]\ncenter = [1.0, 2.0, 3.0]\ndepth = \"deep\"\nwidth = [1.0, 1.0, 1.0]\n";
    assert_eq!(
        err(text_depth),
        "well[0].depth: expected a number, found a string"
    );
    let extra =
        "[[well]]\ncenter = [1.0, 2.0, 3.0]\ndepth = 1.0\nwidth = [1.0, 1.0, 1.0]\nweight = 2\n";
    assert!(err(extra).contains("well[0]: unknown key `weight`"));
    let narrow = "[[well]]\ncenter = [1.0, 2.0, 3.0]\ndepth = 1.0\nwidth = [1.0, 0.01, 1.0]\n";
    assert_eq!(
        err(narrow),
        "well[0].width[1] = 0.01 is outside the allowed range [0.1, 100000]"
    );
    let nan = "[[well]]\ncenter = [nan, 2.0, 3.0]\ndepth = 1.0\nwidth = [1.0, 1.0, 1.0]\n";
    assert!(err(nan).starts_with("well[0].center[0] = NaN"));
    assert!(err("[[well]\n").contains("line 1"));
    assert_eq!(err(""), "potential file has no [[well]] table");
    assert!(err("wells = 3\n").contains("unknown top-level key `wells`"));
    assert_eq!(
        err("well = 3\n"),
        "`well` must be an array of tables ([[well]])"
    );
    let three =
        "[[well]]\ncenter = [1.0, 2.0, 3.0]\ndepth = 1.0\nwidth = [1.0, 1.0, 1.0]\n".repeat(3);
    assert_eq!(
        err(&three),
        "potential file has 3 wells, the firmware holds at most 2"
    );
}
