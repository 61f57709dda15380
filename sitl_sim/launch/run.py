"""The multi-process SITL swarm: process specs, supervision, ports, report aggregation.

``swarm sitl`` (:mod:`sitl_sim.launch.cli`) is a thin shell over this module:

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

import contextlib
import ctypes
import errno
import math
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

from protocol.config import ConfigError, doc, load
from sitl_sim.errors import PortInUseError, SitlError
from sitl_sim.truth.draw import make_world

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
    #: niceness increment of the child (``os.nice``): > 0 yields the CPU to others
    nice: int = 0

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


def child_env() -> dict[str, str]:
    """Environment for ``swarm`` children: this checkout first on ``PYTHONPATH`` so they
    run the same code as the launcher even when the package is not installed."""
    root = str(Path(__file__).resolve().parents[1])
    old = os.environ.get("PYTHONPATH", "")
    return {"PYTHONPATH": root + (os.pathsep + old if old else "")}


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


def _preexec(die_with_parent: bool, nice: int) -> Any:
    if not die_with_parent and not nice:
        return None

    def fn() -> None:  # pragma: no cover - runs in the child before exec
        if die_with_parent:
            _set_pdeathsig()
        if nice:
            with contextlib.suppress(OSError):
                os.nice(nice)

    return fn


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
            log = log_path.open("wb", buffering=0)  # one run per log file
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
                    # its own process group (killpg, and a terminal's Ctrl-C reaches only
                    # the launcher), but the launcher's session: with the kernel's
                    # autogroup scheduling (on by default) every session is one group,
                    # and niceness (ProcSpec.nice) only weighs within a group -- a child
                    # in a new session (start_new_session) was as heavy as an agent
                    # whatever its nice (measured: decision->setpoint p99 84 -> 27 ms)
                    process_group=0,
                    preexec_fn=_preexec(self.die_with_parent, spec.nice),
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


def free_port_block(n_uavs: int) -> tuple[int, int]:
    """A base port whose whole SITL block (``base+10I`` and ``base+10I+2``) is free right now,
    and a free Zenoh port outside it. For tests and benchmarks running beside other swarms."""
    for _ in range(200):
        with socket.socket() as s:
            s.bind(("127.0.0.1", 0))
            base = s.getsockname()[1]
        block = {base + 10 * i + k for i in range(n_uavs) for k in (0, 2)}
        if max(block) > 65000 or not all(port_free(p) for p in block):
            continue
        with socket.socket() as s:
            s.bind(("127.0.0.1", 0))
            zport = s.getsockname()[1]
        if zport not in block:
            return base, zport
    raise SitlError("no free port block")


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


# ----------------------------------------------------------------------------- the swarm


@dataclass(frozen=True)
class SitlConfig:
    """One ``swarm sitl`` run (flags of :mod:`sitl_sim.launch.cli`)."""

    uavs: int | None = field(
        default=3, metadata=doc("number of UAVs (None: the scenario's)", "", lo=1, hi=64)
    )
    scenario: str = field(default="paper", metadata=doc("bundled scenario name or TOML file"))
    speedup: float = field(
        default=100.0, metadata=doc("sim time / wall time of the shared clock", "", lo=0.1,
                                    hi=10000.0)
    )
    lockstep: bool = field(
        default=False,
        metadata=doc("deterministic lockstep clock: it waits at each decision point for the "
                     "next setpoint (bounded)"),
    )
    steps: int | None = field(
        default=None, metadata=doc("decisions per agent (None: the scenario's)", "", lo=1)
    )
    seed: int = field(default=0, metadata=doc("world seed (targets, report, sensor)", "", lo=0))
    out_dir: str = field(default="sitl-out", metadata=doc("output directory"))
    base_port: int = field(
        default=5760,
        metadata=doc("vehicle I serves its GCS on TCP base+10I, the companion on base+10I+2",
                     "", lo=1024, hi=65000),
    )
    zenoh_port: int = field(
        default=7447, metadata=doc("the launcher's Zenoh router listens on tcp/127.0.0.1:P",
                                   "", lo=1024, hi=65535)
    )
    gcs_udp: str = field(
        default="127.0.0.1:14550",
        metadata=doc("vehicles also stream MAVLink to this UDP HOST:PORT ('' = none)"),
    )
    preflight: bool = field(
        default=True,
        metadata=doc("arm, take off and enter GUIDED with MAVSDK before the agents start"),
    )
    frame: str = field(default="plane", metadata=doc("vehicle type", choices=("plane", "copter")))
    mission: str = field(default="sitl", metadata=doc("Zenoh key namespace (swarm/<mission>)"))
    takeoff_alt_m: float = field(
        default=120.0, metadata=doc("take-off altitude above home of vehicle 0 (= its agent's "
                                    "alt_m)", "m", lo=10.0, hi=2000.0)
    )
    # Vertical separation: two planes whose cells cross fly through the same point at
    # the same time in the grid model (measured: 51 m apart in 3-D, seed 9 of the paper
    # scenario, all at one altitude). 30 m per instance keeps them apart like a
    # ground station's altitude blocks would.
    alt_step_m: float = field(
        default=30.0, metadata=doc("altitude added per vehicle instance: vehicle I flies at "
                                   "takeoff_alt_m + I * alt_step_m", "m", lo=0.0, hi=500.0)
    )
    start_timeout_s: float = field(
        default=30.0, metadata=doc("a child must be up (ports open) within", "s (wall)", lo=1.0)
    )
    preflight_timeout_s: float = field(
        default=60.0, metadata=doc("connect+arm+takeoff per vehicle within", "s (wall)", lo=1.0)
    )
    stop_timeout_s: float = field(
        default=10.0, metadata=doc("SIGTERM -> SIGKILL after", "s (wall)", lo=0.1)
    )
    max_wall_s: float = field(
        default=0.0, metadata=doc("stop the run after this long, 0 = no limit", "s (wall)",
                                  lo=0.0)
    )
    compare_fastsim: bool = field(
        default=True,
        metadata=doc("also run fastsim dmpc on the same scenario and seed for the report"),
    )
    agent_set: tuple[str, ...] = field(
        default=(), metadata=doc("extra --set KEY=VALUE passed to every agent")
    )
    vehicle_set: tuple[str, ...] = field(
        default=(), metadata=doc("extra --set KEY=VALUE passed to every vehicle")
    )
    world_set: tuple[str, ...] = field(
        default=(), metadata=doc("extra --set KEY=VALUE passed to the world")
    )

    def check(self) -> None:
        if self.gcs_udp:
            host, _, port = self.gcs_udp.rpartition(":")
            if not host or not port.isdigit() or not 0 < int(port) < 65536:
                raise ConfigError(f"gcs_udp: {self.gcs_udp!r} is not HOST:PORT")


def scenario_toml(scenario: Any, search: Mapping[str, Any]) -> str:
    """A scenario file (``[scenario]`` + ``[search]``) holding exactly ``scenario``."""
    import dataclasses
    import json

    def val(v: Any) -> str:
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, (int, float)):
            return repr(v)
        if isinstance(v, str):
            return json.dumps(v)  # a JSON string is a valid TOML basic string
        if isinstance(v, (tuple, list)):
            return "[" + ", ".join(val(x) for x in v) + "]"
        raise SitlError(f"cannot write {v!r} to TOML")

    lines = ["# written by swarm sitl: the resolved scenario every process of the run loads",
             "[scenario]"]
    lines += [f"{f.name} = {val(getattr(scenario, f.name))}" for f in dataclasses.fields(scenario)]
    lines += ["", "[search]"]
    lines += [f"{k} = {val(v)}" for k, v in search.items()]
    return "\n".join(lines) + "\n"


def write_intel(scenario: Any, seed: int, path: str | Path) -> dict[str, Any]:
    """Write the prior intelligence report the agents start from, as JSON.

    It is :func:`sitl_sim.truth.draw.make_world`'s report for ``seed`` -- the same seed
    streams as the fast simulation and the world process -- taken ``report_age_s``
    before the UAVs enter.
    """
    import json

    _targets, report, _rt, _rs = make_world(scenario, int(seed))
    doc_ = {
        "seed": int(seed),
        "report_xy_m": np.asarray(report, dtype=np.float64).round(3).tolist(),
        "sigma_m": float(scenario.report_sigma_m),
        "age_s": float(scenario.report_age_s),
        "cell_m": float(scenario.cell_m),
        "grid": list(scenario.shape),
    }
    Path(path).write_text(json.dumps(doc_, indent=1) + "\n")
    return doc_


@dataclass(frozen=True)
class UavPorts:
    """Where UAV ``uav``'s vehicle serves MAVLink (ArduPilot SITL layout)."""

    uav: int
    gcs_tcp: int  # SERIAL0: ground stations, MAVSDK preflight
    companion_tcp: int  # SERIAL1: the agent

    @property
    def sysid(self) -> int:
        return self.uav + 1


