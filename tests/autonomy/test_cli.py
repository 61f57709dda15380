"""The ``swarm`` dispatcher: subcommands come from entry points, a third party can add one, and
a broken registration breaks only itself."""

from __future__ import annotations

import sys
from collections.abc import Iterator
from pathlib import Path

import pytest

from autonomy.cli import main, subcommands

PLUGIN = '''"""A third party's swarm subcommand."""
import argparse

from protocol.command import Subcommand

HELP = "say hello"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--name", default="swarm")


def run(args: argparse.Namespace) -> int:
    print(f"hello {args.name}")
    return 7


def _load():
    import sys
    return sys.modules[__name__]


hello = Subcommand(HELP, _load)
'''


@pytest.fixture()
def plugin_on_path(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Iterator[Path]:
    """A distribution ``hello-plugin`` on ``sys.path`` registering ``swarm hello`` and a
    broken ``swarm broken``."""
    (tmp_path / "hello_plugin.py").write_text(PLUGIN)
    info = tmp_path / "hello_plugin-1.0.dist-info"
    info.mkdir()
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: hello-plugin\nVersion: 1.0\n")
    (info / "entry_points.txt").write_text(
        "[swarm_search.commands]\nhello = hello_plugin:hello\n"
        "broken = no_such_module_here:thing\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    yield tmp_path
    sys.modules.pop("hello_plugin", None)


def test_every_bundled_subcommand_is_registered() -> None:
    names = set(subcommands())
    assert {"agent", "bench", "ctl", "export", "router", "sitl", "status", "vehicle", "view",
            "world"} <= names


def test_a_third_party_adds_a_subcommand(plugin_on_path: Path,
                                         capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["hello", "--name", "drones"]) == 7
    assert capsys.readouterr().out.strip() == "hello drones"


def test_a_broken_registration_breaks_only_itself(plugin_on_path: Path,
                                                  capsys: pytest.CaptureFixture[str]) -> None:
    assert isinstance(subcommands()["broken"], str)
    assert main(["broken"]) == 2
    assert "no_such_module_here" in capsys.readouterr().err
    assert main(["hello"]) == 7  # the rest still work


def test_only_the_chosen_subcommand_is_imported() -> None:
    import subprocess

    code = ("import sys; from autonomy.cli import build_parser; build_parser(['export']); "
            "print(sorted(m for m in sys.modules if m.endswith('.cli')))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=60, cwd=Path(__file__).parents[2]).stdout
    assert out.strip() == "['autonomy.cli', 'sitl_sim.export.cli']", out
