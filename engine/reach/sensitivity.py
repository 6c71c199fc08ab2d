"""Rigorous linear sensitivity of a flow: how a perturbation of the start and of the held control moves the state.

The Taylor verifier's symbolic flow (``TaylorReachOptions(symbolic_flow=True)``,
:mod:`engine.reach.taylor`) keeps a part ``L e`` of the state (symbols ``e in
[-1, 1]^s``) outside the Taylor model and moves it across each sub-step by a
matrix.  This module supplies that matrix and its error.

Setting.  Over a sub-step of length ``h`` the control is held.  A *centre*
trajectory ``c(tau)`` starts at ``c0`` under the control ``b``; the true one
``y(tau)`` starts at ``c0 + d0`` under ``b + du``.  With ``d = y - c`` and
``z = (d, du)`` (``du`` constant),

    z' = A~(tau) z,    A~ = [[A, B], [0, 0]],
    A(tau) = int_0^1 D_x f(c + s d, b + s du) ds,  B(tau) = int_0^1 D_u f(...) ds

(the mean value theorem in integral form).  When every state of both
trajectories lies in a box ``X`` and both controls in ``U``, ``A~(tau)`` lies in
the interval matrix ``[A~] = Am +- Ar`` of the Jacobian over ``X x U``
(:func:`interval_jacobian`, forward-mode differentiation in interval
arithmetic), and ``z(tau) = Phi(tau) z0`` with ``Phi`` the fundamental matrix of
that ``A~(.)``.  Then, entrywise,

* ``|Phi(t)| <= e^{|A~| t}`` with ``|A~| = |Am| + Ar`` (each term of the Picard
  series of ``Phi`` is bounded by ``|A~|^j t^j / j!``);
* ``Phi(t) - e^{Am t} = int_0^t e^{Am (t - s)} (A~(s) - Am) Phi(s) ds``, so
  ``|Phi(t) - e^{Am t}| <= t e^{|Am| t} Ar e^{|A~| t}`` for ``t <= h`` (all factors
  nonnegative and nondecreasing in ``t``);
* ``e^{Am t} = sum_{j <= N} (Am t)^j / j! + T`` with ``||T||_inf <= ||Am t||^{N+1} /
  (N+1)! / (1 - ||Am t|| / (N+2))`` (geometric tail), plus the rounding of the
  float sums, at most ``gamma e^{|Am| t}`` entrywise.

So ``Phi(h) in E +- Er`` (:func:`flow_sensitivity`).  Over the whole sub-step,
``Phi(tau) z0 = sum_j tau^j (Am^j z0) / j! + (error)``: each entry of the
polynomial in ``tau`` is bounded by interval evaluation on ``tau in [0, h]``,
giving a box for ``d(tau)`` (the time-interval sets, and the a-priori box ``X``).

The box ``X`` is needed before ``d`` is known: :func:`flow_sensitivity` is
called with a guess ``X = range(c) + [-D, D]``, and the result is valid when the
``d`` bound it returns lies strictly inside ``[-D, D]`` (a trajectory that left
``X`` would have to cross its boundary first, while ``A~`` is still in ``[A~]``,
where its ``d`` is strictly inside: a contradiction).  The caller widens ``D``
and retries otherwise.
"""

from __future__ import annotations

from math import factorial

import numpy as np
from numpy.typing import NDArray

from ..arith.interval import Interval
from ..arith.ops import MethodOps
from ..arith.taylor import TM

Array = NDArray[np.float64]
EPS = np.finfo(float).eps

__all__ = ["interval_jacobian", "model_jacobian", "flow_sensitivity", "Sensitivity"]


