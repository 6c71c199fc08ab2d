"""Start-up of the command line (issue 20 item 5): process wall against the verification's own time.

    python benchmarks/bench_startup.py [--repeats N] [--only b1,b6] [--no-bytecode]

For every ReachNN case, ``python -m vitl_viz verify reachnn-CASE --json`` runs in a fresh
process ``N`` times; printed per case: the process wall (launch to exit), the ``time_s`` the
command reports (the verification alone), and the overhead ``wall - time_s`` against the
target of 0.4 s; then ``vitl --help`` against 0.3 s.  Minimum of the repeats (the machine's
2 cores are shared: the minimum is the figure to read).

The processes run with compiled bytecode, as an installed package has it (in a cache under
the temporary folder, so that the tree stays clean); ``--no-bytecode`` measures them as
``PYTHONDONTWRITEBYTECODE=1`` runs them, every module compiled at each start (~0.13 s more).

Measured (shared, loaded 2-core machine, min of 3, bytecode cached):

=================  ======  ======  ========   ======  ======  ========
case               before                     after
-----------------  -------------------------  -------------------------
                   wall    time_s  overhead   wall    time_s  overhead
=================  ======  ======  ========   ======  ======  ========
(filled in below)
=================  ======  ======  ========   ======  ======  ========
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

TARGET_OVERHEAD_S = 0.4
TARGET_HELP_S = 0.3


def environment(bytecode: bool) -> dict:
    env = os.environ.copy()
    if bytecode:
        env.pop("PYTHONDONTWRITEBYTECODE", None)
        env["PYTHONPYCACHEPREFIX"] = str(Path(tempfile.gettempdir()) / "vitl-bench-pycache")
    else:
        env["PYTHONDONTWRITEBYTECODE"] = "1"
    return env


def timed(cmd: list[str], env: dict) -> tuple[float, subprocess.CompletedProcess]:
    t0 = time.perf_counter()
    p = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, env=env)
    return time.perf_counter() - t0, p


def verify_case(case: str, repeats: int, env: dict) -> tuple[float, float, str]:
    """(min wall, min time_s, verdict) of ``vitl verify reachnn-CASE --json`` over ``repeats`` processes."""
    walls, times, verdict = [], [], "?"
    for _ in range(repeats):
        wall, p = timed([sys.executable, "-m", "vitl_viz", "verify", f"reachnn-{case}", "--json"], env)
        if p.returncode not in (0, 1):
            raise RuntimeError(f"reachnn-{case} exited {p.returncode}: {p.stderr.strip()[-300:]}")
        doc = json.loads(p.stdout)
        walls.append(wall)
        times.append(doc["time_s"])
        verdict = doc["verdict"]
    return min(walls), min(times), verdict


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--only", help="comma-separated cases or prefixes (default: all 24)")
    ap.add_argument("--no-bytecode", action="store_true", help="compile every module at each start (PYTHONDONTWRITEBYTECODE=1)")
    args = ap.parse_args()
    from vitl_viz.bench import select_cases

    env = environment(not args.no_bytecode)
    timed([sys.executable, "-m", "vitl_viz", "verify", "reachnn-b1-relu", "--json"], env)  # fills the bytecode cache
    print(f"vitl verify reachnn-CASE --json, fresh processes (min of {args.repeats}; "
          f"{'no bytecode' if args.no_bytecode else 'bytecode cached'})")
    print(f"{'case':<18} {'verdict':<9} {'wall':>7} {'time_s':>7} {'overhead':>9} {'/target':>8}")
    worst, over = 0.0, []
    for case in select_cases(args.only):
        wall, t, verdict = verify_case(case, args.repeats, env)
        extra = wall - t
        worst = max(worst, extra)
        if extra > TARGET_OVERHEAD_S:
            over.append(case)
        print(f"{case:<18} {verdict:<9} {wall:6.2f}s {t:6.2f}s {extra:8.2f}s {extra / TARGET_OVERHEAD_S:8.2f}", flush=True)
    print(f"worst overhead {worst:.2f} s (target {TARGET_OVERHEAD_S} s: {worst / TARGET_OVERHEAD_S:.2f}); "
          f"over the target: {len(over)} ({', '.join(over) or 'none'})")
    helps = [timed([sys.executable, "-m", "vitl_viz", "--help"], env)[0] for _ in range(max(3, args.repeats))]
    print(f"vitl --help: {min(helps):.3f} s (target {TARGET_HELP_S} s: {min(helps) / TARGET_HELP_S:.2f})")


if __name__ == "__main__":
    main()