def uav_ports(base_port: int, n_uavs: int) -> list[UavPorts]:
    """Ports of each vehicle: GCS on ``base + 10 I``, companion on ``base + 10 I + 2``."""
    return [UavPorts(i, base_port + 10 * i, base_port + 10 * i + 2) for i in range(n_uavs)]


def entry_homes(scenario: Any) -> list[tuple[float, float, float, float]]:
    """Home ``(lat, lon, alt_m, heading_deg)`` of each UAV: its entry cell's centre on the
    bottom edge (:func:`protocol.mission.entry_cells`), facing north, at the altitude of
    the scenario's area origin (``origin_*``)."""
    from protocol.mission import entry_cells

    frame = scenario.area_frame()
    out = []
    for ix, iy in entry_cells(scenario):
        lat, lon = frame.cell_to_latlon(np.int64(ix), np.int64(iy))
        out.append((float(lat), float(lon), float(scenario.origin_alt_m), 0.0))
    return out


@dataclass
class Progress:
    """What the launcher knows of each agent from its ``AgentState`` messages."""

    states: dict[int, Any] = field(default_factory=dict)  # uav -> latest AgentState
    received: int = 0
    rejected: int = 0
    lock: threading.RLock = field(default_factory=threading.RLock, repr=False)
    changed: threading.Condition = field(init=False, repr=False)

    def __post_init__(self) -> None:
        self.changed = threading.Condition(self.lock)

    def decisions(self) -> dict[int, int]:
        with self.lock:
            return {u: int(s.decisions) for u, s in self.states.items()}

    def done(self) -> set[int]:
        """UAVs whose agent reported DONE (its ``--steps`` decisions made)."""
        from protocol.messages import AgentStatus

        with self.lock:
            return {u for u, s in self.states.items() if s.status == AgentStatus.DONE}

    def wait_for(self, pred: Any, timeout_s: float) -> bool:
        """Wait until ``pred(decisions dict)`` is true (True) or ``timeout_s`` passes."""
        deadline = time.monotonic() + timeout_s
        with self.changed:
            while True:
                if pred({u: int(s.decisions) for u, s in self.states.items()}):
                    return True
                left = deadline - time.monotonic()
                if left <= 0:
                    return False
                self.changed.wait(min(left, 0.5))


