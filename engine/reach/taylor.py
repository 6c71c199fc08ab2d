"""Taylor-model flowpipes for nonlinear plants under zero-order-hold control (Flow* style).

The state at a sampling instant is a Taylor model ``x(xi) = p(xi) + I`` over the
normalised initial set ``xi in [-1, 1]^n`` (``x0 = c + r * xi``).  Each control
period (docs/design.md, principle 6):

1. the control is a TM ``u(xi)`` of the period's controller ``controller.at(k)``
   (a switched controller changes here): ``K x + b`` for an affine controller, else
   the options' network abstraction (:mod:`engine.abstraction`): by default the
   state's model pushed through the network layer by layer, or the global
   Bernstein approximation ``B(x(xi)) + [-eps, eps]`` of the controller on the box
   enclosing the current set (:mod:`engine.bernstein`);
2. per sub-step of length ``h``, Picard iteration builds the flow polynomial
   ``q(xi, tau) = x(xi) + int_0^tau f(q, u)`` (``order`` iterations reach the order
   in ``tau``); then a remainder ``J`` with ``P(q + J) - q ⊆ J`` is found by
   widening until the Picard operator maps it into itself, and refined by a few
   more applications;
3. ``q + J`` over ``tau in [0, h]`` encloses every state of the sub-step (the
   time-interval set), ``q(xi, h) + J`` is the next start.

Sets to draw and to check come from each model as the intersection of its
interval range (a box) and a parallelotope from its linear part plus a box for
the rest; both are enclosures, so the check may use either.

Symbolic flow (``symbolic_flow``, the default with the layer-wise abstraction's
symbolic remainders).  Boxing remainders wraps them: an interval ``J`` of the state
at an instant is mapped by the next periods' flow, whose rotation (TORA's
oscillator) turns the box and the next box holds the turned one; re-framing
(``reinit``) boxes it in a parallelotope instead, which wraps as much (TORA's first
re-framed set was 2.3 times its model's range).  Instead, the state at a sampling
instant is ``x(xi) + L e``, with symbols ``e in [-1, 1]^s`` that no model holds:

1. the control: the network takes ``x + L e`` with ``L``'s symbols passed through
   every layer (:meth:`engine.abstraction.LayerwiseAbstraction.abstract_with_symbols`;
   an affine controller: ``Lu = K L``): ``u(xi) + Lu e``; its interval remainder
   becomes one new symbol per input (its midpoint into the constant term);
2. per sub-step, the *centre* flowpipe ``q + J`` of ``x`` under ``u`` as above (the
   models' own remainders are rounding only); a true trajectory starts ``d0 = L e``
   from a centre one under a control ``Lu e`` away, and by the mean value theorem
   ``(d, du)`` follows ``z' = A~(tau) z`` with ``A~`` in the interval Jacobian of the
   plant over a box holding both trajectories; :mod:`engine.reach.sensitivity`
   bounds the fundamental matrix, ``Phi(h) in E +- Er``, and ``|d(tau)| <= D`` (valid
   once the box it assumed holds the centre flowpipe plus ``D``, checked);
3. the time-interval set is ``q + J + [-D, D]``; at the sub-step's end the symbols
   move exactly, ``L <- E[:n] (L; Lu)``, and ``Er |(L; Lu)| 1`` plus rounding goes
   into the model's remainder;
4. at the period's end the model's remainder (the flow's ``J``, truncation, the
   sensitivity's error) becomes ``n`` new symbols; past ``max_symbols`` the smallest
   columns of ``L`` are boxed first.

Where no sensitivity is found (a Jacobian that cannot be bounded, a step too long
for the series) the symbols are boxed into the model and the control and the
sub-step is redone, as without the option.  The time-point sets box ``L e``; the
models are never re-framed (their polynomial stays in the first frame).
"""

from __future__ import annotations

import contextlib
import time
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from ..arith.interval import Interval
from ..cancel import stage
from ..arith.taylor import TM, TM_OPS, space
from ..abstraction import ABSTRACTIONS, _gamma, box_symbols, network_abstraction, symbol_spread, to_symbols
from ..controllers import controller_at
from ..problem import ReachAvoidProblem
from ..sets import Box, Polytope, contains, cube_corners, intersects
from ..simulate import first_entry, goal_miss, outside_depth, property_miss
from .result import Flowpipe, ReachResult, decide_problem, decide_property

Array = NDArray[np.float64]
EPS = np.finfo(float).eps

__all__ = ["TaylorReachOptions", "PolynomialPointMap", "reach_taylor"]


