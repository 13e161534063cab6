#!/bin/bash
# The tracker's speed next to OpenCV's fastest pipeline, interleaved round by round in one
# session (docs/BENCHMARKS.md, "Tracking"): each round runs OpenCV's anchor (1 thread, IPP on,
# BBDT labelling, four instruments) on its three frames, then `autoscope track --repeat 100` on
# the same frames with this checkout's binary and, if given, a second binary (another commit's
# build, for before / after). Prints one line per measurement and the medians at the end.
# Usage, from the workspace root after `cargo build --release -p autoscope-host` (system
# python3 with cv2, or PYTHON=/path/to/python):
#   bash firmware/benches/track_speed_rounds.sh [ROUNDS (6)] [OTHER_AUTOSCOPE_BINARY]
set -euo pipefail
ROUNDS=${1:-6}
OTHER=${2:-}
PY=${PYTHON:-python3}
OUT=${OUT:-/tmp/ocv-track}
NEW=$(pwd)/target/release/autoscope
LOG=$(mktemp)
for r in $(seq 1 "$ROUNDS"); do
  "$PY" firmware/benches/anchors/track_anchor.py --out "$OUT" --threads 1 --ipp on --rounds 1 \
      --reps 20 --ccl bbdt --max-foreign 2 --instruments 4 > /dev/null
  "$PY" -c "import json; d=json.load(open('$OUT/results.json')); [print('OCV', t['size'], t['total_median_ms']) for t in d['timings']]" | tee -a "$LOG"
  for name in NEW OTHER; do
    bin=$NEW
    if [ "$name" = OTHER ]; then [ -n "$OTHER" ] || continue; bin=$OTHER; fi
    for f in 1920x1080:1 960x1080:2 640x480:1; do
      ms=$("$bin" track --image "$OUT/frames/frame_${f%:*}.png" --pixel-aspect "${f#*:}" \
          --repeat 100 --json | "$PY" -c 'import json,sys; print(json.load(sys.stdin)["ms_median"])')
      echo "$name ${f%:*} $ms" | tee -a "$LOG"
    done
  done
done
"$PY" - "$LOG" <<'PYEOF'
import collections, statistics as st, sys
d = collections.defaultdict(list)
for line in open(sys.argv[1]):
    k, size, v = line.split()
    d[(k, size)].append(float(v))
for size in ["1920x1080", "960x1080", "640x480"]:
    ocv = d[("OCV", size)]
    row = [f"{size}: OpenCV {st.median(ocv):.2f} ms"]
    for k in ["NEW", "OTHER"]:
        v = d.get((k, size))
        if v:
            per_round = " ".join(f"{a / b:.1f}" for a, b in zip(ocv, v))
            row.append(f"{k} {st.median(v):.2f} ms ({min(v):.2f} to {max(v):.2f}), "
                       f"{st.median(ocv) / st.median(v):.1f} x, rounds {per_round}")
    print("; ".join(row))
PYEOF
rm -f "$LOG"
