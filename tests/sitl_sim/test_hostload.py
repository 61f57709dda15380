"""The host CPU shares of a run, from /proc/stat's counters."""

from __future__ import annotations

from pathlib import Path

from sitl_sim.hostload import cpu_share, parse_cpu_line, read_cpu_times


def test_shares_of_two_samples() -> None:
    a = parse_cpu_line("cpu  100 0 50 800 10 0 5 35 0 0")
    b = parse_cpu_line("cpu  160 0 70 880 10 0 5 75 0 0")
    # 200 ticks between them: busy 80, idle 80, steal 40
    assert cpu_share(a, b) == {"busy_pct": 40.0, "idle_pct": 40.0, "steal_pct": 20.0}


def test_not_a_cpu_line_or_no_proc_gives_none(tmp_path: Path) -> None:
    assert parse_cpu_line("cpu0 1 2 3 4 5 6 7 8") is None
    assert parse_cpu_line("cpu  1 2 x 4 5 6 7 8") is None
    assert parse_cpu_line("intr 1 2") is None
    assert read_cpu_times(tmp_path / "missing") is None
    a = parse_cpu_line("cpu  1 2 3 4 5 6 7 8")
    assert cpu_share(None, a) is None
    assert cpu_share(a, a) is None  # no time between the samples


def test_this_host_has_counters() -> None:
    t = read_cpu_times()
    if Path("/proc/stat").exists():
        assert t is not None and t.total > 0


def test_the_calibration_kernel_is_a_positive_best_of_runs() -> None:
    from sitl_sim.hostload import calibration_ms

    a = calibration_ms(repeats=2)
    assert 0.0 < a < 10_000.0