@dataclass(frozen=True)
class TaylorReachOptions:
    """Settings of the Taylor-model verifier.

    order: truncation order of the models (in xi and tau together).
    substeps: integration sub-steps per control period; at least ``ceil(period / max_step)``
        are taken (a model's time variable ranges over ``[0, h]``, which needs ``h <= 1``;
        a scene with a 2 s period validated no remainder at ``h = 1`` and did at 0.5).
    network_abstraction: how a non-affine controller becomes a TM: ``"layerwise"``
        (layer by layer, :class:`engine.abstraction.LayerwiseAbstraction`),
        ``"bernstein"`` (one global Bernstein polynomial), or any object with
        ``abstract(controller, x) -> TM``.
    activation_degree: degree of each activation's polynomial (layerwise); at most ``order``
        (a higher degree is capped there: the model would truncate its terms anyway).
    bernstein_degree: degree per state of the controller's global Bernstein approximation.
    bernstein_grid: grid points per axis for its sampled error.
    refine: extra Picard applications to shrink a validated remainder.
    max_widen: attempts to find a contracting remainder before giving up.
    counterexample: search and confirm a counterexample when the unsafe set is met.
    blowup: a set wider than this counts as diverged; the flowpipe stops there.
    reinit: at a sampling instant, when the remainder and nonlinear terms exceed this
        fraction of the linear extent, replace the model by an enclosing
        parallelotope aligned with its linear part (zero remainder).  This stops the
        wrapping effect of interval remainders over long horizons; ``None`` never.
    enclosure_cells: the sets are bounded cell by cell, this many cells per axis of
        the model's domain (at most 64 cells in all; 1: one parallelotope and box).
    symbolic_remainders: the layer-wise abstraction carries the state's and every
        activation's remainder as symbols through the following layers, boxed at the
        network's output (:mod:`engine.abstraction`); ``False``: boxed at each neuron.
    cutoff: coefficients with ``|c| * sup|monomial| < cutoff`` are moved into the remainder
        (Flow*'s cutoff) after each Picard polynomial and each time-point model; 0: none.
    symbolic_flow: carry the remainders across control periods as symbols (the module
        docstring, "Symbolic flow"): the state is ``x(xi) + L e``; each period's flow remainder
        and control remainder become new symbols, moved by the flow's rigorous sensitivity
        matrix (:mod:`engine.reach.sensitivity`) and passed through the network's layers,
        instead of boxed into the next model or a re-framed parallelotope (``reinit`` is then
        not used).  Only with the layer-wise abstraction's symbolic remainders (with boxed
        ones the symbols would be boxed at the network's input every period, and the model,
        never re-framed, widens faster).  ``False``: the remainders stay intervals of the model.
    max_symbols: under ``symbolic_flow``, at most this many symbols; past it the smallest
        columns of ``L`` are boxed into the model's remainder (which becomes new symbols).
    time_pieces: each sub-step's flow model is re-expanded on this many equal pieces of its
        time interval (:func:`_time_pieces`, the same function on each) and each piece gets its
        own set: a set over ``[0, h]`` bounds the terms in ``tau`` one by one, so where the state
        turns within a sub-step (``-30 tau + 500 tau^2``) it reaches past the states by their
        sum.  The pieces are checked one by one like sub-steps (their union encloses the
        period); the period's set is their hull.  Cheap next to a sub-step (no integration).
    """

    order: int = 4
    substeps: int = 1
    network_abstraction: object = "layerwise"
    activation_degree: int = 3
    bernstein_degree: int | tuple[int, ...] = 2
    bernstein_grid: int = 32
    refine: int = 1
    max_widen: int = 30
    counterexample: bool = True
    blowup: float = 1e3
    reinit: float | None = 1e-3
    enclosure_cells: int = 1
    max_step: float = 0.5
    symbolic_remainders: bool = True
    cutoff: float = 0.0
    symbolic_flow: bool = True
    max_symbols: int = 200
    time_pieces: int = 1

    def __post_init__(self):
        if self.order < 1 or self.substeps < 1:
            raise ValueError("order and substeps must be >= 1")
        if isinstance(self.time_pieces, bool) or not isinstance(self.time_pieces, (int, np.integer)) or self.time_pieces < 1:
            raise ValueError(f"time_pieces must be an integer >= 1, not {self.time_pieces!r}")
        if self.max_symbols < 1:
            raise ValueError(f"max_symbols must be >= 1, not {self.max_symbols!r}")
        if not (np.isfinite(self.cutoff) and self.cutoff >= 0):
            raise ValueError(f"cutoff must be a finite number >= 0, not {self.cutoff!r}")
        if not 0 < self.max_step <= 1:
            raise ValueError("max_step must be in (0, 1]")
        if self.network_abstraction not in ABSTRACTIONS and not callable(getattr(self.network_abstraction, "abstract", None)):
            raise ValueError(
                f"unknown network abstraction {self.network_abstraction!r} "
                f"(known: {', '.join(ABSTRACTIONS)}, or an object with abstract(controller, tm))"
            )

    def reach(self, problem: ReachAvoidProblem, controller) -> "ReachResult":
        """The Taylor-model result for ``problem`` (:func:`reach_taylor` with these settings)."""
        return reach_taylor(problem, controller, self)

    @property
    def degree_setting(self) -> str:
        """The name of the setting that is the network abstraction's polynomial degree (what a
        viewer's degree control changes): each activation's under the layer-wise abstraction,
        the global Bernstein polynomial's otherwise."""
        return "activation_degree" if self.network_abstraction == "layerwise" else "bernstein_degree"

    def abstraction(self):
        """The network abstraction these options select."""
        return network_abstraction(
            self.network_abstraction, self.bernstein_degree, self.bernstein_grid, self.activation_degree, self.symbolic_remainders
        )


class _Diverged(Exception):
    pass


def _control(controller, x: TM, options: TaylorReachOptions) -> TM:
    """The control TM (shape (m,)) for a state TM x (shape (n,))."""
    if controller.is_affine:
        K, b = controller.K, controller.b
        rows = []
        for i in range(K.shape[0]):
            acc = x[0] * float(K[i, 0])
            for j in range(1, K.shape[1]):
                acc = acc + x[j] * float(K[i, j])
            rows.append(acc + float(b[i]))
        return TM.stack(rows)
    return options.abstraction().abstract(controller, x)


