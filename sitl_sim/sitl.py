"""The multi-process SITL swarm: process specs, supervision, ports, report aggregation.

``swarm sitl`` (:mod:`sitl_sim.sitl_cli`) is a thin shell over this module:

* :class:`Supervisor` runs child processes (each in its own process group, its stdout and
  stderr in ``<log_dir>/<name>.log``), reaps them as they exit, reports unexpected exits
  (name, exit code, last log lines) and stops them all -- SIGTERM to the group, then
  SIGKILL after a timeout -- so none is left behind.
* :func:`check_ports_free` fails with :class:`~sitl_sim.errors.PortInUseError` naming the
  port and its user before anything is started.
* :func:`max_cim_divergence`, :func:`percentiles` and :func:`aggregate_report` turn the
  children's output files (``world.json``, ``agent<I>.json``, ``agent<I>_cim.npz``) into
  ``report.json``.

Nothing here prints or exits; progress goes through callbacks.
"""

from __future__ import annotations

import ctypes
import errno
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from collections import deque
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

import numpy as np

from sitl_sim.errors import PortInUseError, SitlError

#: roles of the swarm's children
ROLES = ("world", "vehicle", "agent", "other")


# ----------------------------------------------------------------------------- processes


@dataclass(frozen=True)
class ProcSpec:
    """One child process to run.

    ``critical``: its unexpected exit ends the run (world, vehicles); an agent is not
    critical -- the others keep searching and its exit is only reported.
    """

    name: str
    argv: tuple[str, ...]
    role: str = "other"
    critical: bool = True
    env: Mapping[str, str] | None = None
    cwd: str | None = None

    def __post_init__(self) -> None:
        if not self.name or "/" in self.name or self.name.startswith("."):
            raise SitlError(f"child name {self.name!r} is not a valid file name")
        if not self.argv:
            raise SitlError(f"child {self.name}: empty argv")
        if self.role not in ROLES:
            raise SitlError(f"child {self.name}: role {self.role!r} is not one of {ROLES}")


def swarm_argv(*args: str) -> tuple[str, ...]:
    """``python -m autonomy.cli <args>`` with this interpreter."""
    return (sys.executable, "-m", "autonomy.cli", *args)


@dataclass(frozen=True)
class ChildExit:
    """How a child ended.

    ``expected``: the supervisor stopped it (or it was told to finish); ``returncode`` is
    negative for a signal (``-15`` SIGTERM, ``-9`` SIGKILL), as in :mod:`subprocess`.
    ``killed``: SIGTERM was not enough and SIGKILL was sent.
    """

    name: str
    role: str
    pid: int
    returncode: int
    expected: bool
    killed: bool
    wall_s: float
    log_tail: tuple[str, ...] = ()

    @property
    def crashed(self) -> bool:
        """Ended on its own with a non-zero code, or by a signal nobody here sent."""
        return not self.expected and self.returncode != 0

    def describe(self) -> str:
        rc = self.returncode
        how = f"signal {signal.Signals(-rc).name}" if rc < 0 and -rc in _SIGNUMS else f"rc {rc}"
        return f"{self.name} ({self.role}, pid {self.pid}) exited with {how}"

    def to_dict(self) -> dict[str, Any]:
        return {
            "name": self.name,
            "role": self.role,
            "pid": self.pid,
            "returncode": self.returncode,
            "expected": self.expected,
            "crashed": self.crashed,
            "killed": self.killed,
            "wall_s": round(self.wall_s, 3),
            "log_tail": list(self.log_tail),
        }


_SIGNUMS = {int(s) for s in signal.Signals}


@dataclass
class _Child:
    spec: ProcSpec
    proc: subprocess.Popen[bytes]
    log: IO[bytes]
    log_path: Path
    t0: float
    expected: bool = False
    killed: bool = False


def _set_pdeathsig() -> None:  # pragma: no cover - runs in the child before exec
    # Linux: the child gets SIGTERM if the launcher dies without cleaning up (SIGKILL).
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(1, int(signal.SIGTERM), 0, 0, 0)  # PR_SET_PDEATHSIG = 1
    except (OSError, AttributeError):
        pass


def tail_lines(path: str | Path, n: int = 20, *, max_bytes: int = 64 * 1024) -> tuple[str, ...]:
    """The last ``n`` non-empty lines of a text file (decoded leniently), ``()`` if absent."""
    p = Path(path)
    try:
        with p.open("rb") as fh:
            fh.seek(0, os.SEEK_END)
            size = fh.tell()
            fh.seek(max(0, size - max_bytes))
            data = fh.read()
    except OSError:
        return ()
    lines = [ln.rstrip() for ln in data.decode("utf-8", "replace").splitlines() if ln.strip()]
    return tuple(lines[-n:])


