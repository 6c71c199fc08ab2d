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

Measured on the shared 2-core machine, bytecode cached.  Before (min of 3, load average ~0.5-2)
and after (min of 2, load average ~9: other engineers' runs; the walls are not comparable, the
violated cases' time_s is: it no longer holds the ~1-2 s first import of scipy.stats/integrate,
now in the overhead):

=================  ========  =====  ======  ========   =====  ======  ========
case               verdict   wall   time_s  overhead   wall   time_s  overhead
=================  ========  =====  ======  ========   =====  ======  ========
b1-relu            reached    0.84    0.24      0.61    3.03    0.66      2.37
b1-sigmoid         reached    1.07    0.48      0.59    1.90    0.77      1.13
b1-tanh            reached    1.12    0.50      0.61    1.94    0.75      1.19
b1-relu_tanh       reached    1.34    0.46      0.88    1.85    0.52      1.32
b2-relu            reached    1.01    0.11      0.90    1.19    0.07      1.13
b2-sigmoid         reached    1.01    0.20      0.81    1.39    0.23      1.16
b2-tanh            reached    1.08    0.18      0.90    1.40    0.17      1.23
b2-relu_tanh       reached    1.00    0.14      0.86    1.36    0.09      1.27
b3-relu            reached    1.60    0.64      0.95    2.62    0.88      1.74
b3-sigmoid         reached    2.24    1.27      0.97    3.02    1.65      1.37
b3-tanh            reached    2.72    1.42      1.31    1.97    1.04      0.93
b3-relu_sigmoid    violated   3.67    2.76      0.91    2.73    0.90      1.82
b4-relu            reached    1.31    0.10      1.21    0.83    0.04      0.79
b4-sigmoid         violated   2.47    1.82      0.65    1.98    0.21      1.77
b4-tanh            violated   2.06    1.47      0.60    1.79    0.20      1.59
b4-relu_tanh       reached    1.00    0.11      0.89    0.80    0.07      0.73
b5-relu            reached    1.10    0.09      1.02    0.93    0.07      0.86
b5-sigmoid         violated   2.76    2.07      0.69    2.20    0.57      1.63
b5-tanh            reached    1.72    0.70      1.02    0.92    0.36      0.56
b5-relu_tanh       reached    1.08    0.12      0.95    0.95    0.08      0.87
b6-relu            reached    1.33    0.24      1.10    1.17    0.19      0.98
b6-sigmoid         reached    1.66    0.44      1.21    1.38    0.37      1.01
b6-tanh            reached    1.67    0.48      1.19    0.96    0.24      0.71
b6-relu_tanh       reached    1.88    0.38      1.50    0.81    0.15      0.66
=================  ========  =====  ======  ========   =====  ======  ========

``vitl --help``: 0.125 s before, 0.049 s after.  What the overhead is (``-X importtime``, idle):
Python and site 0.05 s, numpy 0.10 s, the engine and scenes ~0.1 s, and where the JSON's vertex
lists (n <= 4) need hulls, scipy.spatial 0.35 s (its package imports scipy.sparse, scipy.special
and scipy.spatial.transform; the array-API layer alone ~0.1 s) plus the hulls (4-D: ~0.2 s);
a violated case adds scipy.stats and scipy.integrate (0.5-1 s).  The 0.4 s target is out of reach
while the default JSON carries vertex lists for n <= 4.

2026-12-18, idle (min of 2), after the 2-D (monotone chain) and 3-D (``engine/hull.py``) hulls of
our own and executors' lazy imports: the overhead of every reached case with 2 or 3 states is
0.24-0.34 s (target met); 4 states (b6, Qhull) 0.66-0.68 s; the violated cases 1.09-1.16 s, of
which ``import scipy.stats`` (for its scrambled Sobol points, ``engine.sets``) is 0.77 s: meeting
the target there needs quasi-random points of our own, which would change every sample the
metrics and falsifiers draw.  ``vitl --help`` 0.051 s.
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