def _control_symbolic(controller, x: TM, L: Array, options: TaylorReachOptions) -> tuple[TM, Array]:
    """``(u, Lu)``: the control encloses ``controller(x(xi) + r + L e)`` as ``u(xi) + Lu e`` (symbolic flow)."""
    s = L.shape[1]
    if controller.is_affine:
        u = _control(controller, x, options)
        K = np.asarray(controller.K, dtype=float)
        Lu = K @ L
        err = _gamma(K.shape[1]) * (np.abs(K) @ np.abs(L).sum(axis=1)) * (1 + _gamma(s))
        return TM(u.space, u.c, u.rem + Interval._raw(-err, err)), Lu
    ab = options.abstraction()
    if callable(getattr(ab, "abstract_with_symbols", None)):
        return ab.abstract_with_symbols(controller, x, L)
    u = ab.abstract(controller, box_symbols(x, L))  # another abstraction: the symbols boxed
    return u, np.zeros((u.shape[0], s))


def _carry_symbols(system, flow: TM, u: TM, L: Array, Lu: Array, h: float):
    """Move the symbols across one sub-step (module docstring, "Symbolic flow").

    ``flow`` encloses the centre trajectories (from the model, under ``u``); the true ones
    start ``L e`` away under ``u + Lu e``.  Returns ``(D, L_new, extra)``: ``|y - c| <= D``
    over the sub-step, and at its end ``y - c in L_new e + [-extra, extra]``; None when no
    a-priori box is found (the caller boxes the symbols).
    """
    from .sensitivity import flow_sensitivity, interval_jacobian

    n, s = L.shape
    Z = np.vstack([L, Lu])
    if s == 0:
        return np.zeros(n), L, np.zeros(n)
    centre = flow.range()
    sL, sU = symbol_spread(L), symbol_spread(Lu)
    U = u.range() + Interval._raw(-sU, sU)
    D = 2.0 * sL + 1e-9 * (np.abs(centre.lo) + np.abs(centre.hi)) + 1e-300
    for _ in range(8):
        X = centre + Interval._raw(-D, D)
        try:
            Ax, Bu = interval_jacobian(system, X, U)
        except (ArithmeticError, ValueError, TypeError, AttributeError, IndexError):
            return None  # not differentiable here, or not in the ops namespace: the symbols are boxed
        sens = flow_sensitivity(Ax, Bu, h, Z)
        if sens is None:
            return None
        if np.all(sens.D < D):
            E = sens.E[:n]
            L_new = E @ Z
            absZ = np.abs(Z).sum(axis=1) * (1 + _gamma(s))  # nonnegative sums, rounded up
            extra = sens.Er[:n] @ absZ + _gamma(Z.shape[0]) * (np.abs(E) @ absZ)
            return sens.D, L_new, extra * (1 + _gamma(2 * Z.shape[0]))
        D = np.maximum(2.0 * sens.D, D)
    return None


def _picard(f, x0: TM, u: TM, order: int) -> TM:
    """Polynomial Picard iterates (remainders dropped): order iterations."""
    zero = Interval(np.zeros(x0.shape))
    base = TM(x0.space, x0.c, zero)
    uu = TM(u.space, u.c, Interval(np.zeros(u.shape)))
    q = base
    for _ in range(order):
        q = base + f(q, uu).integrate()
        q = TM(q.space, q.c, zero)
    return q


def _validate(f, x0: TM, u: TM, q: TM, options: TaylorReachOptions) -> Interval:
    """A remainder J with P(q + J) - q ⊆ J, refined (raises _Diverged if none is found)."""
    n = q.shape[0]

    def picard_rem(J: Interval) -> Interval:
        try:
            img = x0 + f(TM(q.space, q.c, J), u).integrate()
        except ZeroDivisionError:  # J so wide that a denominator's range reaches 0: no image
            return Interval(np.full(n, -np.inf), np.full(n, np.inf))
        diff = TM(q.space, img.c - q.c, img.rem)
        return diff.range()

    def finite(i: Interval) -> bool:
        return bool(np.all(np.isfinite(i.lo) & np.isfinite(i.hi)))

    R = picard_rem(Interval(np.zeros(n)))
    if not finite(R):
        raise _Diverged("no remainder: the flow's image is unbounded (a denominator's range reaches 0)")
    J = Interval(R.lo - (np.abs(R.lo) + 1e-12), R.hi + (np.abs(R.hi) + 1e-12))
    for _ in range(options.max_widen):
        new = picard_rem(J)
        if not finite(new):
            break
        if np.all((new.lo > J.lo) & (new.hi < J.hi)) or np.all(new.subset(J)):
            J = new
            for _ in range(options.refine):
                J = picard_rem(J)
            return J
        # widen the components that do not contract around their hull (twice its radius,
        # same centre); those already mapped inside stay, so that a component fed by
        # another's remainder (x' = y) catches up instead of chasing it at a fixed ratio
        U = J.hull(new)
        r = (U.hi - U.lo) + 1e-12  # twice the hull radius
        inside = new.subset(J)
        J = Interval(np.where(inside, J.lo, U.mid - r), np.where(inside, J.hi, U.mid + r))
        if np.any(J.width > options.blowup):
            break
    # Widening every component together fails for chains of integrators (x3' = x4 with
    # a remainder only on x4: J3 always lags the doubled J4).  Second try: iterate the
    # operator on its own image, inflated (J <- mid(P J) +- 2 rad(P J) + tiny), which
    # lets each component settle at its own width.  Any J with P(J) inside J is valid.
    J = Interval(R.lo - (np.abs(R.lo) + 1e-12), R.hi + (np.abs(R.hi) + 1e-12))
    for _ in range(options.max_widen):
        new = picard_rem(J)
        if not finite(new):
            break
        if np.all(new.subset(J)):
            J = new
            for _ in range(options.refine):
                J = picard_rem(J)
            return J
        r = 2.0 * new.rad + 1e-12 + 1e-9 * np.abs(new.mid)
        J = Interval(new.mid - r, new.mid + r).hull(J)
        if np.any(J.width > options.blowup):
            break
    raise _Diverged("no contracting remainder (the flow may blow up or the step is too long)")


