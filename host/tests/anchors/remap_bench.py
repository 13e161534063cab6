#!/usr/bin/env python3
"""The core's rectification remap against OpenCV's cv2.remap, on the same calibration and the
same raw view, one thread each, interleaved rounds (the machines are noisy: ratios of medians).

OpenCV: initUndistortRectifyMap(CV_16SC2) once (its fastest form, fixed-point maps as ours),
then remap(INTER_LINEAR, BORDER_CONSTANT) timed; ours: firmware/examples/remap_cost (the
calibration's left eye, `RemapTable::apply`).

  cargo build --release -p autoscope-firmware --features std --example remap_cost
  python3 host/tests/anchors/remap_bench.py --exe target/release/examples/remap_cost \
      --calib hil-tests/calib/fhd-sbs-distorted.yml --pixel-aspect 2 --rounds 5
"""
import argparse, json, statistics, subprocess, time

import cv2
import numpy as np


def squeezed_rectify(m, size, aspect):
    """stereoRectify on the unsqueezed rig, squeezed back (as calib::rectify_with_aspect)."""
    def unsq(k):
        k = k.copy(); k[0, 0] *= aspect; k[0, 2] = (k[0, 2] + 0.5) * aspect - 0.5; return k
    big = (int(round(size[0] * aspect)), size[1])
    r1, r2, p1, p2, *_ = cv2.stereoRectify(unsq(m["M1"]), m["D1"], unsq(m["M2"]), m["D2"], big,
                                           m["R"], m["T"], flags=cv2.CALIB_ZERO_DISPARITY, alpha=-1)
    for p in (p1, p2):
        p[0, 0] /= aspect; p[0, 2] = (p[0, 2] + 0.5) / aspect - 0.5; p[0, 3] /= aspect
    return r1, p1


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--exe", required=True)
    ap.add_argument("--calib", required=True)
    ap.add_argument("--pixel-aspect", type=float, default=1.0)
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--reps", type=int, default=100)
    a = ap.parse_args()
    cv2.setNumThreads(1)
    fs = cv2.FileStorage(a.calib, cv2.FILE_STORAGE_READ)
    m = {k: fs.getNode(k).mat() for k in ["M1", "D1", "M2", "D2", "R", "T"]}
    size = (int(fs.getNode("image_width").real()), int(fs.getNode("image_height").real()))
    r1, p1 = squeezed_rectify(m, size, a.pixel_aspect)
    m1, m2 = cv2.initUndistortRectifyMap(m["M1"], m["D1"], r1, p1, size, cv2.CV_16SC2)
    raw = (np.arange(size[0] * size[1] * 3, dtype=np.uint64) * 2654435761 % 251).astype(np.uint8)
    raw = raw.reshape(size[1], size[0], 3)
    ours, theirs = [], []
    for _ in range(a.rounds):
        j = json.loads(subprocess.run([a.exe, a.calib, str(a.pixel_aspect), str(a.reps)],
                                      capture_output=True, text=True, check=True).stdout)
        ours.append(j["ms_median"])
        t = []
        for _ in range(a.reps):
            s = time.perf_counter()
            cv2.remap(raw, m1, m2, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT)
            t.append((time.perf_counter() - s) * 1e3)
        theirs.append(statistics.median(t))
    print(json.dumps({
        "size": size, "opencv": cv2.__version__, "threads": 1,
        "ours_ms_median": statistics.median(ours), "opencv_ms_median": statistics.median(theirs),
        "ours_rounds": ours, "opencv_rounds": theirs,
        "ratio_opencv_over_ours": statistics.median(theirs) / statistics.median(ours),
    }, indent=1))


if __name__ == "__main__":
    main()
