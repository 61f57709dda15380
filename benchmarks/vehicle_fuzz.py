"""Bar (c): 60 s of random and mutated frames at a vehicle's MAVLink ports.

Starts ``swarm vehicle`` (plane, speedup 20), flies it to a DO_REPOSITION target it then
circles, and for ``--duration`` wall seconds throws at SERIAL0, SERIAL1 and its UDP port:

* random bytes; random bytes salted with MAVLink start markers;
* valid frames mutated (bit flips, byte insertions/deletions, truncation, fake lengths);
* frames with a *correct* CRC but random message id and random payload (these reach the
  decoder and the message handlers), including random-valued COMMAND_LONG/COMMAND_INT,
  PARAM_SET, REQUEST_DATA_STREAM, SET_MESSAGE_INTERVAL, SET_POSITION_TARGET_GLOBAL_INT;
* connection churn: fuzz connections are closed and reopened every couple of seconds.

Meanwhile a monitor ground station checks every second that the vehicle is alive, armed, airborne
and answers MAV_CMD_REQUEST_MESSAGE. Prints JSON; exit 0 if every check passed.

    python benchmarks/vehicle_fuzz.py --duration 60
"""

from __future__ import annotations

import argparse
import json
import random
import selectors
import socket
import struct
import subprocess
import sys
import threading
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # a checkout, installed or not

from pymavlink.generator.mavcrc import x25crc

from protocol import mavlink as pm
from protocol.jsonfile import write_json
from protocol.mavlink import MavLink, mavlink2
from protocol.mavlink.gcs import GroundStation, GroundStationTimeout

REPO = Path(__file__).resolve().parents[1]

MSG_IDS = sorted(mavlink2.mavlink_map)
_M = mavlink2
TARGETED = [_M.MAVLINK_MSG_ID_COMMAND_LONG, _M.MAVLINK_MSG_ID_COMMAND_INT,
            _M.MAVLINK_MSG_ID_PARAM_SET, _M.MAVLINK_MSG_ID_REQUEST_DATA_STREAM,
            _M.MAVLINK_MSG_ID_SET_POSITION_TARGET_GLOBAL_INT, _M.MAVLINK_MSG_ID_PARAM_REQUEST_READ,
            _M.MAVLINK_MSG_ID_FILE_TRANSFER_PROTOCOL, _M.MAVLINK_MSG_ID_MISSION_REQUEST_LIST,
            _M.MAVLINK_MSG_ID_TIMESYNC]


def crc_ok_frame(rng: random.Random, msgid: int, seq: int) -> bytes:
    """A MAVLink 2 frame with a valid CRC for ``msgid`` and a random payload."""
    cls = mavlink2.mavlink_map[msgid]
    plen = rng.randint(1, 80)
    payload = bytes(rng.getrandbits(8) for _ in range(plen))
    if msgid in TARGETED and rng.random() < 0.7 and plen > 2:
        # aim at the vehicle: make target_system/component plausible where they sit last
        payload = payload[:-2] + bytes([rng.choice((0, 1)), rng.choice((0, 1))])
    hdr = struct.pack("<BBBBBBBHB", 0xFD, plen, 0, 0, seq & 0xFF, rng.randint(1, 255),
                      rng.randint(0, 255), msgid & 0xFFFF, msgid >> 16)
    crc = x25crc(hdr[1:] + payload)
    crc.accumulate(struct.pack("B", cls.crc_extra))
    return hdr + payload + struct.pack("<H", crc.crc)


def valid_frames(rng: random.Random) -> list[bytes]:
    link = MavLink(rng.randint(1, 250), rng.randint(0, 255))
    msgs = [
        pm.companion_heartbeat(),
        pm.command_long(1, 1, rng.randint(0, 65535), *(rng.uniform(-1e6, 1e6) for _ in range(7))),
        _M.MAVLink_param_request_list_message(1, 1),
        _M.MAVLink_request_data_stream_message(1, 1, rng.randint(0, 12), rng.randint(0, 100), 1),
        pm.command_long(1, 1, _M.MAV_CMD_SET_MESSAGE_INTERVAL,
                        rng.choice((0, 1, 24, 30, 33, 74)), rng.choice((-1, 0, 1, 1000, 1e9))),
    ]
    return [link.encode(m) for m in msgs]