def _shift_matrix(order: int, c: Array, r: Array) -> Array:
    """S[cell, j, k]: the coefficient of eta^k in (c + r eta)^j (binomial), per cell."""
    from math import comb

    j = np.arange(order + 1)
    S = np.zeros((len(c), order + 1, order + 1))
    for jj in j:
        for kk in range(jj + 1):
            S[:, jj, kk] = comb(jj, kk) * c ** (jj - kk) * r**kk
    return S


def _cell_models(t: TM, with_time: bool, k: int):
    """The polynomial of ``t`` re-expanded on each of ``k^vars`` cells of its domain.

    A cell is ``z_v = c_v + r_v eta_v`` with ``eta in [-1, 1]^vars`` (xi: ``[-1, 1]``
    cut in ``k``; tau: ``[0, h]`` cut in ``k``).  The coefficients in ``eta`` come
    from one binomial shift per variable on the dense coefficient tensor.  Returns
    ``(const (C, n), lin (C, n, vars), rest_lo, rest_hi (C, n))``, where ``rest`` bounds
    the terms of degree >= 2 over ``eta in [-1, 1]^vars`` plus the rounding of the
    shift (bounded by ``gamma`` times the same shift applied to ``|coefficients|``);
    the model's remainder is not included.
    """
    sp = t.space
    nv, K, n = sp.n_vars, sp.order, t.shape[0]
    dense = np.zeros((n,) + (K + 1,) * nv)
    dense[(slice(None),) + tuple(sp.exps.T)] = t.c
    absd = np.abs(dense)
    cells = np.stack(np.meshgrid(*[np.arange(k)] * nv, indexing="ij"), axis=-1).reshape(-1, nv)
    C = len(cells)
    q = np.broadcast_to(dense, (C,) + dense.shape).copy()
    qa = np.broadcast_to(absd, (C,) + dense.shape).copy()
    for v in range(nv):
        if with_time and v == nv - 1:
            c = sp.h * (2 * cells[:, v] + 1) / (2 * k)
            r = np.full(C, sp.h / (2 * k))
        else:
            c = -1.0 + (2 * cells[:, v] + 1) / k
            r = np.full(C, 1.0 / k)
        S = _shift_matrix(K, c, r)
        ax = 2 + v  # (cell, out, var0, var1, ...)
        q = _apply_shift(q, S, ax)
        qa = _apply_shift(qa, np.abs(S), ax)
    flat = q.reshape(C, n, -1)
    flat_abs = qa.reshape(C, n, -1)
    exps = np.stack(np.meshgrid(*[np.arange(K + 1)] * nv, indexing="ij"), axis=-1).reshape(-1, nv)
    deg = exps.sum(axis=1)
    const = flat[:, :, 0]
    lin_idx = [int(np.ravel_multi_index(tuple(np.eye(nv, dtype=int)[v]), (K + 1,) * nv)) for v in range(nv)]
    lin = flat[:, :, lin_idx]
    high = deg >= 2
    even = np.all(exps % 2 == 0, axis=1)
    mlo = np.where(even, 0.0, -1.0)[high]
    qh = flat[:, :, high]
    rest_lo = np.minimum(qh * mlo, qh).sum(axis=-1)
    rest_hi = np.maximum(qh * mlo, qh).sum(axis=-1)
    err = (nv * (K + 2) + 4) * EPS * flat_abs.sum(axis=-1) * 1.01
    return const, lin, rest_lo - err, rest_hi + err


def _time_pieces(t: TM, k: int) -> list[TM]:
    """``t`` (a model in ``(xi, tau)``, ``tau in [0, h]``) as ``k`` models, piece ``j`` in ``(xi, s)``
    with ``tau = j h / k + s``, ``s in [0, h / k]``: the same polynomial re-expanded
    (``tau^m = sum_l C(m, l) (j h / k)^(m - l) s^l``), the same remainder (valid on all of
    ``[0, h]``) widened by the re-expansion's rounding.

    Rounding: each new coefficient is a float sum of at most ``order + 1`` float products
    ``w c`` (``w`` = binomial times a power: relative error at most ``(order + 1) u``), so it
    is within ``(2 order + 4) u sum |w c|`` of the exact one; a coefficient error ``delta``
    moves the value on the piece by at most ``|delta| max(1, h / k)^order``.
    """
    from math import comb

    sp = t.space
    if k == 1:
        return [t]
    K, nv, h = sp.order, sp.n_vars, sp.h
    sub = space(sp.n_xi, K, h / k)
    m = sp.exps[:, -1]
    # the (source, target, l) triples of the re-expansion: monomial xi^a tau^m -> xi^a s^l, l <= m
    src, tgt, ls = [], [], []
    for i, e in enumerate(sp.exps):
        for l in range(int(m[i]) + 1):
            src.append(i)
            tgt.append(sub.index[tuple(e[:-1]) + (l,)])
            ls.append(l)
    src, tgt, ls = np.array(src), np.array(tgt), np.array(ls)
    mm = m[src]
    binom = np.array([comb(int(a), int(b)) for a, b in zip(mm, ls)], dtype=float)
    flat = t.c.reshape(-1, sp.M)
    out = []
    scale = max(1.0, h / k) ** K
    for j in range(k):
        c0 = j * h / k
        w = binom * c0 ** (mm - ls)
        terms = flat[:, src] * w
        c = np.zeros((flat.shape[0], sub.M))
        acc = np.zeros_like(c)
        np.add.at(c.T, tgt, terms.T)
        np.add.at(acc.T, tgt, np.abs(terms).T)
        err = (2 * K + 4) * EPS * acc.sum(axis=-1) * scale * 1.01
        rem = t.rem + Interval._raw(-err.reshape(t.shape), err.reshape(t.shape))
        out.append(TM(sub, c.reshape(t.shape + (sub.M,)), rem))
    return out


