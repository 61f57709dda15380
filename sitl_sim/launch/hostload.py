"""The host's CPU use over a run, from ``/proc/stat``: busy, idle and stolen shares.

A virtual machine's hypervisor can take CPU from it ("steal"): the guest's processes
then wait for a core although ``top`` shows them idle-free, and every wall-clock latency
measured meanwhile grows. The launcher samples the counters when the search starts and
when it ends, so a report says how much of the machine the run actually had. Linux only:
elsewhere (no ``/proc/stat``) :func:`read_cpu_times` returns None and so does the share.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

PROC_STAT = Path("/proc/stat")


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
