"""Symbolic remainders and the coefficient cutoff (issue 11, items 2 and 3): what each buys.

    python benchmarks/bench_symrem.py [--only reachnn,oscillator,arch,sizes] [--arch NAMES] [--repeats N]

Everything is measured before/after inside this one run (the machine's cores are
shared: read ratios, not absolute times):

* ``reachnn``: the 24 ReachNN cases with boxed and with symbolic remainders (and
  with the cutoff): verdict, time, final widths, and the sum against POLAR-Express's;
* ``oscillator``: the paper's network, final box against the simulated hull;
* ``arch``: the ARCH-COMP scenes whose flowpipes stop early, per scene the number of
  periods reached each way and a per-period diagnosis of where the width comes from
  (:func:`diagnose`);
* ``sizes``: the network's output remainder, boxed against symbolic, on random
  networks of growing depth and width (the wrapping that symbolic remainders remove).
"""

from __future__ import annotations

import argparse
import sys
import time
from dataclasses import replace
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np  # noqa: E402

from engine.abstraction import LayerwiseAbstraction  # noqa: E402
from engine.arith.interval import Interval  # noqa: E402
from engine.arith.taylor import TM, TM_OPS, space  # noqa: E402
from engine.controllers import MLPController, controller_at  # noqa: E402
from engine.reach import SplitReachOptions, TaylorReachOptions, verify  # noqa: E402
from engine.reach.taylor import REFRAME  # noqa: E402
from engine.reach.flow import Diverged as _Diverged, control_model as _control, picard as _picard, reframe as _reframe, validate_remainder as _validate  # noqa: E402
from engine.sets import Box  # noqa: E402
from engine.simulate import rollout  # noqa: E402
from scenes import get_scene  # noqa: E402
from scenes.oscillator import PAPER_NETWORK  # noqa: E402
from scenes.reachnn import CASES  # noqa: E402

from bench_reachnn import best_time, oscillator_hull  # noqa: E402  (this folder: sys.path[0])


ARCH_UNKNOWN = ("tora", "tora-sigmoid", "acc", "unicycle", "quad", "cartpole")



def _taylor(options) -> TaylorReachOptions:
    return options.base if isinstance(options, SplitReachOptions) else options


def _variant(options: TaylorReachOptions, name: str) -> TaylorReachOptions:
    """``before``: boxed remainders, no saturation (the abstraction before this work); ``boxed``:
    boxed with saturation; ``symbolic`` (the default now); ``symbolic+cutoff``: with a 1e-12 cutoff.
    Another abstraction than the layer-wise one is kept (with the cutoff for the last)."""
    ab = options.abstraction
    if not isinstance(ab, LayerwiseAbstraction):
        return replace(options, cutoff=1e-12) if name == "symbolic+cutoff" else options
    symbolic = name.startswith("symbolic")
    changes = {"abstraction": replace(ab, symbolic=symbolic, saturate=False if name == "before" else ab.saturate)}
    if name == "symbolic+cutoff":
        changes["cutoff"] = 1e-12
    if symbolic and options.symbolic_flow:
        changes["reinit"] = REFRAME  # the symbolic flow never re-frames: a base's reinit does not apply
    return replace(options, **changes)


VARIANTS = ("before", "boxed", "symbolic", "symbolic+cutoff")


def reachnn(repeats: int) -> None:
    from vitl_viz.bench import POLAR_EXPRESS

    print("ReachNN #1-#6, shipped networks: verdict, time (min of %d), final widths x0, x1 per variant" % repeats)
    print(f"{'case':<16} " + " | ".join(f"{v:<30}" for v in VARIANTS))
    totals = dict.fromkeys(VARIANTS, 0.0)
    for case in CASES:
        sc = get_scene(f"reachnn-{case}")
        row = []
        for name in VARIANTS:
            o = _variant(sc.verify_options, name)
            t, fp = best_time(lambda: verify(sc.problem, sc.controller, o), repeats, warmup=False)
            totals[name] += t
            w = np.ptp(fp.flowpipe.last.points, axis=0)[:2]
            row.append(f"{fp.verdict.kind:<8} {t:6.2f}s {w[0]:.5g}, {w[1]:.5g}")
        print(f"{case:<16} " + " | ".join(f"{r:<30}" for r in row), flush=True)
    polar = sum(v[1] for v in POLAR_EXPRESS.values())
    print("sum of 24: " + ", ".join(f"{k} {v:.2f} s" for k, v in totals.items()) + f"  (POLAR-Express {polar:.2f} s)")
    print("time ratios to before: " + ", ".join(f"{k} {v / totals['before']:.2f}" for k, v in totals.items()))