def _apply_shift(q: Array, S: Array, ax: int) -> Array:
    """Contract axis ``ax`` of ``q`` (cell first) with the per-cell shift ``S[cell, j, k]`` (j -> k)."""
    qm = np.moveaxis(q, ax, -1)  # (C, ..., j)
    out = np.einsum("c...j,cjk->c...k", qm, S)
    return np.moveaxis(out, -1, ax)


def _subdivided_box(t: TM, with_time: bool, k: int):
    """A box enclosing ``t`` over its domain: the hull of the per-cell interval bounds (tighter than ``t.range()``)."""
    const, lin, rlo, rhi = _cell_models(t, with_time, k)
    g = np.abs(lin).sum(axis=-1)
    lo = (const - g + rlo).min(axis=0) + t.rem.lo
    hi = (const + g + rhi).max(axis=0) + t.rem.hi
    slack = 4 * EPS * (np.abs(lo) + np.abs(hi))
    return lo - slack, hi + slack


def _subdivided_points(t: TM, with_time: bool, k: int) -> Array:
    """Points whose convex hull encloses ``t``: per cell, the corners of its parallelotope plus the box of the rest."""
    const, lin, rlo, rhi = _cell_models(t, with_time, k)
    C, n, nv = lin.shape
    signs = cube_corners(nv)
    box = np.where(cube_corners(n)[None, :, :] > 0, (rhi + t.rem.hi)[:, None, :], (rlo + t.rem.lo)[:, None, :])  # (C, 2^n, n)
    par = const[:, None, :] + np.einsum("sv,cnv->csn", signs, lin)  # (C, 2^nv, n)
    pts = (par[:, :, None, :] + box[:, None, :, :]).reshape(-1, n)
    mag = np.abs(pts).max(axis=0)
    return pts, 8 * EPS * (mag + 1.0)


def _enclosure(t: TM, with_time: bool, cells: int = 1) -> Polytope:
    """Polytope enclosure of a TM vector: parallelotope of its linear part ⊕ box, clipped by its range.

    ``cells > 1``: the domain is cut into ``k^vars`` cells (``k <= cells``, at most 64
    cells) and the model re-expanded on each (:func:`_cell_models`); the box is then
    the hull of the cells' interval bounds, and in 2-D the polygon the hull of the
    cells' parallelotope-plus-box corners.  Both are enclosures, tighter where the
    model's nonlinear terms are large (the single parallelotope bounds them by a box).
    """
    sp = t.space
    n = t.shape[0]
    if n > 8:  # 2^(n+1) parallelotope corners times 2^n box corners is too many points: the range box
        rng = t.range()
        return Box(rng.lo, rng.hi).to_polytope()
    lin_idx = list(sp.linear) + ([sp.index[tuple(np.eye(sp.n_vars, dtype=int)[-1])]] if with_time else [])
    G = t.c[:, lin_idx]  # (n, g) generators
    rb = t.range_without(lin_idx)
    centre = t.c[:, 0]
    signs = cube_corners(G.shape[1])
    if with_time:  # tau in [0, h]: map the sign to [0, h]
        signs[:, -1] = np.where(signs[:, -1] > 0, sp.h, 0.0)
    box_pts = np.where(cube_corners(n) > 0, rb.hi, rb.lo)
    pts = centre + signs @ G.T
    pts = (pts[:, None, :] + box_pts[None, :, :]).reshape(-1, n)
    rng = t.range()
    lo, hi = rng.lo, rng.hi
    k = 1
    if cells > 1:
        k = max(1, min(cells, int(np.floor(64 ** (1.0 / sp.n_vars) + 1e-9))))
    if k > 1:
        slo, shi = _subdivided_box(t, with_time, k)
        lo, hi = np.maximum(lo, slo), np.minimum(hi, shi)
        if n == 2:
            pts, slack = _subdivided_points(t, with_time, k)
            pts = (pts[:, None, :] + np.array([[-1, -1], [-1, 1], [1, -1], [1, 1]]) * slack).reshape(-1, 2)
    if n == 2:
        from ..polygons import clip_polygons, hull_polygons, polygon_area

        clipped = clip_polygons(hull_polygons([pts]), (lo, hi))[0]
        if polygon_area(clipped) > 0:  # not flat (the shoelace: a convex hull here cost a tenth of learning)
            return Polytope(clipped)
        return Box(lo, hi).to_polytope()
    if k == 1 or (np.all(pts.min(axis=0) >= lo) and np.all(pts.max(axis=0) <= hi)):
        return Polytope(pts)  # the range box holds the parallelotope: nothing to cut
    return _hull_in_box(pts, lo, hi)