def mutate(rng: random.Random, frame: bytes) -> bytes:
    b = bytearray(frame)
    for _ in range(rng.randint(1, 4)):
        op = rng.random()
        if op < 0.4 and b:
            i = rng.randrange(len(b))
            b[i] ^= 1 << rng.randrange(8)
        elif op < 0.55:
            b.insert(rng.randrange(len(b) + 1), rng.getrandbits(8))
        elif op < 0.7 and len(b) > 1:
            del b[rng.randrange(len(b))]
        elif op < 0.85 and len(b) > 2:
            b = b[: rng.randrange(1, len(b))]
        elif len(b) > 1:
            b[1] = rng.getrandbits(8)  # fake length
    return bytes(b)


def fuzz_chunk(rng: random.Random, seq: int) -> bytes:
    r = rng.random()
    if r < 0.2:
        return bytes(rng.getrandbits(8) for _ in range(rng.randint(1, 600)))
    if r < 0.35:
        n = rng.randint(1, 300)
        return bytes(rng.choice((0xFD, 0xFE, rng.getrandbits(8))) for _ in range(n))
    if r < 0.7:
        return b"".join(mutate(rng, f) for f in valid_frames(rng))
    ids = TARGETED if rng.random() < 0.5 else MSG_IDS
    return b"".join(crc_ok_frame(rng, rng.choice(ids), seq + k) for k in range(rng.randint(1, 8)))


class Fuzzer(threading.Thread):
    def __init__(self, kind: str, port: int, seed: int, stop: threading.Event,
                 bytes_per_s: float) -> None:
        super().__init__(daemon=True)
        self.kind, self.port, self.rng, self.stop = kind, port, random.Random(seed), stop
        self.bytes_per_s = bytes_per_s
        self.sent_bytes = self.chunks = self.reconnects = 0

    def run(self) -> None:
        sock: socket.socket | None = None
        opened = 0.0
        t0 = time.monotonic()
        while not self.stop.is_set():
            now = time.monotonic()
            if self.sent_bytes > self.bytes_per_s * (now - t0):
                self.stop.wait(0.005)  # pace the flood so it stays one of many users
                continue
            try:
                if sock is None:
                    if self.kind == "tcp":
                        sock = socket.create_connection(("127.0.0.1", self.port), timeout=2)
                        sock.setblocking(False)
                    else:
                        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
                    opened = now
                chunk = fuzz_chunk(self.rng, self.chunks)
                if self.kind == "tcp":
                    try:
                        sock.send(chunk)
                    except BlockingIOError:
                        pass
                    try:  # drain what the vehicle sends us so its buffers stay bounded
                        while sock.recv(65536):
                            pass
                    except BlockingIOError:
                        pass
                else:
                    sock.sendto(chunk[:1400], ("127.0.0.1", self.port))
                self.sent_bytes += len(chunk)
                self.chunks += 1
                if self.kind == "tcp" and now - opened > self.rng.uniform(1.0, 4.0):
                    sock.close()
                    sock = None
                    self.reconnects += 1
            except OSError:
                if sock is not None:
                    sock.close()
                sock = None
        if sock is not None:
            sock.close()