def oscillator(repeats: int) -> None:
    sc = get_scene("oscillator")
    p = sc.problem
    hull = oscillator_hull(p)
    print(f"\noscillator, the paper's network (layer-wise), 15 periods: final box / simulated hull")
    for label, base in (("scene settings", TaylorReachOptions()), ("order 4, 2 sub-steps, no reframe",
                                                                     TaylorReachOptions(substeps=2, abstraction=LayerwiseAbstraction(symbolic=False), reinit=None))):
        for name in VARIANTS:
            o = replace(_variant(base, name), counterexample=False)
            t, fp = best_time(lambda: verify(p, PAPER_NETWORK, o), repeats, warmup=False)
            r = np.ptp(fp.flowpipe.last.points, axis=0) / hull
            print(f"  {label:<34} {name:<16} x1 {r[0]:.4f}x  x2 {r[1]:.4f}x  {t * 1e3:7.1f} ms")


def diagnose(problem, controller, options: TaylorReachOptions, max_periods: int | None = None, time_limit: float = 120.0):
    """Re-run the flowpipe loop of :func:`engine.reach.taylor.reach_taylor` and record, per period,
    where the set's width comes from:

    * ``u_w``, ``u_rem``: the control's range width and its remainder (the network's wrapping),
      ``u_sim``: the width of the controller's values at 2,000 points of the model (corners
      first), a lower bound of the true control range;
    * ``J``: the Picard remainder's width at the last sub-step (the plant's truncation and the
      interval inputs amplified by the dynamics);
    * ``lin``, ``nonlin``, ``rem``: the time-point model's linear extent, its nonlinear terms
      and its remainder (their widths summed over states), before re-framing;
    * ``reframed``: whether the model was replaced by a parallelotope;
    * ``box``, ``sim``: the time-point model's box width and the simulated runs' hull width
      (corners and 300 samples of X_0), summed over states: ``box / sim`` is the
      over-approximation, which grows where the flowpipe wraps.

    Returns ``(rows, reason)``."""
    system = problem.system
    n, H, K = system.n, problem.horizon, options.order
    H = H if max_periods is None else min(H, max_periods)
    S = max(options.substeps, int(np.ceil(system.period / options.max_step)))
    h = system.period / S
    x0 = problem.x0 if isinstance(problem.x0, Box) else Box(*problem.x0.bounds())
    sp, spt = space(n, K), space(n, K + 1, h)
    x = sp.variables() * x0.radius + x0.center
    rows, reason, t0 = [], "", time.perf_counter()
    rng = np.random.default_rng(0)
    starts = np.vstack([x0.vertices()[:256], x0.sample(300, seed=0)])
    try:
        sim = rollout(system, controller, starts, H, substeps=1, method="scipy", rtol=1e-8, atol=1e-10).samples
        sim_w = np.ptp(sim, axis=0).sum(axis=1)  # (H + 1,)
    except Exception:  # noqa: BLE001 - a diagnosis without the simulated widths
        sim_w = np.full(H + 1, np.nan)

    def f(state, u):
        return system.rhs(state, u, TM_OPS)

    try:
        for k in range(H):
            if time.perf_counter() - t0 > time_limit:
                reason = f"time limit after period {k}"
                break
            ctrl_k = controller_at(controller, k)
            u = _control(ctrl_k, x, options.abstraction)
            xi = np.vstack([np.array(np.meshgrid(*[[-1.0, 1.0]] * n)).reshape(n, -1).T[:256], rng.uniform(-1, 1, (2000, n))])
            u_sim = float(np.ptp(ctrl_k(x.eval_poly(xi) + x.rem.mid), axis=0).sum())
            xs, J = x, None
            for _ in range(S):
                X0, U = xs.with_time(spt), u.with_time(spt)
                q = _picard(f, X0, U, K + 1).cutoff(options.cutoff)
                J = _validate(f, X0, U, q, options.max_widen, options.refine, options.blowup)
                xs = TM(spt, q.c, J).at_time(h).truncate_remainder_to(K).drop_time(sp).cutoff(options.cutoff)
            lin = 2 * np.abs(xs.linear_part()).sum(axis=1)
            nonlin = TM(sp, xs.c, Interval(np.zeros(n))).range_without(sp.linear).width
            box_w = float(xs.range().width.sum())
            rows.append(dict(k=k + 1, box=box_w, sim=float(sim_w[k + 1]), u_w=float(u.range().width.sum()), u_sim=u_sim, u_rem=float(u.rem.width.sum()), J=float(J.width.sum()),
                             lin=float(lin.sum()), nonlin=float(nonlin.sum()), rem=float(xs.rem.width.sum()), reframed=False))
            x = xs
            if options.reinit is not None:
                framed = _reframe(x, options.reinit)
                if framed is not None:
                    x = framed[0]
                    rows[-1]["reframed"] = True
            r = x.range()
            if not np.all(np.isfinite(r.lo) & np.isfinite(r.hi)) or np.any(r.width > options.blowup):
                raise _Diverged(f"the state set exceeds width {options.blowup:g}")
    except (_Diverged, ZeroDivisionError, FloatingPointError) as exc:
        reason = f"stops after period {len(rows)}: {exc}"
    return rows, reason


