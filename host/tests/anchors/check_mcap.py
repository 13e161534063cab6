#!/usr/bin/env python3
"""Reads an `autoscope export-mcap` file with Foxglove's reference MCAP reader for Python
(the `mcap` package) and checks what docs/recording.md promises: every channel present with its
schema name, one decision message per controller cycle, timestamps that never decrease on a
channel, and images that decode to width x height pixels. Prints a JSON summary; exits 1 on the
first broken promise.

    python3 check_mcap.py FILE.mcap --cycles N
"""

import argparse
import base64
import json
import sys

from mcap.reader import make_reader

EXPECTED = {
    "/camera/left": "foxglove.RawImage",
    "/camera/left/annotations": "foxglove.ImageAnnotations",
    "/decision": "autoscope.Decision",
    "/telemetry": "autoscope.Telemetry",
    "/events": "autoscope.Event",
    "/robot/command": "autoscope.RobotCommand",
    "/robot/status": "autoscope.RobotStatus",
    "/robot/reply": "autoscope.RobotReply",
    "/robot/health": "autoscope.RobotHealth",
    "/ergonomics": "autoscope.ErgoSample",
    "/activity": "autoscope.Activity",
}


def fail(msg):
    print(f"check_mcap: {msg}", file=sys.stderr)
    sys.exit(1)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("file")
    ap.add_argument("--cycles", type=int, required=True)
    args = ap.parse_args()

    counts = {}
    last_time = {}
    decisions = []
    images = 0
    with open(args.file, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        if summary is None:
            fail("no summary section")
        seen = {c.topic: summary.schemas[c.schema_id].name for c in summary.channels.values()}
        for topic, schema in EXPECTED.items():
            if seen.get(topic) != schema:
                fail(f"channel {topic}: schema {seen.get(topic)!r}, expected {schema!r}")
        for c in summary.channels.values():
            if c.message_encoding != "json":
                fail(f"{c.topic}: encoding {c.message_encoding}")
            if summary.schemas[c.schema_id].encoding != "jsonschema":
                fail(f"{c.topic}: schema encoding {summary.schemas[c.schema_id].encoding}")
            json.loads(summary.schemas[c.schema_id].data)
        for schema, channel, message in reader.iter_messages(log_time_order=False):
            topic = channel.topic
            counts[topic] = counts.get(topic, 0) + 1
            if message.log_time < last_time.get(topic, 0):
                fail(f"{topic}: log time {message.log_time} after {last_time[topic]}")
            last_time[topic] = message.log_time
            body = json.loads(message.data)
            if topic == "/decision":
                decisions.append(body)
            elif topic == "/camera/left":
                data = base64.b64decode(body["data"])
                bpp = {"rgb8": 3, "mono8": 1}[body["encoding"]]
                if body["step"] != body["width"] * bpp:
                    fail(f"image step {body['step']} for width {body['width']}")
                if len(data) != body["step"] * body["height"]:
                    fail(f"image of {len(data)} bytes, expected {body['step'] * body['height']}")
                stamp = body["timestamp"]
                if stamp["sec"] * 10**9 + stamp["nsec"] != message.log_time:
                    fail("image timestamp differs from its log time")
                images += 1
    if len(decisions) != args.cycles:
        fail(f"{len(decisions)} decision messages for {args.cycles} cycles")
    cycles = [d["cycle"] for d in decisions]
    if cycles != list(range(cycles[0], cycles[0] + len(cycles))):
        fail("decision cycles are not consecutive")
    if any(not d["why"] for d in decisions):
        fail("a decision without a reason")
    print(json.dumps({"counts": counts, "images": images, "decisions": len(decisions)}))


if __name__ == "__main__":
    main()
