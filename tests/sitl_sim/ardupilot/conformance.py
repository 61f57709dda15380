"""Conformance helpers: one vehicle, the bundled simulator or a real ArduPilot SITL, over MAVLink.

A :class:`Backend` is one running vehicle of one frame, reached the way a ground station
and a companion computer reach it: a scripted ground station on SERIAL0 (sysid 255,
component 190, which sends a GCS HEARTBEAT as a real one does) and one on SERIAL1
(the vehicle's sysid, component 191: the companion computer), both
:class:`~protocol.mavlink.gcs.GroundStation`.

* ``"sim"``: ``swarm vehicle`` (this checkout's simulator, a child process), given the
  parameters the stock ArduPilot has (:data:`SIM_SETTINGS`) and ArduPilot's stream defaults;
* ``"ardupilot"``: the real binary, through :class:`sitl_sim.ardupilot.ArduPilotInstance`
  (found by ``SWARM_ARDUPILOT_DIR``; without it the test is skipped, naming the setting:
  ``conftest.ardupilot_or_skip``).

The real one runs at :data:`SPEEDUP`, the simulator at :data:`SIM_SPEEDUP` (what is measured
is sim time, the same at any speedup), from the same home. What only a fresh vehicle shows (arming
before it is ready, what a link gets before anyone asks) is measured once at start and kept
in :attr:`Backend.boot`; what only a vehicle on the ground shows (arming refusals in a mode)
in :attr:`Backend.ground`, when :meth:`Backend.airborne_guided` takes off. Every test then
asks for the state it needs (:meth:`Backend.airborne_guided` is idempotent), so the tests
of a module share one flight in any order. Durations are sim seconds, read from the
vehicle's ``time_boot_ms`` (GLOBAL_POSITION_INT at 10 Hz on SERIAL0); wall timeouts are
generous, for a loaded machine.
"""

from __future__ import annotations

import json
import math
import os
import time
from collections import Counter
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pytest
from conftest import GroundStation, ardupilot_or_skip, swarm

from protocol import mavlink as pm
from protocol.mavlink import mavlink2
from sitl_sim.ardupilot import ArduPilotInstance, Frame, free_instance

M = mavlink2
#: sim time over wall time of the real ArduPilot (ArduPlane's SITL holds about 10-12 here)
SPEEDUP = 10.0
#: the simulator's (it holds 40 here without effort)
SIM_SPEEDUP = 40.0
#: ArduPilot SITL's default home (CMAC)
HOME = (-35.363261, 149.165230, 584.0, 353.0)
#: the simulator's settings that give it the stock ArduPilot 4.6.2 parameters
SIM_SETTINGS: dict[str, dict[str, str]] = {
    "plane": {"airspeed_mps": "22", "airspeed_min_mps": "10", "airspeed_max_mps": "30",
              "loiter_radius_m": "80", "wp_radius_m": "50", "takeoff_alt_m": "50",
              "battery_mah": "3300", "gps_warmup_s": "60", "stream_defaults": "ardupilot"},
    "copter": {"copter_speed_mps": "10", "copter_accel_mps2": "2.5", "wp_radius_m": "2",
               "rtl_alt_m": "15", "battery_mah": "3300", "gps_warmup_s": "60",
               "stream_defaults": "ardupilot"},
}
#: the instance numbers the real vehicles take (free ones from here: away from swarms' 0..)
FIRST_INSTANCE = 40
#: the messages both backends can send, whose unasked rates are compared
COMPARED = ("GLOBAL_POSITION_INT", "ATTITUDE", "VFR_HUD", "SYS_STATUS", "GPS_RAW_INT",
            "SYSTEM_TIME", "BATTERY_STATUS", "MISSION_CURRENT")
#: a reach on a fresh vehicle: how long it may take to be ready (wall s)
READY_WALL_S = 90.0


