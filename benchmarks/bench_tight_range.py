"""TM.tight_range against TM.range on Double Pendulum's denominator, and the two Double Pendulum scenes.

    python benchmarks/bench_tight_range.py

Prints, for ``cos(d)^2 / 2 - 1`` with ``d = 0.3 xi1 - 0.25 xi2 + 0.2 xi3 + 0.15 xi4 + 2 tau``
(order 5, h = 0.05): the sampled range (200,000 points), the monomial-by-monomial
:meth:`TM.range`, and :meth:`TM.tight_range` at 16 to 1,024 cells with the median time of
5 runs and the overestimate of each end as a fraction of the sampled width; then both
Double Pendulum scenes verified on X_0 with the monomial bound alone (what the division
had before) and with the cell-by-cell one: periods, reason, median CPU time of 3 runs and
their ratio.  The machine's cores are shared: read the times as upper bounds, the ratios
as measured inside one run.
"""

from __future__ import annotations

import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from engine.arith.taylor import TM, _branch_and_bound, space  # noqa: E402
from engine.reach import verify  # noqa: E402
from scenes import get_scene  # noqa: E402


def median_time(fn, reps, clock=time.perf_counter):
    ts = []
    for _ in range(reps):
        t0 = clock()
        out = fn()
        ts.append(clock() - t0)
    return out, float(np.median(ts))


def denominator() -> None:
    sp = space(4, 5, 0.05)
    v = sp.variables()
    d = v[0] * 0.3 + v[1] * (-0.25) + v[2] * 0.2 + v[3] * 0.15 + sp.time() * 2.0
    cd = d.cos()
    den = cd * cd / 2.0 - 1.0
    rng = np.random.default_rng(0)
    z = rng.uniform(-1, 1, (200_000, 5))
    z[:, -1] = rng.uniform(0, 0.05, len(z))
    vals = den.eval_poly(z)
    lo, hi = vals.min(), vals.max()
    w = hi - lo
    print(f"cos(d)^2/2 - 1: sampled polynomial [{lo:.4f}, {hi:.4f}], remainder +-{den.rem.mag:.2e}")
    r = den.poly_range()
    print(f"  TM.range (monomial by monomial)  [{float(r.lo):+.4f}, {float(r.hi):+.4f}]  over by {(lo - r.lo) / w:.2f}, {(r.hi - hi) / w:.2f} of the width")
    for cells in (16, 64, 256, 1024):
        (a, b), t = median_time(lambda: _branch_and_bound(sp, den.c, cells, 0.0), 5 if cells <= 256 else 1)
        print(f"  {cells:5d} cells                      [{a:+.4f}, {b:+.4f}]  over by {(lo - a) / w:.2f}, {(b - hi) / w:.2f}   {t * 1e3:8.1f} ms")


def scenes() -> None:
    print("Double Pendulum on X_0 (order 4, 1 sub-step), counterexample search off:")
    for name in ("arch-double-pendulum-less", "arch-double-pendulum-more"):
        sc = get_scene(name)
        opts = replace(sc.verify_options, counterexample=False)
        run = lambda: verify(sc.problem, sc.controller, opts)
        run()
        new, t_new = median_time(run, 3, time.process_time)
        tight = TM.tight_range
        TM.tight_range = lambda self, *a, **k: self.range()
        try:
            old, t_old = median_time(run, 3, time.process_time)
        finally:
            TM.tight_range = tight
        for label, res, t in (("monomial bound", old, t_old), ("cell by cell  ", new, t_new)):
            print(f"  {name.removeprefix('arch-'):<21} {label} periods {res.flowpipe.horizon:2d}  {t:6.3f} s CPU  {res.verdict.reason[:90]}")
        print(f"  {'':<21} ratio cell by cell / monomial bound: {t_new / t_old:.2f}")


if __name__ == "__main__":
    denominator()
    scenes()