def _hull_in_box(pts: Array, lo: Array, hi: Array) -> Polytope:
    """An enclosure of ``hull(pts) ∩ [lo, hi]`` (each of the two encloses the model).

    Not the hull of the points clipped into the box: a vertex moved onto a face drags the
    edges at it inward, past states (``(xi, -xi + 2 xi^2, .)``: the vertex (1, -1) clipped
    to (1, -0.125) leaves (0.25, -0.125) outside).  The intersection of the two
    H-representations instead, every offset loosened by ``1e-10 (1 + max |pts|)`` for the
    rounding of the facets and of the vertex enumeration; the box alone where that fails
    (a flat hull).
    """
    from scipy.spatial import QhullError

    from ..sets import SetError

    margin = 1e-10 * (1.0 + float(np.abs(pts).max()))
    n = pts.shape[1]
    try:
        A, b = Polytope(pts).halfspaces()
        eye = np.eye(n)
        return Polytope.from_halfspaces(np.vstack([A, eye, -eye]), np.concatenate([b + margin, hi + margin, -lo + margin]))
    except (SetError, QhullError, ValueError, ArithmeticError):
        return Box(lo, hi).to_polytope()


def _reframe(x: TM, tol: float):
    """A rotated box ``c' + Q diag(w) xi`` enclosing ``x`` (zero remainder), with the map state -> new xi.

    ``x = c + G xi + rest`` with ``rest`` in the box ``mid +- rad``.  ``Q`` comes from a
    pivoted QR of ``G`` (Lohner's method: the frame follows the flow, and a set that
    flattens stays thin instead of wrapping into a wide box).  With ``M = Q^T`` and
    the residual ``E = I - M Q``, ``|Q^-1 v| <= |M v| + delta |v|`` with
    ``delta = |E| / (1 - |E|) |M|`` (inf-norms), so
    ``Q^-1 (x - c - mid) in [-w, w]`` for ``w = |M G| 1 + |M| rad + delta (|G| + |rad|)``.
    Returns None when the remainder and nonlinear terms are below ``tol`` of the extent.
    """
    import scipy.linalg

    sp = x.space
    G = x.linear_part()
    rb = x.range_without(sp.linear)
    mid, rad = rb.mid, rb.rad + np.abs(rb.mid) * 1e-15
    extent = np.abs(G).sum(axis=1)
    if np.all(rad <= tol * np.maximum(extent, 1e-300)):
        return None
    Q, _, _ = scipy.linalg.qr(G, pivoting=True)
    M = Q.T
    E = np.eye(len(G)) - M @ Q
    e = np.abs(E).sum(axis=1).max()
    if not np.isfinite(e) or e >= 0.5:
        return None
    delta = e / (1 - e) * np.abs(M).sum(axis=1).max() * (np.abs(G).sum(axis=1).max() + rad.max())
    eps = np.finfo(float).eps
    MG = np.abs(M @ G).sum(axis=1)
    w = (MG + np.abs(M) @ rad + delta) * (1 + 8 * len(G) * eps) + 1e-300
    c_new = x.c[:, 0] + mid
    new = sp.constant(c_new)
    new.c[:, sp.linear] = Q * w[None, :]
    err = 4 * eps * (np.abs(c_new) + (np.abs(Q) * w).sum(axis=1))
    new = TM(sp, new.c, Interval(-err, err))
    A = M / w[:, None]  # xi_new = A (state - c_new)
    return new, A, c_new