def check(mon: GroundStation) -> dict:
    """Is it alive, armed, flying, answering? Waits up to 2 s wall."""
    mon.send(pm.command_long(1, 1, mavlink2.MAV_CMD_REQUEST_MESSAGE,
                             mavlink2.MAVLINK_MSG_ID_AUTOPILOT_VERSION))
    got: dict = {}
    deadline = time.monotonic() + 2.0
    while time.monotonic() < deadline and not {"ack", "av", "hb", "gpi"} <= set(got):
        for m in mon.pump(0.02):
            t = m.get_type()
            if t == "COMMAND_ACK" and m.command == mavlink2.MAV_CMD_REQUEST_MESSAGE:
                got["ack"] = m.result
            elif t == "AUTOPILOT_VERSION":
                got["av"] = True
            elif t == "HEARTBEAT" and m.get_srcSystem() == 1:
                armed = bool(m.base_mode & mavlink2.MAV_MODE_FLAG_SAFETY_ARMED)
                got["hb"] = (armed, m.custom_mode)
            elif t == "GLOBAL_POSITION_INT":
                got["gpi"] = (m.relative_alt / 1000.0, m.time_boot_ms)
    return got


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=60.0)
    ap.add_argument("--speedup", type=float, default=20.0)
    ap.add_argument("--rate-kbps", type=float, default=150.0, help="per fuzzer, KB/s")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--out")
    a = ap.parse_args()
    gcs = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)  # a GCS that never answers
    gcs.bind(("127.0.0.1", 0))
    gcs.setblocking(False)
    cmd = [sys.executable, "-m", "autonomy.cli", "vehicle", "--base-port", "0", "--speedup",
           str(a.speedup), "--gcs", f"127.0.0.1:{gcs.getsockname()[1]}"]
    log_path = Path(a.out).with_suffix(".vehicle.log") if a.out else Path("/tmp/vehicle_fuzz.log")
    log_f = log_path.open("w")
    p = subprocess.Popen(cmd, cwd=REPO, stdout=subprocess.PIPE, stderr=log_f, text=True)
    stop = threading.Event()
    fuzzers: list[Fuzzer] = []
    mon: GroundStation | None = None
    try:
        with selectors.DefaultSelector() as sel:
            sel.register(p.stdout, selectors.EVENT_READ)
            if not sel.select(15):
                print("benchmark: vehicle did not start", file=sys.stderr)
                return 2
        ports = json.loads(p.stdout.readline())["ports"]
        mon = GroundStation(f"tcp:127.0.0.1:{ports['serial0']}")
        try:  # arm, GUIDED, take off (each re-sent until accepted), then fly to a point
            mon.launch(80.0)
        except GroundStationTimeout as exc:
            print(f"benchmark: the vehicle did not take off: {exc}", file=sys.stderr)
            return 2
        home = (-35.363262, 149.165237)
        repo = pm.do_reposition(1, 1, home[0] + 0.01, home[1] + 0.01, 100.0)
        deadline = time.monotonic() + 10
        flying = False
        while time.monotonic() < deadline and not flying:
            try:
                flying = mon.command_int(repo, timeout_s=0.5) == mavlink2.MAV_RESULT_ACCEPTED
            except GroundStationTimeout:
                continue
        deadline = time.monotonic() + 20
        before = check(mon)
        while before.get("gpi", (0,))[0] < 60.0 and time.monotonic() < deadline:
            before = check(mon)  # climbing out
        for i, (kind, port) in enumerate((("tcp", ports["serial0"]), ("tcp", ports["serial1"]),
                                          ("udp", ports["udp_local"]), ("tcp", ports["serial0"]))):
            f = Fuzzer(kind, port, a.seed * 100 + i, stop, a.rate_kbps * 1000)
            fuzzers.append(f)
            f.start()
        checks, failures = 0, []
        t0 = time.monotonic()
        while time.monotonic() - t0 < a.duration:
            got = check(mon)
            checks += 1
            ok = (p.poll() is None and got.get("ack") == 0 and got.get("av")
                  and got.get("hb", (False,))[0] and got.get("gpi", (0,))[0] > 30.0)
            if not ok:
                failures.append({"t_s": round(time.monotonic() - t0, 1), "got": got,
                                 "alive": p.poll() is None})
            stop.wait(max(0.0, 1.0 - (time.monotonic() - t0) % 1.0))
        stop.set()
        for f in fuzzers:
            f.join(5)
        after = check(mon)
        alive = p.poll() is None
        p.terminate()
        tail = p.communicate(timeout=10)[0].strip().splitlines()
        stopped = json.loads(tail[-1]) if tail else {}
        res = {
            "duration_s": a.duration, "speedup": a.speedup,
            "fuzz_bytes": sum(f.sent_bytes for f in fuzzers),
            "fuzz_chunks": sum(f.chunks for f in fuzzers),
            "fuzz_reconnects": sum(f.reconnects for f in fuzzers),
            "checks": checks, "failed_checks": len(failures), "failures": failures[:5],
            "before": before, "after": after, "alive_at_end": alive,
            "vehicle_rx_errors": stopped.get("rx_errors"),
            "vehicle_messages_in": stopped.get("messages_in"),
            "vehicle_log": str(log_path),
            "vehicle_log_lines": len(log_path.read_text().splitlines()),
            "vehicle_tracebacks": log_path.read_text().count("Traceback"),
        }
        res["pass"] = bool(alive and not failures and after.get("ack") == 0
                           and after.get("gpi", (0,))[0] > 30.0)
        print(json.dumps(res, indent=2, default=str))
        if a.out:
            write_json(a.out, res, indent=2)
        return 0 if res["pass"] else 1
    finally:
        stop.set()
        if mon is not None:
            mon.close()
        if p.poll() is None:
            p.terminate()
            p.wait(10)
        gcs.close()


if __name__ == "__main__":
    raise SystemExit(main())
