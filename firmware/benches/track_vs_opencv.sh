#!/bin/sh
# Tracking benchmark session: OpenCV's pipeline (track_anchor.py, 1 thread, IPP on, BBDT
# labelling), this crate's bench (`Tracker::process` on the same PNG frames + adversarial
# images) and `autoscope track --repeat 100`, interleaved, ROUNDS times, in one session.
# Usage (from the workspace root, after `python3 -m venv /tmp/ocv && /tmp/ocv/bin/pip install
# numpy opencv-python-headless` and `cargo build --release -p autoscope-host`):
#   sh firmware/benches/track_vs_opencv.sh [ANCHORS_DIR (default: the copy in firmware/benches/anchors)] [OUT_DIR] [ROUNDS]
set -e
ANCHORS=${1:-firmware/benches/anchors}
OUT=${2:-/tmp/ocv-track}
ROUNDS=${3:-3}
ROOT=$(pwd)
i=1
while [ "$i" -le "$ROUNDS" ]; do
  echo "=== session round $i: OpenCV"
  (cd "$ANCHORS" && /tmp/ocv/bin/python track_anchor.py --out "$OUT" \
      --threads 1 --ipp on --rounds 1 --reps 20 --ccl bbdt --max-foreign 2)
  echo "=== session round $i: autoscope-firmware bench"
  TRACK_FRAMES="$OUT/frames" TRACK_ROUNDS=1 TRACK_REPS=60 \
      cargo bench -q -p autoscope-firmware --bench track
  echo "=== session round $i: autoscope track"
  for f in 1920x1080:1 960x1080:2 640x480:1; do
    "$ROOT/target/release/autoscope" track --image "$OUT/frames/frame_${f%:*}.png" \
        --pixel-aspect "${f#*:}" --repeat 100 --json
  done
  i=$((i + 1))
done