class ZenohHub:
    """The launcher's Zenoh router: every child connects to it, so killing a child never
    partitions the others; it also listens to the agents' ``state/*`` for progress."""

    def __init__(self, port: int, mission: str, shape: tuple[int, int]) -> None:
        from protocol.keys import KeySpace, Kind
        from protocol.zenoh_cfg import ZenohConfig, loopback_endpoint, open_session

        self.endpoint = loopback_endpoint(port)
        self.keys = KeySpace(mission)
        self.shape = shape
        self.progress = Progress()
        self._session = open_session(
            ZenohConfig(mode="router", listen=(self.endpoint,), multicast_scouting=False)
        )
        self.session = self._session
        try:
            from protocol.shared_clock import ClockFollower

            self._sub = self._session.declare_subscriber(
                self.keys.wildcard(Kind.STATE), self._on_state
            )
            #: the swarm's shared clock as the launcher sees it (for the final drain)
            self.clock = ClockFollower(self._session, self.keys)
        except Exception:
            self._session.close()
            raise

    def _on_state(self, sample: Any) -> None:
        from protocol.errors import MessageError
        from protocol.messages import AgentState, decode

        pr = self.progress
        try:
            msg = decode(bytes(sample.payload.to_bytes()), area_shape=self.shape)
            if not isinstance(msg, AgentState):
                raise MessageError(f"{type(msg).__name__} on a state key")
        except Exception:  # a bad message must never kill the hub's callback thread
            with pr.lock:
                pr.rejected += 1
            return
        with pr.changed:
            pr.received += 1
            prev = pr.states.get(msg.uav)
            if prev is None or msg.decisions >= prev.decisions:
                pr.states[msg.uav] = msg
            pr.changed.notify_all()

    def close(self) -> None:
        self.clock.close()
        try:
            self._sub.undeclare()
        except Exception:  # noqa: BLE001 - closing anyway
            pass
        self._session.close()


# ----------------------------------------------------------------------------- preflight


@dataclass(frozen=True)
class PreflightResult:
    uav: int
    ok: bool
    wall_s: float
    detail: str = ""

    def to_dict(self) -> dict[str, Any]:
        return {"uav": self.uav, "ok": self.ok, "wall_s": round(self.wall_s, 3),
                "detail": self.detail}


async def _preflight_one(p: UavPorts, alt_m: float, timeout_s: float) -> PreflightResult:
    import asyncio

    from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
    from mavsdk.asyncio.plugins.action import ActionAsync
    from mavsdk.asyncio.plugins.telemetry import TelemetryAsync

    t0 = time.monotonic()
    stage = "connect"

    async def flow() -> str:
        nonlocal stage
        cfg = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
        async with Mavsdk(cfg) as sdk:
            await sdk.add_any_connection(f"tcpout://127.0.0.1:{p.gcs_tcp}")
            drone = await sdk.first_autopilot(timeout_s=max(1.0, timeout_s / 2))
            if drone is None:
                raise SitlError(f"no autopilot heartbeat on tcp 127.0.0.1:{p.gcs_tcp}")
            tel, act = TelemetryAsync(drone), ActionAsync(drone)
            stage = "position/home"
            while True:
                h = await tel.health()
                if h.is_global_position_ok and h.is_home_position_ok:
                    break
                await asyncio.sleep(0.05)
            stage = "arm"
            await act.set_takeoff_altitude(float(alt_m))
            await act.arm()
            stage = "takeoff"
            await act.takeoff()  # MAVSDK 4.x on ArduPilot: DO_SET_MODE GUIDED + NAV_TAKEOFF
            stage = "climb"
            while True:
                pos = await tel.position()
                if pos.relative_altitude_m >= 0.8 * alt_m:
                    break
                await asyncio.sleep(0.05)
            return f"at {pos.relative_altitude_m:.0f} m"

    try:
        detail = await asyncio.wait_for(flow(), timeout_s)
    except TimeoutError:
        return PreflightResult(p.uav, False, time.monotonic() - t0,
                               f"timed out after {timeout_s:.0f} s at stage {stage!r}")
    except Exception as exc:  # MAVSDK's ActionError etc.: report, do not crash the launcher
        return PreflightResult(p.uav, False, time.monotonic() - t0,
                               f"failed at stage {stage!r}: {type(exc).__name__}: {exc}")
    return PreflightResult(p.uav, True, time.monotonic() - t0, detail)


def preflight(ports: Sequence[UavPorts], alt_m: float | Sequence[float],
              timeout_s: float) -> list[PreflightResult]:
    """Arm, take off and leave in GUIDED every vehicle, like a ground station (MAVSDK 4.x).

    ``alt_m``: one take-off altitude for all, or one per vehicle (same order as ``ports``).
    All vehicles in parallel; each bounded by ``timeout_s``. Returns one result per
    vehicle (never raises for a vehicle's failure: the caller decides).
    """
    alts = [float(alt_m)] * len(ports) if isinstance(alt_m, int | float) else list(alt_m)
    if len(alts) != len(ports):
        raise SitlError(f"preflight: {len(alts)} altitudes for {len(ports)} vehicles")
    import asyncio

    import mavsdk

    mavsdk.log_subscribe(lambda *_a: True)  # True = swallowed; MAVSDK's debug would flood

    async def all_() -> list[PreflightResult]:
        return list(await asyncio.gather(*(_preflight_one(p, a, timeout_s)
                                           for p, a in zip(ports, alts, strict=True))))

    return asyncio.run(all_())


def check_guided(port: int, sysid: int, mode_guided: int, timeout_s: float = 5.0) -> bool:
    """True if vehicle ``sysid`` on TCP ``port`` reports armed + ``mode_guided`` (pymavlink)."""
    from protocol import mavlink as pm

    link = pm.MavLink(255, 190, name="preflight-check")
    deadline = time.monotonic() + timeout_s
    with pm.MavConnection(f"tcp:127.0.0.1:{port}", link) as conn:
        while time.monotonic() < deadline:
            for msg in conn.recv(0.2):
                if msg.get_type() == "HEARTBEAT" and msg.get_srcSystem() == sysid:
                    armed = bool(msg.base_mode & pm.mav.MAV_MODE_FLAG_SAFETY_ARMED)
                    if armed and int(msg.custom_mode) == mode_guided:
                        return True
    return False


# ----------------------------------------------------------------------------- the run


