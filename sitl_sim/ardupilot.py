"""Real ArduPilot SITL instances: find the binaries, start one, wait for its HEARTBEAT, stop it.

One job: run the real autopilot (``arduplane`` / ``arducopter`` built with ``--board sitl``)
the way ArduPilot's own ``sim_vehicle.py`` does, for tests and for the SITL launcher.

* :func:`find_binaries` -- the binaries and their stock parameter files in one folder: the
  one given, else the environment variable :data:`ENV_VAR` (``SWARM_ARDUPILOT_DIR``). The
  folder holds ``arduplane``/``arducopter`` and ``plane.parm``/``copter.parm``, or it is an
  ArduPilot build's ``build/sitl/bin`` (or the checkout above it), whose parameter files are
  ``Tools/autotest/models/plane.parm`` and ``Tools/autotest/default_params/copter.parm``.
* :class:`ArduPilotInstance` -- one instance ``-I I --sysid I+1`` in its own working
  directory (it writes ``eeprom.bin``, ``terrain/`` and ``logs/`` there), with ``--home``,
  ``--speedup``, ``--defaults STOCK,swarm.parm`` (a parameter file it writes: the
  parameters asked for, and ``LOG_BACKEND_TYPE 0`` unless they set it) and ``--serial0
  tcp:0`` (SERIAL0 does not wait for a client before booting). Its stdout and stderr go to
  ``<frame>.log`` in the working directory. :meth:`~ArduPilotInstance.start` returns once
  the instance sent its first HEARTBEAT; :meth:`~ArduPilotInstance.stop` sends SIGTERM,
  then SIGKILL.

Ports of instance ``I`` (ArduPilot's SITL layout): TCP ``5760+10I`` SERIAL0, ``5762+10I``
SERIAL1, ``5763+10I`` SERIAL2, UDP ``5501+10I`` RC input. They bind every interface; the
instance is reached on 127.0.0.1 only. :func:`free_instance` picks an instance number
whose ports are free. Errors are :class:`~sitl_sim.errors.ArduPilotError` (binaries
missing: :class:`~sitl_sim.errors.ArduPilotNotFound`).
"""

from __future__ import annotations

import contextlib
import os
import signal
import socket
import subprocess
import time
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Literal

from protocol.mavlink import mavlink2
from protocol.mavlink.link import MavLink
from sitl_sim.errors import ArduPilotError, ArduPilotNotFound

#: the environment variable naming the folder of the binaries
ENV_VAR = "SWARM_ARDUPILOT_DIR"
#: the vehicle frames, as the rest of the project names them
Frame = Literal["plane", "copter"]
#: binary, SITL model and stock parameter file of each frame
_BINARY: dict[str, str] = {"plane": "arduplane", "copter": "arducopter"}
_MODEL: dict[str, str] = {"plane": "plane", "copter": "quad"}
_PARM: dict[str, str] = {"plane": "plane.parm", "copter": "copter.parm"}
#: where an ArduPilot checkout keeps the stock parameter files
_PARM_IN_CHECKOUT: dict[str, str] = {"plane": "Tools/autotest/models/plane.parm",
                                     "copter": "Tools/autotest/default_params/copter.parm"}
#: ArduPlane's built-in copy of its defaults (in the binary's ROMFS)
_PLANE_ROMFS_PARM = "@ROMFS/models/plane.parm"
#: ArduPilot SITL's default home: the CMAC field near Canberra (lat, lon, alt AMSL, heading)
DEFAULT_HOME: tuple[float, float, float, float] = (-35.363261, 149.165230, 584.0, 353.0)
#: TCP port of instance 0's SERIAL0; each instance adds 10
BASE_PORT = 5760
_RC_IN_PORT = 5501
#: the parameter file an instance writes in its working directory
PARAM_FILE = "swarm.parm"


