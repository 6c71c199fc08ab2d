"""One control period of the Taylor-model flowpipe: the control's model, the Picard flow and its
validated remainder, the symbols carried across a sub-step, and re-framing (see
:mod:`engine.reach.taylor` for how the driver strings them together)."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from ..abstraction import _gamma, box_symbols, symbol_spread
from ..arith.interval import Interval
from ..arith.taylor import TM

Array = NDArray[np.float64]

__all__ = ["Diverged", "control_model", "control_symbolic", "carry_symbols", "picard", "validate_remainder", "reframe"]


class Diverged(Exception):
    pass


def control_model(controller, x: TM, abstraction) -> TM:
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
    return abstraction.abstract(controller, x)


def control_symbolic(controller, x: TM, L: Array, abstraction) -> tuple[TM, Array]:
    """``(u, Lu)``: the control encloses ``controller(x(xi) + r + L e)`` as ``u(xi) + Lu e`` (symbolic flow)."""
    s = L.shape[1]
    if controller.is_affine:
        u = control_model(controller, x, abstraction)
        K = np.asarray(controller.K, dtype=float)
        Lu = K @ L
        err = _gamma(K.shape[1]) * (np.abs(K) @ np.abs(L).sum(axis=1)) * (1 + _gamma(s))
        return TM(u.space, u.c, u.rem + Interval._raw(-err, err)), Lu
    ab = abstraction
    if callable(getattr(ab, "abstract_with_symbols", None)):
        return ab.abstract_with_symbols(controller, x, L)
    u = ab.abstract(controller, box_symbols(x, L))  # another abstraction: the symbols boxed
    return u, np.zeros((u.shape[0], s))


def carry_symbols(system, flow: TM, u: TM, L: Array, Lu: Array, h: float, along_model: bool = False):
    """Move the symbols across one sub-step (module docstring, "Symbolic flow").

    ``flow`` encloses the centre trajectories (from the model, under ``u``); the true ones
    start ``L e`` away under ``u + Lu e``.  Returns ``(D, L_new, extra)``: ``|y - c| <= D``
    over the sub-step, and at its end ``y - c in L_new e + [-extra, extra]``; None when no
    a-priori box is found (the caller boxes the symbols).

    ``along_model``: the Jacobian is also bounded along the models (``flow`` and ``u`` widened by
    the symbols' reach, :func:`engine.reach.sensitivity.model_jacobian`) and intersected with the
    box's; where states and control are correlated through ``xi`` the sensitivity's error, which
    the Jacobian's spread over the a-priori set drives, shrinks by as much.
    """
    from .sensitivity import flow_sensitivity, interval_jacobian, model_jacobian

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
        if along_model:
            try:
                Mx, Mu = model_jacobian(system, TM(flow.space, flow.c, flow.rem + Interval._raw(-D, D)),
                                        TM(u.space, u.c, u.rem + Interval._raw(-sU, sU)).with_time(flow.space))
                Ax, Bu = _meet(Ax, Mx), _meet(Bu, Mu)
            except (ArithmeticError, ValueError, TypeError, AttributeError, IndexError):
                pass  # the box's Jacobian alone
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


def _meet(a: Interval, b: Interval) -> Interval:
    """The intersection of two enclosures of the same values (``a`` where ``b`` is not finite)."""
    ok = np.isfinite(b.lo) & np.isfinite(b.hi)
    return Interval._raw(np.where(ok, np.maximum(a.lo, b.lo), a.lo), np.where(ok, np.minimum(a.hi, b.hi), a.hi))


def picard(f, x0: TM, u: TM, order: int) -> TM:
    """Polynomial Picard iterates (remainders dropped): order iterations."""
    zero = Interval(np.zeros(x0.shape))
    base = TM(x0.space, x0.c, zero)
    uu = TM(u.space, u.c, Interval(np.zeros(u.shape)))
    q = base
    for _ in range(order):
        q = base + f(q, uu).integrate()
        q = TM(q.space, q.c, zero)
    return q


def validate_remainder(f, x0: TM, u: TM, q: TM, max_widen: int = 30, refine: int = 1, blowup: float = 1e3) -> Interval:
    """A remainder J with P(q + J) - q ⊆ J, refined (raises Diverged if none is found)."""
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
        raise Diverged("no remainder: the flow's image is unbounded (a denominator's range reaches 0)")
    J = Interval(R.lo - (np.abs(R.lo) + 1e-12), R.hi + (np.abs(R.hi) + 1e-12))
    for _ in range(max_widen):
        new = picard_rem(J)
        if not finite(new):
            break
        if np.all((new.lo > J.lo) & (new.hi < J.hi)) or np.all(new.subset(J)):
            J = new
            for _ in range(refine):
                J = picard_rem(J)
            return J
        # widen the components that do not contract around their hull (twice its radius,
        # same centre); those already mapped inside stay, so that a component fed by
        # another's remainder (x' = y) catches up instead of chasing it at a fixed ratio
        U = J.hull(new)
        r = (U.hi - U.lo) + 1e-12  # twice the hull radius
        inside = new.subset(J)
        J = Interval(np.where(inside, J.lo, U.mid - r), np.where(inside, J.hi, U.mid + r))
        if np.any(J.width > blowup):
            break
    # Widening every component together fails for chains of integrators (x3' = x4 with
    # a remainder only on x4: J3 always lags the doubled J4).  Second try: iterate the
    # operator on its own image, inflated (J <- mid(P J) +- 2 rad(P J) + tiny), which
    # lets each component settle at its own width.  Any J with P(J) inside J is valid.
    J = Interval(R.lo - (np.abs(R.lo) + 1e-12), R.hi + (np.abs(R.hi) + 1e-12))
    for _ in range(max_widen):
        new = picard_rem(J)
        if not finite(new):
            break
        if np.all(new.subset(J)):
            J = new
            for _ in range(refine):
                J = picard_rem(J)
            return J
        r = 2.0 * new.rad + 1e-12 + 1e-9 * np.abs(new.mid)
        J = Interval(new.mid - r, new.mid + r).hull(J)
        if np.any(J.width > blowup):
            break
    raise Diverged("no contracting remainder (the flow may blow up or the step is too long)")


def reframe(x: TM, tol: float):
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
