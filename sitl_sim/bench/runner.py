"""The bench's runs: every ``(method, seed)`` task of the fast simulation, over a pool.

:func:`run_bench` runs each ``(method, seed)`` pair with :func:`sitl_sim.fastsim.run` (the
ceiling ``oracle`` with :func:`sitl_sim.oracle.run_oracle`), in
parallel over processes (``concurrent.futures.ProcessPoolExecutor``); runs are independent
and deterministic, so the result does not depend on ``workers``. Nothing here prints;
progress is reported through an ``on_result`` callback.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable, Iterable, Sequence
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait

import numpy as np
from numpy.typing import NDArray

from autonomy.core.baselines import METHODS
from protocol.config import ConfigError
from protocol.mission import ScenarioConfig
from protocol.search import SearchConfig
from sitl_sim.fastsim import RunResult, run
from sitl_sim.oracle import ORACLE, run_oracle

#: every method the bench runs: the planners and baselines, and the ceiling
BENCH_METHODS: tuple[str, ...] = (*METHODS, ORACLE)

#: cost order used to schedule runs (slow first balances the pool)
_COST_ORDER = {"dmpc": 0, "dmpc-nopred": 1, "oracle": 2, "greedy": 3, "lawnmower": 4}

@dataclasses.dataclass(frozen=True)
class Task:
    """One run of the bench: a method, a seed and the configuration it runs with."""

    method: str
    seed: int
    scenario: ScenarioConfig
    search: SearchConfig
    label: str = ""
    #: the search area (nx, ny) bool (None: the whole grid); compared by its digest
    area: NDArray[np.bool_] | None = dataclasses.field(default=None, compare=False)

    @property
    def key(self) -> str:
        return self.label or self.method


def _run_task(task: Task) -> tuple[str, RunResult]:
    if task.method == ORACLE:
        return task.key, run_oracle(task.scenario, task.seed, task.area)
    return task.key, run(task.method, task.scenario, task.search, task.seed, area=task.area)


def run_tasks(
    tasks: Sequence[Task],
    *,
    workers: int = 2,
    on_result: Callable[[str, RunResult], None] | None = None,
    on_task: Callable[[Task, RunResult], None] | None = None,
) -> dict[str, list[RunResult]]:
    """Run ``tasks`` (in ``workers`` processes; 1 = in this process); ``on_result(key,
    result)`` and ``on_task(task, result)`` as each finishes (e.g. to store it).

    Returns ``{task.key: [RunResult sorted by seed]}``.
    """
    if workers < 1:
        raise ConfigError(f"workers: {workers} must be >= 1")
    out: dict[str, list[RunResult]] = {}
    ordered = sorted(tasks, key=lambda t: (_COST_ORDER.get(t.method, 9), t.seed))

    def take(task: Task, key: str, r: RunResult) -> None:
        out.setdefault(key, []).append(r)
        if on_task is not None:
            on_task(task, r)
        if on_result is not None:
            on_result(key, r)

    if workers == 1:
        for t in ordered:
            take(t, *_run_task(t))
    elif ordered:
        with ProcessPoolExecutor(max_workers=workers) as pool:
            futures = {pool.submit(_run_task, t): t for t in ordered}
            pending = set(futures)
            while pending:
                done, pending = wait(pending, return_when=FIRST_COMPLETED)
                for f in done:
                    take(futures[f], *f.result())
    for rs in out.values():
        rs.sort(key=lambda r: r.seed)
    return out


def run_bench(
    scenario: ScenarioConfig,
    search: SearchConfig,
    methods: Sequence[str] = METHODS,
    seeds: Iterable[int] = range(20),
    *,
    workers: int = 2,
    on_result: Callable[[str, RunResult], None] | None = None,
) -> dict[str, list[RunResult]]:
    """Every method in ``methods`` on every seed. Returns ``{method: [RunResult]}``."""
    bad = [m for m in methods if m not in METHODS]
    if bad:
        raise ConfigError(f"methods: unknown {bad}; known: {list(METHODS)}")
    seeds = list(seeds)
    tasks = [Task(m, s, scenario, search) for m in methods for s in seeds]
    return run_tasks(tasks, workers=workers, on_result=on_result)


class Stopwatch:
    """Wall time of the whole bench (a measurement, reported as ``wall_s``)."""

    def __init__(self) -> None:
        self.t0 = time.perf_counter()

    def elapsed_s(self) -> float:
        return time.perf_counter() - self.t0