class _Dual:
    """A value ``v`` with its gradient ``g`` (one more axis: the variables): both Intervals, or
    both Taylor models (:func:`model_jacobian`: the Jacobian along a flow model)."""

    __slots__ = ("v", "g")
    __array_ufunc__ = None

    def __init__(self, v: Interval, g: Interval):
        self.v, self.g = v, g

    def __getitem__(self, idx):
        if isinstance(idx, tuple) and len(idx) and idx[0] is Ellipsis:
            idx = idx[1:]
            idx = idx[0] if len(idx) == 1 else idx
        return _Dual(self.v[idx], self.g[idx])

    @staticmethod
    def _lift(other, like: "_Dual") -> "_Dual":
        if isinstance(other, _Dual):
            return other
        if isinstance(like.g, TM):  # a constant (number, interval or model) as a model
            v = other if isinstance(other, TM) else like.v._coerce(other)
            return _Dual(v, like.g.space.zero(v.shape + like.g.shape[-1:]))
        c = other if isinstance(other, Interval) else Interval(np.asarray(other, dtype=float))
        return _Dual(c, Interval(np.zeros(c.shape + like.g.shape[-1:])))

    def _scale_self(self) -> Interval:
        """``v * g`` (the value scaling its own gradient row by row)."""
        return self._scale(self.v)

    def _scale(self, k: Interval) -> Interval:
        """``k * g`` with ``k`` per value (broadcast over the variables' axis)."""
        if isinstance(self.g, TM):
            if isinstance(k, TM):
                r = k.rem
                return self.g * TM(k.space, k.c[..., None, :], Interval._raw(r.lo[..., None], r.hi[..., None]))
            return self.g * Interval._raw(k.lo[..., None], k.hi[..., None])
        return Interval._raw(k.lo[..., None], k.hi[..., None]) * self.g

    def __neg__(self):
        return _Dual(-self.v, -self.g)

    def __add__(self, other):
        o = self._lift(other, self)
        return _Dual(self.v + o.v, self.g + o.g)

    __radd__ = __add__

    def __sub__(self, other):
        return self + (-self._lift(other, self))

    def __rsub__(self, other):
        return self._lift(other, self) - self

    def __mul__(self, other):
        if isinstance(other, (Interval, TM)):
            return _Dual(self.v * other, self._scale(other))
        if not isinstance(other, _Dual):
            k = np.asarray(other, dtype=float)
            return _Dual(self.v * k, self.g * (k[..., None] if k.ndim else k))
        return _Dual(self.v * other.v, self._scale(other.v) + other._scale(self.v))

    __rmul__ = __mul__

    def __truediv__(self, other):
        if not isinstance(other, _Dual):
            return self * Interval(np.asarray(other, dtype=float)).reciprocal()
        inv = other.v.reciprocal()
        num = self._scale(other.v) - other._scale(self.v)  # (v1' v2 - v1 v2')
        return _Dual(self.v * inv, _Dual(inv * inv, num)._scale_self())

    def __rtruediv__(self, other):
        return self._lift(other, self) / self

    def __pow__(self, k: int):
        if not isinstance(k, (int, np.integer)) or k < 0:
            raise ValueError("powers take integers >= 0")
        if k == 0:
            zero = self.g.space.zero(self.g.shape) if isinstance(self.g, TM) else Interval(np.zeros(self.g.shape))
            return _Dual(self.v**0, zero)
        return _Dual(self.v**k, self._scale(self.v ** (k - 1) * float(k)))

    def _chain(self, value: Interval, slope: Interval) -> "_Dual":
        return _Dual(value, self._scale(slope))

    def sin(self):
        return self._chain(self.v.sin(), self.v.cos())

    def cos(self):
        return self._chain(self.v.cos(), -self.v.sin())

    def exp(self):
        e = self.v.exp()
        return self._chain(e, e)

    def tanh(self):
        t = self.v.tanh()
        return self._chain(t, 1.0 - t * t)

    def sqrt(self):
        from ..arith.ops import interval_sqrt

        s = self.v.sqrt() if isinstance(self.v, TM) else interval_sqrt(self.v)
        return self._chain(s, (s * 2.0).reciprocal())


class _DualOps(MethodOps):
    """The dynamics' ``ops`` namespace on :class:`_Dual` numbers."""

    @staticmethod
    def stack(items):
        items = list(items)
        like = next((i for i in items if isinstance(i, _Dual)), None)
        if like is None:
            raise TypeError("no component of the derivative depends on the state or the control")
        items = [_Dual._lift(i, like) for i in items]
        if isinstance(like.v, TM):  # scalar models (model_jacobian): values (n,), gradients (n, p)
            return _Dual(TM.stack([i.v for i in items]), TM.stack([i.g for i in items]))
        v = Interval._raw(np.stack([i.v.lo for i in items], axis=-1), np.stack([i.v.hi for i in items], axis=-1))
        # values (..., n); gradients (..., n, p)
        g = Interval._raw(np.stack([i.g.lo for i in items], axis=-2), np.stack([i.g.hi for i in items], axis=-2))
        return _Dual(v, g)


DUAL_OPS = _DualOps()


def interval_jacobian(system, X: Interval, U: Interval) -> tuple[Interval, Interval]:
    """Interval matrices ``[D_x f]`` (n, n) and ``[D_u f]`` (n, m) containing the Jacobians of the
    plant's ``f`` at every point of the box ``X x U`` (forward-mode differentiation, outward rounded)."""
    n, m = X.shape[0], U.shape[0]
    p = n + m
    eye = np.eye(p)
    x = _Dual(X, Interval(eye[:n]))
    u = _Dual(U, Interval(eye[n:]))
    out = system.dynamics(x, u, DUAL_OPS)
    if not isinstance(out, _Dual) or out.g.shape != (n, p):
        raise ValueError("the dynamics did not differentiate to an (n, n + m) Jacobian")
    return out.g[:, :n], out.g[:, n:]


