"""benchmarks/sitl_vs_fast.py over saved reports: malformed ones are skipped with a reason."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = pytest.mark.slow

SCRIPT = Path(__file__).resolve().parents[2] / "benchmarks" / "sitl_vs_fast.py"


def _report(seed: int, t: int, ft: int, c: float, fc: float) -> dict:
    return {"seed": seed, "targets_found": t, "coverage": c, "max_cim_divergence": 0.0,
            "decision_to_setpoint_ms": {"p50": 3.0, "p99": 9.0}, "wall_s": 300.0,
            "fastsim_dmpc": {"targets_found": ft, "coverage": fc}}


def test_aggregates_good_reports_and_skips_bad_ones(tmp_path: Path) -> None:
    runs = tmp_path / "runs"
    for name, text in (("s0", json.dumps(_report(0, 4, 6, 0.44, 0.43))),
                       ("s1", json.dumps(_report(1, 6, 6, 0.40, 0.42))),
                       ("broken", "{not json"),
                       ("nocompare", json.dumps({**_report(2, 1, 1, 0.1, 0.1),
                                                 "fastsim_dmpc": None}))):
        (runs / name).mkdir(parents=True)
        (runs / name / "report.json").write_text(text)
    out = tmp_path / "out"
    p = subprocess.run([sys.executable, str(SCRIPT), "--from", str(runs), "--out", str(out)],
                       capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, p.stderr
    assert "skipping" in p.stderr and "broken" in p.stderr and "nocompare" in p.stderr
    s = json.loads((out / "sitl_vs_fast.json").read_text())
    assert [r["seed"] for r in s["rows"]] == [0, 1]
    assert s["summary"]["targets"]["sitl_mean"] == 5.0
    assert s["summary"]["targets"]["fast_mean"] == 6.0
    assert (out / "sitl_vs_fast.png").stat().st_size > 0


def test_no_usable_report_is_an_error(tmp_path: Path) -> None:
    (tmp_path / "runs" / "x").mkdir(parents=True)
    (tmp_path / "runs" / "x" / "report.json").write_text("[]")
    p = subprocess.run([sys.executable, str(SCRIPT), "--from", str(tmp_path / "runs"),
                        "--out", str(tmp_path / "out")], capture_output=True, text=True,
                       timeout=120)
    assert p.returncode == 1 and "no reports" in p.stderr