def backend_params(slow: pytest.MarkDecorator) -> list[Any]:
    """The two backends as fixture params, both ``slow``: ``sim`` (test id ``bundled``) and
    ``ardupilot`` (id ``real``: ``pytest -k real`` runs only the real ArduPilot)."""
    return [pytest.param("sim", id="bundled", marks=slow),
            pytest.param("ardupilot", id="real", marks=slow)]


def dist_m(lat1: float, lon1: float, lat2: float, lon2: float) -> float:
    """Horizontal distance (m), equirectangular (good to cm over a few km)."""
    dn = math.radians(lat2 - lat1) * 6371000.0
    de = math.radians(lon2 - lon1) * 6371000.0 * math.cos(math.radians(lat1))
    return math.hypot(dn, de)


def offset(lat: float, lon: float, north_m: float, east_m: float) -> tuple[float, float]:
    """The point ``north_m``/``east_m`` from ``lat``/``lon`` (deg)."""
    return (lat + math.degrees(north_m / 6371000.0),
            lon + math.degrees(east_m / (6371000.0 * math.cos(math.radians(lat)))))


def gcs_heartbeat() -> Any:
    return M.MAVLink_heartbeat_message(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3)


@dataclass
class Backend:
    """One running vehicle (see the module docstring)."""

    name: str
    frame: str
    sysid: int
    urls: dict[str, str]
    stop: Callable[[], None]
    g0: GroundStation = field(init=False)
    g1: GroundStation = field(init=False)
    #: what the fresh vehicle answered and sent (module docstring)
    boot: dict[str, Any] = field(default_factory=dict)
    #: what it answered on the ground before the takeoff
    ground: dict[str, Any] = field(default_factory=dict)
    flying: bool = False
    #: wall seconds from start to the vehicle's first HEARTBEAT, and to ready to arm
    timings: dict[str, float] = field(default_factory=dict)
    #: what the tests measured, by behaviour (:func:`record`)
    measured: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        kw: dict[str, Any] = {"kind": self.frame, "target_system": self.sysid}
        self.g0 = GroundStation(self.urls["serial0"], **kw)
        self.g1 = GroundStation(self.urls["serial1"], sysid=self.sysid,
                                compid=pm.COMPANION_COMPONENT, name="companion", **kw)

    @property
    def mode_name(self) -> str:
        hb = self.g0.hb
        return pm.mode_name(hb.custom_mode, self.frame) if hb is not None else "?"

    # ------------------------------------------------------------------ reading
    def pump(self, timeout_s: float = 0.02,
             each: Callable[[str, Any], None] | None = None) -> list[Any]:
        """Read both links (both record what they read); SERIAL0's messages. ``each(link,
        m)`` is called on every message, ``link`` ``"serial0"`` or ``"serial1"``."""
        out = self.g0.pump(timeout_s)
        got1 = self.g1.pump(0.0)
        if each is not None:
            for m in out:
                each("serial0", m)
            for m in got1:
                each("serial1", m)
        return out

    def now_s(self) -> float:
        """The vehicle's time since boot (s), from the last GLOBAL_POSITION_INT on SERIAL0."""
        m = self.g0.last.get("GLOBAL_POSITION_INT")
        if m is None:
            m = self.g0.wait("GLOBAL_POSITION_INT", timeout_s=10)
        return float(m.time_boot_ms) / 1000.0

    def watch(self, sim_s: float, each: Callable[[str, Any], None] | None = None
              ) -> list[Any]:
        """Every GLOBAL_POSITION_INT of SERIAL0 over the next ``sim_s`` of sim time; ``each``
        as in :meth:`pump`."""
        t_end = self.now_s() + sim_s
        deadline = time.monotonic() + sim_s / SPEEDUP * 6 + 15
        gpis: list[Any] = []
        while time.monotonic() < deadline:
            for m in self.pump(0.02, each):
                if m.get_type() == "GLOBAL_POSITION_INT":
                    gpis.append(m)
                    if m.time_boot_ms / 1000.0 >= t_end:
                        return gpis
        raise AssertionError(f"{self.name}: {sim_s} s of sim time did not pass in time")

    def position(self) -> tuple[float, float, float]:
        """lat, lon (deg) and altitude above home (m) now."""
        self.pump(0.02)
        m = self.g0.last.get("GLOBAL_POSITION_INT") or self.g0.wait("GLOBAL_POSITION_INT")
        return m.lat * 1e-7, m.lon * 1e-7, m.relative_alt / 1000.0

    def texts_during(self, g: GroundStation, act: Callable[[], Any],
                     sim_s: float = 2.0) -> tuple[Any, list[str]]:
        """``act()``'s value and the STATUSTEXTs ``g`` reads from before it to ``sim_s``
        after it."""
        g.texts.clear()
        value = act()
        self.watch(sim_s)
        return value, list(g.texts)

    # ------------------------------------------------------------------ commanding
    def command(self, cmd: int, *params: float, on: str = "serial1") -> int:
        """A COMMAND_LONG from the companion (``serial1``) or the GCS; its ACK result."""
        g = self.g1 if on == "serial1" else self.g0
        return g.command(cmd, *params, timeout_s=10.0)

    def command_int(self, msg: Any, on: str = "serial1") -> int:
        g = self.g1 if on == "serial1" else self.g0
        return g.command_int(msg, timeout_s=10.0)

    def set_mode(self, name: str) -> None:
        number = pm.mode_number(name, self.frame)
        assert self.command(M.MAV_CMD_DO_SET_MODE, 1, number, on="serial0") == 0, name
        assert self.g0.wait_until(lambda: self.g0.hb.custom_mode == number, 10), name

    def arm_until_accepted(self) -> list[str]:
        """Arm, again every sim second until ACCEPTED; the refusal texts (in order)."""
        refusals: list[str] = []
        deadline = time.monotonic() + READY_WALL_S
        while time.monotonic() < deadline:
            self.g0.texts.clear()
            r = self.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1, on="serial0")
            if r == M.MAV_RESULT_ACCEPTED:
                return refusals
            self.watch(1.0)
            refusals += [t for t in self.g0.texts if t.startswith("Arm")]
        raise AssertionError(f"{self.name} {self.frame}: never armed; said {refusals[-5:]}")

    def airborne_guided(self) -> None:
        """Flying in GUIDED (a plane circling, a copter holding), taking off the first time:
        armed once it can be (a plane in MANUAL, a copter in GUIDED), disarmed, refused in a
        mode that does not arm (RTL, LAND; kept in :attr:`ground`), then a plane armed in
        TAKEOFF climbs to TKOFF_ALT (50 m), a copter armed in GUIDED takes off to 20 m."""
        if self.flying:
            if self.mode_name != "GUIDED":
                self.set_mode("GUIDED")
            return
        t0 = time.monotonic()
        fly_mode, unarmable = ("TAKEOFF", "RTL") if self.frame == "plane" else ("GUIDED", "LAND")
        self.set_mode("MANUAL" if self.frame == "plane" else fly_mode)  # armed, it stays
        self.ground["refusals"] = self.arm_until_accepted()
        self.timings["ready_wall_s"] = time.monotonic() - t0
        # ready, on the ground: disarmed again, a mode that does not arm
        assert self.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 0, on="serial0") == 0
        self.set_mode(unarmable)
        self.ground[f"arm_in_{unarmable.lower()}"] = self.texts_during(
            self.g0, lambda: self.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1, on="serial0"))
        self.set_mode(fly_mode)
        self.arm_until_accepted()
        if self.frame == "plane":  # TAKEOFF climbs to TKOFF_ALT at once
            assert self.g0.wait_until(lambda: self.position()[2] > 45.0, 60)
            self.set_mode("GUIDED")
        else:
            assert self.command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 20,
                                on="serial0") == 0
            # the takeoff ends at 20 m (ArduCopter then resets GUIDED's speeds to WPNAV_*)
            assert self.g0.wait_until(lambda: self.position()[2] > 19.5, 60)
            self.watch(3.0)
        self.flying = True

    # ------------------------------------------------------------------ start, stop
    def record_boot(self) -> None:
        """What a fresh vehicle answers and sends: arming (a copter in GUIDED), a HOME_POSITION
        request before home is set, and every link's streams before anyone asks (about 6 s of
        sim time, counted in autopilot HEARTBEATs); then SERIAL0 asks for 10 Hz positions."""
        g0, g1 = self.g0, self.g1
        hb = g0.wait("HEARTBEAT", lambda m: m.get_srcComponent() == 1, 30)
        self.boot["first_mode"] = pm.mode_name(hb.custom_mode, self.frame)
        g0.send(gcs_heartbeat())
        if self.frame == "copter":
            self.boot["guided_at_boot"] = self.command(
                M.MAV_CMD_DO_SET_MODE, 1, pm.mode_number("GUIDED", "copter"), on="serial0")
        g0.texts.clear()
        self.boot["arm"] = self.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1, on="serial0")
        g0.last.pop("HOME_POSITION", None)
        self.boot["home_request"] = self.command(M.MAV_CMD_REQUEST_MESSAGE,
                                                 M.MAVLINK_MSG_ID_HOME_POSITION, on="serial0")
        g0.wait_until(lambda: "HOME_POSITION" in g0.last, 0.2)
        self.boot["home_sent"] = "HOME_POSITION" in g0.last
        for g in (g0, g1):  # what is buffered from before: not part of the window
            for _ in range(100):
                if not g.pump(0.0):
                    break
        counts = {"serial0": Counter[str](), "serial1": Counter[str]()}
        deadline = time.monotonic() + 30
        while min(c["beats"] for c in counts.values()) < 8 and time.monotonic() < deadline:
            for name, g in (("serial0", g0), ("serial1", g1)):
                for m in g.pump(0.01):
                    counts[name][m.get_type()] += 1
                    if m.get_type() == "HEARTBEAT" and m.get_srcComponent() == 1:
                        counts[name]["beats"] += 1
        self.boot["arm_texts"] = [t for t in g0.texts if t.startswith("Arm")]
        # per link, per autopilot HEARTBEAT (1 Hz of sim time): Hz
        self.boot["unasked"] = {name: {k: v / c["beats"] for k, v in c.items() if k != "beats"}
                                for name, c in counts.items()}
        beats = {name: c["beats"] for name, c in counts.items()}
        self.boot["stream_window_beats"] = beats
        self.boot["gpi_interval_ack"] = self.command(
            M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, 100_000,
            on="serial0")
        if self.frame == "copter":  # a few sim seconds on: GPS, but no position estimate yet
            self.boot["arm_again"] = self.texts_during(
                g0, lambda: self.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1, on="serial0"), 0.5)

    def close(self) -> None:
        for g in (self.g0, self.g1):
            g.close()
        self.stop()