def model_jacobian(system, x: TM, u: TM) -> tuple[Interval, Interval]:
    """Interval matrices ``[D_x f]`` (n, n) and ``[D_u f]`` (n, m) containing the Jacobians at every
    ``(x(z) + r, u(z) + r')`` over the models' domain and remainders: the Jacobian evaluated in
    Taylor-model arithmetic on the models (forward-mode, each entry a model), then bounded.

    Where ``x`` and ``u`` are correlated through the domain (a state model and its control), this is
    far tighter than :func:`interval_jacobian` on the box of their ranges: Double Pendulum's
    ``d f_4 / d x_1`` over a cell's first sub-step spans +-3.5 on its states, +-9.2 on their box."""
    n, m = x.shape[0], u.shape[0]
    p = n + m
    eye = np.eye(p)
    sp = x.space
    gx, gu = sp.zero((n, p)), sp.zero((m, p))
    gx.c[..., 0], gu.c[..., 0] = eye[:n], eye[n:]
    out = system.dynamics(_Dual(x, gx), _Dual(u, gu), DUAL_OPS)
    if not isinstance(out, _Dual) or out.g.shape != (n, p):
        raise ValueError("the dynamics did not differentiate to an (n, n + m) Jacobian")
    J = out.g.range()
    return J[:, :n], J[:, n:]


def _exp_abs(P: Array, N: int) -> Array:
    """An entrywise upper bound of ``e^P`` for a nonnegative matrix ``P`` (series to ``N`` terms, tail bounded)."""
    norm = np.abs(P).sum(axis=1).max()
    term = np.eye(len(P))
    acc = term.copy()
    for j in range(1, N + 1):
        term = term @ P / j
        acc = acc + term
    gam = 4 * (N + 2) * (len(P) + 2) * EPS
    tail = norm ** (N + 1) / factorial(N + 1) / (1.0 - norm / (N + 2))
    return acc * (1 + gam) + tail


class Sensitivity:
    """``Phi(h) in E +- Er`` and, for a matrix of symbol columns ``Z`` (its ``z0 = Z e``), the
    bound ``D`` of ``|Phi(tau) Z e|`` over ``tau in [0, h]`` (module docstring)."""

    __slots__ = ("E", "Er", "D")

    def __init__(self, E: Array, Er: Array, D: Array):
        self.E, self.Er, self.D = E, Er, D


def flow_sensitivity(Ax: Interval, Bu: Interval, h: float, Z: Array) -> Sensitivity | None:
    """The sensitivity of the sub-step's flow for Jacobians in ``[Ax]`` (n, n), ``[Bu]`` (n, m), of length ``h``.

    ``Z`` (n + m, s): the perturbation of the start (first n rows) and of the control
    (last m rows) as columns over the symbols.  Returns None when ``|A~| h`` is too large
    for the series (the caller boxes the symbols instead).
    """
    n, m = Bu.shape
    p = n + m
    lo = np.zeros((p, p))
    hi = np.zeros((p, p))
    lo[:n, :n], hi[:n, :n] = Ax.lo, Ax.hi
    lo[:n, n:], hi[:n, n:] = Bu.lo, Bu.hi
    if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi))):
        return None
    Am = 0.5 * (lo + hi)
    Ar = np.maximum(hi - Am, Am - lo) * (1 + 4 * EPS)
    Aabs = np.abs(Am) + Ar
    norm = float(np.abs(Aabs).sum(axis=1).max() * h)
    if not np.isfinite(norm) or norm > 30.0:
        return None
    N = int(max(12, np.ceil(3 * norm) + 12))
    # e^{Am h}: the float series, its rounding and its tail
    Mh = Am * h
    term = np.eye(p)
    E = term.copy()
    cols = [Z.copy()]  # Am^j Z / j! (times tau^j later)
    for j in range(1, N + 1):
        term = term @ Mh / j
        E = E + term
        cols.append(Am @ cols[-1] / j)
    norm_m = float(np.abs(Mh).sum(axis=1).max())
    tail = norm_m ** (N + 1) / factorial(N + 1) / (1.0 - norm_m / (N + 2))
    expabs_m = _exp_abs(np.abs(Am) * h, N)
    gam = 4 * (N + 2) * (p + 2) * EPS
    varying = h * (expabs_m @ Ar @ _exp_abs(Aabs * h, N)) * (1 + gam)  # nonnegative products, rounded up
    Er = (gam * expabs_m + tail + varying) * (1 + 4 * EPS)
    # |Phi(tau) Z| over tau in [0, h]: interval evaluation of the polynomial in tau per entry
    plo = cols[0].copy()
    phi = cols[0].copy()
    for j in range(1, N + 1):
        c = cols[j] * h**j
        plo = plo + np.minimum(c, 0.0)
        phi = phi + np.maximum(c, 0.0)
    mag = np.maximum(np.abs(plo), np.abs(phi)).sum(axis=1)
    s = Z.shape[1]
    absZ = np.abs(Z).sum(axis=1) * (1 + (s + 3) * EPS)
    # the rounding of the products Am^j Z / j! and of their sums (relative to the sums of
    # magnitudes, at most e^{|Am| h} |Z| 1: gam covers both), the series' tail, the time
    # variation of A~; the nonnegative sums rounded up
    extra = (gam * (expabs_m @ absZ) + tail * absZ.sum() + varying @ absZ) * (1 + 2 * (p + 3) * EPS)
    D = (mag * (1 + (s + N + 4) * EPS) + extra)[:n] * (1 + 4 * EPS)
    return Sensitivity(E, Er, D)
