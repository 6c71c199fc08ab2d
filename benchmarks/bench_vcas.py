"""ARCH-COMP VCAS: the eight instances' verdicts and times against the best published ones.

    python benchmarks/bench_vcas.py [--repeats N]

Per instance: ``verify`` (the discrete-time verifier, :mod:`engine.reach.discrete`, which searches
a counterexample itself where its sets fail) timed ``--repeats`` times after one warm-up run, the
median printed beside the best published time (CROWN-Reach 0.030 s, the slowest tool among the
best 0.22 s; their hardware, not this machine's) and the ratio to each; then the same for the
suite's job (:func:`engine.suite.run_instance`: a 256-run falsification, then the verifier).  The
machine's cores are shared: read the times as upper bounds.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from engine.reach import verify  # noqa: E402
from engine.suite import SuiteSpec, load_libraries, run_instance  # noqa: E402
from scenes import get_scene  # noqa: E402
from scenes import vcas  # noqa: E402

BEST, SLOWEST_BEST = 0.030, 0.22
"""CROWN-Reach's time an instance, and the top of the best tools' 0.03-0.22 s (shared README)."""


def _median(fn, repeats: int) -> tuple[float, object]:
    out = fn()  # warm-up: imports, caches
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times), out


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args()
    load_libraries()
    print(f"{'instance':<18} {'verdict':<9} {'known':<9} {'agrees':<7} {'verify s':>9} {'/0.030':>7} {'/0.22':>6} "
          f"{'suite s':>8} {'cells':>5} {'boxes':>5}")
    total = 0.0
    for name in vcas.NAMES:
        scene = get_scene(f"arch-{name}")
        t_ver, res = _median(lambda: verify(scene.problem, scene.controller, scene.verify_options), args.repeats)
        t_suite, rec = _median(lambda: run_instance(SuiteSpec(f"arch-{name}", 0, 256, vcas.KNOWN[name]), get_scene),
                               args.repeats)
        verdict = "proved" if res.proved else ("violated" if res.violated else "unknown")
        agrees = {"verified": verdict == "proved", "violated": verdict == "violated"}[vcas.KNOWN[name]]
        agrees = agrees and rec["verdict"] == verdict
        total += t_ver
        print(f"{name:<18} {verdict:<9} {vcas.KNOWN[name]:<9} {str(agrees):<7} {t_ver:9.3f} {t_ver / BEST:7.2f} "
              f"{t_ver / SLOWEST_BEST:6.2f} {rec['time_s']:8.3f} {res.info['cells']:>5} {res.info['boxes']:>5}")
    print(f"verify: {total:.2f} s for the eight (medians of {args.repeats}); best published 0.03-0.22 s each")


if __name__ == "__main__":
    main()
