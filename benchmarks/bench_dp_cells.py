"""Double Pendulum (less robust): what stops a cell of X_0, and what each setting buys.

    python benchmarks/bench_dp_cells.py [--trace] [--what-if] [--only NAMES]

The scene proves X_0 = [1, 1.3]^4 by an adaptive split into about 170 cells of 1/4 to 1/8 of
its width.  The proxy here: X_0's two corner halves [1, 1.15]^4 and [1.15, 1.3]^4 (half its
width), each verified alone with the split's base settings (order 3, two sub-steps, the box's
Jacobian: ``model_jacobian=False``) and with variants of them, then two cells of 3/8 and one of
1/4 of the width with the base and with the Jacobian along the models (the scene's setting):
verdict, periods enclosed (of 20), time.  A setting that carries the halves
to 20 periods would need some 16 cells instead of 170.

``--trace``: per period of the first half, the spread of the symbols carried in (``|L| 1``,
largest component), the control's new interval remainder (the network abstraction's
error), the flow's validated remainder ``J`` and the sensitivity's error ``extra`` per sub-step.

``--what-if`` (NOT sound: no verdict of these runs proves anything): the same halves with one
error source taken away, to measure what each costs: the interval Jacobian's spread scaled
(``jacobian x0`` is a sensitivity without error), the symbols' reach ``D`` left out of the
box the Jacobian is bounded on, the network's interval remainder dropped, the flow
remainder divided by 10.  The machine is shared: read the times as upper bounds.
"""

from __future__ import annotations

import argparse
import sys
import time
from dataclasses import replace
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np  # noqa: E402

import engine.reach.sensitivity as sensitivity  # noqa: E402
import engine.reach.taylor as taylor  # noqa: E402
from engine.abstraction import LayerwiseAbstraction, symbol_spread  # noqa: E402
from engine.arith.interval import Interval  # noqa: E402
from engine.arith.taylor import TM  # noqa: E402
from engine.reach import verify  # noqa: E402
from engine.sets import Box  # noqa: E402
from scenes import get_scene  # noqa: E402

HALVES = [([1.0] * 4, [1.15] * 4), ([1.15] * 4, [1.3] * 4)]
SMALLER = [([1.15] * 4, [1.2625] * 4), ([1.0] * 4, [1.1125] * 4), ([1.0] * 4, [1.075] * 4)]  # 3/8, 3/8, 1/4 of the width
VARIANTS = {
    "base": {},
    "Jacobian along the models": {"model_jacobian": True},
    "order 4": {"order": 4},
    "4 sub-steps": {"substeps": 4},
    "4 time pieces": {"time_pieces": 4},
    "degree 2": {"abstraction": LayerwiseAbstraction(degree=2)},
    "re-framed (no symbols)": {"symbolic_flow": False},
}


def _run(scene, options, cell):
    p = scene.problem.with_x0(Box(*cell))
    t0 = time.perf_counter()
    res = verify(p, scene.controller, options)
    return res, time.perf_counter() - t0


def _print(label, cell, res, t):
    print(f"{label:34s} [{cell[0][0]:.3f}, {cell[1][0]:.3f}]^4  {res.verdict.kind:8s} periods {res.flowpipe.horizon:2d}/20  "
          f"{t:6.1f} s", flush=True)


class _Patch:
    """Replace module attributes for one run (what-if runs and the trace), restored after."""

    def __init__(self, **targets):
        self.targets = targets  # "module.attr" -> replacement

    def __enter__(self):
        self.saved = {}
        for key, new in self.targets.items():
            mod, attr = key.split(".")
            module = {"taylor": taylor, "sensitivity": sensitivity}[mod]
            self.saved[key] = (module, attr, getattr(module, attr))
            setattr(module, attr, new)

    def __exit__(self, *exc):
        for module, attr, old in self.saved.values():
            setattr(module, attr, old)


