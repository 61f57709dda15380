"""What the web view draws, as one JSON-able snapshot of a :class:`SwarmPicture`.

:class:`SnapshotBuilder` turns the picture into grid coordinates (``x`` east, ``y``
north, in cells from the area's south-west corner; a cell's centre is at ``ix + 0.5``) with
the mission's :class:`~protocol.geodesy.AreaFrame`, and keeps what the picture does not:
each UAV's track in grid coordinates (converted once per new position) and the curves of
coverage (cells the UAVs' target cells reached) and of confirmed targets over the steps.
Pure apart from the numbers it is given; the server calls :meth:`SnapshotBuilder.build`.
"""

from __future__ import annotations

import base64
import math
from typing import Any

import numpy as np

from autonomy.ground.picture import SwarmPicture
from protocol.area import SearchArea
from protocol.geodesy import AreaFrame


def _r(v: float, nd: int = 2) -> float:
    return round(float(v), nd)


class SnapshotBuilder:
    """Snapshots of one mission's picture (see the module docstring)."""

    def __init__(self, frame: AreaFrame, frame_kind: str = "plane") -> None:
        self.frame = frame
        self.kind = frame_kind
        self.cell_m = frame.cell_m
        nx, ny = frame.shape
        self.visited = np.zeros((nx, ny), dtype=bool)
        self._tracks: dict[int, list[list[float]]] = {}
        self._track_seen: dict[int, int] = {}
        self.curve_step: list[int] = []
        self.curve_cov: list[float] = []
        self.curve_targets: list[int] = []
        self._area_key: Any = None
        self._area: list[dict[str, Any]] = []
        self._belief_key: Any = None
        self._belief: dict[str, Any] | None = None

    def xy(self, lat: Any, lon: Any) -> tuple[np.ndarray, np.ndarray]:
        n, e, _ = self.frame.latlon_to_ned(lat, lon)
        return np.atleast_1d(e) / self.cell_m, np.atleast_1d(n) / self.cell_m

    def _zones(self, area: SearchArea | None) -> list[dict[str, Any]]:
        out = []
        for z in () if area is None else area.zones:
            if z.is_circle:
                assert z.centre is not None
                x, y = self.xy(*z.centre)
                out.append({"include": z.include, "circle": [_r(x[0]), _r(y[0]),
                                                              _r(z.radius_m / self.cell_m)]})
            else:
                x, y = self.xy([p[0] for p in z.vertices], [p[1] for p in z.vertices])
                out.append({"include": z.include,
                            "ring": [[_r(a), _r(b)] for a, b in zip(x, y, strict=True)]})
        return out

    def build(self, picture: SwarmPicture) -> dict[str, Any]:
        nx, ny = self.frame.shape
        uavs = []
        step = -1
        t_s = 0.0
        for v in picture.live():
            s = v.state
            if s is not None:
                step = max(step, s.step)
                t_s = max(t_s, s.sim_time_us * 1e-6)
                if s.armed:
                    ix, iy = int(s.cell[0]), int(s.cell[1])
                    if 0 <= ix < nx and 0 <= iy < ny:
                        self.visited[ix, iy] = True
            tr = self._tracks.setdefault(v.uav, [])
            fresh = min(v.track_total - self._track_seen.get(v.uav, 0), len(v.track))
            if fresh > 0:
                new = list(v.track)[-fresh:]
                x, y = self.xy([p[0] for p in new], [p[1] for p in new])
                tr.extend([_r(a), _r(b)] for a, b in zip(x, y, strict=True))
                del tr[:-4000]
                self._track_seen[v.uav] = v.track_total
            plan = []
            if v.plan is not None:
                plan = [[int(c[0]) + 0.5, int(c[1]) + 0.5] for c in np.asarray(v.plan.cells)]
                st = v.plan.start
                plan.insert(0, [st[0] + 0.5, st[1] + 0.5])
            uavs.append({"uav": v.uav, "alive": v.alive, "track": tr, "plan": plan,
                         "pos": tr[-1] if tr else None})
        n_conf = 0
        targets = []
        if picture.targets is not None:
            for t in picture.targets.targets():
                x, y = self.xy(t["lat_deg"], t["lon_deg"])
                targets.append({"id": t["id"], "x": _r(x[0]), "y": _r(y[0]),
                                "sigma": _r(t["sigma_m"] / self.cell_m), "p": _r(t["p"])})
            n_conf = len(targets)
        if step >= 0 and (not self.curve_step or step > self.curve_step[-1]):
            self.curve_step.append(step)
            self.curve_cov.append(_r(self.visited.mean(), 4))
            self.curve_targets.append(n_conf)
        truth = None
        if picture.truth is not None and picture.truth.pos_e7.size:
            p = picture.truth.pos_e7.astype(np.float64) * 1e-7
            x, y = self.xy(p[:, 0], p[:, 1])
            truth = [[_r(a), _r(b)] for a, b in zip(x, y, strict=True)]
        area_msg = picture.area
        key = None if area_msg is None else (area_msg.sim_time_us, area_msg.uav)
        if key != self._area_key:
            self._area_key = key
            self._area = self._zones(None if area_msg is None else area_msg.to_area())
        cm = picture.coarse_map()
        if cm is not None and cm[0] != self._belief_key:
            bstep, arr = cm
            self._belief_key = bstep
            a = np.asarray(arr, dtype=np.float64)
            top = float(a.max()) if a.size else 1.0
            top = top if math.isfinite(top) and top > 0 else 1.0
            # the page's colour scale is relative to the maximum: 8 bits of it per cell,
            # C order (ix-major), base64 (a tenth of the JSON list's size and time)
            q = np.clip(np.round(a / top * 255.0), 0, 255).astype(np.uint8)
            self._belief = {"step": int(bstep), "shape": list(a.shape), "max": top,
                            "u8": base64.b64encode(q.tobytes()).decode("ascii")}
        agree_step, agree = picture.agreement()
        return {
            "grid": [nx, ny], "step": step, "t_s": _r(t_s, 1), "uavs": uavs,
            "targets": targets, "truth": truth, "area": self._area,
            "area_effective_step": None if area_msg is None else area_msg.effective_step,
            "belief": self._belief,
            "curves": {"step": self.curve_step[-2000:], "coverage": self.curve_cov[-2000:],
                       "targets": self.curve_targets[-2000:]},
            "table": picture.rows(self.kind),
            "agreement": {"step": agree_step, "agree": agree},
        }