# ------------------------------------------------------------------------ the two backends


def _start_sim(frame: Frame, tmp: Path) -> Backend:
    sets = [a for k, v in SIM_SETTINGS[frame].items() for a in ("--vehicle-set", f"{k}={v}")]
    lat, lon, alt, hdg = HOME
    t0 = time.monotonic()
    p = swarm("vehicle", "--instance", "0", "--base-port", "0", "--frame", frame,
              "--speedup", str(SIM_SPEEDUP), "--no-gcs", f"--home={lat},{lon},{alt},{hdg}",
              *sets)
    assert p.stdout is not None
    line = p.stdout.readline()
    ready = json.loads(line)
    assert ready["ready"], line
    ports = ready["ports"]

    def stop() -> None:
        p.terminate()
        try:
            p.wait(10)
        except Exception:  # noqa: BLE001 - a vehicle that does not stop is killed
            p.kill()
            p.wait(10)

    url = f"tcp:127.0.0.1:{ports['serial0']}"
    b = Backend("sim", frame, int(ready["sysid"]),
                {"serial0": url, "serial1": f"tcp:127.0.0.1:{ports['serial1']}",
                 "listen": url}, stop)
    b.timings["start_wall_s"] = time.monotonic() - t0
    return b


def _start_ardupilot(frame: Frame, tmp: Path) -> Backend:
    binaries = ardupilot_or_skip(frame)
    inst = ArduPilotInstance(binaries, frame, free_instance(FIRST_INSTANCE), tmp / frame,
                             home=HOME, speedup=SPEEDUP).start()
    b = Backend("ardupilot", frame, inst.sysid,
                {"serial0": inst.url("serial0"), "serial1": inst.url("serial1"),
                 "listen": inst.url("serial2")}, lambda: None)
    b.stop = lambda: _stop_instance(inst)
    b.timings["start_wall_s"] = inst.boot_wall_s
    return b


