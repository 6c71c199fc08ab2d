"""The symbolic flow (remainders carried across control periods as symbols): what it buys.

    python benchmarks/bench_symflow.py [--only tora,unicycle,acc,reachnn,oscillator] [--repeats N]

Per case, the re-framed flow (``symbolic_flow=False``, the verifier before) against the
symbolic one (the default), in this one run (the machine's cores are shared: read the
ratios): verdict, periods reached, time (the shortest of the repeats) and the last
computed set's box against the hull of dense simulated runs (corners, centre and 300
samples, 10 states a period).  TORA is run on X_0 whole and on its scene's two halves.
"""

from __future__ import annotations

import argparse
import sys
import time
from dataclasses import replace
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np  # noqa: E402

from engine.reach import TaylorReachOptions, verify  # noqa: E402
from engine.sets import Box  # noqa: E402
from engine.simulate import rollout  # noqa: E402
from scenes import get_scene  # noqa: E402
from scenes.oscillator import PAPER_NETWORK  # noqa: E402
from scenes.reachnn import CASES  # noqa: E402


def _base(options) -> TaylorReachOptions:
    return getattr(options, "base", options) or TaylorReachOptions()


def _hull_last(p, ctrl, horizon):
    x0s = np.vstack([p.x0.vertices(), p.x0.center[None], p.x0.sample(300, seed=1)])
    sub = 10
    tr = rollout(p.system, ctrl, x0s, horizon, substeps=sub, method="scipy", rtol=1e-10, atol=1e-12)
    seg = tr.states[:, (horizon - 1) * sub : horizon * sub + 1].reshape(-1, p.system.n)
    return np.ptp(seg, axis=0)


def _row(label, p, ctrl, options, repeats):
    out = {}
    for sym in (False, True):
        o = replace(options, symbolic_flow=sym, counterexample=False)
        best, res = np.inf, None
        for _ in range(max(1, repeats)):
            t0 = time.perf_counter()
            res = verify(p, ctrl, o)
            best = min(best, time.perf_counter() - t0)
        out[sym] = (res, best)
    H = max(1, min(out[False][0].flowpipe.horizon, out[True][0].flowpipe.horizon))
    hull = _hull_last(p, ctrl, H)
    cells = []
    for sym in (False, True):
        res, t = out[sym]
        lo, hi = res.flowpipe.time_interval_sets[H - 1].bounds()
        ratio = np.max((hi - lo) / np.maximum(hull, 1e-12))
        cells.append(f"{res.verdict.kind:<8} {res.flowpipe.horizon:>3}/{p.horizon:<3} {t:7.2f} s  box/sim {ratio:7.2f}")
    print(f"{label:<22} re-framed: {cells[0]}   symbolic: {cells[1]}   time ratio {out[True][1] / out[False][1]:.2f}", flush=True)
    return out


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--only", default="tora,unicycle,acc,reachnn,oscillator")
    ap.add_argument("--repeats", type=int, default=1)
    args = ap.parse_args()
    only = set(args.only.split(","))
    print("(box/sim: the widest ratio of the last period both reached, time-interval box over the simulated hull)")
    if "tora" in only:
        sc = get_scene("arch-tora")
        p, base = sc.problem, _base(sc.verify_options)
        _row("tora, X_0 whole", p, sc.controller, base, args.repeats)
        mid = 0.5 * (p.x0.lo[0] + p.x0.hi[0])
        for i, (a, b) in enumerate(((p.x0.lo[0], mid), (mid, p.x0.hi[0]))):
            lo, hi = p.x0.lo.copy(), p.x0.hi.copy()
            lo[0], hi[0] = a, b
            _row(f"tora, half {i + 1} of x1", p.with_x0(Box(lo, hi)), sc.controller, base, args.repeats)
    for name in ("unicycle", "acc"):
        if name in only:
            sc = get_scene(f"arch-{name}")
            _row(name, sc.problem, sc.controller, _base(sc.verify_options), args.repeats)
    if "oscillator" in only:
        sc = get_scene("oscillator")
        _row("oscillator (paper)", sc.problem, PAPER_NETWORK, _base(sc.verify_options), max(3, args.repeats))
    if "reachnn" in only:
        tot = {False: 0.0, True: 0.0}
        same = 0
        for case in CASES:
            sc = get_scene(f"reachnn-{case}")
            o = _base(sc.verify_options)
            kinds = {}
            for sym in (False, True):
                oo = replace(o, symbolic_flow=sym)
                verify(sc.problem, sc.controller, oo)  # warm-up
                t0 = time.perf_counter()
                r = verify(sc.problem, sc.controller, oo)
                tot[sym] += time.perf_counter() - t0
                kinds[sym] = (r.verdict.kind, np.ptp(r.flowpipe.last.points, axis=0)[:2])
            same += kinds[False][0] == kinds[True][0]
            w0, w1 = kinds[False][1], kinds[True][1]
            print(f"  reachnn-{case:<14} {kinds[False][0]:<9} {kinds[True][0]:<9} final widths {w0[0]:.4g}, {w0[1]:.4g} -> {w1[0]:.4g}, {w1[1]:.4g}")
        print(f"reachnn: {same} of 24 verdicts the same; sum of 24 {tot[False]:.2f} s re-framed, {tot[True]:.2f} s symbolic "
              f"(ratio {tot[True] / tot[False]:.2f})")


if __name__ == "__main__":
    main()