class Supervisor:
    """Start, watch and stop child processes; never leaves one running or unreaped.

    Each child runs in its own session (process group), so a signal reaches whatever it
    spawned too, and a Ctrl-C in the launcher's terminal does not hit the children
    directly: the launcher decides the order in which they stop. Thread-safe.
    Use as a context manager: leaving it stops every child.
    """

    def __init__(
        self,
        log_dir: str | Path,
        *,
        tail_n: int = 20,
        term_timeout_s: float = 5.0,
        die_with_parent: bool = True,
    ) -> None:
        self.log_dir = Path(log_dir)
        self.log_dir.mkdir(parents=True, exist_ok=True)
        self.tail_n = int(tail_n)
        self.term_timeout_s = float(term_timeout_s)
        self.die_with_parent = bool(die_with_parent)
        self._lock = threading.RLock()
        self._children: dict[str, _Child] = {}
        self._exits: dict[str, ChildExit] = {}
        self._new: deque[ChildExit] = deque()

    # -- starting
    def start(self, spec: ProcSpec) -> int:
        """Start ``spec``; returns its pid. Raises :class:`SitlError` on a duplicate name
        or if the executable cannot be run."""
        with self._lock:
            if spec.name in self._children:
                raise SitlError(f"a child named {spec.name!r} was already started")
            log_path = self.log_dir / f"{spec.name}.log"
            log = log_path.open("ab", buffering=0)
            env = dict(os.environ)
            env.setdefault("PYTHONUNBUFFERED", "1")
            if spec.env:
                env.update(spec.env)
            try:
                proc = subprocess.Popen(
                    list(spec.argv),
                    stdin=subprocess.DEVNULL,
                    stdout=log,
                    stderr=subprocess.STDOUT,
                    env=env,
                    cwd=spec.cwd,
                    start_new_session=True,
                    preexec_fn=_set_pdeathsig if self.die_with_parent else None,
                )
            except OSError as exc:
                log.close()
                raise SitlError(f"cannot start {spec.name} ({spec.argv[0]}): {exc}") from None
            self._children[spec.name] = _Child(spec, proc, log, log_path, time.monotonic())
            return proc.pid

    # -- looking
    @property
    def names(self) -> list[str]:
        with self._lock:
            return list(self._children)

    def pid(self, name: str) -> int:
        return self._child(name).proc.pid

    def log_path(self, name: str) -> Path:
        return self._child(name).log_path

    def running(self, role: str | None = None) -> list[str]:
        """Names of children still running (optionally of one role); reaps the others."""
        self._reap_exited()
        with self._lock:
            return [
                n
                for n, c in self._children.items()
                if n not in self._exits and (role is None or c.spec.role == role)
            ]

    def is_running(self, name: str) -> bool:
        return name in self.running()

    def exits(self) -> list[ChildExit]:
        """Every child that has ended so far, in the order they were reaped."""
        self._reap_exited()
        with self._lock:
            return list(self._exits.values())

    def crashes(self) -> list[ChildExit]:
        return [e for e in self.exits() if e.crashed]

    def _child(self, name: str) -> _Child:
        with self._lock:
            try:
                return self._children[name]
            except KeyError:
                raise SitlError(f"no child named {name!r}") from None

    def _reap(self, c: _Child, rc: int) -> ChildExit:
        # caller holds the lock; rc is the leader's exit status
        name = c.spec.name
        if name in self._exits:
            return self._exits[name]
        # stragglers the child left in its group go too (they would outlive the run)
        _killpg(c.proc.pid, signal.SIGKILL)
        try:
            c.log.close()
        except OSError:
            pass
        ex = ChildExit(
            name=name,
            role=c.spec.role,
            pid=c.proc.pid,
            returncode=int(rc),
            expected=c.expected,
            killed=c.killed,
            wall_s=time.monotonic() - c.t0,
            log_tail=tail_lines(c.log_path, self.tail_n),
        )
        self._exits[name] = ex
        self._new.append(ex)
        return ex

    def _reap_exited(self) -> None:
        with self._lock:
            for c in self._children.values():
                if c.spec.name in self._exits:
                    continue
                rc = c.proc.poll()
                if rc is not None:
                    self._reap(c, rc)

    def poll(self) -> list[ChildExit]:
        """Reap children that have exited; returns the exits no earlier ``poll`` returned."""
        with self._lock:
            self._reap_exited()
            out = list(self._new)
            self._new.clear()
            return out

    def wait(self, name: str, timeout_s: float | None = None) -> ChildExit | None:
        """Wait for ``name`` to exit on its own; None on timeout (it keeps running)."""
        c = self._child(name)
        try:
            rc = c.proc.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            return None
        with self._lock:
            return self._reap(c, rc)

    # -- stopping
    def expect_exit(self, name: str) -> None:
        """Mark ``name``'s coming exit as wanted (e.g. an agent told to run N steps)."""
        with self._lock:
            self._child(name).expected = True

    def signal(self, name: str, sig: int) -> None:
        """Send ``sig`` to ``name``'s process group without marking the exit expected
        (fault injection: the exit then counts as a crash)."""
        c = self._child(name)
        with self._lock:
            if name not in self._exits:
                _killpg(c.proc.pid, sig)

    def stop(self, name: str, timeout_s: float | None = None) -> ChildExit:
        """SIGTERM ``name``'s group, SIGKILL it after ``timeout_s``; returns its exit."""
        return self.stop_many([name], timeout_s)[0]

    def stop_many(self, names: Iterable[str], timeout_s: float | None = None) -> list[ChildExit]:
        """Stop several children at once (SIGTERM all, wait, SIGKILL the stubborn)."""
        timeout = self.term_timeout_s if timeout_s is None else float(timeout_s)
        cs = [self._child(n) for n in names]
        with self._lock:
            for c in cs:
                if c.spec.name not in self._exits and c.proc.poll() is None:
                    c.expected = True
                    _killpg(c.proc.pid, signal.SIGTERM)
        deadline = time.monotonic() + timeout
        out: list[ChildExit] = []
        for c in cs:
            rc: int | None
            try:
                rc = c.proc.wait(timeout=max(0.0, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                with self._lock:
                    c.killed = True
                _killpg(c.proc.pid, signal.SIGKILL)
                rc = c.proc.wait()
            with self._lock:
                out.append(self._reap(c, rc))
        return out

    def stop_all(
        self, timeout_s: float | None = None, order: Sequence[str] = ("agent", "vehicle", "world",
                                                                      "other")
    ) -> list[ChildExit]:
        """Stop every running child, role by role in ``order`` (agents first, so nobody
        commands a vehicle that is gone; the world last, so it sees the whole run)."""
        out: list[ChildExit] = []
        for role in order:
            names = self.running(role)
            if names:
                out.extend(self.stop_many(names, timeout_s))
        rest = self.running()
        if rest:
            out.extend(self.stop_many(rest, timeout_s))
        return out

    def __enter__(self) -> Supervisor:
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop_all()


def _killpg(pid: int, sig: int) -> None:
    try:
        os.killpg(pid, sig)
    except ProcessLookupError:
        pass
    except PermissionError:  # pragma: no cover - pgid reused by someone else's process
        pass


# ----------------------------------------------------------------------------- ports


def port_free(port: int, host: str = "127.0.0.1", *, udp: bool = False) -> bool:
    """True if ``port`` can be bound on ``host`` right now (TCP, or UDP with ``udp``)."""
    kind = socket.SOCK_DGRAM if udp else socket.SOCK_STREAM
    with socket.socket(socket.AF_INET, kind) as s:
        if not udp:
            s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind((host, int(port)))
        except OSError as exc:
            if exc.errno in (errno.EADDRINUSE, errno.EACCES):
                return False
            raise
    return True


def check_ports_free(ports: Mapping[str, int], host: str = "127.0.0.1") -> None:
    """Raise :class:`PortInUseError` listing every TCP port of ``ports`` (what -> port)
    that is taken, with a hint to move them."""
    bad = []
    for what, port in ports.items():
        if not 1 <= int(port) <= 65535:
            raise PortInUseError(f"{what}: port {port} is out of range 1..65535")
        if not port_free(int(port), host):
            bad.append(f"{what} (tcp {host}:{port})")
    dup = _duplicates(ports)
    if dup:
        raise PortInUseError(f"ports assigned twice: {dup}")
    if bad:
        raise PortInUseError(
            "port(s) already in use: " + ", ".join(bad)
            + "; another swarm or SITL may be running -- stop it or move the ports with "
            "--base-port / --zenoh-port"
        )


def _duplicates(ports: Mapping[str, int]) -> dict[int, list[str]]:
    by: dict[int, list[str]] = {}
    for what, port in ports.items():
        by.setdefault(int(port), []).append(what)
    return {p: w for p, w in by.items() if len(w) > 1}


def wait_tcp_listening(
    port: int,
    host: str = "127.0.0.1",
    *,
    timeout_s: float = 10.0,
    alive: Any = None,
) -> bool:
    """Poll until something accepts on ``host:port`` (True) or ``timeout_s`` passes.

    ``alive``: optional callable; when it returns False the wait gives up early.
    The probe connection is closed straight away (a served TCP client may come and go).
    """
    deadline = time.monotonic() + timeout_s
    delay = 0.02
    while True:
        try:
            with socket.create_connection((host, int(port)), timeout=0.5):
                return True
        except OSError:
            pass
        if alive is not None and not alive():
            return False
        if time.monotonic() >= deadline:
            return False
        threading.Event().wait(delay)
        delay = min(delay * 1.5, 0.2)


# ----------------------------------------------------------------------------- report


@dataclass(frozen=True)
class Divergence:
    """Largest |p_i - p_j| between agents' finalized maps at their greatest common step."""

    value: float | None  # None when fewer than two agents have a common checkpoint
    step: int | None
    agents: tuple[int, ...]
    worst_pair: tuple[int, int] | None = None
    steps_by_agent: dict[int, list[int]] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        return {
            "value": self.value,
            "step": self.step,
            "agents": list(self.agents),
            "worst_pair": list(self.worst_pair) if self.worst_pair else None,
        }


def load_checkpoints(path: str | Path) -> dict[int, np.ndarray]:
    """``agent<I>_cim.npz`` -> ``{step: p (nx, ny)}``.

    Accepted layouts: arrays ``steps`` (K,) and ``p`` (K, nx, ny); or one array per
    checkpoint named ``p_<step>`` (or ``step_<step>``).
    """
    with np.load(Path(path)) as z:
        names = set(z.files)
        if "steps" in names and "p" in names:
            steps = np.asarray(z["steps"]).astype(np.int64).ravel()
            p = np.asarray(z["p"], dtype=np.float64)
            if p.ndim == 2:
                p = p[None]
            if p.shape[0] != steps.size:
                raise SitlError(f"{path}: {steps.size} steps but {p.shape[0]} maps")
            return {int(s): p[i] for i, s in enumerate(steps)}
        out: dict[int, np.ndarray] = {}
        for n in names:
            for pre in ("p_", "step_"):
                if n.startswith(pre) and n[len(pre):].isdigit():
                    out[int(n[len(pre):])] = np.asarray(z[n], dtype=np.float64)
        if not out:
            raise SitlError(f"{path}: no checkpoints (arrays {sorted(names)})")
        return out


def max_cim_divergence(maps: Mapping[int, Mapping[int, np.ndarray]]) -> Divergence:
    """``maps``: agent -> {step: p}. Compares every pair at the greatest step all have."""
    agents = tuple(sorted(a for a, m in maps.items() if m))
    steps_by = {a: sorted(maps[a]) for a in agents}
    if len(agents) < 2:
        return Divergence(None, None, agents, None, steps_by)
    common = set.intersection(*(set(maps[a]) for a in agents))
    if not common:
        return Divergence(None, None, agents, None, steps_by)
    k = max(common)
    worst = -1.0
    pair: tuple[int, int] | None = None
    for i, a in enumerate(agents):
        for b in agents[i + 1:]:
            pa, pb = maps[a][k], maps[b][k]
            if pa.shape != pb.shape:
                raise SitlError(f"agents {a} and {b} have maps of shapes {pa.shape}, {pb.shape}")
            d = float(np.max(np.abs(pa - pb)))
            if d > worst:
                worst, pair = d, (a, b)
    return Divergence(worst, int(k), agents, pair, steps_by)


def percentiles(values: Iterable[float], qs: Sequence[float] = (50, 99)) -> dict[str, Any]:
    """``{"p50": .., "p99": .., "n": ..}`` (None values when empty)."""
    v = np.asarray(list(values), dtype=np.float64)
    v = v[np.isfinite(v)]
    out: dict[str, Any] = {f"p{q:g}": (float(np.percentile(v, q)) if v.size else None) for q in qs}
    out["max"] = float(v.max()) if v.size else None
    out["n"] = int(v.size)
    return out
