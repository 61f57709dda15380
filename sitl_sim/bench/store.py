"""The bench's runs on disk: each finished ``(method, seed)`` run, so that a long comparison
can be resumed after an interruption.

:class:`RunStore` keeps one file per run under ``DIR/runs/``, named by the task's label and
seed and keyed by a digest of everything the run depends on (method, seed, the scenario's
and the search config's every field, the search area's cells, :data:`FORMAT`): a run of
another configuration has another key and is never taken for this one. A file that
cannot be read back (cut short, from another version) is ignored with a log line and the
run is made again. Files are written whole (to a temporary name, then renamed).
"""

from __future__ import annotations

import contextlib
import dataclasses
import hashlib
import json
import logging
import os
import pickle
from pathlib import Path

import numpy as np

from sitl_sim.bench.runner import Task
from sitl_sim.fastsim import RunResult

log = logging.getLogger(__name__)

#: the stored format; a change of :class:`~sitl_sim.fastsim.RunResult` bumps it
FORMAT = 2


def task_key(task: Task) -> str:
    """A digest of everything ``task``'s result depends on."""
    doc = {"format": FORMAT, "method": task.method, "seed": task.seed, "label": task.label,
           "scenario": dataclasses.asdict(task.scenario),
           "search": dataclasses.asdict(task.search)}
    if task.area is not None:
        a = np.ascontiguousarray(task.area, dtype=bool)
        doc["area"] = [list(a.shape), hashlib.sha256(a.tobytes()).hexdigest()]
    return hashlib.sha256(json.dumps(doc, sort_keys=True, default=str).encode()).hexdigest()


class RunStore:
    """Finished runs under ``directory`` (made when the first is saved)."""

    def __init__(self, directory: str | Path) -> None:
        self.directory = Path(directory)

    def path(self, task: Task) -> Path:
        safe = "".join(c if c.isalnum() or c in "-_" else "_" for c in task.key)
        return self.directory / f"{safe}_{task.seed}_{task_key(task)[:16]}.pkl"

    def load(self, task: Task) -> RunResult | None:
        """``task``'s stored result, or None (not run yet, or unreadable: logged)."""
        p = self.path(task)
        if not p.is_file():
            return None
        try:
            with p.open("rb") as f:
                key, result = pickle.load(f)  # noqa: S301 - our own files, keyed
        except (OSError, EOFError, pickle.UnpicklingError, ValueError, TypeError,
                AttributeError) as exc:
            log.warning("bench: stored run %s unreadable (%s); running it again", p, exc)
            return None
        if key != task_key(task) or not isinstance(result, RunResult):
            log.warning("bench: stored run %s is not this task's; running it again", p)
            return None
        return result

    def save(self, task: Task, result: RunResult) -> None:
        """Store ``result`` of ``task`` whole (a temporary file renamed into place)."""
        self.directory.mkdir(parents=True, exist_ok=True)
        p = self.path(task)
        tmp = p.with_name(p.name + ".tmp")
        with tmp.open("wb") as f:
            pickle.dump((task_key(task), result), f, protocol=pickle.HIGHEST_PROTOCOL)
            f.flush()
            os.fsync(f.fileno())
        tmp.replace(p)

    def clear(self) -> int:
        """Remove every stored run; how many were removed."""
        n = 0
        for p in self.directory.glob("*.pkl"):
            with contextlib.suppress(OSError):
                p.unlink()
                n += 1
        return n