def wait_log_line(path: Path, prefix: str, timeout_s: float, alive: Any = None) -> str | None:
    """Wait for a line starting with ``prefix`` in a child's log file; the line or None.

    ``alive``: optional callable; returning False ends the wait early (child died).
    """
    deadline = time.monotonic() + timeout_s
    ev = threading.Event()
    while True:
        try:
            text = path.read_text(errors="replace")
        except OSError:
            text = ""
        for line in text.splitlines():
            if line.startswith(prefix):
                return line
        if (alive is not None and not alive()) or time.monotonic() >= deadline:
            return None
        ev.wait(0.05)


READY = '{"ready": true'
#: wall-clock jitter the agents' merge window is sized to absorb (see SitlRun.window_steps)
WINDOW_JITTER_WALL_S = 1.0
#: niceness of the simulation's processes (world, vehicles). On real aircraft the agent runs
#: on its own companion computer; here 2 cores are shared by 7 processes at 100x, and an
#: agent preempted between "ready" and the setpoint write is a latency spike that real
#: hardware would not have. The simulators tolerate being second: they integrate on the
#: shared clock (the physics catches up), and their only deadline is the guided failsafe
#: (which has a wall-time minimum). Effective only because the children share the
#: launcher's session (see Supervisor.start: autogroup scheduling).
SIM_NICE = 15
#: the world's clock speedup while the processes start (until all agents are up). At the
#: run's speedup the start-up itself (8 s wall on a slow 2-core machine: 800 s of sim time
#: at 100x) delayed the UAVs' entry by ~32 steps against the fast simulation's t = 0, so the
#: targets had spread from the report for 44 % longer than the paper's 30 min
START_SPEEDUP = 1.0
#: no agent decision for this long (wall) ends the run as stalled
STALL_WALL_S = 60.0


class _DeadlineStop:
    """``threading.Event``-like: set when ``stop`` is set or the wall ``deadline`` passed."""

    def __init__(self, stop: threading.Event, deadline: float) -> None:
        self._stop, self._deadline = stop, deadline

    def is_set(self) -> bool:
        return self._stop.is_set() or time.monotonic() > self._deadline


