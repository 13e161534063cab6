#!/usr/bin/env python3
"""Autoscope's rectification against OpenCV's, from the same calibration files.

For every calibration given (the shared rig, in YAML and XML, and synthetic rigs written here
with other distortion models, rotations and sizes, in both formats):
  * R1 R2 P1 P2 from `autoscope calib-info --json --alpha A` against cv2.stereoRectify
    (CALIB_ZERO_DISPARITY, the same alpha) for A in -1, 0, 0.5, 1: largest difference relative
    to each matrix's largest element;
  * the rectified images of `autoscope rectify` against cv2.initUndistortRectifyMap (CV_32FC1)
    + cv2.remap (INTER_LINEAR, BORDER_CONSTANT): mean absolute difference in grey levels;
  * on the shared chessboard pairs, the RMS of yL - yR of the detected corners after each
    rectification (9 x 6 corners, cornerSubPix 11 x 11).
Prints one JSON object; exits 1 if a tolerance of issue 18 is missed:
1e-6 relative, <= 1 grey level on average, corner RMS within 0.1 px of OpenCV's.

  python3 rectify_anchor.py --autoscope target/release/autoscope --data data/calib-chessboard \
      --work /tmp/rect-anchor
"""
import argparse
import json
import os
import subprocess
import sys

import cv2
import numpy as np

PATTERN = (9, 6)


def read_calib(path):
    fs = cv2.FileStorage(path, cv2.FILE_STORAGE_READ)
    m = {k: fs.getNode(k).mat() for k in ["M1", "D1", "M2", "D2", "R", "T"]}
    size = (int(fs.getNode("image_width").real()), int(fs.getNode("image_height").real()))
    fs.release()
    return m, size


def write_calib(path, m, size):
    fs = cv2.FileStorage(path, cv2.FILE_STORAGE_WRITE)
    fs.write("image_width", size[0])
    fs.write("image_height", size[1])
    for k in ["M1", "D1", "M2", "D2", "R", "T"]:
        fs.write(k, m[k])
    fs.release()


def opencv_rectify(m, size, alpha):
    r1, r2, p1, p2, q, roi1, roi2 = cv2.stereoRectify(
        m["M1"], m["D1"], m["M2"], m["D2"], size, m["R"], m["T"],
        flags=cv2.CALIB_ZERO_DISPARITY, alpha=alpha)
    return {"R1": r1, "R2": r2, "P1": p1, "P2": p2}


def rel_diff(ours, ref):
    ours, ref = np.asarray(ours, float), np.asarray(ref, float)
    return float(np.max(np.abs(ours - ref)) / max(np.max(np.abs(ref)), 1e-300))


def run(cmd):
    p = subprocess.run(cmd, capture_output=True, text=True)
    if p.returncode != 0:
        sys.exit(f"{' '.join(cmd)} failed ({p.returncode}): {p.stderr}")
    return p.stdout


def opencv_remap(m, size, rect, img, eye):
    k, d = (m["M1"], m["D1"]) if eye == 0 else (m["M2"], m["D2"])
    r, p = (rect["R1"], rect["P1"]) if eye == 0 else (rect["R2"], rect["P2"])
    mx, my = cv2.initUndistortRectifyMap(k, d, r, p, size, cv2.CV_32FC1)
    return cv2.remap(img, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT)


def corners(gray):
    ok, c = cv2.findChessboardCorners(gray, PATTERN)
    if not ok:
        return None
    c = cv2.cornerSubPix(gray, c, (11, 11), (-1, -1),
                         (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 30, 0.01))
    return c.reshape(-1, 2)