def reach_taylor(problem: ReachAvoidProblem, controller, options: TaylorReachOptions = TaylorReachOptions()) -> ReachResult:
    """Flowpipe and verdict of ``problem`` under ``controller`` with Taylor models."""
    t_start = time.perf_counter()
    system = problem.system
    n, H, K = system.n, problem.horizon, options.order
    S = max(options.substeps, int(np.ceil(system.period / options.max_step)))
    h = system.period / S
    x0 = problem.x0 if isinstance(problem.x0, Box) else Box(*problem.x0.bounds())
    sp = space(n, K)
    # One order more in (xi, tau): the integral of a degree-K term in xi is kept, not truncated.
    spt = space(n, K + 1, h)
    x = sp.variables() * x0.radius + x0.center  # x(xi) = c + r xi

    def f(state: TM, u: TM) -> TM:
        return system.rhs(state, u, TM_OPS)

    point_tms = [x]
    point_models = [x]  # per instant, the state's model with its symbols boxed (for the property checks)
    point_sets = [Polytope(x0.vertices()) if isinstance(problem.x0, Box) else problem.x0]
    interval_sets: list[Polytope] = []
    substep_sets: list[list[Polytope]] = []  # per period, its sub-steps' sets (or their time pieces'; their union is tighter than the hull)
    interval_models: list[list[TM]] = []  # per period, its sub-steps' flow models (or pieces', one per set above)
    reframes: dict[int, tuple] = {}
    controls = []
    reason = ""
    # the symbols pay off only where the network passes them through (boxed at its input, the
    # polynomial in the first frame widens faster than the re-framed model: ACC's cells stopped)
    symbolic = options.symbolic_flow and bool(getattr(options.abstraction(), "symbolic", False))
    L = np.zeros((n, 0))  # symbolic flow: the state is x(xi) + L e
    period = contextlib.ExitStack()  # the stage "period k of H", for the checkpoints inside it
    try:
        for k in range(H):
            period.close()
            # a caller that no longer wants this flowpipe stops it here (engine.cancel)
            period.enter_context(stage("period", k + 1, H))
            if symbolic:
                u, Lu = _control_symbolic(controller_at(controller, k), x, L, options)
                u, Lu = to_symbols(u, Lu)  # the control's remainder: one new symbol per input
                L = np.hstack([L, np.zeros((n, Lu.shape[1] - L.shape[1]))])
                ur = box_symbols(u, Lu).range()
            else:
                u = _control(controller_at(controller, k), x, options)
                ur = u.range()
            if not np.all(np.isfinite(ur.lo) & np.isfinite(ur.hi)):
                raise _Diverged("the control is not finite on the state set (the controller overflows)")
            controls.append(np.stack([ur.lo, ur.hi], axis=-1))
            period_sets, flows = [], []
            xs = x
            for _ in range(S):
                while True:
                    X0 = xs.with_time(spt)
                    U = u.with_time(spt)
                    # the cutoff (options.cutoff) on the Picard polynomial needs no remainder: J is
                    # validated for the polynomial as cut; on the time-point model it moves terms there
                    q = _picard(f, X0, U, K + 1).cutoff(options.cutoff)
                    J = _validate(f, X0, U, q, options)
                    flow = TM(spt, q.c, J)
                    carried = _carry_symbols(system, flow, u, L, Lu, h) if symbolic else None
                    if not symbolic or carried is not None:
                        break
                    # no a-priori box for the symbols' sensitivity: box them and redo the sub-step
                    xs, u = box_symbols(xs, L), box_symbols(u, Lu)
                    L, Lu = np.zeros((n, 0)), np.zeros((system.m, 0))
                if symbolic:
                    D, L, extra = carried
                    flow_all = TM(spt, flow.c, flow.rem + Interval._raw(-D, D))
                else:
                    flow_all = flow
                for piece in _time_pieces(flow_all, options.time_pieces):
                    flows.append(piece)
                    period_sets.append(_enclosure(piece, with_time=True, cells=options.enclosure_cells))
                xs = flow.at_time(h).truncate_remainder_to(K).drop_time(sp).cutoff(options.cutoff)
                if symbolic:
                    xs = TM(sp, xs.c, xs.rem + Interval._raw(-extra, extra))
            x = xs
            if symbolic:
                if L.shape[1] + n > options.max_symbols:  # box the smallest columns
                    order_ = np.argsort(np.abs(L).sum(axis=0))
                    drop = order_[: L.shape[1] + n - options.max_symbols]
                    x = box_symbols(x, L[:, drop])
                    L = np.delete(L, drop, axis=1)
                x, L = to_symbols(x, L)
            elif options.reinit is not None:
                framed = _reframe(x, options.reinit)
                if framed is not None:
                    x_old = x
                    x, A, cnew = framed
                    reframes[k + 1] = (A, cnew, x_old.c)
            xb = box_symbols(x, L) if symbolic else x
            r = xb.range()
            if not np.all(np.isfinite(r.lo) & np.isfinite(r.hi)) or np.any(r.width > options.blowup):
                raise _Diverged(f"the state set exceeds width {options.blowup:g}")
            pts = np.concatenate([s.points for s in period_sets])
            interval_sets.append(Polytope(pts) if len(period_sets) > 1 else period_sets[0])
            substep_sets.append(period_sets)
            interval_models.append(flows)
            point_tms.append(x)
            point_models.append(xb)
            point_sets.append(_enclosure(xb, with_time=False, cells=options.enclosure_cells))
    except (_Diverged, ZeroDivisionError, FloatingPointError) as exc:
        reason = f"the flowpipe stops after period {len(interval_sets)} of {H}: {exc}"
    finally:
        period.close()
    Hc = len(interval_sets)
    if problem.unsafe is None:
        meets = np.zeros(Hc, dtype=bool)
    else:
        # a period meets X_u when one of its sub-steps' sets does: their union encloses the
        # period's states (each sub-step's set its own time interval's), and is tighter than
        # the hull kept for drawing (a path turning around a corner of X_u)
        meets = np.array([any(intersects(s, problem.unsafe) for s in subs) for subs in substep_sets[:Hc]], dtype=bool)
    unsafe_step = int(np.argmax(meets)) if meets.any() else None
    # the enclosures' vertices are float sums: keep a relative margin to the goal's faces
    goal_step = next(
        (
            k
            for k in problem.goal_steps()
            if k < len(point_sets)
            and contains(problem.goal, point_sets[k], margin=1e-10 * (1 + np.abs(point_sets[k].points).max()))
        ),
        None,
    )
    # polynomial of each time-point model in its own frame; at a reframe the model
    # *before* it maps the previous frame's xi to the state, which the new frame takes over
    coeffs = np.stack([reframes[k][2] if k in reframes else t.c for k, t in enumerate(point_tms)])
    frames = {k: (v[0], v[1]) for k, v in reframes.items()}
    point_map = PolynomialPointMap(coeffs, sp.exps, x0.center, x0.radius, frames)
    if not problem.classic:
        verdict = decide_property(
            problem, point_sets, interval_sets,
            (lambda: _property_counterexample(problem, controller, x0, point_map)) if options.counterexample else None,
            reason,
            interval_models=interval_models,
            substep_sets=substep_sets,
            point_models=point_models,
        )
    else:
        verdict = decide_problem(
            problem,
            Hc,
            unsafe_step,
            goal_step,
            lambda: _counterexample(problem, controller, x0, point_map, unsafe_step) if options.counterexample else None,
            # searched only over a complete flowpipe: a diverged one often means a stiff closed
            # loop, whose tight-tolerance rollouts would take minutes
            (lambda: _goal_counterexample(problem, controller, x0, point_map)) if options.counterexample and Hc == H else None,
            reason,
        )
    ctrl_arr = np.array(controls) if controls else np.zeros((0, system.m, 2))
    flowpipe = Flowpipe(point_sets, interval_sets, ctrl_arr, system.period, meets)
    # each period's interval set holds its sub-steps' points in order: these counts split it back
    # into the sub-steps' sets, the ones the unsafe check used
    substep_points = [[len(s.points) for s in subs] for subs in substep_sets[:Hc]]
    return ReachResult(flowpipe, verdict, point_map,
                       info={"order": K, "substeps": S, "time_s": time.perf_counter() - t_start, "substep_points": substep_points})


