"""Child processes of the swarm: specs, start, reaping, crash reports, ordered stop.

:class:`Supervisor` runs child processes (each in its own process group, its stdout and
stderr in ``<log_dir>/<name>.log``), reaps them as they exit, reports unexpected exits
(name, exit code, last log lines) and stops them all -- SIGTERM to the group, then
SIGKILL after a timeout -- so none is left behind. Nothing here prints or exits.
"""

from __future__ import annotations

import contextlib
import ctypes
import os
import signal
import subprocess
import sys
import threading
import time
from collections import deque
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any

from sitl_sim.errors import SitlError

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
        #: name -> how many times :meth:`restart` started it again
        self.restarts: dict[str, int] = {}

    # -- starting
    def restart(self, name: str) -> int:
        """Start an exited child again with the same spec (its log goes on); returns the
        new pid. Raises :class:`SitlError` if it is still running or was never started."""
        with self._lock:
            c = self._child(name)
            if name not in self._exits:
                raise SitlError(f"{name} is still running")
            del self._children[name], self._exits[name]
            self.restarts[name] = self.restarts.get(name, 0) + 1
            return self.start(c.spec, append=True)

    def start(self, spec: ProcSpec, *, append: bool = False) -> int:
        """Start ``spec``; returns its pid. Raises :class:`SitlError` on a duplicate name
        or if the executable cannot be run."""
        with self._lock:
            if spec.name in self._children:
                raise SitlError(f"a child named {spec.name!r} was already started")
            log_path = self.log_dir / f"{spec.name}.log"
            log = log_path.open("ab" if append else "wb", buffering=0)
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
                    # whatever its nice (docs/results/README.md, the latency fix)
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


class DeadlineStop:
    """``threading.Event``-like: set when ``stop`` is set or the wall ``deadline`` passed."""

    def __init__(self, stop: threading.Event, deadline: float) -> None:
        self._stop, self._deadline = stop, deadline

    def is_set(self) -> bool:
        return self._stop.is_set() or time.monotonic() > self._deadline

    def wait(self, timeout: float | None = None) -> bool:
        """Wait until set, at most ``timeout`` seconds; returns :meth:`is_set`."""
        left = self._deadline - time.monotonic()
        self._stop.wait(max(0.0, left if timeout is None else min(timeout, left)))
        return self.is_set()
