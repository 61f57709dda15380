"""The compiled loops (the search core's and the ground truth's) built into their disk cache,
timed, for a process that starts others (the SITL launcher, the bench, the test session):
built once there, the children load them (~1 s) rather than each compiling them (~21 CPU s
after an install or an update). The build runs in two processes at once, this one and a
helper, each compiling about half of the loops (11 and 12 s here), so that on two cores it
takes about half the time; the helper's half is then loaded from the cache (or compiled
here if the helper failed). When this process's half loads from the cache, it loads the
other half too and stops the helper, rather than wait for its start-up."""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

from autonomy.core import kernels
from sitl_sim.truth import loops

#: how long a build must take to count as a compile rather than a load from the cache, s
COMPILE_S = 2.0
#: the helper's longest build, s (then it is stopped and this process builds its half)
HELPER_TIMEOUT_S = 300.0
#: what the helper builds: the peers' loops and the truth's
_HELPER = ("from autonomy.core import kernels; kernels.warm_up(1); "
           "from sitl_sim.truth import loops; loops.warm_up()")


def build_core_cache() -> float | None:
    """Compile or load every loop of :mod:`autonomy.core.kernels` and
    :mod:`sitl_sim.truth.loops`; the wall seconds it took if that was a compile (longer than
    :data:`COMPILE_S`), else None."""
    t0 = time.perf_counter()
    helper: subprocess.Popen[bytes] | None
    # the helper imports this very tree (the one whose sources key the cache)
    root = str(Path(kernels.__file__).resolve().parents[2])
    path = os.environ.get("PYTHONPATH")
    env = {**os.environ, "PYTHONPATH": root if not path else root + os.pathsep + path}
    try:
        helper = subprocess.Popen([sys.executable, "-c", _HELPER], stdin=subprocess.DEVNULL,
                                  stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                                  env=env)
    except OSError:
        helper = None  # this process builds it all
    kernels.warm_up(0)
    if helper is not None and time.perf_counter() - t0 < COMPILE_S:
        # this half came from the cache, so the rest likely does too: load it here (a
        # fraction of a second) rather than wait for the helper's start-up (about a second)
        t1 = time.perf_counter()
        kernels.warm_up(1)
        loops.warm_up()
        if time.perf_counter() - t1 < COMPILE_S:
            _stop(helper)
            return None
    if helper is not None:
        try:
            helper.wait(timeout=HELPER_TIMEOUT_S)
        except subprocess.TimeoutExpired:
            _stop(helper)
    kernels.warm_up(1)  # from the cache the helper wrote (or compiled now)
    loops.warm_up()
    took_s = time.perf_counter() - t0
    return took_s if took_s > COMPILE_S else None


def _stop(helper: subprocess.Popen[bytes]) -> None:
    """End the helper and reap it (numba writes each cache entry whole, so a stopped helper
    leaves none half-written)."""
    if helper.poll() is None:
        helper.kill()
    helper.wait()
