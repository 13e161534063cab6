#!/usr/bin/env python3
"""Writes the tracker's worst-case frame: 1920 x 1080, every pixel the green marker's colour, so
that every group of pixels passes every test of the binarization and the closed mask is full
(the work the tracker's early stops and skipped words cannot save). Used by docs/BENCHMARKS.md:

    python3 firmware/benches/anchors/worst_track_frame.py /tmp/worst_full.png
    autoscope track --image /tmp/worst_full.png --repeat 50 --json
"""
import sys

import cv2
import numpy as np

out = sys.argv[1] if len(sys.argv) > 1 else "/tmp/worst_full.png"
frame = np.zeros((1080, 1920, 3), np.uint8)
frame[:] = (60, 190, 40)  # BGR of rgb(40, 190, 60), inside ColorClass::GREEN_MARKER
cv2.imwrite(out, frame)
print(out)
