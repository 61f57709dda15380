"""Where the world keeps its run record: trajectories, cell visits and target tracks.

The record grows with the run (a point per vehicle every ``track_period_s``, a row per
reading, the targets' positions at every step). :class:`MemoryRecord` keeps it in lists
(tests, short runs); :class:`FileRecord` appends it as JSON lines to a file in the run's
directory, so the world's resident memory stays flat over a long run, and reads it back
once when ``world.json`` is written. Both give the same :meth:`load` result.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import IO, Any, Protocol

from sitl_sim.errors import SimError


class RunRecord(Protocol):
    """What :class:`~sitl_sim.world.model.WorldModel` appends to and reads back."""

    def track(self, uav: int, row: list[float]) -> None:
        """A trajectory point ``[t_s, north_m, east_m, alt_m]``."""

    def visit(self, uav: int, row: list[float]) -> None:
        """A cell visit ``[t_s, step, ix, iy, n_detected]``."""

    def targets(self, t_s: float, xy_m: list[list[float]]) -> None:
        """The targets' positions ``(n_targets, 2)`` at sim time ``t_s``."""

    def load(self) -> dict[str, Any]:
        """``{"tracks": {uav: rows}, "visits": {uav: rows}, "target_t_s": [...],
        "target_xy_m": [...]}`` in the order appended."""


class MemoryRecord:
    """The run record in lists."""

    def __init__(self) -> None:
        self._tracks: dict[int, list[list[float]]] = {}
        self._visits: dict[int, list[list[float]]] = {}
        self._t_s: list[float] = []
        self._xy: list[list[list[float]]] = []

    def track(self, uav: int, row: list[float]) -> None:
        self._tracks.setdefault(uav, []).append(row)

    def visit(self, uav: int, row: list[float]) -> None:
        self._visits.setdefault(uav, []).append(row)

    def targets(self, t_s: float, xy_m: list[list[float]]) -> None:
        self._t_s.append(t_s)
        self._xy.append(xy_m)

    def load(self) -> dict[str, Any]:
        return {"tracks": self._tracks, "visits": self._visits, "target_t_s": self._t_s,
                "target_xy_m": self._xy}


class FileRecord:
    """The run record as JSON lines ``["t"|"v"|"x", key, row]`` in ``path`` (truncated at
    start). Buffered: a crash loses at most the buffer's last lines, never the file."""

    def __init__(self, path: Path) -> None:
        self.path = Path(path)
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._f: IO[str] | None = self.path.open("w", encoding="utf-8")
        except OSError as exc:
            raise SimError(f"cannot write the run record {self.path}: {exc}") from exc

    def _write(self, kind: str, key: float, row: list[Any]) -> None:
        if self._f is not None:
            self._f.write(json.dumps([kind, key, row], separators=(",", ":")) + "\n")

    def track(self, uav: int, row: list[float]) -> None:
        self._write("t", uav, row)

    def visit(self, uav: int, row: list[float]) -> None:
        self._write("v", uav, row)

    def targets(self, t_s: float, xy_m: list[list[float]]) -> None:
        self._write("x", t_s, xy_m)

    def load(self) -> dict[str, Any]:
        mem = MemoryRecord()
        if self._f is not None:
            self._f.flush()
        with self.path.open(encoding="utf-8") as f:
            for line in f:
                try:
                    kind, key, row = json.loads(line)
                except (ValueError, TypeError):
                    continue  # a line cut short by a crash
                if kind == "t":
                    mem.track(int(key), row)
                elif kind == "v":
                    mem.visit(int(key), row)
                elif kind == "x":
                    mem.targets(float(key), row)
        return mem.load()

    def close(self) -> None:
        if self._f is not None:
            self._f.close()
            self._f = None
