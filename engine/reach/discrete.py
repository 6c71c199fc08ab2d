"""Discrete-time plants (``x_{k+1} = F(x_k, u_k)``): reachable boxes by branching on the controller's modes.

The verifier for :class:`engine.system.System` with ``discrete=True``.  The reachable states
at instant ``k`` are held as a few boxes, each with the controller's mode known on it (a
stationary controller has one mode); one step maps every box to the boxes of instant ``k + 1``:

1. **Which modes can win.**  For a :class:`engine.controllers.ModeSwitchingController` in mode
   ``q`` on box ``B``, the new mode ``a = argmax_j s_j(x)`` of the scores of network ``q``.  The
   network's score *differences* ``s_j - s_i`` are enclosed on ``B`` at once (the Taylor-model
   abstraction of :mod:`engine.abstraction`, its last layer replaced by the rows ``W_j - W_i``,
   so that what the hidden layers share cancels): mode ``i`` is ruled out only where some
   ``s_j - s_i`` has a lower bound above the rounding of that difference plus ``1e-9`` of the
   scores' scale (so that a float evaluation, what a simulation computes, agrees); every mode not
   ruled out is a branch.  Sound: a state of ``B`` whose argmax is ``i`` has ``s_j - s_i <= 0`` for all
   ``j``.
2. **The inputs of each branch.**  Mode ``a`` allows the rows of ``inputs[a]`` (any of them: the
   pilot's choice), or on the part of ``B`` inside ``hold[a]``'s region when ``a = q`` the hold
   rows: ``B`` is cut along that box into the part inside and the boxes outside
   (:func:`box_minus`), each with its own rows.  A branch's inputs are the box hull of its rows.
3. **The image.**  ``F`` evaluated on Taylor models of the box and the input box (order 1 for an
   affine step, exact up to rounding, which goes into the remainder), its range a box.
4. **Merging.**  The images of one step are merged per new mode (their box hull), so that no
   more than ``K`` boxes (the number of modes) are carried to the next step, whatever the horizon.

Instant ``k``'s set is the polytope hull of its boxes, period ``k``'s that of instants ``k`` and
``k + 1`` (the state is constant within a period), with the boxes as its pieces
(:class:`engine.reach.result.ReachSet`): the property's checks try the hull, then each box.

When the sets do not prove the property, ``X_0`` is bisected (its widest coordinate) and each
half verified again, up to ``max_cells`` cells; the flowpipe is the union of the cells' boxes.
A cell whose sets still fail is searched for a counterexample (:func:`find_violation`): runs
from its corners, centre and quasi-random points under the first, the last, a greedy adversary's
(the allowed input whose next state is nearest a violation, by the property's slack) and random
input choices, confirmed by re-simulation; the counterexample is an initial state and the
inputs applied at every step (``ReachResult.info["counterexample_inputs"]``).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from functools import lru_cache

import numpy as np
from numpy.typing import NDArray

from ..arith.interval import Interval
from ..arith.taylor import TM_OPS, space
from ..sets import Box, Polytope
from .result import Flowpipe, ReachResult, ReachSet, decide_property

Array = NDArray[np.float64]

__all__ = ["DiscreteReachOptions", "reach_discrete", "possible_modes", "box_minus", "step_boxes", "find_violation"]

_EPS = np.finfo(float).eps


@dataclass(frozen=True)
class DiscreteReachOptions:
    """Settings of the discrete-time verifier (module docstring).

    order: Taylor-model order of the network enclosure and of the plant's image (1: affine forms).
    max_cells: how many cells ``X_0`` may be cut into when its sets do not prove the property.
    falsify: quasi-random initial states a failing cell's counterexample search tries (besides its
        corners and centre), each under ``falsify_choices`` random input sequences and three fixed ones.
    seed: the search's seed.
    """

    order: int = 1
    max_cells: int = 64
    falsify: int = 64
    falsify_choices: int = 8
    seed: int = 0

    def __post_init__(self):
        for name, least in (("order", 1), ("max_cells", 1), ("falsify", 0), ("falsify_choices", 0), ("seed", 0)):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < least:
                raise ValueError(f"DiscreteReachOptions {name} must be a whole number >= {least}, got {v!r}")

    discrete_time = True

    def replace(self, **changes) -> "DiscreteReachOptions":
        return dataclasses.replace(self, **changes)

    def reach(self, problem, controller) -> ReachResult:
        return reach_discrete(problem, controller, self)


# ----------------------------------------------------------------------------- one step


def _box_tm(lo: Array, hi: Array, order: int):
    """A Taylor model ``c + r xi`` (xi in [-1, 1]^n) enclosing the box ``[lo, hi]``."""
    c = 0.5 * (lo + hi)
    r = np.maximum(hi - c, c - lo)
    r = np.nextafter(r, np.inf) * (r > 0)  # c +- r covers [lo, hi] despite the rounding of c
    return space(lo.size, order).variables() * r + c


@lru_cache(maxsize=8)
def _abstraction(order: int):
    from ..abstraction import LayerwiseAbstraction

    return LayerwiseAbstraction(degree=max(1, order), symbolic=True)


@lru_cache(maxsize=16)
def _difference_rows(K: int) -> tuple[Array, Array]:
    """Index pairs ``(j, i)``, ``j != i``: the rows ``s_j - s_i``."""
    j, i = np.meshgrid(np.arange(K), np.arange(K), indexing="ij")
    keep = j != i
    return j[keep], i[keep]


def score_differences(network, lo: Array, hi: Array, order: int = 1) -> tuple[Array, Array, Array]:
    """``(j, i, lower)``: for every ordered pair ``j != i`` of outputs, a lower bound of
    ``s_j(x) - s_i(x)`` over the box ``[lo, hi]`` (module docstring, step 1).

    The hidden layers are abstracted once (:meth:`engine.abstraction.LayerwiseAbstraction.abstract_symbolic`),
    then the rows ``W_j - W_i`` (rounded: their error, ``eps |W_j - W_i| |z|`` with ``|z|`` the
    hidden layer's magnitude, is subtracted) are applied to its model.
    """
    from ..controllers import MLPController

    *hidden, (W, b, act) = network.layers
    if act != "linear":
        raise ValueError("the mode networks' last layer must be linear (the scores)")
    j, i = _difference_rows(W.shape[0])
    x = _box_tm(np.asarray(lo, dtype=float), np.asarray(hi, dtype=float), order)
    ab = _abstraction(order)
    z = ab.abstract_symbolic(MLPController(hidden), x) if hidden else None
    if z is None:
        from ..abstraction import _Symbolic

        z = _Symbolic.of(x)
    zr = z.boxed().range()
    zmag = np.maximum(np.abs(zr.lo), np.abs(zr.hi)).max(initial=0.0)
    DW, Db = W[j] - W[i], b[j] - b[i]
    d = z.affine(DW, Db).boxed().range()
    err = _EPS * (np.abs(DW).sum(axis=1) * zmag + np.abs(Db)) * 2.0
    return j, i, d.lo - err


def possible_modes(controller, q: int, lo: Array, hi: Array, order: int = 1) -> list[int]:
    """The new modes ``argmax`` of network ``q`` can choose somewhere on the box ``[lo, hi]`` (a superset)."""
    j, i, lower = score_differences(controller.networks[q], lo, hi, order)
    # a mode is ruled out only by a margin that also covers a float evaluation of the network (what
    # a simulation computes) differing from the real-valued one: 1e-9 of the scores' scale
    net = controller.networks[q]
    scale = 1.0 + float(np.abs(net(0.5 * (np.asarray(lo) + np.asarray(hi)))).max())
    beaten = np.zeros(controller.modes, dtype=bool)
    beaten[i[lower > 1e-9 * scale]] = True
    return [a for a in range(controller.modes) if not beaten[a]]


def box_minus(lo: Array, hi: Array, rlo: Array, rhi: Array) -> tuple[tuple[Array, Array] | None, list[tuple[Array, Array]]]:
    """``[lo, hi]`` cut by the box ``[rlo, rhi]``: ``(inside or None, outside boxes)``.

    Every point of ``[lo, hi]`` outside ``[rlo, rhi]`` lies in one of the outside boxes (at most
    ``2n``, peeled one coordinate at a time); they share their faces with the inside part, so a
    point on a face is in both and gets both parts' inputs (sound: a superset).
    """
    lo, hi = np.array(lo, dtype=float), np.array(hi, dtype=float)
    ilo, ihi = np.maximum(lo, rlo), np.minimum(hi, rhi)
    if np.any(ilo > ihi):
        return None, [(lo, hi)]
    out = []
    cur_lo, cur_hi = lo.copy(), hi.copy()
    for d in range(lo.size):
        if cur_lo[d] < ilo[d]:
            a, b = cur_lo.copy(), cur_hi.copy()
            b[d] = ilo[d]
            out.append((a, b))
            cur_lo[d] = ilo[d]
        if cur_hi[d] > ihi[d]:
            a, b = cur_lo.copy(), cur_hi.copy()
            a[d] = ihi[d]
            out.append((a, b))
            cur_hi[d] = ihi[d]
    return (cur_lo, cur_hi), out


def _image(system, lo: Array, hi: Array, ulo: Array, uhi: Array, order: int) -> tuple[Array, Array]:
    """A box enclosing ``F(x, u)`` for ``x in [lo, hi]``, ``u in [ulo, uhi]`` (Taylor models, then their range)."""
    n = lo.size
    xu = _box_tm(np.concatenate([lo, ulo]), np.concatenate([hi, uhi]), order)
    nxt = system.rhs(xu[:n], xu[n:], TM_OPS)
    r = nxt.range()
    return np.asarray(r.lo, dtype=float), np.asarray(r.hi, dtype=float)


def _branches(controller, q, lo, hi, order):
    """``(new mode, lo, hi, input rows)`` of the box ``[lo, hi]`` in mode ``q`` (steps 1 and 2)."""
    out = []
    for a in possible_modes(controller, q, lo, hi, order):
        rows = controller.inputs[a]
        hold = controller.hold[a]
        if hold is None or a != q:
            out.append((a, lo, hi, rows))
            continue
        inside, outside = box_minus(lo, hi, hold[0].lo, hold[0].hi)
        if inside is not None:
            out.append((a, inside[0], inside[1], hold[1]))
        out += [(a, blo, bhi, rows) for blo, bhi in outside]
    return out


def step_boxes(system, controller, boxes: list, k: int, order: int = 1) -> tuple[list, Array]:
    """The boxes of instant ``k + 1`` from those of instant ``k`` (module docstring): ``boxes`` and the
    result are lists of ``(mode, lo, hi)`` (mode None for a stationary controller), merged per mode;
    also the bounds of the inputs applied, (m, 2)."""
    from ..controllers import controller_at

    ctrl = controller_at(controller, k)
    merged: dict = {}
    ulo_all, uhi_all = None, None
    for q, lo, hi in boxes:
        if getattr(ctrl, "set_valued", False):
            images = []
            for a, blo, bhi, rows in _branches(ctrl, q, lo, hi, order):
                ulo, uhi = rows.min(axis=0), rows.max(axis=0)
                images.append((a, *_image(system, blo, bhi, ulo, uhi, order), ulo, uhi))
        else:
            images = [(None, *_stationary_image(system, ctrl, lo, hi, order))]
        for a, nlo, nhi, ulo, uhi in images:
            ulo_all = ulo if ulo_all is None else np.minimum(ulo_all, ulo)
            uhi_all = uhi if uhi_all is None else np.maximum(uhi_all, uhi)
            if a in merged:
                mlo, mhi = merged[a]
                merged[a] = (np.minimum(mlo, nlo), np.maximum(mhi, nhi))
            else:
                merged[a] = (nlo, nhi)
    return [(a, lo, hi) for a, (lo, hi) in merged.items()], np.stack([ulo_all, uhi_all], axis=1)


def _stationary_image(system, ctrl, lo: Array, hi: Array, order: int) -> tuple[Array, Array, Array, Array]:
    """``F(x, kappa(x))`` on the box for a stationary controller: the control's model from the state's
    (an affine law exactly, a network through its abstraction), so that their dependence is kept;
    ``(next lo, next hi, u lo, u hi)``."""
    x = _box_tm(lo, hi, order)
    if getattr(ctrl, "is_affine", False):
        from ..arith.taylor import TM

        u = TM.stack([sum((x[j] * float(ctrl.K[i, j]) for j in range(lo.size)), x[0] * 0.0) + float(ctrl.b[i])
                      for i in range(ctrl.m)])
    else:
        u = _abstraction(order).abstract(ctrl, x)
    r, ur = system.rhs(x, u, TM_OPS).range(), u.range()
    return (np.asarray(r.lo, dtype=float), np.asarray(r.hi, dtype=float), np.asarray(ur.lo, dtype=float),
            np.asarray(ur.hi, dtype=float))


# ----------------------------------------------------------------------------- the verifier


def _initial_boxes(controller, lo: Array, hi: Array) -> list:
    if not getattr(controller, "set_valued", False):
        return [(None, lo, hi)]
    s = controller.mode_state
    qs = range(int(np.ceil(lo[s] - 0.5)), int(np.floor(hi[s] + 0.5)) + 1)  # the modes rounding can give
    out = []
    for q in qs:
        if not 0 <= q < controller.modes:
            raise ValueError(f"X_0's state {s} must hold modes in 0..{controller.modes - 1}, got [{lo[s]}, {hi[s]}]")
        blo, bhi = lo.copy(), hi.copy()
        blo[s], bhi[s] = max(lo[s], q - 0.5), min(hi[s], q + 0.5)
        out.append((q, blo, bhi))
    return out


def _cell_sets(problem, controller, lo, hi, order) -> tuple[list, Array]:
    """Per instant 0..H, the boxes ``(mode, lo, hi)`` of one cell; and the input bounds (H, m, 2)."""
    boxes = _initial_boxes(controller, lo, hi)
    out, controls = [boxes], []
    for k in range(problem.horizon):
        boxes, u = step_boxes(problem.system, controller, boxes, k, order)
        out.append(boxes)
        controls.append(u)
    return out, np.stack(controls)


def _hull(boxes) -> Polytope:
    """The polytope of the boxes' corners (exact bounds, no rounding)."""
    from ..sets import cube_corners

    n = boxes[0][1].size
    c = cube_corners(n) > 0
    return Polytope(np.vstack([np.where(c, hi, lo) for _, lo, hi in boxes]))


def _flowpipe(problem, per_instant: list[list], controls: Array) -> Flowpipe:
    """The flowpipe of the boxes of every instant (module docstring)."""
    pts = [_hull(b) for b in per_instant]
    reach = []
    for k in range(len(per_instant) - 1):
        pieces = tuple(Box(lo, hi) for _, lo, hi in per_instant[k] + per_instant[k + 1])
        both = Polytope(np.vstack([pts[k].points, pts[k + 1].points]))
        reach.append(ReachSet(both, pts[k + 1], pieces))
    return Flowpipe.of(pts[0], reach, controls, problem.system.period)


def _fails(problem, fp) -> bool:
    from .result import check_parts

    return fp.horizon < problem.horizon or any(k is not None for _, k, _ in check_parts(problem, fp))


def reach_discrete(problem, controller, options: DiscreteReachOptions | None = None) -> ReachResult:
    """Reachable sets and verdict of a discrete-time closed loop (module docstring)."""
    options = options or DiscreteReachOptions()
    system = problem.system
    if not system.discrete:
        raise ValueError("the discrete-time verifier needs a discrete-time plant (System(discrete=True))")
    lo0, hi0 = (np.asarray(v, dtype=float) for v in problem.x0.bounds())
    cells = [(lo0, hi0)]
    done: list = []  # (lo, hi, per_instant, controls, proved)
    hit = None
    while cells:
        lo, hi = cells.pop(0)
        sets, controls = _cell_sets(problem, controller, lo, hi, options.order)
        ok = not _fails(problem, _flowpipe(problem, sets, controls))
        width = hi - lo
        if getattr(controller, "set_valued", False):
            width[controller.mode_state] = 0.0
        if not ok and hit is None:  # a run that violates the property ends the search (cheap: simulations)
            hit = find_violation(problem, controller, Box(lo, hi), options)
        if ok or hit is not None or len(done) + len(cells) + 2 > options.max_cells or width.max() <= 0:
            done.append((lo, hi, sets, controls, ok))
            continue
        d = int(np.argmax(width))
        a, b = Box(lo, hi).split(d)
        cells += [(a.lo, a.hi), (b.lo, b.hi)]
    H = problem.horizon
    per_instant = [[box for cell in done for box in cell[2][k]] for k in range(H + 1)]
    controls = np.stack([np.stack([np.min([c[3][k][:, 0] for c in done], axis=0), np.max([c[3][k][:, 1] for c in done], axis=0)],
                                  axis=1) for k in range(H)])
    fp = _flowpipe(problem, per_instant, controls)
    verdict = decide_property(problem, fp, lambda: None if hit is None else (hit[0],) + tuple(hit[2:]))
    info = {"verifier": "discrete", "cells": len(done), "order": options.order,
            "boxes": max(len(b) for b in per_instant)}
    if hit is not None and verdict.violated:
        inputs = hit[1]
        info["counterexample_inputs"] = inputs.tolist()
        shown = "; ".join(", ".join(f"{v:.6g}" for v in row) for row in inputs)
        verdict = dataclasses.replace(verdict, reason=f"{verdict.reason}; the inputs applied at steps 0..{H - 1}: {shown}")
    return ReachResult(fp, verdict, None, info)


# ----------------------------------------------------------------------------- counterexamples


def _slack(problem, X: Array) -> Array:
    """The smallest slack over the property's safety parts of states ``X`` (N, n)."""
    s = np.full(X.shape[0], np.inf)
    for part in problem.parts:
        if part.safety:
            s = np.minimum(s, part.slack(problem, X[:, None, :], np.zeros(1))[:, 0])
    return s


def _greedy_choices(problem, controller, x0s: Array) -> Array:
    """Per run, the allowed input at each step whose next state has the least slack (a one-step adversary)."""
    from ..controllers import controller_at

    system = problem.system
    x = np.array(x0s, dtype=float)
    N = x.shape[0]
    choices = np.zeros((N, problem.horizon), dtype=np.int64)
    for k in range(problem.horizon):
        ctrl = controller_at(controller, k)
        pick = getattr(ctrl, "input_choices", None)
        if pick is None:
            x = system.f(x, np.asarray(ctrl(x), dtype=float).reshape(N, -1))
            continue
        U, count = pick(x)
        C = U.shape[1]
        nxt = system.f(np.repeat(x, C, axis=0), U.reshape(N * C, -1)).reshape(N, C, -1)
        s = _slack(problem, nxt.reshape(N * C, -1)).reshape(N, C)
        s[np.arange(C)[None, :] >= count[:, None]] = np.inf
        c = np.argmin(np.nan_to_num(s, nan=np.inf), axis=1)
        choices[:, k] = c
        x = nxt[np.arange(N), c]
    return choices


def find_violation(problem, controller, cell: Box, options: DiscreteReachOptions | None = None):
    """A confirmed violation from ``cell`` (a box of X_0): ``(x0, inputs (H, m), what, t, x_t)`` or None.

    Runs from the cell's corners, centre and ``options.falsify`` quasi-random points, each under
    the first allowed inputs, the last ones, a greedy adversary's (:func:`_greedy_choices`) and
    ``options.falsify_choices`` random sequences; a run that violates the property is simulated
    again (:func:`engine.simulate.property_miss`) and only that confirmation counts.
    """
    from ..simulate import property_miss, property_violations, rollout, step_inputs

    options = options or DiscreteReachOptions()
    lo, hi = problem.x0.bounds()
    cell = Box(np.maximum(cell.lo, lo), np.minimum(cell.hi, hi))  # a state of X_0
    starts = np.unique(np.vstack([cell.vertices(), cell.center[None]] + ([cell.sample(options.falsify, seed=options.seed)]
                                                                          if options.falsify else [])), axis=0)
    H, N = problem.horizon, starts.shape[0]
    rng = np.random.default_rng(options.seed)
    def plans():  # cheapest first: the first inputs, the last, the adversary's, random ones
        yield np.zeros((N, H), dtype=np.int64)
        yield np.full((N, H), -1, dtype=np.int64)
        yield _greedy_choices(problem, controller, starts)
        for _ in range(options.falsify_choices):
            yield rng.integers(0, 1 << 30, size=(N, H))

    for choices in plans():
        traj = rollout(problem.system, controller, starts, H, choices=choices)
        for i, v in enumerate(property_violations(problem, traj)):
            if v is None:
                continue
            hit = property_miss(problem, controller, starts[i : i + 1], choices=choices[i : i + 1])
            if hit is not None:
                inputs = np.stack([step_inputs(controller.at(k) if hasattr(controller, "at") else controller,
                                               traj.states[i, k][None], choices[i, k : k + 1])[0] for k in range(H)])
                return (hit[0], inputs) + tuple(hit[1:])
    return None
