#!/usr/bin/env python3
"""Times two commands in turn (A B A B ...) as whole processes and prints the ratio A / B
pair by pair: its median holds when a shared machine's speed drifts between the pairs.

    python3 firmware/benches/paired_time.py --pairs 7 --cpu 1 \
        --a 'target/release/autoscope eval-stereo ... --json' \
        --b '/tmp/autoscope-before eval-stereo ... --json'

One warm-up run of each first. `--cpu N` pins both to that processor (taskset). Output: the
median, minimum and maximum wall seconds of each and of the ratio; with --json one object.
"""

import argparse
import json
import shlex
import statistics
import subprocess
import sys
import time


def run(cmd, cpu):
    argv = shlex.split(cmd)
    if cpu is not None:
        argv = ["taskset", "-c", str(cpu)] + argv
    t0 = time.perf_counter()
    done = subprocess.run(argv, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    wall = time.perf_counter() - t0
    if done.returncode != 0:
        sys.exit(f"paired_time: {cmd!r} exited with {done.returncode}")
    return wall


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--a", required=True, help="command A (the numerator)")
    ap.add_argument("--b", required=True, help="command B (the denominator)")
    ap.add_argument("--pairs", type=int, default=7)
    ap.add_argument("--cpu", type=int, help="pin both commands to this processor")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    if args.pairs < 1:
        sys.exit("paired_time: --pairs must be at least 1")
    run(args.a, args.cpu)
    run(args.b, args.cpu)
    a, b = [], []
    for _ in range(args.pairs):
        a.append(run(args.a, args.cpu))
        b.append(run(args.b, args.cpu))
    ratio = [x / y for x, y in zip(a, b)]
    out = {
        name: {"median": statistics.median(v), "min": min(v), "max": max(v)}
        for name, v in (("a_wall_s", a), ("b_wall_s", b), ("a_over_b", ratio))
    }
    out["pairs"] = args.pairs
    if args.json:
        print(json.dumps(out))
    else:
        for name in ("a_wall_s", "b_wall_s", "a_over_b"):
            v = out[name]
            print(f"{name:9} median {v['median']:.4f}  min {v['min']:.4f}  max {v['max']:.4f}")


if __name__ == "__main__":
    main()
