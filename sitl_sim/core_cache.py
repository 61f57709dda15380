"""The compiled loops (the search core's and the ground truth's) built into their disk cache,
timed, for a process that starts others (the SITL launcher, the bench): built once there,
the children load them (~1 s) rather than each compiling them (~16 CPU s after an install
or an update)."""

from __future__ import annotations

import time

from autonomy.core import kernels
from sitl_sim.truth import loops

#: how long a build must take to count as a compile rather than a load from the cache, s
COMPILE_S = 2.0


def build_core_cache() -> float | None:
    """Compile or load every loop of :mod:`autonomy.core.kernels` and
    :mod:`sitl_sim.truth.loops`; the wall seconds it took if that was a compile (longer than
    :data:`COMPILE_S`), else None."""
    t0 = time.perf_counter()
    kernels.warm_up()
    loops.warm_up()
    took_s = time.perf_counter() - t0
    return took_s if took_s > COMPILE_S else None
