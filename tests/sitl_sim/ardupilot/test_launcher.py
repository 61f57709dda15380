"""The real-ArduPilot launcher (``sitl_sim.ardupilot``): finding the binaries, the parameter
file and command line it writes, and (with ``SWARM_ARDUPILOT_DIR``) one real instance started,
answering with the written parameters, logging in its own folder and stopped."""

from __future__ import annotations

import socket
import time
from pathlib import Path

import pytest
from conftest import GroundStation, ardupilot_or_skip

from protocol import mavlink as pm
from protocol.mavlink import mavlink2
from sitl_sim.ardupilot import (
    ENV_VAR,
    PARAM_FILE,
    ArduPilotInstance,
    find_binaries,
    free_instance,
    param_file_text,
    ports_of,
)
from sitl_sim.errors import ArduPilotError, ArduPilotNotFound

M = mavlink2


def _exe(path: Path) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("#!/bin/sh\nexit 0\n")
    path.chmod(0o755)
    return path


def test_binaries_in_a_folder_with_their_parameter_files(tmp_path: Path) -> None:
    _exe(tmp_path / "arduplane")
    _exe(tmp_path / "arducopter")
    (tmp_path / "plane.parm").write_text("AIRSPEED_CRUISE 22\n")
    (tmp_path / "copter.parm").write_text("WPNAV_SPEED 1000\n")
    b = find_binaries(tmp_path)
    assert b.binary("plane") == tmp_path / "arduplane" and b.has("copter")
    assert b.defaults("copter") == str(tmp_path / "copter.parm")


def test_binaries_of_an_ardupilot_build(tmp_path: Path, monkeypatch: pytest.MonkeyPatch
                                        ) -> None:
    """A checkout's ``build/sitl/bin`` (or the checkout): the parameter files come from its
    ``Tools/autotest``; the environment variable is the default place."""
    _exe(tmp_path / "build/sitl/bin/arducopter")
    parm = tmp_path / "Tools/autotest/default_params/copter.parm"
    parm.parent.mkdir(parents=True)
    parm.write_text("FRAME_CLASS 1\n")
    for where in (tmp_path, tmp_path / "build/sitl/bin"):
        monkeypatch.setenv(ENV_VAR, str(where))
        b = find_binaries()
        assert b.defaults("copter") == str(parm) and b.has("copter") and not b.has("plane")
    with pytest.raises(ArduPilotNotFound, match="no arduplane"):
        b.binary("plane")


def test_missing_binaries_name_the_setting(tmp_path: Path, monkeypatch: pytest.MonkeyPatch
                                           ) -> None:
    monkeypatch.delenv(ENV_VAR, raising=False)
    with pytest.raises(ArduPilotNotFound, match=ENV_VAR):
        find_binaries()
    for where in (tmp_path / "nowhere", tmp_path):
        with pytest.raises(ArduPilotNotFound, match=ENV_VAR):
            find_binaries(where)


def test_parameter_file_and_command_line(tmp_path: Path) -> None:
    _exe(tmp_path / "arduplane")
    b = find_binaries(tmp_path)
    assert b.defaults("plane") == "@ROMFS/models/plane.parm"  # built into the binary
    assert param_file_text({"wp_loiter_rad": 120, "SR1_POSITION": 5}) == (
        "LOG_BACKEND_TYPE 0\nWP_LOITER_RAD 120\nSR1_POSITION 5\n")
    assert param_file_text({"LOG_BACKEND_TYPE": 1}) == "LOG_BACKEND_TYPE 1\n"
    with pytest.raises(ArduPilotError, match="parameter name"):
        param_file_text({"NOT A NAME": 1})
    inst = ArduPilotInstance(b, "plane", 3, tmp_path / "run", speedup=5,
                             home=(-35.0, 149.0, 600.0, 90.0))
    argv = inst.command()
    assert argv[:3] == [str(tmp_path / "arduplane"), "--model", "plane"]
    joined = " ".join(argv)
    for part in ("--speedup 5", "-I 3", "--sysid 4", "--home -35.0000000,149.0000000,600,90",
                 f"--defaults @ROMFS/models/plane.parm,{tmp_path / 'run' / PARAM_FILE}",
                 "--serial0 tcp:0", "-w"):
        assert part in joined, part
    assert inst.ports == ports_of(3) == {"serial0": 5790, "serial1": 5792, "serial2": 5793}
    with pytest.raises(ArduPilotError, match="frame"):
        ArduPilotInstance(b, "rover", 0, tmp_path)  # type: ignore[arg-type]


def test_free_instance_skips_taken_ports() -> None:
    i = free_instance(60)
    with socket.socket() as s:
        s.bind(("0.0.0.0", ports_of(i)["serial1"]))
        assert free_instance(i) > i


def test_an_instance_that_exits_at_once_is_reported_with_its_log(tmp_path: Path) -> None:
    exe = tmp_path / "arducopter"
    exe.write_text("#!/bin/sh\necho 'bad option' >&2\nexit 3\n")
    exe.chmod(0o755)
    (tmp_path / "copter.parm").write_text("")
    inst = ArduPilotInstance(find_binaries(tmp_path), "copter", free_instance(60),
                             tmp_path / "run")
    with pytest.raises(ArduPilotError, match=r"(?s)exited \(code 3\).*bad option"):
        inst.start(timeout_s=10)
    assert not inst.running


@pytest.mark.slow
def test_a_real_instance_boots_with_the_written_parameters_and_stops(tmp_path: Path) -> None:
    b = ardupilot_or_skip("copter")
    t0 = time.monotonic()
    inst = ArduPilotInstance(b, "copter", free_instance(40), tmp_path / "copter", speedup=10,
                             params={"WPNAV_SPEED": 1234, "SR1_POSITION": 2})
    with inst:
        assert time.monotonic() - t0 < 10
        with GroundStation(inst.url("serial1"), kind="copter",
                           target_system=inst.sysid) as g:
            for name, value in (("WPNAV_SPEED", 1234), ("SR1_POSITION", 2),
                                ("LOG_BACKEND_TYPE", 0), ("SYSID_THISMAV", inst.sysid)):
                g.send(M.MAVLink_param_request_read_message(inst.sysid, 1, name.encode(), -1))
                m = g.wait("PARAM_VALUE", lambda m, n=name: pm.text_of(m.param_id) == n, 10)
                assert m.param_value == value, name
            gpi = g.wait("GLOBAL_POSITION_INT", timeout_s=10)  # SR1_POSITION 2: unasked
            assert gpi.get_srcSystem() == inst.sysid
    assert inst.proc is not None and inst.proc.returncode in (0, -15)
    assert (tmp_path / "copter" / "eeprom.bin").exists()
    log = inst.log_path.read_text(errors="replace")
    assert "Starting sketch 'ArduCopter'" in log and f"{PARAM_FILE}" in log


def test_a_relative_workdir_is_named_absolutely(tmp_path: Path,
                                               monkeypatch: pytest.MonkeyPatch) -> None:
    """The binary runs inside its working directory, so the parameter file's path it is
    given must not be relative to the launcher's (``swarm sitl --out run`` once made
    ArduPlane panic: it could not load ``run/ardupilot/vehicle0/swarm.parm``)."""
    _exe(tmp_path / "arduplane")
    monkeypatch.chdir(tmp_path)
    inst = ArduPilotInstance(find_binaries(tmp_path), "plane", 3, Path("run") / "v0")
    assert inst.workdir == tmp_path.resolve() / "run" / "v0"
    assert f"@ROMFS/models/plane.parm,{tmp_path.resolve() / 'run' / 'v0' / PARAM_FILE}" in \
        inst.command()