def synthetic_rigs(base, size):
    """Rigs the project was not tuned on: other models, rotations, sizes."""
    rigs = []
    w, h = size
    # Rational model (8 coefficients), tangential terms, a larger rotation.
    m = {k: v.copy() for k, v in base.items()}
    m["D1"] = np.array([[-0.21, 0.05, 0.001, -0.0008, 0.01, 0.02, -0.01, 0.004]])
    m["D2"] = np.array([[-0.19, 0.04, -0.0012, 0.0005, 0.0, 0.01, 0.0, 0.002]])
    m["R"] = cv2.Rodrigues(np.array([[0.012], [-0.03], [0.008]]))[0]
    m["M2"] = m["M2"].copy()
    m["M2"][0, 0] *= 1.01
    m["M2"][1, 1] *= 1.01
    rigs.append(("rational", m, size))
    # A laparoscope-like eye of FHD side by side: 960 x 1080, 2:1 pixels, 4 mm baseline,
    # a small vertical misalignment, barrel distortion.
    e = {
        "M1": np.array([[685.5, 0, 480.3], [0, 1371.0, 541.2], [0, 0, 1.0]]),
        "M2": np.array([[686.1, 0, 478.9], [0, 1372.2, 538.0], [0, 0, 1.0]]),
        "D1": np.array([[-0.12, 0.03, 0.0, 0.0, 0.0]]),
        "D2": np.array([[-0.11, 0.025, 0.0, 0.0, 0.0]]),
        "R": cv2.Rodrigues(np.array([[0.004], [0.002], [-0.001]]))[0],
        "T": np.array([[-4.0], [0.05], [0.02]]),
    }
    rigs.append(("fhd-eye", e, (960, 1080)))
    # A vertical rig (the baseline along y).
    v = {k: vv.copy() for k, vv in base.items()}
    v["T"] = np.array([[0.05], [-3.2], [0.03]])
    rigs.append(("vertical", v, size))
    return rigs


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--autoscope", required=True)
    ap.add_argument("--data", required=True)
    ap.add_argument("--work", required=True)
    args = ap.parse_args()
    os.makedirs(args.work, exist_ok=True)
    exe = args.autoscope
    shared_yml = os.path.join(args.data, "stereo_calibration.yml")
    base, size = read_calib(shared_yml)
    calibs = [("shared-yml", shared_yml, base, size)]
    xml = os.path.join(args.work, "shared.xml")
    write_calib(xml, base, size)
    calibs.append(("shared-xml", xml, base, size))
    for name, m, sz in synthetic_rigs(base, size):
        for ext in ["yml", "xml"]:
            p = os.path.join(args.work, f"{name}.{ext}")
            write_calib(p, m, sz)
            calibs.append((f"{name}-{ext}", p, m, sz))

    pairs = sorted(f[4:] for f in os.listdir(args.data) if f.startswith("left") and f.endswith(".jpg"))
    report = {"matrices": {}, "images": {}, "corners": {}}
    failures = []
    rng = np.random.default_rng(18)
    for name, path, m, sz in calibs:
        worst = 0.0
        for alpha in [-1.0, 0.0, 0.5, 1.0]:
            ours = json.loads(run([exe, "calib-info", "--calib", path, "--alpha", str(alpha), "--json"]))
            ref = opencv_rectify(m, sz, alpha)
            for k in ["R1", "R2", "P1", "P2"]:
                worst = max(worst, rel_diff(ours[k], ref[k]))
        report["matrices"][name] = worst
        if worst > 1e-6:
            failures.append(f"{name}: matrices differ by {worst:.2e} relative")

        # Images: the shared pairs for the shared rig, textured noise for the others.
        if sz == size:
            imgs = [(cv2.imread(os.path.join(args.data, "left" + p)),
                     cv2.imread(os.path.join(args.data, "right" + p))) for p in pairs[:4]]
        else:
            noise = lambda: cv2.GaussianBlur(rng.integers(0, 256, (sz[1], sz[0], 3), dtype=np.uint8), (5, 5), 1.5)
            imgs = [(noise(), noise())]
        ref = opencv_rectify(m, sz, -1.0)
        diffs = []
        for i, (l, r) in enumerate(imgs):
            lp, rp = os.path.join(args.work, f"in-l{i}.png"), os.path.join(args.work, f"in-r{i}.png")
            cv2.imwrite(lp, l)
            cv2.imwrite(rp, r)
            ol, orr = os.path.join(args.work, "out-l.png"), os.path.join(args.work, "out-r.png")
            run([exe, "rectify", "--calib", path, "--left", lp, "--right", rp,
                 "--out-left", ol, "--out-right", orr])
            for eye, (src, out) in enumerate([(l, ol), (r, orr)]):
                theirs = opencv_remap(m, sz, ref, src, eye)
                ours = cv2.imread(out)
                diffs.append(float(np.mean(np.abs(ours.astype(int) - theirs.astype(int)))))
        report["images"][name] = {"mean_abs_diff": max(diffs), "images": len(diffs)}
        if max(diffs) > 1.0:
            failures.append(f"{name}: rectified images differ by {max(diffs):.3f} grey levels on average")

    # Corners on the shared rig's pairs, after each rectification.
    ref = opencv_rectify(base, size, -1.0)
    dy_ours, dy_cv, dy_raw = [], [], []
    for p in pairs:
        lraw = cv2.imread(os.path.join(args.data, "left" + p))
        rraw = cv2.imread(os.path.join(args.data, "right" + p))
        ol, orr = os.path.join(args.work, "c-l.png"), os.path.join(args.work, "c-r.png")
        lp, rp = os.path.join(args.work, "c-in-l.png"), os.path.join(args.work, "c-in-r.png")
        cv2.imwrite(lp, lraw)
        cv2.imwrite(rp, rraw)
        run([exe, "rectify", "--calib", shared_yml, "--left", lp, "--right", rp,
             "--out-left", ol, "--out-right", orr])
        sets = {
            "ours": (cv2.imread(ol), cv2.imread(orr)),
            "opencv": (opencv_remap(base, size, ref, lraw, 0), opencv_remap(base, size, ref, rraw, 1)),
            "raw": (lraw, rraw),
        }
        found = {}
        for k, (l, r) in sets.items():
            cl = corners(cv2.cvtColor(l, cv2.COLOR_BGR2GRAY))
            cr = corners(cv2.cvtColor(r, cv2.COLOR_BGR2GRAY))
            found[k] = None if cl is None or cr is None else cl[:, 1] - cr[:, 1]
        if found["ours"] is None or found["opencv"] is None:
            continue  # compare the same pairs on both sides
        dy_ours.extend(found["ours"])
        dy_cv.extend(found["opencv"])
        if found["raw"] is not None:
            dy_raw.extend(found["raw"])
    rms = lambda v: float(np.sqrt(np.mean(np.square(v)))) if len(v) else float("nan")
    report["corners"] = {
        "corners": len(dy_ours),
        "rms_dy_ours": rms(dy_ours),
        "rms_dy_opencv": rms(dy_cv),
        "rms_dy_raw": rms(dy_raw),
    }
    if not dy_ours or abs(rms(dy_ours) - rms(dy_cv)) > 0.1:
        failures.append(f"corner rows: ours {rms(dy_ours):.3f} px RMS vs OpenCV {rms(dy_cv):.3f}")
    report["failures"] = failures
    print(json.dumps(report, indent=1))
    sys.exit(1 if failures else 0)


if __name__ == "__main__":
    main()