@dataclass(frozen=True, eq=False)
class PolynomialPointMap:
    """The polynomial part of each time-point Taylor model, as a map of points of X_0.

    ``poly[k]`` (shape (steps, n, M)) is step ``k``'s polynomial over its own coordinates
    with monomial exponents ``exps`` (M, n); the first frame is
    ``xi = (x0 - center) / radius``, and at a step in ``reframes`` (``A, c``) the models
    after it use ``xi = A (state - c)``.  The remainder, tiny, is left out: pushed
    points serve the metrics and the counterexample search, not the proof.
    """

    poly: Array
    exps: NDArray[np.int_]
    center: Array
    radius: Array
    reframes: dict = field(default_factory=dict)

    def push(self, points: Array) -> Array:
        """Images of points of X_0 at every sampling instant, shape (steps, N, n)."""
        xi = (np.asarray(points, dtype=float) - self.center) / np.where(self.radius > 0, self.radius, 1.0)
        out = np.empty((len(self.poly), len(xi), self.poly.shape[1]))
        for k in range(len(self.poly)):
            mono = np.prod(xi[:, None, :] ** self.exps[None, :, :], axis=2)  # (N, M)
            out[k] = mono @ self.poly[k].T
            if k in self.reframes:
                A, c = self.reframes[k]
                xi = (out[k] - c) @ A.T
        return out


def _counterexample(problem, controller, x0: Box, point_map: PolynomialPointMap, unsafe_step: int):
    """Candidates: corners, centre and the samples whose images go deepest into X_u; confirmed by scipy.

    First the samples deepest in the first two flagged periods, simulated to two periods
    past the first; when none enters X_u there, the deepest sample of every period from
    the first flagged one on, simulated over the whole horizon (a trajectory may enter
    X_u periods later; a simulation is cheap next to giving up with "unknown").
    """
    unsafe = problem.unsafe
    samples = x0.sample(256, seed=7)
    images = point_map.push(samples)
    cands = [x0.vertices(), x0.center[None]]
    A, b = unsafe.halfspaces()
    depth = (images[unsafe_step:] @ A.T - b).max(axis=2)  # (periods, samples)
    for row in depth[:2]:
        cands.append(samples[np.argsort(row)[:4]])
    short = min(problem.horizon, unsafe_step + 2)
    found = first_entry(problem, controller, np.vstack(cands), short, method="scipy")
    if found is not None or short >= problem.horizon:
        return found
    later = np.unique(np.vstack([samples[np.argmin(depth, axis=1)]] + cands), axis=0)
    return first_entry(problem, controller, later, problem.horizon, method="scipy")


def _goal_counterexample(problem, controller, x0: Box, point_map: PolynomialPointMap):
    """A run outside the goal at every allowed instant: corners, centre, samples, the worst by the flowpipe's map first."""
    samples = x0.sample(1024, seed=7)
    first = [x0.vertices(), x0.center[None]]
    steps = [k for k in problem.goal_steps() if k < len(point_map.poly)]
    if steps:  # the samples whose polynomial images stay farthest outside the goal
        images = point_map.push(samples)
        A, b = problem.goal.halfspaces()
        out = np.min([(images[k] @ A.T - b).max(axis=1) for k in steps], axis=0)
        order = np.argsort(-out)
        first.append(samples[order[:62]])
        samples = samples[order[62:]]
    found = goal_miss(problem, controller, np.vstack(first))
    return found if found is not None else goal_miss(problem, controller, samples)


def _property_counterexample(problem, controller, x0: Box, point_map: PolynomialPointMap):
    """A densely simulated run violating some part of the property (:func:`engine.simulate.property_miss`).

    Candidates: corners and centre of X_0 with the 62 samples whose polynomial images
    (at the sampling instants) go deepest into a violation, then the other samples.
    """
    from ..problem import INSIDE

    samples = x0.sample(1024, seed=7)
    first = [x0.vertices(), x0.center[None]]
    images = point_map.push(samples)  # (steps, N, n)
    T = len(images)
    score = np.full(len(samples), -np.inf)
    if problem.unsafe is not None:
        score = np.maximum(score, (-outside_depth(problem.unsafe, images)).max(axis=0))
    if problem.safe is not None:
        score = np.maximum(score, outside_depth(problem.safe, images).max(axis=0))
    for c in problem.conditions:
        ks = [k for k in c.instants(problem.system.period, problem.horizon) if k < T]
        if ks:
            d = outside_depth(c.region, images[ks])
            score = np.maximum(score, (d if c.kind == INSIDE else -d).max(axis=0))
    from ..arith.ops import FLOAT_OPS

    for con in problem.constraints:
        score = np.maximum(score, con.g(images, FLOAT_OPS).max(axis=0))
    ks = [k for k in problem.goal_steps() if k < T]
    if ks:
        score = np.maximum(score, outside_depth(problem.goal, images[ks]).min(axis=0))
    order = np.argsort(-score)
    first.append(samples[order[:62]])
    found = property_miss(problem, controller, np.vstack(first))
    return found if found is not None else property_miss(problem, controller, samples[order[62:]])
