//! The `autoscope fit-potential` command line, exactly as other tools call it.

use std::process::Command;

fn exe() -> Command {
    Command::new(env!("CARGO_BIN_EXE_autoscope"))
}

#[test]
fn fit_potential_contract() {
    let dir = std::env::temp_dir().join(format!("autoscope-fit-cli-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    // Two clusters on a deterministic lattice: around (200, 300, 20) and (600, 700, 60).
    let mut a = String::from("t,x,y,d\n");
    let mut b = String::from("t,x,y,d\n");
    for i in 0..400 {
        let (u, v, w) = (
            (i % 20) as f64 - 9.5,
            ((i / 20) % 20) as f64 - 9.5,
            (i % 7) as f64 - 3.0,
        );
        a.push_str(&format!(
            "{},{},{},{}\n",
            i,
            200.0 + 2.0 * u,
            300.0 + 3.0 * v,
            20.0 + 0.5 * w
        ));
        b.push_str(&format!(
            "{},{},{},{}\n",
            i,
            600.0 + 3.0 * v,
            700.0 + 2.0 * u,
            60.0 + w
        ));
    }
    std::fs::write(dir.join("a.csv"), a).unwrap();
    std::fs::write(dir.join("b.csv"), b).unwrap();
    let out = dir.join("potential.toml");
    let plot = dir.join("plot.png");
    let run = Command::output(
        exe()
            .arg("fit-potential")
            .arg("--input")
            .arg(dir.join("a.csv"))
            .arg("--input")
            .arg(dir.join("b.csv"))
            .args(["--wells", "2", "--seed", "9", "--out"])
            .arg(&out)
            .arg("--plot")
            .arg(&plot),
    )
    .unwrap();
    assert!(
        run.status.success(),
        "{}",
        String::from_utf8_lossy(&run.stderr)
    );
    let summary: serde_json::Value = serde_json::from_slice(&run.stdout).unwrap();
    assert_eq!(summary["samples"], 800);
    let text = std::fs::read_to_string(&out).unwrap();
    let file =
        autoscope_firmware::attractor::toml_config::parse_potential_file::<8>(&text).unwrap();
    let wells = file.wells;
    assert_eq!(wells.len(), 2);
    assert_eq!(
        summary["bic"].as_array().map(Vec::len),
        Some(1),
        "--wells 2: one candidate"
    );
    let mut centres: Vec<[f32; 3]> = wells.iter().map(|w| w.center).collect();
    centres.sort_by(|p, q| p[0].total_cmp(&q[0]));
    for (c, want) in centres
        .iter()
        .zip([[200.0, 300.0, 20.0], [600.0, 700.0, 60.0]])
    {
        for k in 0..3 {
            assert!((c[k] - want[k]).abs() < 0.5, "{c:?} vs {want:?}");
        }
    }
    // The derived noise: the densest well's barrier 2 D / sigma^2 is the default 16, the
    // other's (equal weight, twice the disparity spread: half the density) 16 - ln 2.
    let explorer = file.explorer.expect("the [explorer] table");
    let sigma2 = f64::from(explorer.sigma[0]).powi(2);
    let mut barriers: Vec<f64> = wells
        .iter()
        .map(|w| 2.0 * f64::from(w.depth) / sigma2)
        .collect();
    barriers.sort_by(f64::total_cmp);
    assert!((barriers[1] - 16.0).abs() < 0.01, "{barriers:?}");
    assert!(
        (barriers[0] - (16.0 - 2f64.ln())).abs() < 0.1,
        "{barriers:?}"
    );
    assert!(std::fs::metadata(&plot).unwrap().len() > 0);

    // Malformed CSV: exit code 2, the file, line number and reason on stderr.
    std::fs::write(dir.join("bad.csv"), "t,x,y,d\n0,1,2,3\n1,2,zz,4\n").unwrap();
    let run = Command::output(
        exe()
            .arg("fit-potential")
            .arg("--input")
            .arg(dir.join("bad.csv"))
            .arg("--out")
            .arg(dir.join("never.toml")),
    )
    .unwrap();
    assert_eq!(run.status.code(), Some(2));
    let err = String::from_utf8_lossy(&run.stderr);
    assert!(
        err.contains("bad.csv:line 3: y = `zz` is not a number"),
        "{err}"
    );
    assert!(!dir.join("never.toml").exists());
    std::fs::remove_dir_all(&dir).ok();
}