class SitlRun:
    """One multi-process SITL swarm run: world + one vehicle and one agent per UAV.

    ``start()`` checks ports, writes ``scenario.toml`` and ``intel.json``, opens the Zenoh
    router, starts the world and the vehicles, runs the MAVSDK preflight and starts the
    agents; ``supervise()`` waits until every agent has finished (or a world/vehicle
    crashed, ``stop`` was set or ``max_wall_s`` passed); ``finish()`` stops every child and
    writes ``report.json`` and the plots. Use as a context manager: leaving it always
    stops the children and closes the router.
    """

    def __init__(self, cfg: SitlConfig, *, on_event: Any = None) -> None:
        from protocol.config import parse_overrides
        from protocol.mission import load_scenario_file
        from sitl_sim.world.model import WorldConfig

        self.cfg = cfg
        self.on_event = on_event or (lambda _msg: None)
        over: dict[str, Any] = {}
        if cfg.uavs is not None:
            over["n_uavs"] = int(cfg.uavs)
        if cfg.steps is not None:
            over["steps"] = int(cfg.steps)
        self.scenario, self.search_table = load_scenario_file(cfg.scenario, over)
        self.world_cfg = load(WorldConfig, None, parse_overrides(list(cfg.world_set)))
        self.n = self.scenario.n_uavs
        self.steps = self.scenario.steps
        self.out = Path(cfg.out_dir)
        self.ports = uav_ports(cfg.base_port, self.n)
        self.homes = entry_homes(self.scenario)
        from autonomy.agent.config import AgentConfig
        from protocol.config import parse_overrides as _po

        #: the agents' resolved config (the launcher needs their checkpoint period)
        self.agent_cfg = load(AgentConfig, None, _po(list(cfg.agent_set)))
        if any(s.split("=", 1)[0].strip() == "acceptance_radius_m" for s in cfg.world_set):
            raise ConfigError("world_set: acceptance_radius_m follows the agents' (set it "
                              "with agent_set) -- agent, world and vehicle share one radius")
        self.sup: Supervisor | None = None
        self.hub: ZenohHub | None = None
        self.preflight_results: list[PreflightResult] = []
        self.t0_wall = time.monotonic()
        self.t_started: float | None = None
        self.ended_by = "not started"
        self.events: list[str] = []
        self.report: dict[str, Any] | None = None
        #: shared-clock time at which the last agent finished its decisions
        self.search_end_sim_s: float | None = None

    # -- helpers
    def _event(self, msg: str) -> None:
        self.events.append(msg)
        self.on_event(msg)

    def port_map(self) -> dict[str, int]:
        ports = {"zenoh router": self.cfg.zenoh_port}
        for p in self.ports:
            ports[f"vehicle{p.uav} gcs"] = p.gcs_tcp
            ports[f"vehicle{p.uav} companion"] = p.companion_tcp
        return ports

    @property
    def scenario_path(self) -> Path:
        return self.out / "scenario.toml"

    @property
    def intel_path(self) -> Path:
        return self.out / "intel.json"

    def _zenoh_flags(self, multicast_flag: str) -> list[str]:
        assert self.hub is not None
        return ["--mission", self.cfg.mission, "--zenoh-mode", "client",
                "--zenoh-connect", self.hub.endpoint, multicast_flag]

    def world_spec(self) -> ProcSpec:
        c = self.cfg
        args = ["world", "--scenario", str(self.scenario_path), "--seed", str(c.seed),
                "--uavs", str(self.n), "--speedup", str(c.speedup), "--out", str(self.out),
                *self._zenoh_flags("--no-multicast")]
        if c.lockstep:
            args.append("--lockstep")
        if START_SPEEDUP < c.speedup:
            args += ["--start-speedup", str(START_SPEEDUP)]
        radius = f"acceptance_radius_m={self.agent_cfg.acceptance_radius_m!r}"
        for s in [radius, *c.world_set]:  # the origin: the world reads the scenario's
            args += ["--set", s]
        return ProcSpec("world", swarm_argv(*args), role="world", critical=True, env=child_env(),
                        nice=SIM_NICE)

    def vehicle_spec(self, i: int) -> ProcSpec:
        c = self.cfg
        lat, lon, alt, hdg = self.homes[i]
        w_m, h_m = self.scenario.area_m
        fence = 1.2 * math.hypot(w_m, h_m) + 1000.0
        args = ["vehicle", "--instance", str(i), "--frame", c.frame,
                f"--home={lat:.8f},{lon:.8f},{alt:.2f},{hdg:.1f}",  # '=': lat may be < 0
                "--speedup", str(c.speedup), "--base-port", str(c.base_port),
                "--set", f"fence_radius_m={fence:.0f}"]
        # One decision radius for the swarm: the vehicle's guided target counts as reached
        # (lockstep holds there) where the agent decides and the world senses. Plane and
        # copter otherwise keep their ArduPilot-like defaults (the plane flies to the point,
        # then loiters; GUID_TIMEOUT 10 s sim with a wall-time minimum in the vehicle).
        # The vehicle's radius sits 0.1 m inside the agents' so that the position it sends
        # at a lockstep hold (GLOBAL_POSITION_INT: 1e-7 deg, ~1 cm) is inside theirs.
        # It navigates on the area's tangent plane (the world's and the agents').
        lat0, lon0, alt0 = self.scenario.origin
        args += ["--decision-radius-m", f"{self.agent_cfg.acceptance_radius_m - 0.1!r}",
                 f"--frame-origin={lat0!r},{lon0!r},{alt0!r}"]
        args += ["--gcs", c.gcs_udp] if c.gcs_udp else ["--no-gcs"]
        # one time line for the whole swarm: the vehicles follow the world's ClockMaster
        args += ["--clock", "zenoh", *self._zenoh_flags("--no-zenoh-multicast")]
        if c.lockstep:
            args.append("--lockstep")
        for s in c.vehicle_set:
            args += ["--set", s]
        return ProcSpec(f"vehicle{i}", swarm_argv(*args), role="vehicle", critical=True,
                        env=child_env(), nice=SIM_NICE)

    @property
    def window_steps(self) -> int:
        """The agents' late-observation window: 2 steps plus one wall second of scheduling
        jitter at this speedup (2 shared cores can stall a process that long), so a
        peer's delta is not late just because the machine was busy."""
        if self.cfg.lockstep:
            return 2
        return 2 + math.ceil(self.cfg.speedup * WINDOW_JITTER_WALL_S / self.scenario.step_s)

    def alt_m(self, i: int) -> float:
        """Flight altitude above home of vehicle ``i`` (take-off and the agent's setpoints)."""
        return self.cfg.takeoff_alt_m + i * self.cfg.alt_step_m

    def agent_spec(self, i: int) -> ProcSpec:
        c = self.cfg
        args = ["agent", "--instance", str(i),
                "--mavlink", f"tcp:127.0.0.1:{self.ports[i].companion_tcp}",
                "--scenario", str(self.scenario_path), "--intel", str(self.intel_path),
                "--seed", str(c.seed), "--out", str(self.out), "--steps", str(self.steps),
                "--clock", "zenoh", "--keep-merging",
                *self._zenoh_flags("--no-zenoh-multicast"),
                "--agent-set", f"alt_m={self.alt_m(i)}",
                "--agent-set", f"window_steps={self.window_steps}"]
        for s in c.agent_set:
            args += ["--agent-set", s]
        return ProcSpec(f"agent{i}", swarm_argv(*args), role="agent", critical=False,
                        env=child_env())

    # -- phases
    def start(self) -> None:
        """Bring the swarm up; raises :class:`SitlError` (children are left to
        :meth:`close`)."""
        import json

        c = self.cfg
        check_ports_free(self.port_map())
        self.out.mkdir(parents=True, exist_ok=True)
        for old in [*self.out.glob("agent*.json"), *self.out.glob("agent*_cim.npz"),
                    self.out / "world.json", self.out / "report.json"]:
            old.unlink(missing_ok=True)
        self.scenario_path.write_text(scenario_toml(self.scenario, self.search_table))
        intel = write_intel(self.scenario, c.seed, self.intel_path)
        intel["origin"] = {"lat0_deg": self.scenario.origin_lat_deg,
                           "lon0_deg": self.scenario.origin_lon_deg,
                           "alt0_m": self.scenario.origin_alt_m}
        self.intel_path.write_text(json.dumps(intel, indent=1) + "\n")
        self.sup = Supervisor(self.out / "logs", term_timeout_s=c.stop_timeout_s)
        self.hub = ZenohHub(c.zenoh_port, c.mission, self.scenario.shape)
        self._event(f"zenoh router on {self.hub.endpoint}")
        self._start_all_ready([self.world_spec()])
        self._event("world up (clock master)")
        # Vehicles and agents all start before the preflight, in parallel: an agent that
        # came up later than its peers would have missed their first observations (and
        # its own), and its map would differ from theirs for the whole run. Agents only
        # command once their vehicle is armed and in GUIDED, i.e. after the preflight.
        vehicles = [self.vehicle_spec(i) for i in range(self.n)]
        self._start_all_ready(vehicles)
        self._event(f"{self.n} vehicles up (GCS tcp {self.ports[0].gcs_tcp}"
                    f"..{self.ports[-1].gcs_tcp})")
        self._start_all_ready([self.agent_spec(i) for i in range(self.n)])
        self._event(f"{self.n} agents up, waiting for armed + GUIDED")
        # start-up over: the world's clock leaves START_SPEEDUP for the run's speedup
        self.sup.signal("world", signal.SIGUSR1)
        if c.preflight:
            self.preflight_results = preflight(self.ports,
                                               [self.alt_m(i) for i in range(self.n)],
                                               c.preflight_timeout_s)
            bad = [r for r in self.preflight_results if not r.ok]
            if bad:
                raise SitlError("preflight failed: " + "; ".join(
                    f"vehicle{r.uav}: {r.detail}" for r in bad))
            self._event("preflight done: " + ", ".join(
                f"vehicle{r.uav} {r.detail} in {r.wall_s:.1f} s"
                for r in self.preflight_results))
        self.t_started = time.monotonic()
        self._event(f"searching: {self.steps} decisions per agent")

    def _start_all_ready(self, specs: Sequence[ProcSpec]) -> None:
        assert self.sup is not None
        sup = self.sup
        for sp in specs:
            sup.start(sp)
        for sp in specs:
            line = wait_log_line(sup.log_path(sp.name), READY, self.cfg.start_timeout_s,
                                 alive=lambda n=sp.name: sup.is_running(n))
            if line is None:
                ex = [e for e in sup.exits() if e.name == sp.name]
                why = (f"exited ({ex[0].describe()})" if ex else
                       f"not ready within {self.cfg.start_timeout_s:.0f} s")
                tail = "\n  ".join(tail_lines(sup.log_path(sp.name), 15))
                raise SitlError(f"{sp.name} {why}; its log ({sup.log_path(sp.name)}):"
                                f"\n  {tail}")

    def supervise(self, stop: threading.Event | None = None, on_progress: Any = None) -> str:
        """Wait for the end of the run; returns why it ended."""
        assert self.sup is not None and self.hub is not None
        stop = stop or threading.Event()
        c = self.cfg
        last_total, last_change = -1, time.monotonic()
        while True:
            for ex in self.sup.poll():
                if ex.crashed:
                    self._event(f"CRASH: {ex.describe()}; last lines: "
                                + " | ".join(ex.log_tail[-5:]))
                    if ex.role != "agent":
                        self.ended_by = f"{ex.name} crashed"
                        return self.ended_by
                else:
                    self._event(f"{ex.name} finished (rc {ex.returncode})")
            dec = self.hub.progress.decisions()
            if on_progress is not None:
                on_progress(dec)
            total = sum(dec.values())
            if total != last_total:
                last_total, last_change = total, time.monotonic()
            elif time.monotonic() - last_change > STALL_WALL_S:
                self.ended_by = f"stalled: no decision for {STALL_WALL_S:.0f} s wall"
                self._event(self.ended_by)
                return self.ended_by
            running = self.sup.running("agent")
            if not running:
                self.ended_by = "agents finished"
                return self.ended_by
            done = self.hub.progress.done()
            if all(int(n.removeprefix("agent")) in done for n in running):
                self.ended_by = self._drain(stop)
                return self.ended_by
            if stop.is_set():
                self.ended_by = "interrupted"
                return self.ended_by
            if c.max_wall_s and time.monotonic() - self.t0_wall > c.max_wall_s:
                self.ended_by = f"wall-time limit {c.max_wall_s:.0f} s"
                return self.ended_by
            stop.wait(0.1)

    def drain_target_s(self, now_s: float) -> float:
        """Sim time at which every agent has finalized a common checkpoint holding every
        observation made up to ``now_s`` (all agents done).

        Observations of steps up to ``g = floor(now_s / step_s)`` exist; the first
        checkpoint after them is ``K = ceil((g + 1) / checkpoint_steps) * checkpoint_steps``
        (all steps < K folded), finalized once the clock passes
        ``(K + 1 + window_steps) * step_s``; one more step of margin for the agents' and
        the launcher's clock-follower differences.
        """
        step_s = self.scenario.step_s
        cp = self.agent_cfg.checkpoint_steps
        g = math.floor(now_s / step_s + 1e-9)
        k = -(-(g + 1) // cp) * cp
        return (k + 2 + self.window_steps) * step_s

    def _drain(self, stop: threading.Event) -> str:
        """All agents are done: they keep merging (``--keep-merging``) until the shared
        clock reaches :meth:`drain_target_s`, so their last common checkpoint holds every
        observation of the run. Bounded in wall time."""
        assert self.hub is not None and self.sup is not None
        clock = self.hub.clock
        self.search_end_sim_s = clock.now_s()
        target = self.drain_target_s(self.search_end_sim_s)
        self._event(f"all agents done; draining observations until sim "
                    f"{target:.0f} s (now {clock.now_s():.0f} s)")
        speed = max(self.cfg.speedup, 1e-3)  # lockstep too: it runs at speedup between holds
        limit = time.monotonic() + 10.0 + 3.0 * (target - clock.now_s()) / speed
        while clock.now_s() < target:
            if stop.is_set():
                return "interrupted"
            if time.monotonic() > limit:
                self._event("drain timed out (the shared clock did not reach the target)")
                return "agents finished (drain timed out)"
            if not self.sup.running("agent"):
                break
            clock.sleep_until(target, _DeadlineStop(stop, limit))
        return "agents finished"

    def stop_children(self) -> list[ChildExit]:
        if self.sup is None:
            return []
        # agents first (nobody commands a vanishing vehicle), then the world (it writes
        # world.json with the whole search in it), then the vehicles
        return self.sup.stop_all(order=("agent", "world", "vehicle", "other"))

    def finish(self) -> dict[str, Any]:
        """Stop everything, then write ``report.json`` and the plots; returns the report."""
        import json

        self.close()
        exits = self.sup.exits() if self.sup is not None else []
        extra: dict[str, Any] = {
            "seed": self.cfg.seed,
            "scenario": self.cfg.scenario,
            "uavs": self.n,
            "steps_requested": self.steps,
            "speedup": self.cfg.speedup,
            "lockstep": self.cfg.lockstep,
            "preflight": [r.to_dict() for r in self.preflight_results],
            "search_wall_s": (round(time.monotonic() - self.t_started, 3)
                              if self.t_started else None),
            "search_end_sim_s": self.search_end_sim_s,
            "events": self.events,
        }
        fast = None
        if self.cfg.compare_fastsim and self.t_started is not None:
            t = time.monotonic()
            fast = fastsim_reference(self.scenario, self.search_table, self.cfg.seed)
            extra["fastsim_dmpc"] = {
                "targets_found": int(fast.targets_found[-1]),
                "coverage": float(fast.coverage[-1]),
                "steps": int(len(fast.coverage)),
                "wall_s": round(time.monotonic() - t, 3),
            }
        rep = build_report(self.out, n_uavs=self.n, exits=exits,
                           wall_s=time.monotonic() - self.t0_wall, ended_by=self.ended_by,
                           extra=extra)
        try:
            rep["plots"] = [str(p) for p in write_plots(self.out, self.scenario,
                                                        self.cfg.seed, fast)]
        except Exception as exc:  # noqa: BLE001 - a plot failure must not lose the report
            rep["plots"] = []
            rep["problems"].append(f"plots failed: {type(exc).__name__}: {exc}")
        (self.out / "report.json").write_text(json.dumps(rep, indent=1, default=str) + "\n")
        self.report = rep
        return rep

    def close(self) -> None:
        """Stop every child and the Zenoh router (idempotent)."""
        try:
            self.stop_children()
        finally:
            if self.hub is not None:
                self.hub.close()
                self.hub = None

    def __enter__(self) -> SitlRun:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


# ----------------------------------------------------------------------------- report


def _read_json(path: Path) -> dict[str, Any] | None:
    import json

    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return None


#: a gap between two readings of this many steps or more spans a near-miss decision (the
#: world takes no reading on a pass), not one leg
LEG_GAP_STEPS = 1.8


def leg_times_s(world: Mapping[str, Any], uav: int) -> np.ndarray:
    """Sim seconds between UAV ``uav``'s consecutive readings in ``world.json``, shape (L,):
    from the first leg flown at altitude (the leg to the entry reading is the climb),
    without the gaps that span a near-miss decision (``LEG_GAP_STEPS``). With leg pacing
    each is about one ``step_s``."""
    visits = world["trajectories"][str(uav)]["visits_t_step_ix_iy_ndet"]
    legs = np.diff(np.array([v[0] for v in visits], dtype=np.float64)[1:])
    return legs[legs < LEG_GAP_STEPS * float(world["step_s"])]


def score_at(world: Mapping[str, Any], sim_s: float | None) -> dict[str, Any] | None:
    """``targets_found`` and ``coverage`` from the world's per-step curves at the step of
    sim time ``sim_s`` (the end of the search: the last agent's last decision), so that
    what the vehicles see while the agents drain (loitering over their last cell) does not
    count. None when the world wrote no curves or ``sim_s`` is None."""
    c = world.get("curves") or {}
    steps, found, cov = c.get("step") or [], c.get("targets_found") or [], c.get("coverage") or []
    if sim_s is None or not steps or not (len(steps) == len(found) == len(cov)):
        return None
    step_s = float(world.get("step_s") or 0.0)
    if not step_s > 0:
        return None
    k = math.floor(float(sim_s) / step_s + 1e-9)
    i = next((j for j, s in enumerate(steps) if int(s) >= k), len(steps) - 1)
    return {"step": int(steps[i]), "sim_s": float(sim_s), "targets_found": int(found[i]),
            "coverage": float(cov[i])}


def build_report(
    out_dir: str | Path,
    *,
    n_uavs: int,
    exits: Sequence[ChildExit],
    wall_s: float,
    ended_by: str,
    extra: Mapping[str, Any] | None = None,
) -> dict[str, Any]:
    """``report.json`` from the children's files in ``out_dir`` (see module docstring).

    Missing files are reported as such (``None`` figures), never invented.
    """
    out = Path(out_dir)
    world = _read_json(out / "world.json")
    extra = dict(extra or {})
    search_end = score_at(world, extra.get("search_end_sim_s")) if world else None
    by_name = {e.name: e for e in exits}
    agents: list[dict[str, Any]] = []
    lat: list[float] = []
    maps: dict[int, dict[int, np.ndarray]] = {}
    problems: list[str] = []
    for i in range(n_uavs):
        a = _read_json(out / f"agent{i}.json")
        ex = by_name.get(f"agent{i}")
        entry: dict[str, Any] = {"uav": i, "exit": ex.to_dict() if ex else None,
                                 "report_file": a is not None}
        if a is None:
            problems.append(f"agent{i}.json missing")
        else:
            d2s = a.get("decision_to_setpoint_ms") or {}
            lat.extend(float(x) for x in d2s.get("samples", []))
            entry.update({
                "decisions": a.get("decisions"),
                "setpoints": a.get("setpoints"),
                "messages_sent": a.get("messages_sent"),
                "messages_received": a.get("messages_received"),
                "messages_rejected": a.get("messages_rejected"),
                "rejected": a.get("rejected"),
                "late_observations": a.get("late_observations"),
                "finalized_step": a.get("finalized_step"),
                "decision_to_setpoint_ms": {k: d2s.get(k) for k in ("p50", "p99", "max", "n")},
                "sim_s": a.get("sim_s"),
                # leg pacing and near-miss decisions (see autonomy.agent.cli)
                **{k: (a.get("counters") or {}).get(k, 0)
                   for k in ("speed_commands", "speed_refused", "pass_reached")},
            })
        npz = out / f"agent{i}_cim.npz"
        if npz.exists():
            try:
                maps[i] = load_checkpoints(npz)
            except (SitlError, OSError, ValueError) as exc:
                problems.append(f"{npz.name}: {exc}")
        else:
            problems.append(f"{npz.name} missing")
        agents.append(entry)
    div = max_cim_divergence(maps)
    crashes = [e.to_dict() for e in exits if e.crashed]
    decisions = [a["decisions"] for a in agents if isinstance(a.get("decisions"), int)]
    final = {"targets_found": world.get("targets_found") if world else None,
             "coverage": world.get("coverage") if world else None}
    scored = search_end or final
    rep: dict[str, Any] = {
        "ended_by": ended_by,
        # at the end of the search (the last agent's last decision) when known, else the
        # world's final figures; both are kept
        "targets_found": scored["targets_found"],
        "n_targets": world.get("n_targets") if world else None,
        "coverage": scored["coverage"],
        "score_at": search_end,
        "world_final": final,
        "steps": max(decisions) if decisions else None,
        "steps_min": min(decisions) if decisions else None,
        "world_steps": world.get("steps") if world else None,
        "sim_s": world.get("sim_s") if world else None,
        "wall_s": round(float(wall_s), 3),
        "max_cim_divergence": div.value,
        "cim_divergence": div.to_dict(),
        "min_separation_m": world.get("min_separation_m") if world else None,
        "decision_to_setpoint_ms": percentiles(lat),
        "agents": agents,
        "crashes": crashes,
        "children": [e.to_dict() for e in exits],
        "clock_hold_timeouts": ((world.get("clock") or {}).get("hold_timeouts")
                                if world else None),
        "world_rejected": world.get("rejected_total") if world else None,
        "world_readings": world.get("readings") if world else None,
        "problems": problems if world else ["world.json missing", *problems],
    }
    if extra:
        rep.update(extra)
    return rep


@dataclass(frozen=True)
class _PlotRun:
    """Duck-typed stand-in for :class:`sitl_sim.fastsim.RunResult` for the bench plots."""

    method: str
    seed: int
    trajectories: np.ndarray  # (n_uavs, T, 2) cells (float)
    target_tracks_m: np.ndarray  # (T, n_targets, 2)
    report_xy_m: np.ndarray
    found_step: np.ndarray
    final_p: np.ndarray
    coverage: np.ndarray


def _world_curves(world: Mapping[str, Any]) -> dict[str, np.ndarray]:
    c = world.get("curves") or {}
    return {"targets_found": np.asarray(c.get("targets_found", []), dtype=np.float64),
            "coverage": np.asarray(c.get("coverage", []), dtype=np.float64)}


def write_plots(
    out_dir: str | Path,
    scenario: Any,
    seed: int,
    fast: Any = None,
) -> list[Path]:
    """The bench's plots for this run: targets found and coverage vs step (with the fast
    simulation's dmpc curve for the same seed when given) and the trajectories over the
    final map. Needs ``world.json``; the map is the agent with the latest checkpoint's."""
    from sitl_sim import plots

    out = Path(out_dir)
    world = _read_json(out / "world.json")
    if world is None:
        return []
    wc = _world_curves(world)
    cv: dict[str, dict[str, np.ndarray]] = {}
    if wc["coverage"].size:
        z = np.zeros_like(wc["coverage"])
        cv["sitl"] = {"targets_found_mean": wc["targets_found"], "targets_found_std": z,
                      "coverage_mean": wc["coverage"], "coverage_std": z}
    if fast is not None:
        f = np.asarray(fast.targets_found, dtype=np.float64)
        cv["dmpc"] = {"targets_found_mean": f, "targets_found_std": np.zeros_like(f),
                      "coverage_mean": np.asarray(fast.coverage),
                      "coverage_std": np.zeros_like(f)}
    paths: list[Path] = []
    if cv:
        paths.append(plots.plot_targets_found(cv, out / "targets_found.png", scenario.n_targets))
        paths.append(plots.plot_coverage(cv, out / "coverage.png"))
    # final map: the agent whose last checkpoint is the latest
    best: tuple[int, np.ndarray] | None = None
    for npz in sorted(out.glob("agent*_cim.npz")):
        try:
            cps = load_checkpoints(npz)
        except (SitlError, OSError, ValueError):
            continue
        k = max(cps)
        if best is None or k > best[0]:
            best = (k, cps[k])
    final_p = best[1] if best else np.full(scenario.shape, 1e-6)
    cell = float(scenario.cell_m)
    trajs = []
    for u in range(scenario.n_uavs):
        tr = ((world.get("trajectories") or {}).get(str(u)) or {}).get("track_t_n_e_alt") or []
        a = np.asarray(tr, dtype=np.float64).reshape(-1, 4)
        trajs.append(np.stack([a[:, 2] / cell - 0.5, a[:, 1] / cell - 0.5], axis=1))
    t_max = max((len(t) for t in trajs), default=0)
    if t_max == 0:
        return paths
    traj = np.full((len(trajs), t_max, 2), np.nan)
    for u, t in enumerate(trajs):
        if len(t):
            traj[u, : len(t)] = t
            traj[u, len(t):] = t[-1]
    tt = world.get("target_tracks") or {}
    tracks = np.asarray(tt.get("xy_m", []), dtype=np.float64)
    if tracks.ndim != 3:
        tracks = np.zeros((1, 0, 2))
    run = _PlotRun(
        method="sitl", seed=int(seed), trajectories=traj, target_tracks_m=tracks,
        report_xy_m=np.asarray(world.get("report_xy_m", []), dtype=np.float64).reshape(-1, 2),
        found_step=np.asarray(world.get("found_step", []), dtype=np.int64),
        final_p=final_p, coverage=np.asarray([float(world.get("coverage") or 0.0)]),
    )
    paths.append(plots.plot_trajectories(run, scenario, out / "trajectories_sitl.png"))  # type: ignore[arg-type]
    return paths


def fastsim_reference(scenario: Any, search_table: Mapping[str, Any], seed: int) -> Any:
    """``fastsim.run('dmpc', ...)`` on the same scenario, search config and seed."""
    from autonomy.core.config import resolve_search
    from sitl_sim import fastsim

    search = resolve_search(scenario, search_table)
    return fastsim.run("dmpc", scenario, search, int(seed))