@dataclass(frozen=True)
class ArduPilotBinaries:
    """The binaries (None where absent) and stock parameter files found in ``directory``."""

    directory: Path
    plane: Path | None
    copter: Path | None
    plane_parm: Path | None
    copter_parm: Path | None

    def binary(self, frame: Frame) -> Path:
        """The SITL binary of ``frame``; :class:`ArduPilotNotFound` if it is not there."""
        exe = self.plane if frame == "plane" else self.copter
        if exe is None:
            raise ArduPilotNotFound(f"no {_BINARY[frame]} in {self.directory} ({ENV_VAR})")
        return exe

    def defaults(self, frame: Frame) -> str:
        """The stock ``--defaults`` file of ``frame`` (a plane falls back to the copy built
        into its binary); :class:`ArduPilotNotFound` for a copter without ``copter.parm``."""
        parm = self.plane_parm if frame == "plane" else self.copter_parm
        if parm is not None:
            return str(parm)
        if frame == "plane":
            return _PLANE_ROMFS_PARM
        raise ArduPilotNotFound(f"no copter.parm next to {self.directory} ({ENV_VAR})")

    def has(self, frame: Frame) -> bool:
        """Both the binary and the parameter file of ``frame`` are at hand."""
        try:
            self.binary(frame)
            self.defaults(frame)
        except ArduPilotNotFound:
            return False
        return True


def _executable(p: Path) -> Path | None:
    return p if p.is_file() and os.access(p, os.X_OK) else None


def find_binaries(directory: str | os.PathLike[str] | None = None) -> ArduPilotBinaries:
    """The ArduPilot SITL binaries in ``directory``, else in ``$SWARM_ARDUPILOT_DIR``.

    Raises :class:`ArduPilotNotFound` if neither names an existing folder or the folder
    holds neither binary (the message names :data:`ENV_VAR`)."""
    raw = os.fspath(directory) if directory is not None else os.environ.get(ENV_VAR, "")
    if not raw:
        raise ArduPilotNotFound(f"{ENV_VAR} is not set (a folder with arduplane/arducopter "
                                "and plane.parm/copter.parm, or an ArduPilot build/sitl/bin)")
    root = Path(raw).expanduser().resolve()
    if not root.is_dir():
        raise ArduPilotNotFound(f"{ENV_VAR}={raw}: no such folder")
    for bindir in (root, root / "build" / "sitl" / "bin"):
        plane = _executable(bindir / _BINARY["plane"])
        copter = _executable(bindir / _BINARY["copter"])
        if plane or copter:
            break
    else:
        raise ArduPilotNotFound(f"{ENV_VAR}={raw}: neither arduplane nor arducopter there "
                                "(nor in its build/sitl/bin)")
    # a build's bin folder is <checkout>/build/sitl/bin: its parameter files are in Tools/
    checkout = bindir.parents[2] if bindir.parts[-3:] == ("build", "sitl", "bin") else None
    parms: dict[str, Path | None] = {}
    for frame in ("plane", "copter"):
        found = [p for p in (root / _PARM[frame], bindir / _PARM[frame],
                             checkout / _PARM_IN_CHECKOUT[frame] if checkout else None)
                 if p is not None and p.is_file()]
        parms[frame] = found[0] if found else None
    return ArduPilotBinaries(bindir, plane, copter, parms["plane"], parms["copter"])


def ports_of(instance: int) -> dict[str, int]:
    """The TCP ports of SITL instance ``instance``: ``serial0``, ``serial1``, ``serial2``."""
    base = BASE_PORT + 10 * instance
    return {"serial0": base, "serial1": base + 2, "serial2": base + 3}


def _port_free(port: int, kind: int) -> bool:
    with socket.socket(socket.AF_INET, kind) as s:
        try:
            s.bind(("0.0.0.0", port))
        except OSError:
            return False
    return True


