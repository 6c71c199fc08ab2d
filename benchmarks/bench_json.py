"""``vitl verify --json`` against ``vitl verify`` (issue 20 item 4): the JSON's cost as the dimension grows.

    python benchmarks/bench_json.py [--repeats N] [--only arch-quad]

For each scene, fresh processes of ``vitl verify SCENE`` and ``vitl verify SCENE --json``
(alternating, ``N`` of each); printed: the median process walls, their ratio (target for
arch-quad, 12 states: at most 1.3) and the JSON's size (target: under 5 MB).  Before schema 2,
arch-attitude (6 states) took 3.9 s without ``--json`` and 7 min 57 s and 19.7 MB with it (every
set's vertices enumerated).  The machine's 2 cores are shared: read the medians, and the ratio
of medians taken side by side.

Measured (schema 2; shared 2-core machine at load average 7-10, so the walls are mostly the load):

===============  ===========  ===========  =====  ========
scene            verify       --json       ratio  JSON MB
===============  ===========  ===========  =====  ========
reachnn-b6-relu  4.11 s       5.65 s       1.37   0.548     (4 states: vertex lists and hull rows, median of 3)
arch-attitude    18.63 s      14.85 s      0.80   0.064     (6 states: box rows; median of 3)
arch-quad        165.71 s     99.18 s      0.60   0.282     (12 states: every set a box; 1 run each)
===============  ===========  ===========  =====  ========
"""

from __future__ import annotations

import argparse
import statistics
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SCENES = ("reachnn-b6-relu", "arch-attitude", "arch-quad")


def wall(argv: list[str]) -> tuple[float, int]:
    t0 = time.perf_counter()
    p = subprocess.run([sys.executable, "-m", "vitl_viz", "verify", *argv], cwd=ROOT, capture_output=True, text=True)
    dt = time.perf_counter() - t0
    if p.returncode not in (0, 1):
        raise RuntimeError(f"vitl verify {' '.join(argv)} exited {p.returncode}: {p.stderr.strip()[-300:]}")
    return dt, len(p.stdout.encode())


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--only", help="comma-separated scenes (default: %s)" % ",".join(SCENES))
    args = ap.parse_args()
    scenes = args.only.split(",") if args.only else SCENES
    print(f"{'scene':<18} {'verify':>9} {'--json':>9} {'ratio':>6} {'JSON MB':>8}   (medians of {args.repeats})")
    for name in scenes:
        plain, js, size = [], [], 0
        for _ in range(args.repeats):
            plain.append(wall([name])[0])
            t, size = wall([name, "--json"])
            js.append(t)
        a, b = statistics.median(plain), statistics.median(js)
        print(f"{name:<18} {a:8.2f}s {b:8.2f}s {b / a:6.2f} {size / 1e6:8.3f}", flush=True)


if __name__ == "__main__":
    main()
