"""The files a run's processes share: the resolved scenario, the intelligence report, homes.

Every process of a run loads the same ``scenario.toml`` (:func:`scenario_toml`, the resolved
scenario and search tables) and the agents the same ``intel.json`` (:func:`write_intel`, the
fast simulation's prior report for the seed). :func:`entry_homes` places each vehicle's home
at its entry cell.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import secrets
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from autonomy.agent.limits import pace_speeds_mps
from protocol.jsonfile import write_json
from protocol.mavlink import load_signing_key
from protocol.mission import entry_cells
from sitl_sim.errors import SitlError
from sitl_sim.truth.draw import make_world


def scenario_toml(scenario: Any, search: Mapping[str, Any],
                  agent: Mapping[str, Any] | None = None) -> str:
    """A scenario file (``[scenario]``, ``[search]``, ``[agent]``) holding exactly
    ``scenario``."""
    def val(v: Any) -> str:
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, (int, float)):
            return repr(v)
        if isinstance(v, str):
            return json.dumps(v)  # a JSON string is a valid TOML basic string
        if isinstance(v, (tuple, list)):
            return "[" + ", ".join(val(x) for x in v) + "]"
        raise SitlError(f"cannot write {v!r} to TOML")

    lines = ["# written by swarm sitl: the resolved scenario every process of the run loads",
             "[scenario]"]
    lines += [f"{f.name} = {val(getattr(scenario, f.name))}" for f in dataclasses.fields(scenario)]
    lines += ["", "[search]"]
    lines += [f"{k} = {val(v)}" for k, v in search.items()]
    if agent:
        lines += ["", "[agent]"]
        lines += [f"{k} = {val(v)}" for k, v in agent.items()]
    return "\n".join(lines) + "\n"


def write_intel(scenario: Any, seed: int, path: str | Path) -> dict[str, Any]:
    """Write the prior intelligence report the agents start from, as JSON.

    It is :func:`sitl_sim.truth.draw.make_world`'s report for ``seed`` -- the same seed
    streams as the fast simulation and the world process -- taken ``report_age_s``
    before the UAVs enter.
    """
    _targets, report, _rt, _rs = make_world(scenario, int(seed))
    doc_ = {
        "seed": int(seed),
        "report_xy_m": np.asarray(report, dtype=np.float64).round(3).tolist(),
        "sigma_m": float(scenario.report_sigma_m),
        "age_s": float(scenario.report_age_s),
        "cell_m": float(scenario.cell_m),
        "grid": list(scenario.shape),
    }
    write_json(path, doc_)
    return doc_


def entry_homes(scenario: Any) -> list[tuple[float, float, float, float]]:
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