def _what_ifs():
    """(label, patches) of the unsound what-if runs."""
    ij, carry, control, validate = sensitivity.interval_jacobian, taylor.carry_symbols, taylor.control_symbolic, taylor.validate_remainder
    centre = {}

    def scaled(f):
        def jac(system, X, U):
            out = []
            for a in ij(system, X, U):
                r = (a.hi - a.lo) / 2 * f
                out.append(Interval._raw(a.mid - r, a.mid + r))
            return tuple(out)
        return jac

    def keep_centre(system, flow, u, L, Lu, h, *rest):
        centre["flow"], centre["u"] = flow, u
        return carry(system, flow, u, L, Lu, h, *rest)

    def without_reach(system, X, U):
        return ij(system, centre["flow"].range(), centre["u"].range())

    def exact_network(*a):
        u, Lu = control(*a)
        z = np.zeros(u.shape)
        return TM(u.space, u.c, Interval(z, z.copy())), Lu

    def small_j(*a, **k):
        J = validate(*a, **k)
        return Interval(J.lo * 0.1, J.hi * 0.1)

    out = [(f"what-if: jacobian spread x{f:g}", {"sensitivity.interval_jacobian": scaled(f)}) for f in (0.75, 0.6, 0.4, 0.0)]
    out.append(("what-if: no symbol reach in its box", {"taylor.carry_symbols": keep_centre, "sensitivity.interval_jacobian": without_reach}))
    out.append(("what-if: exact network", {"taylor.control_symbolic": exact_network}))
    out.append(("what-if: flow remainder / 10", {"taylor.validate_remainder": small_j}))
    return out


def _trace(scene, options):
    """Per period of the first half: the symbols' spread, the control's new remainder, J, extra."""
    rec = {"ctrl": [], "J": [], "extra": []}
    carry, control, validate = taylor.carry_symbols, taylor.control_symbolic, taylor.validate_remainder

    def c(*a):
        u, Lu = control(*a)
        L = a[2]
        rec["ctrl"].append((symbol_spread(L).max() if L.shape[1] else 0.0, float(u.rem.width.max())))
        return u, Lu

    def v(*a, **k):
        J = validate(*a, **k)
        rec["J"].append(float(J.width.max()))
        return J

    def s(*a):
        out = carry(*a)
        rec["extra"].append(None if out is None else float(out[2].max()))
        return out

    with _Patch(**{"taylor.control_symbolic": c, "taylor.validate_remainder": v, "taylor.carry_symbols": s}):
        res, _ = _run(scene, options, HALVES[0])
    S = res.info["substeps"]
    print("period  |L|1 in  control rem  flow J (max of sub-steps)  sensitivity error per sub-step")
    for k, (spread, urem) in enumerate(rec["ctrl"]):
        J = max(rec["J"][k * S:(k + 1) * S] or [0.0])
        ex = ", ".join("boxed" if e is None else f"{e:.3g}" for e in rec["extra"][k * S:(k + 1) * S])
        print(f"{k:6d}  {spread:8.3g}  {urem:11.3g}  {J:25.3g}  {ex}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trace", action="store_true")
    ap.add_argument("--what-if", action="store_true")
    ap.add_argument("--only", default="", help="comma-separated variant names")
    a = ap.parse_args()
    scene = get_scene("arch-double-pendulum-less")
    base = replace(scene.verify_options.base, counterexample=False, model_jacobian=False)
    names = [n for n in a.only.split(",") if n] or list(VARIANTS)
    for name in names:
        options = replace(base, **VARIANTS[name])
        for cell in HALVES:
            _print(name, cell, *_run(scene, options, cell))
    for name in ("base", "Jacobian along the models"):
        for cell in SMALLER:
            _print(name, cell, *_run(scene, replace(base, **VARIANTS[name]), cell))
    if a.trace:
        _trace(scene, base)
    if a.what_if:
        for label, patches in _what_ifs():
            with _Patch(**patches):
                for cell in HALVES:
                    _print(label, cell, *_run(scene, base, cell))


if __name__ == "__main__":
    main()