def free_instance(first: int = 0, last: int = 250) -> int:
    """The lowest instance number in ``first..last`` whose TCP ports (SERIAL0-2) and UDP RC
    port are free now (another process may still take them before the instance binds)."""
    for i in range(first, last + 1):
        tcp = ports_of(i).values()
        if all(_port_free(p, socket.SOCK_STREAM) for p in tcp) and \
                _port_free(_RC_IN_PORT + 10 * i, socket.SOCK_DGRAM):
            return i
    raise ArduPilotError(f"no free SITL instance number in {first}..{last}")


def param_file_text(params: Mapping[str, float]) -> str:
    """``params`` as an ArduPilot parameter file (``NAME VALUE`` lines, in order), with
    ``LOG_BACKEND_TYPE 0`` (no dataflash logs) unless ``params`` sets it."""
    merged = {"LOG_BACKEND_TYPE": 0.0, **{k.upper(): float(v) for k, v in params.items()}}
    for name in merged:
        if not name or len(name) > 16 or not all(c.isalnum() or c == "_" for c in name):
            raise ArduPilotError(f"{name!r} is not an ArduPilot parameter name")
    return "".join(f"{k} {v:.9g}\n" for k, v in merged.items())


class ArduPilotInstance:
    """One real ArduPilot SITL process (see the module docstring).

    ``frame`` plane or copter; ``instance`` the SITL instance number (sysid
    ``instance + 1`` unless ``sysid`` says otherwise); ``workdir`` its working directory
    (made if missing); ``home`` lat, lon (deg), altitude AMSL (m), heading (deg);
    ``speedup`` simulated over wall time; ``params`` written to :data:`PARAM_FILE` and loaded
    after the stock defaults; ``wipe`` starts from an empty eeprom (``-w``: the defaults
    apply, not what an earlier run in the same folder stored).
    """

    def __init__(self, binaries: ArduPilotBinaries, frame: Frame, instance: int,
                 workdir: str | os.PathLike[str], *,
                 home: tuple[float, float, float, float] = DEFAULT_HOME,
                 speedup: float = 1.0, params: Mapping[str, float] | None = None,
                 sysid: int | None = None, wipe: bool = True) -> None:
        if frame not in _BINARY:
            raise ArduPilotError(f"frame {frame!r}: expected plane or copter")
        if not 0 <= instance <= 250:
            raise ArduPilotError(f"instance {instance}: expected 0..250")
        if not speedup > 0:
            raise ArduPilotError(f"speedup {speedup}: expected > 0")
        self.binaries = binaries
        self.frame: Frame = frame
        self.instance = instance
        self.sysid = instance + 1 if sysid is None else sysid
        # absolute: the binary runs in it, so a relative path would not name it from there
        self.workdir = Path(workdir).resolve()
        self.home = home
        self.speedup = float(speedup)
        self.params = dict(params or {})
        self.wipe = wipe
        self.ports = ports_of(instance)
        self.log_path = self.workdir / f"{_BINARY[frame]}.log"
        self.proc: subprocess.Popen[bytes] | None = None
        self._log: IO[bytes] | None = None
        #: wall seconds from start() to the first HEARTBEAT
        self.boot_wall_s = 0.0

    def command(self) -> list[str]:
        """The command line (the binary, and its options)."""
        lat, lon, alt, hdg = self.home
        defaults = f"{self.binaries.defaults(self.frame)},{self.workdir / PARAM_FILE}"
        argv = [str(self.binaries.binary(self.frame)), "--model", _MODEL[self.frame],
                "--speedup", f"{self.speedup:g}", "-I", str(self.instance),
                "--sysid", str(self.sysid), "--home", f"{lat:.7f},{lon:.7f},{alt:g},{hdg:g}",
                "--defaults", defaults, "--serial0", "tcp:0"]
        return argv + (["-w"] if self.wipe else [])

    @property
    def running(self) -> bool:
        return self.proc is not None and self.proc.poll() is None

    def url(self, serial: str = "serial0") -> str:
        """The MAVProxy-style URL of one of its serial ports (``tcp:127.0.0.1:PORT``)."""
        return f"tcp:127.0.0.1:{self.ports[serial]}"

    def log_tail(self, lines: int = 20) -> str:
        """The end of its stdout/stderr log."""
        try:
            text = self.log_path.read_text(errors="replace")
        except OSError:
            return ""
        return "\n".join(text.splitlines()[-lines:])

    def start(self, timeout_s: float = 30.0) -> ArduPilotInstance:
        """Write the parameter file, start the process, and return once it sent its first
        HEARTBEAT on SERIAL0; :class:`ArduPilotError` (with the log's end) if it exits or
        is silent for ``timeout_s`` wall seconds (it is stopped then)."""
        if self.proc is not None:
            raise ArduPilotError(f"{self.frame} instance {self.instance} already started")
        argv = self.command()
        self.workdir.mkdir(parents=True, exist_ok=True)
        (self.workdir / PARAM_FILE).write_text(param_file_text(self.params))
        self._log = open(self.log_path, "ab")  # noqa: SIM115 - closed by stop()
        t0 = time.monotonic()
        try:
            self.proc = subprocess.Popen(argv, cwd=self.workdir, stdin=subprocess.DEVNULL,
                                         stdout=self._log, stderr=subprocess.STDOUT,
                                         start_new_session=True)
        except OSError as exc:
            self._close_log()
            raise ArduPilotError(f"cannot start {argv[0]}: {exc}") from None
        try:
            self.wait_heartbeat(timeout_s)
        except ArduPilotError:
            self.stop()
            raise
        self.boot_wall_s = time.monotonic() - t0
        return self

    def wait_heartbeat(self, timeout_s: float, serial: str = "serial0") -> None:
        """Connect to ``serial`` and wait for the autopilot's HEARTBEAT, then disconnect
        (the port takes the next client)."""
        deadline = time.monotonic() + timeout_s
        link = MavLink(255, mavlink2.MAV_COMP_ID_MISSIONPLANNER, name="ardupilot-boot")
        while time.monotonic() < deadline:
            if not self.running:
                code = self.proc.returncode if self.proc is not None else None
                raise ArduPilotError(f"{self.frame} instance {self.instance} exited "
                                     f"(code {code}); log {self.log_path}:\n{self.log_tail()}")
            try:
                with socket.create_connection(("127.0.0.1", self.ports[serial]),
                                              timeout=0.5) as s:
                    if self._heartbeat_on(s, link, deadline):
                        return
            except OSError:
                time.sleep(0.1)  # not listening yet
        raise ArduPilotError(f"{self.frame} instance {self.instance}: no HEARTBEAT within "
                             f"{timeout_s:g} s; log {self.log_path}:\n{self.log_tail()}")

    def _heartbeat_on(self, s: socket.socket, link: MavLink, deadline: float) -> bool:
        while time.monotonic() < deadline and self.running:
            try:
                data = s.recv(4096)
            except TimeoutError:
                continue
            if not data:
                return False
            for m in link.feed(data):
                if m.get_type() == "HEARTBEAT" and m.get_srcSystem() == self.sysid and \
                        m.get_srcComponent() == mavlink2.MAV_COMP_ID_AUTOPILOT1:
                    return True
        return False

    def stop(self, timeout_s: float = 5.0) -> int | None:
        """SIGTERM, then SIGKILL after ``timeout_s`` wall seconds; the exit code (None if it
        was never started)."""
        p = self.proc
        code: int | None = None
        if p is not None:
            if p.poll() is None:
                with contextlib.suppress(ProcessLookupError):
                    p.send_signal(signal.SIGTERM)
                try:
                    p.wait(timeout_s)
                except subprocess.TimeoutExpired:
                    with contextlib.suppress(ProcessLookupError):
                        p.kill()
                    p.wait(timeout_s)
            code = p.returncode
        self._close_log()
        return code

    def _close_log(self) -> None:
        if self._log is not None:
            self._log.close()
            self._log = None

    def __enter__(self) -> ArduPilotInstance:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()