def _stop_instance(inst: ArduPilotInstance) -> None:
    inst.stop()


def running(name: str, frame: Frame, tmp: Path) -> Iterator[Backend]:
    """A module fixture's body: backend ``name`` of ``frame`` started, its boot recorded,
    yielded, closed (and what it measured written, :func:`record`)."""
    b = (_start_sim if name == "sim" else _start_ardupilot)(frame, tmp)
    try:
        b.record_boot()
        yield b
    finally:
        b.close()
        _write_record(b)


#: the folder the measurements go to, one JSON file per backend and frame (unset: nowhere)
OUT_ENV = "SWARM_CONFORMANCE_OUT"


def record(b: Backend, behaviour: str, values: dict[str, Any]) -> None:
    """Keep what a test measured of ``behaviour`` (written when the backend closes, if
    ``$SWARM_CONFORMANCE_OUT`` names a folder: how docs/results/conformance.md is made)."""
    b.measured[behaviour] = values


def _write_record(b: Backend) -> None:
    out = os.environ.get(OUT_ENV)
    if not out:
        return
    path = Path(out) / f"{b.frame}_{b.name}.json"
    path.parent.mkdir(parents=True, exist_ok=True)
    old = json.loads(path.read_text()) if path.exists() else {}
    boot = {k: v for k, v in b.boot.items() if k != "unasked"}
    unasked = {link: {t: round(hz, 2) for t, hz in sorted(rates.items())}
               for link, rates in b.boot.get("unasked", {}).items()}
    ground = {k: list(v) if isinstance(v, tuple) else v for k, v in b.ground.items()}
    path.write_text(json.dumps({**old, **b.measured, "boot": boot, "unasked": unasked,
                                "ground": ground, "timings": b.timings}, indent=1,
                               default=str) + "\n")


