"""The automatic strategy against the tuned settings: verdicts, times and the ratio of totals.

    python benchmarks/bench_strategy.py [--only NAMES] [--all] [--repeat N]

For each ReachNN case (24) and ARCH-COMP instance (the ones that take minutes only with
``--all``), the shipped network is verified twice in this process: with the scene's tuned
settings exactly as ``vitl verify --strategy fixed --settings scene`` does, and with
:class:`engine.reach.AutoReachOptions` from the verifier's defaults (``--strategy auto
--settings auto``: nothing tuned).  Printed per case: both verdicts, whether they agree, both
times (the median of ``--repeat`` runs), the settings that decided under the strategy and its
tries; then the totals and their ratio (issue 20's target: every case decided as with the
tuned settings, the total at most 2x).  The libraries' first import is done before any clock
starts.  The machine's cores are shared: read the times as upper bounds, the ratio as the
figure.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from engine.reach import AutoReachOptions, verdict_group, verify  # noqa: E402
from engine.suite import load_libraries  # noqa: E402
from scenes import get_scene  # noqa: E402
from scenes.arch import NAMES as ARCH  # noqa: E402
from scenes.reachnn import CASES  # noqa: E402

SLOW_ARCH = ("double-pendulum-less", "double-pendulum-more", "nav-point", "cartpole", "docking", "quad", "airplane")
"""Instances whose verification takes minutes on the shared machine (run with ``--all``)."""


def timed(scene, options, repeat: int):
    times, res = [], None
    for _ in range(repeat):
        t0 = time.perf_counter()
        res = verify(scene.problem, scene.controller, options)
        times.append(time.perf_counter() - t0)
    return res, statistics.median(times)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--only", help="comma-separated scene names (reachnn-b1-relu, arch-tora, ...)")
    ap.add_argument("--all", action="store_true", help="the ARCH-COMP instances that take minutes too")
    ap.add_argument("--repeat", type=int, default=1)
    args = ap.parse_args()
    names = [f"reachnn-{c}" for c in CASES] + [f"arch-{n}" for n in ARCH if args.all or n not in SLOW_ARCH]
    if args.only:
        names = [n.strip() for n in args.only.split(",") if n.strip()]
    load_libraries()
    print(f"{'scene':<28} {'tuned':<9} {'auto':<9} {'same':<5} {'tuned s':>8} {'auto s':>8} {'ratio':>6}  settings (tries)")
    tot_t = tot_a = 0.0
    same = 0
    for name in names:
        sc = get_scene(name)
        r_t, t_t = timed(sc, sc.verify_options, args.repeat)
        r_a, t_a = timed(sc, AutoReachOptions(), args.repeat)
        agree = verdict_group(r_t.verdict.kind) == verdict_group(r_a.verdict.kind)
        same += agree
        tot_t, tot_a = tot_t + t_t, tot_a + t_a
        tries = len(r_a.info["strategy"]["tries"])
        print(f"{name:<28} {r_t.verdict.kind:<9} {r_a.verdict.kind:<9} {'yes' if agree else 'NO':<5} {t_t:8.2f} {t_a:8.2f} "
              f"{t_a / t_t:6.2f}  {r_a.info['settings_text']} ({tries})", flush=True)
    print(f"\n{same} of {len(names)} decided as with the tuned settings; totals: tuned {tot_t:.2f} s, auto {tot_a:.2f} s, "
          f"ratio {tot_a / tot_t:.2f} (target <= 2)")


if __name__ == "__main__":
    main()
