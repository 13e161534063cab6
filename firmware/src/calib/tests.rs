use super::*;

const YAML: &str = include_str!("../../../data/calib-chessboard/stereo_calibration.yml");
const XML: &str = include_str!("../../../data/calib-chessboard/stereo_calibration.xml");

fn close(name: &str, ours: &[f64], opencv: &[f64], rel: f64) {
    // Relative to the matrix's largest element: near-zero entries of a rotation are compared
    // at the scale of the rotation.
    let scale = opencv.iter().fold(0.0f64, |m, v| m.max(v.abs()));
    for (i, (a, b)) in ours.iter().zip(opencv).enumerate() {
        assert!(
            (a - b).abs() <= rel * scale,
            "{name}[{i}]: ours {a}, OpenCV {b} (|diff| {:.3e}, allowed {:.3e})",
            (a - b).abs(),
            rel * scale
        );
    }
}

fn rows<const R: usize, const C: usize>(m: &nalgebra::SMatrix<f64, R, C>) -> Vec<f64> {
    m.transpose().iter().copied().collect()
}

#[test]
fn the_rectification_matches_opencv_stereo_rectify_on_the_shared_rig() {
    let cal = StereoCalibration::parse(YAML, None).unwrap();
    assert_eq!(cal.size, (640, 480));
    let stored = cal.stored.expect("the file has R1 R2 P1 P2");
    // The file's matrices are OpenCV 5.1's stereoRectify(ZERO_DISPARITY, alpha -1).
    let ours = cal.rectify(-1.0);
    close("R1", &rows(&ours.r1), &rows(&stored.r1), 1e-6);
    close("R2", &rows(&ours.r2), &rows(&stored.r2), 1e-6);
    close("P1", &rows(&ours.p1), &rows(&stored.p1), 1e-6);
    close("P2", &rows(&ours.p2), &rows(&stored.p2), 1e-6);
    close("Q", &rows(&ours.q), &rows(&stored.q), 1e-6);
    assert!((ours.baseline() - cal.t.norm()).abs() < 1e-9);
}

#[test]
fn xml_and_yaml_calibrations_give_the_same_rig() {
    let y = StereoCalibration::parse(YAML, None).unwrap();
    let x = StereoCalibration::parse(XML, None).unwrap();
    assert_eq!(
        (x.size, x.left, x.right, x.r, x.t),
        (y.size, y.left, y.right, y.r, y.t)
    );
    assert!(x.stored.is_none());
}

#[test]
fn rodrigues_round_trips() {
    for v in [
        Vector3::new(0.1, -0.2, 0.3),
        Vector3::new(0.0, 0.0, 0.0),
        Vector3::new(3.0, 0.1, 0.0),
    ] {
        let back = rodrigues_to_vector(&rodrigues_to_matrix(&v));
        assert!((back - v).norm() < 1e-9, "{v:?} -> {back:?}");
    }
}

#[test]
fn undistortion_inverts_distortion() {
    let cal = StereoCalibration::parse(YAML, None).unwrap();
    for (x, y) in [(0.0, 0.0), (0.3, -0.2), (-0.5, 0.4)] {
        let (u, v) = cal.left.distort(x, y);
        let (bx, by) = cal.left.undistort(u, v, &Matrix3::identity());
        // Five fixed-point iterations, as OpenCV: close, not exact, at the corners.
        assert!(
            (bx - x).abs() < 2e-3 && (by - y).abs() < 2e-3,
            "{x},{y} -> {bx},{by}"
        );
    }
}

#[test]
fn a_calibration_for_another_size_or_with_bad_matrices_is_refused_by_key() {
    let e = StereoCalibration::parse(YAML, Some((960, 1080))).unwrap_err();
    assert!(e.message.contains("640 x 480"), "{e}");
    let no_size = XML
        .replace("<image_width>640</image_width>", "")
        .replace("<image_height>480</image_height>", "");
    let e = StereoCalibration::parse(&no_size, None).unwrap_err();
    assert_eq!(e.key, "image_width", "{e}");
    assert_eq!(
        StereoCalibration::parse(&no_size, Some((640, 480)))
            .unwrap()
            .size,
        (640, 480)
    );
    let e = StereoCalibration::parse(&YAML.replace("M2:", "X2:"), None).unwrap_err();
    assert_eq!(e.key, "M2", "{e}");
    let e = StereoCalibration::parse(
        &YAML.replace("data: [ -3.3255411705262774", "data: [ 0.0"),
        None,
    );
    assert!(e.is_ok(), "a translation with a zero x is still a rig");
    let bad_r = YAML.replacen("0.99998420448833603", "1.5", 1);
    assert_eq!(StereoCalibration::parse(&bad_r, None).unwrap_err().key, "R");
}

#[test]
fn remap_tables_send_the_principal_point_near_its_raw_place() {
    let cal = StereoCalibration::parse(YAML, None).unwrap();
    let rect = cal.rectify(0.0);
    let [l, r] = cal.remap_tables(&rect);
    assert_eq!(l.len(), 640 * 480);
    assert_eq!(r.len(), 640 * 480);
    // The rectified principal point samples near the raw principal point (small rotation).
    let (cx, cy) = (
        rect.p1[(0, 2)].round() as usize,
        rect.p1[(1, 2)].round() as usize,
    );
    let e = l[cy * 640 + cx];
    let raw = (cal.left.matrix[(0, 2)], cal.left.matrix[(1, 2)]);
    assert!(
        (e.x.to_num::<f64>() - raw.0).abs() < 15.0,
        "{e:?} vs {raw:?}"
    );
    assert!(
        (e.y.to_num::<f64>() - raw.1).abs() < 15.0,
        "{e:?} vs {raw:?}"
    );
}

#[test]
fn a_squeezed_rig_is_rectified_as_its_square_self_and_keeps_its_aspect() {
    let cal = StereoCalibration::parse(YAML, None).unwrap();
    assert_eq!(cal.rectify_with_aspect(0.3, 1.0), cal.rectify(0.3));
    // The same rig seen through 2:1 pixels: half the width, half the horizontal focal length.
    let mut squeezed = cal.clone();
    squeezed.size = (320, 480);
    for c in [&mut squeezed.left, &mut squeezed.right] {
        c.matrix[(0, 0)] /= 2.0;
        c.matrix[(0, 2)] = (c.matrix[(0, 2)] + 0.5) / 2.0 - 0.5;
    }
    let square = cal.rectify(-1.0);
    let r = squeezed.rectify_with_aspect(-1.0, 2.0);
    close("R1", &rows(&r.r1), &rows(&square.r1), 1e-12);
    assert!((r.p1[(1, 1)] / r.p1[(0, 0)] - 2.0).abs() < 1e-12);
    assert!((r.p1[(0, 0)] - square.p1[(0, 0)] / 2.0).abs() < 1e-9);
    assert!((r.p1[(0, 2)] - ((square.p1[(0, 2)] + 0.5) / 2.0 - 0.5)).abs() < 1e-9);
    assert!((r.baseline() - square.baseline()).abs() < 1e-12);
    // OpenCV's own rectify would make the squeezed pixels square: twice the focal length.
    let plain = squeezed.rectify(-1.0);
    assert!((plain.p1[(0, 0)] / r.p1[(0, 0)] - 2.0).abs() < 1e-9);
}
