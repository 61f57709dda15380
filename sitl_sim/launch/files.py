"""What the launcher derives for its children: homes, speed limits, the signing key.

:func:`entry_homes` places each vehicle's home at its entry cell; :func:`vehicle_speed_limits`
sets a simulated vehicle's limits to the scenario's paced legs; :func:`write_signing_key`
makes ``--secure``'s passphrase. (The mission file every child reads is
:meth:`protocol.mission.Mission.write`'s.)
"""

from __future__ import annotations

import math
import os
import secrets
from pathlib import Path

import numpy as np

from autonomy.agent.limits import pace_speeds_mps
from protocol.mavlink import load_signing_key
from protocol.mission import ScenarioConfig, entry_cells

#: a vehicle's home: (lat_deg, lon_deg, alt_m above WGS-84, heading_deg)
Home = tuple[float, float, float, float]


def entry_homes(scenario: ScenarioConfig) -> list[Home]:
    """Home ``(lat, lon, alt_m, heading_deg)`` of each UAV: its entry cell's centre on the
    bottom edge (:func:`protocol.mission.entry_cells`), facing north, at the altitude of
    the scenario's area origin (``origin_*``)."""
    frame = scenario.area_frame()
    out = []
    for ix, iy in entry_cells(scenario):
        lat, lon = frame.cell_to_latlon(np.int64(ix), np.int64(iy))
        out.append((float(lat), float(lon), float(scenario.origin_alt_m), 0.0))
    return out


def vehicle_speed_limits(frame: str, cell_m: float, step_s: float,
                         pace_max_mps: float) -> list[str]:
    """VehicleConfig overrides that let a vehicle fly the scenario's paced legs (as an owner
    sets AIRSPEED_MIN/MAX, or WPNAV_SPEED, on a real one; the agents' preflight checks them)."""
    straight, diag = pace_speeds_mps(cell_m, step_s, pace_max_mps)
    if frame == "plane":
        lo = min(20.0, math.floor(straight))
        hi = max(50.0, math.ceil(diag) + 1.0)
        cruise = min(max(40.0, lo), hi)
        return [f"airspeed_min_mps={lo:g}", f"airspeed_max_mps={hi:g}",
                f"airspeed_mps={cruise:g}"]
    return [f"copter_speed_mps={max(10.0, math.ceil(diag) + 1.0):g}"]


def write_signing_key(path: Path) -> bytes:
    """A fresh MAVLink 2 signing passphrase in ``path`` (mode 0600); returns its key
    (``sha256`` of the passphrase: what ``signing setup <passphrase>`` in MAVProxy uses)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "w") as f:
        f.write(secrets.token_urlsafe(18) + "\n")  # 24 characters: a passphrase
    return load_signing_key(path)
