"""The loops' cache build: with or without its helper process, every loop is built."""

from __future__ import annotations

import sys

import numba
import pytest

from autonomy.core import kernels
from sitl_sim import core_cache
from sitl_sim.truth import loops


def _dispatchers() -> list[numba.core.registry.CPUDispatcher]:
    mods = (kernels, loops)
    return [f for m in mods for f in vars(m).values()
            if isinstance(f, numba.core.registry.CPUDispatcher) and f.signatures]


@pytest.mark.parametrize("executable", [sys.executable, "/nonexistent/python"])
def test_every_loop_is_built_with_or_without_the_helper(
        executable: str, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(core_cache.sys, "executable", executable)
    took = core_cache.build_core_cache()  # the session built the cache: loaded, not compiled
    assert took is None
    names = {f.py_func.__name__ for f in _dispatchers()}
    assert {"_separable_reflect", "fold_looked_cells", "_peer_context",
            "_competition_penalties", "_peer_decision", "move_segments",
            "footprint_looks"} <= names, names
