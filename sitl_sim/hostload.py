"""The host's CPU over a run: busy, idle and stolen shares (``/proc/stat``), and its speed.

A virtual machine's hypervisor can take CPU from it ("steal"): the guest's processes
then wait for a core although ``top`` shows them idle-free, and every wall-clock latency
measured meanwhile grows. The launcher samples the counters when the search starts and
when it ends, so a report says how much of the machine the run actually had. Linux only:
elsewhere (no ``/proc/stat``) :func:`read_cpu_times` returns None and so does the share.
:func:`group_cpu_s` reads the CPU seconds of process groups (``/proc/<pid>/stat``), what
the launcher measures its children's load by. :func:`calibration_ms` times a fixed kernel:
the reference a timing is read against.
"""

from __future__ import annotations

import os
import time
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

PROC_STAT = Path("/proc/stat")
PROC = Path("/proc")
#: clock ticks per second of ``/proc``'s CPU counters
CLOCK_TICKS = os.sysconf("SC_CLK_TCK") if hasattr(os, "sysconf") else 100


@dataclass(frozen=True)
class CpuTimes:
    """The aggregate ``cpu`` line of ``/proc/stat``, in clock ticks."""

    user: int
    nice: int
    system: int
    idle: int
    iowait: int
    irq: int
    softirq: int
    steal: int

    @property
    def total(self) -> int:
        return (self.user + self.nice + self.system + self.idle + self.iowait + self.irq
                + self.softirq + self.steal)


def parse_cpu_line(line: str) -> CpuTimes | None:
    """The ``cpu  u n s i w x y st ...`` line; None if it is not one."""
    parts = line.split()
    if len(parts) < 9 or parts[0] != "cpu":
        return None
    try:
        vals = [int(v) for v in parts[1:9]]
    except ValueError:
        return None
    return CpuTimes(*vals)


def read_cpu_times(path: Path = PROC_STAT) -> CpuTimes | None:
    """The host's CPU counters now, or None where there is no ``/proc/stat``."""
    try:
        with path.open() as f:
            return parse_cpu_line(f.readline())
    except OSError:
        return None


def cpu_share(a: CpuTimes | None, b: CpuTimes | None) -> dict[str, float] | None:
    """Shares (percent of all CPU time between samples ``a`` and ``b``): ``busy_pct``
    (user, nice, system, irq), ``idle_pct`` (idle, iowait) and ``steal_pct``."""
    if a is None or b is None:
        return None
    total = b.total - a.total
    if total <= 0:
        return None
    busy = (b.user - a.user) + (b.nice - a.nice) + (b.system - a.system) + (
        b.irq - a.irq) + (b.softirq - a.softirq)
    idle = (b.idle - a.idle) + (b.iowait - a.iowait)
    return {"busy_pct": round(100.0 * busy / total, 1),
            "idle_pct": round(100.0 * idle / total, 1),
            "steal_pct": round(100.0 * (b.steal - a.steal) / total, 1)}


def parse_proc_stat(text: str) -> tuple[int, int, int] | None:
    """``(pid, pgrp, utime + stime ticks)`` of a ``/proc/<pid>/stat`` line; None if it is not
    one. The command name (field 2, in parentheses) may hold spaces and parentheses: the
    fields are counted after its last ``)``."""
    head, sep, rest = text.rpartition(")")
    if not sep:
        return None
    parts = rest.split()
    try:
        pid = int(head.split("(", 1)[0])
        # after the name: state, ppid, pgrp, session, tty, tpgid, flags, minflt, cminflt,
        # majflt, cmajflt, utime, stime (fields 3..15 of proc(5))
        return pid, int(parts[2]), int(parts[11]) + int(parts[12])
    except (ValueError, IndexError):
        return None


def group_cpu_s(pgids: Iterable[int], proc: Path = PROC) -> dict[int, float]:
    """CPU seconds (user + system) used so far by the live processes of each process
    group in ``pgids``: ``{pgid: seconds}`` (0.0 for a group with no live process). Reaped
    processes no longer count (their time is their parent's ``cutime``)."""
    want = {int(g): 0.0 for g in pgids}
    if not want:
        return want
    try:
        entries = [e for e in os.listdir(proc) if e.isdigit()]
    except OSError:
        return want
    for e in entries:
        try:
            text = (proc / e / "stat").read_text()
        except OSError:
            continue  # gone meanwhile
        got = parse_proc_stat(text)
        if got is not None and got[1] in want:
            want[got[1]] += got[2] / CLOCK_TICKS
    return want


def self_cpu_s() -> float:
    """CPU seconds (user + system) of this process, all its threads."""
    t = os.times()
    return t.user + t.system


#: the calibration kernel's Python part: ``sum(range(CAL_PY_N))``
CAL_PY_N = 1_000_000
#: the calibration kernel's numpy part: ``CAL_NP_REPS`` products of two 200 x 200 matrices
CAL_NP_REPS = 20


def calibration_ms(repeats: int = 5) -> float:
    """The host's speed now: the best of ``repeats`` wall times (ms) of a fixed kernel --
    ``sum(range(1e6))`` in Python plus 20 products of two 200 x 200 float64 matrices in
    numpy (one thread's work). Printed beside a timing, it says how fast the machine was
    when the timing was taken: two runs compare by the ratio of their figures to it."""
    a = np.random.default_rng(0).standard_normal((200, 200))
    best = float("inf")
    for _ in range(max(1, repeats)):
        t = time.perf_counter()
        sum(range(CAL_PY_N))
        b = a
        for _ in range(CAL_NP_REPS):
            b = a @ b
            b /= np.abs(b).max()
        best = min(best, time.perf_counter() - t)
    return round(1000.0 * best, 2)
