#!/usr/bin/env python3
"""Autoscope's stereo engine next to OpenCV's StereoSGBM on the same pair, in one run.

Both engines get the same grey images (OpenCV's BGR2GRAY of the inputs, written as PNG) and
are scored by the same rule: GT-known pixels with x >= the disparity range, a pixel without
an output counted as bad (the rule of issue 14 and of `autoscope eval-stereo`). OpenCV runs
MODE_SGBM, block 5, with the parameters of anchors/stereo_anchor.py (P1 = 8 bs^2,
P2 = 32 bs^2, preFilterCap 63, uniquenessRatio 10, speckle 100 / 32, disp12MaxDiff 1), one
thread. The timings alternate, round by round (the machines are noisy: compare the ratio of
each round, and the median of those ratios).

  python3 firmware/benches/stereo_vs_opencv.py --autoscope target/release/autoscope \\
      --left data/aloe/aloeL.jpg --right data/aloe/aloeR.jpg --gt data/aloe/aloeGT.png \\
      [--scale 0.25] [--rounds 5] [--reps 3] [--backend auto] [--config F.json] [--json]

`--scale s` first shrinks the pair (cv2.INTER_AREA) and its GT (nearest, times s): a quarter
of Aloe has disparities 11..53, the small-range kind of pair (64 disparities).
"""

import argparse
import atexit
import json
import math
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time

import cv2
import numpy as np


def write_pfm(path, disp):
    """Middlebury PFM, bottom row first; NaN (unknown) written as +inf."""
    h, w = disp.shape
    d = np.where(np.isfinite(disp), disp, np.inf).astype("<f4")
    with open(path, "wb") as f:
        f.write(b"Pf\n%d %d\n-1.0\n" % (w, h))
        f.write(np.ascontiguousarray(d[::-1]).tobytes())


def load(args):
    left = cv2.imread(args.left, cv2.IMREAD_COLOR)
    right = cv2.imread(args.right, cv2.IMREAD_COLOR)
    raw = cv2.imread(args.gt, cv2.IMREAD_UNCHANGED)
    if left is None or right is None or raw is None:
        sys.exit("cannot read the pair or its ground truth")
    if raw.ndim == 3:
        raw = raw[..., 0]
    gt = np.where(raw > 0, raw.astype(np.float64) / args.gt_scale, np.nan)
    lg = cv2.cvtColor(left, cv2.COLOR_BGR2GRAY)
    rg = cv2.cvtColor(right, cv2.COLOR_BGR2GRAY)
    if args.scale != 1.0:
        h, w = lg.shape
        size = (int(round(w * args.scale)), int(round(h * args.scale)))
        lg = cv2.resize(lg, size, interpolation=cv2.INTER_AREA)
        rg = cv2.resize(rg, size, interpolation=cv2.INTER_AREA)
        gt = cv2.resize(gt, size, interpolation=cv2.INTER_NEAREST) * args.scale
    return lg, rg, gt


def scores(disp, gt, nd):
    """bad1, bad2 (%) over GT-known pixels with x >= nd; invalid (< 0) counted as bad."""
    mask = np.isfinite(gt)
    mask[:, :nd] = False
    d = disp[mask]
    g = gt[mask]
    err = np.where(d >= 0, np.abs(d - g), np.inf)
    return 100.0 * float((err > 1).mean()), 100.0 * float((err > 2).mean())


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--autoscope", required=True, help="the autoscope binary")
    ap.add_argument("--left", required=True)
    ap.add_argument("--right", required=True)
    ap.add_argument("--gt", required=True, help="GT PNG, value = disparity * --gt-scale")
    ap.add_argument("--gt-scale", type=float, default=1.0)
    ap.add_argument("--scale", type=float, default=1.0)
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--reps", type=int, default=3, help="timed runs per engine per round")
    ap.add_argument("--backend", default="auto")
    ap.add_argument("--config", help="engine configuration JSON for eval-stereo "
                    "(e.g. {\"search_window\": 32} for the coarse-to-fine search)")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()

    lg, rg, gt = load(args)
    h, w = lg.shape
    nd = int(16 * math.ceil((math.ceil(np.nanmax(gt)) + 1) / 16.0))
    tmp = tempfile.mkdtemp(prefix="stereo-vs-opencv-")
    atexit.register(shutil.rmtree, tmp, True)
    lp, rp, gp = (os.path.join(tmp, n) for n in ("left.png", "right.png", "gt.pfm"))
    cv2.imwrite(lp, lg)
    cv2.imwrite(rp, rg)
    write_pfm(gp, gt)

    cv2.setNumThreads(1)
    bs = 5
    sgbm = cv2.StereoSGBM_create(
        minDisparity=0, numDisparities=nd, blockSize=bs, P1=8 * bs * bs, P2=32 * bs * bs,
        disp12MaxDiff=1, preFilterCap=63, uniquenessRatio=10, speckleWindowSize=100,
        speckleRange=32, mode=cv2.STEREO_SGBM_MODE_SGBM)
    ours_cmd = [args.autoscope, "eval-stereo", "--left", lp, "--right", rp, "--gt", gp,
                "--max-disp", str(nd), "--repeat", str(args.reps), "--backend", args.backend,
                "--json"] + (["--config", args.config] if args.config else [])

    cv_ms, our_ms, ratios = [], [], []
    disp = None
    ours = None
    for _ in range(args.rounds):
        times = []
        for _ in range(args.reps):
            t0 = time.perf_counter()
            disp = sgbm.compute(lg, rg)
            times.append(1000.0 * (time.perf_counter() - t0))
        cv = statistics.median(times)
        out = subprocess.run(ours_cmd, check=True, capture_output=True, text=True).stdout
        ours = json.loads(out)
        cv_ms.append(cv)
        our_ms.append(ours["ms_median"])
        ratios.append(cv / ours["ms_median"])

    mde = w * h * nd / 1e6
    cv_bad1, cv_bad2 = scores(disp.astype(np.float64) / 16.0, gt, nd)
    result = {
        "width": w, "height": h, "max_disp": nd, "rounds": args.rounds,
        "opencv": {"ms_median": statistics.median(cv_ms),
                   "mde_per_s": mde / (statistics.median(cv_ms) / 1000.0),
                   "bad1": cv_bad1, "bad2": cv_bad2, "version": cv2.__version__},
        "autoscope": {"ms_median": statistics.median(our_ms),
                      "mde_per_s": mde / (statistics.median(our_ms) / 1000.0),
                      "bad1": ours["bad1"], "bad2": ours["bad2"], "backend": ours["backend"]},
        "speed_ratio_median": statistics.median(ratios),
        "speed_ratio_rounds": ratios,
    }
    if args.json:
        print(json.dumps(result))
        return
    print(f"{w}x{h}, {nd} disparities, {args.rounds} rounds of {args.reps} runs each")
    for name in ("opencv", "autoscope"):
        r = result[name]
        print(f"  {name:9s}  median {r['ms_median']:8.1f} ms  {r['mde_per_s']:7.0f} MDE/s"
              f"  bad1 {r['bad1']:5.2f}  bad2 {r['bad2']:5.2f}")
    print(f"  speed ratio, median of rounds: {result['speed_ratio_median']:.2f}x"
          f" (rounds: {', '.join(f'{r:.2f}' for r in ratios)})")


if __name__ == "__main__":
    main()