def arch(names, max_periods: int | None, time_limit: float) -> None:
    print("\nARCH-COMP scenes that end unknown: periods reached (first cell of X_0's split, the scene's settings),")
    print("and per period the control's width u_w (u_sim: sampled), its remainder u_rem, the Picard remainder J, and the")
    print("time-point model's linear extent, nonlinear terms and remainder; box/sim: its box against the")
    print("simulated hull (widths summed over states)")
    for name in names:
        sc = get_scene(f"arch-{name}")
        inner = _taylor(sc.verify_options)
        p = sc.problem
        if isinstance(sc.verify_options, SplitReachOptions):  # the first cell of the split, as the verifier does
            p = replace(p, x0=sc.verify_options.boxes(p.x0)[0])
        for label in ("before", "boxed", "symbolic"):
            o = replace(_variant(inner, label), counterexample=False)
            t0 = time.perf_counter()
            rows, reason = diagnose(p, sc.controller, o, max_periods, time_limit)
            dt = time.perf_counter() - t0
            print(f"\narch-{name} [{label}] order {o.order}, {p.system.n} states: {len(rows)}/{p.horizon} periods in {dt:.1f} s; {reason}")
            step = max(1, len(rows) // 8)
            for r in rows[::step] + ([rows[-1]] if rows and (len(rows) - 1) % step else []):
                print(f"  k={r['k']:<4} box/sim {r['box'] / r['sim']:7.3g} u_w {r['u_w']:9.3g} u_sim {r['u_sim']:9.3g} u_rem {r['u_rem']:9.3g} J {r['J']:9.3g} "
                      f"lin {r['lin']:9.3g} nonlin {r['nonlin']:9.3g} rem {r['rem']:9.3g}{'  reframed' if r['reframed'] else ''}")


def sizes() -> None:
    print("\nnetwork output remainder width, boxed vs symbolic (random networks, an order-3 model of a box of radius 0.05)")
    print(f"{'net':<26} {'act':<8} {'boxed':>10} {'symbolic':>10} {'ratio':>6} {'t boxed':>8} {'t sym':>8}")
    rng = np.random.default_rng(0)
    for n, widths, act in [(2, (20, 20), "relu"), (4, (100, 100, 100), "relu"), (4, (100, 100, 100), "tanh"),
                           (4, (100, 100, 100), "sigmoid"), (4, (500,), "relu"), (6, (64, 64, 64), "relu")]:
        sizes_ = (n,) + widths + (1,)
        layers = [(rng.normal(0, np.sqrt(2 / i), (o, i)), rng.normal(0, 0.1, o), act) for i, o in zip(sizes_[:-2], sizes_[1:-1])]
        layers.append((rng.normal(0, 1 / np.sqrt(sizes_[-2]), (1, sizes_[-2])), np.zeros(1), "linear"))
        net = MLPController(layers)
        sp = space(n, 3)
        x = sp.variables() * 0.05 + rng.uniform(-0.5, 0.5, n)
        tb, ub = best_time(lambda: LayerwiseAbstraction(symbolic=False).abstract(net, x), 2, warmup=False)
        ts, us = best_time(lambda: LayerwiseAbstraction(symbolic=True).abstract(net, x), 2, warmup=False)
        wb, ws = ub.rem.width[0], us.rem.width[0]
        print(f"{'-'.join(map(str, sizes_)):<26} {act:<8} {wb:10.3g} {ws:10.3g} {ws / wb if wb else 1:6.3f} {tb:8.3f} {ts:8.3f}", flush=True)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--only", default="reachnn,oscillator,arch,sizes")
    ap.add_argument("--arch", default=",".join(ARCH_UNKNOWN))
    ap.add_argument("--max-periods", type=int, default=None)
    ap.add_argument("--repeats", type=int, default=1)
    ap.add_argument("--time-limit", type=float, default=60.0, help="seconds per ARCH diagnosis run")
    args = ap.parse_args()
    parts = args.only.split(",")
    if "sizes" in parts:
        sizes()
    if "reachnn" in parts:
        reachnn(args.repeats)
    if "oscillator" in parts:
        oscillator(args.repeats)
    if "arch" in parts:
        arch(args.arch.split(","), args.max_periods, args.time_limit)


if __name__ == "__main__":
    main()
