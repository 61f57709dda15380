"""Replay detections from a JSON Lines file into a running agent: the detector input's example.

Each line is one reading (the schema is in the README, *Detector input*, and in
:func:`protocol.messages.reading_from_json`); each is checked, encoded as a
``DetectorReading`` and published on ``swarm/<mission>/detect/<uav>``, the key the agent of
UAV ``uav`` reads. A camera or radar integrator does the same from a live pipeline, or calls
``AgentCore.on_detector_reading`` in-process.

    python examples/replay_detections.py readings.jsonl --mission sitl \\
        --zenoh-connect tcp/127.0.0.1:7447 --no-zenoh-multicast

A bad line is reported with its line number and skipped; the exit status is 1 if any was.
Before the first reading for a UAV the adapter waits (``--wait-s``) until Zenoh has a
subscriber for its key -- a put on a session that has not yet learned the agent's
subscription goes nowhere -- and a reading with no agent listening is counted as unheard.
``--interval-s`` spaces the readings out in wall time (0: as fast as Zenoh takes them).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from protocol.errors import MessageError, ProtocolError
from protocol.keys import KeySpace
from protocol.messages import encode, reading_from_json
from protocol.zenoh_cfg import add_zenoh_arguments, open_session, zenoh_config_from_args


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("file", type=Path, help="JSON Lines file, one reading per line")
    ap.add_argument("--interval-s", type=float, default=0.0,
                    help="wall seconds between readings [0]")
    ap.add_argument("--wait-s", type=float, default=10.0,
                    help="how long to wait for an agent subscribed to a UAV's key [10]")
    add_zenoh_arguments(ap)
    args = ap.parse_args(argv)
    try:
        lines = args.file.read_text().splitlines()
        keys = KeySpace(args.mission)
        session = open_session(zenoh_config_from_args(args))
    except (OSError, ProtocolError) as exc:
        print(f"replay_detections: {exc}", file=sys.stderr)
        return 2
    sent = bad = unheard = 0
    pubs: dict[int, object] = {}
    try:
        for n, line in enumerate(lines, 1):
            if not line.strip():
                continue
            try:
                reading = reading_from_json(json.loads(line))
                payload = encode(reading)
            except (ValueError, MessageError) as exc:  # json.JSONDecodeError is a ValueError
                print(f"replay_detections: line {n}: {exc}", file=sys.stderr)
                bad += 1
                continue
            pub = pubs.get(reading.uav)
            if pub is None:
                pub = pubs[reading.uav] = session.declare_publisher(keys.detect(reading.uav))
                if not _wait_matching(pub, args.wait_s):
                    print(f"replay_detections: no agent subscribed to "
                          f"{keys.detect(reading.uav)} after {args.wait_s} s", file=sys.stderr)
            if not pub.matching_status.matching:  # type: ignore[attr-defined]
                unheard += 1
            pub.put(payload)  # type: ignore[attr-defined]
            sent += 1
            if args.interval_s > 0:
                time.sleep(args.interval_s)
    finally:
        session.close()
    print(json.dumps({"sent": sent, "unheard": unheard, "bad_lines": bad}))
    return 1 if bad or unheard else 0


def _wait_matching(pub: object, timeout_s: float) -> bool:
    """Wait until Zenoh knows a subscriber for ``pub``'s key (polled: a one-off start-up)."""
    deadline = time.monotonic() + timeout_s
    while not pub.matching_status.matching:  # type: ignore[attr-defined]
        if time.monotonic() >= deadline:
            return False
        time.sleep(0.02)
    return True


if __name__ == "__main__":
    raise SystemExit(main())