# ------------------------------------------------------------------------ shared checks


def param_list(b: Backend) -> dict[str, Any]:
    """PARAM_REQUEST_LIST on SERIAL0: every PARAM_VALUE by name (the count must be met)."""
    g = b.g0
    g.send(M.MAVLink_param_request_list_message(b.sysid, 1))
    got: dict[str, Any] = {}
    count = -1
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline and len(got) != count:
        for m in b.pump(0.05):
            if m.get_type() == "PARAM_VALUE":
                got[pm.text_of(m.param_id)] = m
                count = m.param_count
    assert len(got) == count, f"{len(got)} of {count} parameters"
    return got


def param_read(b: Backend, name: str) -> Any:
    """PARAM_REQUEST_READ by name: its PARAM_VALUE."""
    b.g0.send(M.MAVLink_param_request_read_message(b.sysid, 1, name.encode(), -1))
    return b.g0.wait("PARAM_VALUE", lambda m: pm.text_of(m.param_id) == name, 10)


def rates_hz(b: Backend, sim_s: float, types: tuple[str, ...]) -> dict[str, dict[str, float]]:
    """How often each link receives each of ``types`` over the next ``sim_s`` (Hz of sim
    time): ``{"serial0": {type: Hz}, "serial1": {...}}``."""
    seen = {"serial0": Counter[str](), "serial1": Counter[str]()}
    b.pump(0.0)
    t0 = b.now_s()
    gp = b.watch(sim_s, lambda link, m: seen[link].update([m.get_type()]))
    span = gp[-1].time_boot_ms / 1000.0 - t0
    return {link: {t: c[t] / span for t in types} for link, c in seen.items()}
