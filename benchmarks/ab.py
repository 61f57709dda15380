"""Interleaved A/B timing of one command at two commits: a speed ratio that travels.

An absolute time on this machine measures the host (its speed moves 3-4x between days, and
its hypervisor steals up to 40 % of the CPU for minutes), so a speed claim is a ratio of two
commits measured side by side: each commit is checked out once into its own worktree, then
the command runs at A, B, A, B, ... (``--rounds`` pairs), each run in a fresh process, with
its wall time, its CPU time (the children's user + system), the host's steal share over the
run and a calibration kernel's time (:func:`sitl_sim.hostload.calibration_ms`) taken
before every pair. It prints each run, the ratio B/A of the medians of wall and CPU time, and
the per-pair ratios' spread; JSON to ``--out``.

    python benchmarks/ab.py bfcad6d HEAD -- swarm bench --seeds 3 --methods dmpc,greedy \\
        --workers 1 --no-progress --out {out}

``{out}`` in the command is replaced by a fresh directory per run. The command runs in the
commit's worktree with that tree first on ``PYTHONPATH`` (``swarm`` is run as ``python -m
autonomy.cli``, so each commit runs its own code).
"""

from __future__ import annotations

import argparse
import json
import os
import shlex
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from sitl_sim.hostload import calibration_ms, cpu_share, read_cpu_times  # noqa: E402

REPO = Path(__file__).resolve().parents[1]


def worktree(rev: str, root: Path) -> Path:
    """A detached worktree of ``rev`` under ``root`` (made once)."""
    sha = subprocess.run(["git", "rev-parse", "--short", rev], cwd=REPO, check=True,
                         capture_output=True, text=True).stdout.strip()
    path = root / sha
    if not path.exists():
        subprocess.run(["git", "worktree", "add", "--detach", "-q", str(path), sha], cwd=REPO,
                       check=True)
    return path


def run_once(tree: Path, argv: list[str], out_root: Path) -> dict[str, Any]:
    """One run of ``argv`` in ``tree``: wall and CPU seconds, the host's steal share."""
    out = Path(tempfile.mkdtemp(dir=out_root))
    cmd = [a.replace("{out}", str(out)) for a in argv]
    if cmd and cmd[0] == "swarm":
        cmd = [sys.executable, "-m", "autonomy.cli", *cmd[1:]]
    env = {**os.environ, "PYTHONPATH": str(tree)}
    c0, t0 = os.times(), time.perf_counter()
    h0 = read_cpu_times()
    p = subprocess.run(cmd, cwd=tree, env=env, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    c1, h1 = os.times(), read_cpu_times()
    cpu = (c1.children_user - c0.children_user) + (c1.children_system - c0.children_system)
    share = cpu_share(h0, h1) or {}
    if p.returncode != 0:
        raise SystemExit(f"{tree.name}: {shlex.join(cmd)} failed ({p.returncode}):\n"
                         f"{p.stderr[-2000:]}")
    return {"wall_s": round(wall, 3), "cpu_s": round(cpu, 3),
            "steal_pct": share.get("steal_pct")}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("rev_a")
    ap.add_argument("rev_b")
    ap.add_argument("--rounds", type=int, default=3, help="A/B pairs [%(default)s]")
    ap.add_argument("--out", default="", help="JSON results")
    args = list(sys.argv[1:] if argv is None else argv)
    if "--" not in args:
        ap.error("give the command to time after --")
    cut = args.index("--")
    a = ap.parse_args(args[:cut])
    cmd = args[cut + 1:]
    if not cmd:
        ap.error("no command after --")
    root = Path(tempfile.mkdtemp(prefix="ab-"))
    trees = {"A": worktree(a.rev_a, root), "B": worktree(a.rev_b, root)}
    runs: dict[str, list[dict[str, Any]]] = {"A": [], "B": []}
    cal: list[float] = []
    try:
        for k in range(a.rounds):
            cal.append(calibration_ms())
            for side in ("A", "B") if k % 2 == 0 else ("B", "A"):
                r = run_once(trees[side], cmd, root)
                r["calibration_ms"] = cal[-1]
                runs[side].append(r)
                print(f"round {k + 1} {side} ({trees[side].name}): wall {r['wall_s']:.1f} s, "
                      f"cpu {r['cpu_s']:.1f} s, steal {r['steal_pct']} %, calibration "
                      f"{cal[-1]} ms", flush=True)
    finally:
        for t in trees.values():
            subprocess.run(["git", "worktree", "remove", "--force", str(t)], cwd=REPO,
                           capture_output=True)
    res: dict[str, Any] = {"a": a.rev_a, "b": a.rev_b, "a_commit": trees["A"].name,
                           "b_commit": trees["B"].name, "command": cmd, "runs": runs,
                           "calibration_ms": cal}
    for key in ("wall_s", "cpu_s"):
        ma = statistics.median(r[key] for r in runs["A"])
        mb = statistics.median(r[key] for r in runs["B"])
        pairs = [rb[key] / ra[key] for ra, rb in zip(runs["A"], runs["B"], strict=True)]
        res[f"ratio_{key}"] = round(mb / ma, 3)
        res[f"pair_ratios_{key}"] = [round(x, 3) for x in pairs]
        print(f"{key}: A median {ma:.2f}, B median {mb:.2f}, B/A {mb / ma:.3f} (pairs "
              f"{min(pairs):.3f}..{max(pairs):.3f})")
    print(f"calibration {min(cal)}..{max(cal)} ms; steal "
          f"{[r['steal_pct'] for s in runs.values() for r in s]} %")
    if a.out:
        Path(a.out).write_text(json.dumps(res, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
