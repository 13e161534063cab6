//! `autoscope run-video` over recorded FHD side-by-side videos rendered by the emulator with
//! ground truth: the tips it reports, and the cycles it runs, which must be those of the same
//! frames run in process through the controller's wire protocol. Needs ffmpeg (CI installs it).

use std::path::{Path, PathBuf};

use autoscope_hil::scenario::{ControllerKind, ScenarioConfig};
use autoscope_hil::still_video::{InProcessRun, StillVideo, score_video, write_video};
use autoscope_hil::surgeon::ScenarioKind;
use autoscope_host::run_video::{CYCLES_HEADER, CyclesCsv, RunVideoArgs, load_config, run};
use autoscope_host::video::Encoding;

fn scenario(kind: ScenarioKind, seed: u64, seconds: f64) -> ScenarioConfig {
    let mut c = ScenarioConfig::new(kind, seed);
    c.seconds = seconds;
    c.controller = ControllerKind::Attractor;
    c
}

fn calib(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("calib")
        .join(name)
}

fn args(video: &Path, config: &Path, out: &Path) -> RunVideoArgs {
    RunVideoArgs {
        video: video.to_path_buf(),
        config: config.to_path_buf(),
        out: out.to_path_buf(),
        json: true,
        max_frames: None,
        no_annotate: false,
    }
}

#[test]
fn run_video_reports_the_true_tip_in_every_frame_of_a_compressed_fhd_video() {
    let dir = tempfile::tempdir().unwrap();
    let (video, truth) = (dir.path().join("sbs.mp4"), dir.path().join("truth.csv"));
    // H.264 at crf 18, as a recorder would keep it; two instruments, the one of interest
    // swapping halfway.
    let frames = write_video(
        scenario(ScenarioKind::TwoTools, 11, 5.0),
        None,
        30.0,
        &video,
        &truth,
        Encoding::H264 { crf: 18 },
    )
    .unwrap();
    assert_eq!(frames, 150);
    // The eye of the emulator's FHD camera: f b / Z from its 685.5 px and 4 mm at 50 mm.
    let config = dir.path().join("rt.toml");
    std::fs::write(
        &config,
        "[view]\neye_width = 960\neye_height = 1080\npixel_aspect = 2\nmax_disp = 144\nworking_disp = 55\n",
    )
    .unwrap();
    let out = dir.path().join("out");
    let s = run(&args(&video, &config, &out)).unwrap();
    assert_eq!(s.frames, 150);
    let cycles = std::fs::read_to_string(out.join("cycles.csv")).unwrap();
    assert_eq!(cycles.lines().next(), Some(CYCLES_HEADER));
    assert_eq!(cycles.lines().count(), 151, "one row per frame");
    assert!(out.join("annotated.mp4").metadata().unwrap().len() > 10_000);
    let score = score_video(&std::fs::read_to_string(&truth).unwrap(), &cycles, 3.0).unwrap();
    assert_eq!(score.frames_showing_a_tip, 150, "{score:?}");
    assert!(score.tip_within_pct >= 99.0, "{score:?}");
    assert!((s.tip_valid_pct - 100.0).abs() < 1e-9, "{s:?}");
    // Commands were chosen from the frames: some motion, and SET_LIMIT on arming.
    assert_eq!(s.commands.get("SET_LIMIT"), Some(&1), "{s:?}");
}

#[test]
fn run_video_cycles_equal_the_same_frames_run_in_process_through_a_lens() {
    let dir = tempfile::tempdir().unwrap();
    let (video, truth) = (dir.path().join("sbs.mkv"), dir.path().join("truth.csv"));
    let lens = calib("fhd-sbs-distorted.yml");
    let cfg = scenario(ScenarioKind::Follow, 4, 1.5);
    // Lossless: the decoded frames are the rendered ones, byte for byte.
    write_video(
        cfg.clone(),
        Some(&lens),
        30.0,
        &video,
        &truth,
        Encoding::Lossless,
    )
    .unwrap();
    let config = dir.path().join("rt.toml");
    std::fs::write(
        &config,
        format!(
            "[view]\npixel_aspect = 2\n[camera]\ncalibration = {:?}\nworking_distance_mm = 50\n",
            lens.display()
        ),
    )
    .unwrap();
    let out = dir.path().join("out");
    let mut a = args(&video, &config, &out);
    a.no_annotate = true;
    run(&a).unwrap();
    let cycles = std::fs::read_to_string(out.join("cycles.csv")).unwrap();

    // The same frames, rendered again, through the node in process.
    let rt = load_config(&config).unwrap();
    assert!(rt.calibration.is_some());
    let mut camera_cfg = cfg;
    camera_cfg.camera = autoscope_hil::camera::CameraConfig::benchmark();
    let cal = autoscope_firmware::calib::StereoCalibration::load(&lens, None).unwrap();
    camera_cfg.camera = autoscope_hil::lens::calibrated(&camera_cfg.camera, cal).unwrap();
    let mut frames = StillVideo::new(&camera_cfg, 30.0);
    let mut node = InProcessRun::new(&rt).unwrap();
    let mut expected = CyclesCsv::new(Vec::new()).unwrap();
    while let Some(f) = frames.next_frame() {
        expected
            .push(&node.step(f.index, f.t_s, &f.sbs).unwrap())
            .unwrap();
    }
    let expected = String::from_utf8(expected.finish().unwrap()).unwrap();
    assert_eq!(cycles.lines().count(), 46);
    assert_eq!(cycles, expected);
    // And the lensed frames were rectified: the tips are where the truth has them.
    let score = score_video(&std::fs::read_to_string(&truth).unwrap(), &cycles, 3.0).unwrap();
    assert!(score.tip_within_pct >= 99.0, "{score:?}");
}
