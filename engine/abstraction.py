"""Network abstractions: a controller's output as a Taylor model of the state's.

A network abstraction is an object with one method,
``abstract(controller, x: TM) -> TM``: given the state's Taylor model ``x(xi)``
(shape (n,)) it returns a model ``u(xi)`` (shape (m,)) with
``controller(x) in u(xi)`` for every point of the model's domain and every
member of ``x``'s remainder.  The Taylor verifier
(:mod:`engine.reach.taylor`) only calls that method, so a new abstraction needs
no change there.

:class:`LayerwiseAbstraction` (the default for networks) pushes ``x`` through the
network layer by layer, as POLAR does:

* an affine layer ``W z + b`` is exact Taylor-model arithmetic (the rounding of
  every coefficient goes into the remainder);
* an activation ``sigma`` on a neuron whose input model ``y`` ranges over
  ``[l, u]`` is replaced by a univariate polynomial ``p`` in ``s = (y - c) / r``
  (``c, r`` the range's centre and radius) with a remainder ``[e_lo, e_hi]``, such
  that ``sigma(y) - p(s) in [e_lo, e_hi]`` for all ``y in [l, u]``; the neuron's
  output model is ``p(s(xi)) + [e_lo, e_hi]`` (Horner in Taylor-model arithmetic,
  its truncation going soundly into the remainder).

Polynomials for smooth activations (tanh, sigmoid): three candidates of degree
``d``, and per neuron the one with the narrowest remainder: the Bernstein
polynomial of ``sigma`` on ``[l, u]``, the Taylor polynomial about ``c`` and the
interpolant at the Chebyshev nodes (near-minimax).  Their remainders all come from
one rigorous 1-D bound: with ``e = sigma - p`` sampled on ``G`` points of spacing
``delta``, on every cell between two samples ``e`` differs from the chord through
its end values by at most ``sup |e''| delta^2 / 8``, so

    e in [min_g e_g - E2 delta^2 / 8,  max_g e_g + E2 delta^2 / 8],
    E2 = sup |sigma''| + r^-2 sum_k k (k - 1) |a_k|

(``|s| <= 1``; ``sup |tanh''| = 4 / (3 sqrt 3)``, ``sup |sigmoid''| = 1 / (6 sqrt 3)``),
widened by a few ulps of the floating-point evaluations.

ReLU: exact when ``[l, u]`` has one sign (the identity or zero).  Otherwise the
degree-``d`` Bernstein polynomial ``BP`` of ReLU on ``[l, u]``: ReLU is convex and
nondecreasing, so ``BP >= ReLU`` and ``BP`` is nondecreasing; ``BP - ReLU`` is
``BP <= BP(0)`` on ``[l, 0]`` and the convex ``BP(y) - y`` on ``[0, u]``, whose
end values are ``BP(0)`` and ``0`` (Bernstein interpolates the end points).  Hence
``ReLU in BP - BP(0) / 2 + [-BP(0) / 2, BP(0) / 2]``, the tight form.

Symbolic remainders (``LayerwiseAbstraction(symbolic=True)``, the default): instead of one
interval per neuron, a layer's value is ``z(xi, e) = p(xi) + L e + rho`` with
independent symbols ``e_j in [-1, 1]`` (one per remainder that was made a symbol),
a matrix ``L`` and a small interval ``rho`` (rounding).  The state's remainder and,
after each activation, every neuron's remainder interval ``[m - w, m + w]`` become
symbols (``m`` into the constant term, a new column ``w`` of ``L``).

* An affine layer is exact on the symbols: ``W z + b = (W p + b) + (W L) e + W rho``.
  Boxed remainders would give ``|W| |L| 1`` per neuron at once; the symbols keep the
  signs, so that ``W3 diag(g2) W2 L1`` cancels where ``|W3| diag(|g2|) |W2| |L1|`` adds.
* An activation needs the range of its input: ``[l, u] = range(p) + [-|L| 1, |L| 1] +
  rho`` (the same range as boxed remainders give, so the same polynomial ``q`` and
  error ``[e_lo, e_hi]``).  With ``S = L e + rho`` and ``s(y) = (y - c) / r``, the mean
  value theorem gives ``q(s(p + S)) = q(s(p)) + q'(zeta) S / r`` for some ``zeta``
  between ``s(p)`` and ``s(p + S)``, both in ``D = hull(s(range p), s([l, u]))``.
  With ``g = q'(D) / r`` (interval Horner) ``= gm + [-gd, gd]``:

      sigma(p + S) in q(s(p)) + gm L e + (gm rho + [-gd, gd] |S|max + [e_lo, e_hi]),

  ``q(s(p))`` in Taylor-model arithmetic on the polynomial alone (its truncation
  into the interval).  The symbols pass through scaled by ``gm``; only the spread
  ``gd`` of the slope is boxed.  Where the boxed form (Horner on ``p + [S]``, whose
  polynomial is the same ``q(s(p))``) has a remainder no wider than this one's
  interval part alone, the neuron takes it (its symbols are dropped into the
  interval).  A comparison with the symbolic form's whole width would box too often:
  the symbols pay off downstream, where they cancel.  A mixed-sign ReLU has a third
  form, linear: ``relu(y) - lam y in [0, max(-lam l, (1 - lam) u)]`` for any ``lam in
  [0, 1]`` (``relu - lam y`` is ``-lam y`` on ``[l, 0]`` and ``(1 - lam) y`` on ``[0, u]``),
  with the chord's ``lam = u / (u - l)``; it passes the symbols scaled by ``lam`` and
  boxes no slope spread, and is taken where its interval part is the narrower.

Saturation (both forms): tanh and sigmoid are increasing, so ``sigma(y) in [sigma(l),
sigma(u)]``; a neuron whose remainder (interval and symbols) alone is at least that
wide (a low-degree polynomial on a wide, saturated range, whose error swamps it)
becomes that constant interval instead.  Where the remainder is narrower the
polynomial is kept: it carries the dependence on the state that a constant loses.  A one-signed ReLU passes ``L`` (on) or zeroes it (off).
* At the network's output the symbols are boxed: ``u = p + (rho + [-|L| 1, |L| 1])``.

Every bound is rounded outward (``gamma`` terms of the sums).  Boxed remainders
are what ``symbolic=False`` does: ``q`` evaluated by Horner on the whole model
``p + [l', u']``.

:class:`BernsteinAbstraction` is the global one of :mod:`engine.bernstein` (one
Bernstein polynomial of the whole controller over the box around the set, with a
sampled error bound): exponential in the state dimension, kept selectable.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from math import factorial

import numpy as np
from numpy.typing import NDArray

from .arith.interval import Interval
from .cancel import checkpoint
from .arith.taylor import TM, _derivative_polys
from .bernstein import _bernstein_to_centered

Array = NDArray[np.float64]
EPS = np.finfo(float).eps

__all__ = [
    "NetworkAbstraction",
    "LayerwiseAbstraction",
    "BernsteinAbstraction",
    "activation_polynomial",
]

# sup |sigma'''| over the reals, rounded up
_THIRD_DERIVATIVE = {"tanh": 2.0000001, "sigmoid": 0.12500001}


class NetworkAbstraction:
    """Protocol: ``abstract(controller, x) -> TM`` encloses ``controller(x)`` (see the module docstring).

    The two built in (:class:`LayerwiseAbstraction`, :class:`BernsteinAbstraction`) are frozen
    option objects, validated on construction, each with only the settings it uses (a setting
    that does not apply cannot be written), and a polynomial ``degree`` that :meth:`with_degree`
    changes (what a viewer's degree control does)."""

    def abstract(self, controller, x: TM) -> TM:  # pragma: no cover - interface
        raise NotImplementedError

    def with_degree(self, degree):
        """The same abstraction with polynomial degree ``degree`` (validated like the constructor's)."""
        return replace(self, degree=degree)


def _count(owner: str, name: str, value, least: int) -> None:
    """Refuse ``value`` unless it is an integer ``>= least`` (``True`` is no count)."""
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < least:
        raise ValueError(f"{owner}: {name} must be an integer >= {least}, not {value!r}")


def _flag(owner: str, name: str, value) -> None:
    if not isinstance(value, (bool, np.bool_)):
        raise ValueError(f"{owner}: {name} must be True or False, not {value!r}")


def _sigmoid(z: Array) -> Array:
    e = np.exp(-np.abs(z))
    return np.where(z >= 0, 1.0 / (1.0 + e), e / (1.0 + e))


_SMOOTH = {"tanh": np.tanh, "sigmoid": _sigmoid}


def _polyval(a: Array, s: Array) -> Array:
    """``sum_k a[..., k] s^k`` for coefficient rows ``a`` (W, d+1) at points ``s`` (W, G)."""
    acc = np.repeat(a[:, -1:], s.shape[1], axis=1)
    for k in range(a.shape[1] - 2, -1, -1):
        acc = acc * s + a[:, k : k + 1]
    return acc


def _sampled_bound(f, kind: str, a: Array, c: Array, r: Array, grid: int) -> tuple[Array, Array]:
    """Rigorous ``[e_lo, e_hi]`` of ``e(y) = f(y) - p((y - c) / r)`` on ``[c - r, c + r]`` (module docstring).

    On the cell ``[y_g, y_{g+1}]`` (length ``<= delta``) ``e`` lies within
    ``E2_g delta^2 / 8`` of its chord, with ``E2_g = max(|e''(y_g)|, |e''(y_{g+1})|) +
    (sup |f'''| + sup |p'''|) delta`` bounding ``|e''|`` on the cell (mean value theorem
    on ``e''``).  ``sup |tanh'''| = 2``, ``sup |sigmoid'''| = 1/8``; ``|p'''| <= r^-3 sum
    k (k-1) (k-2) |a_k|`` for ``|s| <= 1``.
    """
    d = a.shape[1] - 1
    t = np.linspace(-1.0, 1.0, grid)
    y = c[:, None] + r[:, None] * t[None, :]
    y[:, 0], y[:, -1] = c - r, c + r
    inv = 1.0 / r
    s = (y - c[:, None]) * inv[:, None]
    fy = f(y)
    e = fy - _polyval(a, s)
    k = np.arange(d + 1)
    # e'' at the samples: f'' = P_2(f), p'' = r^-2 sum k (k-1) a_k s^(k-2)
    f2 = np.polyval(_derivative_polys(kind, 2)[2], fy)
    a2 = (a * (k * (k - 1))[None, :])[:, 2:] if d >= 2 else np.zeros((len(a), 1))
    p2 = _polyval(a2, s) * (inv**2)[:, None]
    e2 = np.abs(f2 - p2) * (1 + 1e-6) + 16 * EPS * (np.abs(f2) + np.abs(p2))
    p3 = (np.abs(a) * (k * (k - 1) * (k - 2))[None, :]).sum(axis=1) * inv**3 * 1.01
    delta = np.diff(y, axis=1).max(axis=1) * (1 + 1e-9)  # the float samples' largest gap
    cell_e2 = np.maximum(e2[:, :-1], e2[:, 1:]) + ((_THIRD_DERIVATIVE[kind] + p3) * delta)[:, None]
    curv = cell_e2 * (delta**2 / 8.0)[:, None]
    lo_cell = np.minimum(e[:, :-1], e[:, 1:]) - curv
    hi_cell = np.maximum(e[:, :-1], e[:, 1:]) + curv
    # evaluation error: f a few ulps, Horner (d + 2) ulps of sum |a_k|, the rounding of s times |p'|
    absa = np.abs(a).sum(axis=1)
    slack = 8 * EPS * (1 + np.abs(fy).max(axis=1)) + (2 * d + 6) * EPS * absa + 4 * EPS * (np.abs(a) * k[None, :]).sum(axis=1)
    return lo_cell.min(axis=1) - slack, hi_cell.max(axis=1) + slack


def activation_polynomial(kind: str, lo: Array, hi: Array, degree: int, grid: int = 257):
    """Per neuron: ``(a, c, r, e_lo, e_hi)`` with ``sigma(y) - sum_k a_k ((y - c) / r)^k in [e_lo, e_hi]`` on ``[lo, hi]``.

    ``a`` has shape (W, degree + 1); the candidate with the narrowest remainder
    is chosen per neuron (module docstring).  ``kind``: ``tanh``, ``sigmoid`` or
    ``relu`` (mixed-sign ranges only: the tight Bernstein form).
    """
    lo = np.asarray(lo, dtype=float)
    hi = np.asarray(hi, dtype=float)
    c = 0.5 * (lo + hi)
    r = np.maximum(0.5 * (hi - lo), 1e-12 * (1.0 + np.abs(c)))
    # [c - r, c + r] covers [lo, hi] even after rounding the end points
    r = np.maximum(r, np.maximum(hi - c, c - lo)) * (1 + 4 * EPS) + 4 * EPS * np.abs(c)
    d = int(degree)
    T = _bernstein_to_centered(d)
    nodes = c[:, None] + r[:, None] * (np.arange(d + 1) / d * 2.0 - 1.0)[None, :]
    if kind == "relu":
        bern = np.maximum(nodes, 0.0)
        a = bern @ T  # BP in s
        s0 = -c / r  # the kink's s
        bp0 = np.maximum(_polyval(a, s0[:, None])[:, 0], 0.0)
        half = 0.5 * bp0
        a[:, 0] -= half
        # rounding: of the nodes, of the basis change, of evaluating BP(0), of the shift
        slack = 16 * (d + 2) * EPS * (bern.sum(axis=1) + np.abs(a).sum(axis=1) + np.abs(c) + r)
        return a, c, r, -half - slack, half + slack
    f = _SMOOTH[kind]
    cands = []
    # Bernstein on [c - r, c + r]
    cands.append(f(nodes) @ T)
    # Taylor about c: a_k = f^(k)(c) r^k / k!
    polys = _derivative_polys(kind, d)
    fc = f(c)
    cands.append(np.stack([np.polyval(polys[k], fc) * r**k / factorial(k) for k in range(d + 1)], axis=1))
    # interpolation at the Chebyshev nodes
    cheb = np.cos((2 * np.arange(d + 1) + 1) * np.pi / (2 * (d + 1)))
    V = np.vander(cheb, d + 1, increasing=True)
    vals = f(c[:, None] + r[:, None] * cheb[None, :])
    cands.append(np.linalg.solve(V, vals.T).T)
    best = None
    for a in cands:
        elo, ehi = _sampled_bound(f, kind, a, c, r, grid)
        if best is None:
            best = [a, elo, ehi]
            continue
        better = (ehi - elo) < (best[2] - best[1])
        best[0] = np.where(better[:, None], a, best[0])
        best[1] = np.where(better, elo, best[1])
        best[2] = np.where(better, ehi, best[2])
    a, elo, ehi = best
    return a, c, r, elo, ehi


def _affine_tm(W: Array, b: Array, z: TM) -> TM:
    """``W z + b`` for a TM vector ``z`` (exact up to rounding, which goes into the remainder)."""
    n_in = W.shape[1]
    absW = np.abs(W)
    c = W @ z.c
    c[:, 0] += b
    rm = z.rem.mid
    rr = np.maximum(z.rem.hi - rm, rm - z.rem.lo)
    cm = W @ rm
    cr = absW @ rr
    g = (n_in + 3) * EPS * 1.01
    err = g * (absW @ np.abs(z.c)).sum(axis=-1) + 2 * EPS * np.abs(c[:, 0])  # coefficient rounding, |monomial| <= 1
    err = err + g * (absW @ np.abs(rm) + cr) + EPS * np.abs(cm)
    return TM(z.space, c, Interval._raw(cm - cr - err, cm + cr + err))


def _constant_rows(c: Array, rlo: Array, rhi: Array, rows: Array, lo: Array, hi: Array) -> None:
    """Make ``rows`` of a model (coefficients ``c``, remainder ``rlo, rhi``) the constants ``[lo, hi]``."""
    if rows.size == 0:
        return
    mid = 0.5 * (lo + hi)
    c[rows] = 0.0
    c[rows, 0] = mid
    rlo[rows] = (lo - mid) - 2 * EPS * np.abs(mid)
    rhi[rows] = (hi - mid) + 2 * EPS * np.abs(mid)


def _select(z: TM, idx: Array) -> TM:
    return TM(z.space, z.c[idx], Interval._raw(z.rem.lo[idx], z.rem.hi[idx]))


def _gamma(k: int) -> float:
    """Relative error bound of a sum of ``k`` products in floating point (with margin)."""
    return (k + 3) * EPS * 1.01


# ``t + L e`` with symbols ``e in [-1, 1]^s``: the forms the layer-wise abstraction and the
# Taylor verifier's symbolic flow (engine.reach.taylor) both carry.


def symbol_spread(L: Array) -> Array:
    """``|L| 1`` rounded up: per row, an upper bound of ``|L e|`` over ``e in [-1, 1]^s``."""
    return np.abs(L).sum(axis=1) * (1 + _gamma(L.shape[1]))


def box_symbols(t: TM, L: Array) -> TM:
    """``t + L e`` as one model: the symbols boxed into the remainder."""
    w = symbol_spread(L)
    return TM(t.space, t.c, t.rem + Interval._raw(-w, w))


def to_symbols(t: TM, L: Array) -> tuple[TM, Array]:
    """``t``'s remainder ``[m - w, m + w]`` becomes ``m`` in the constant and new symbols ``w e``
    (columns appended to ``L``, one per row with ``w > 0``); what is left is the rounding of
    ``m`` and of the sum."""
    mid, rad = t.rem.mid, t.rem.rad
    c = t.c.copy()
    c[:, 0] = c[:, 0] + mid
    err = 2 * EPS * (np.abs(c[:, 0]) + np.abs(mid))
    keep = np.flatnonzero(rad > 0)
    new = np.zeros((len(rad), keep.size))
    new[keep, np.arange(keep.size)] = rad[keep]
    return TM(t.space, c, Interval._raw(-err, err)), np.hstack([L, new])


class _Symbolic:
    """``tm + L e`` with symbols ``e in [-1, 1]^s`` (shape of ``tm``: (W,), ``L``: (W, s))."""

    __slots__ = ("tm", "L")

    def __init__(self, tm: TM, L: Array):
        self.tm, self.L = tm, L

    @staticmethod
    def of(x: TM) -> "_Symbolic":
        """The state: its remainder ``[lo, hi]`` becomes ``mid + rad e`` (one symbol a component)."""
        return _Symbolic(*to_symbols(x, np.zeros((x.shape[0], 0))))

    def spread(self) -> Array:
        """Upper bound of ``|L e|`` per row (``|L| 1`` rounded up)."""
        return symbol_spread(self.L)

    def boxed(self) -> TM:
        return box_symbols(self.tm, self.L)

    def affine(self, W: Array, b: Array) -> "_Symbolic":
        y = _affine_tm(W, b, self.tm)
        if self.L.shape[1] == 0:
            return _Symbolic(y, np.zeros((W.shape[0], 0)))
        L = W @ self.L
        # rounding of W L: gamma (|W| |L|) summed over the symbols (|e_j| <= 1) = gamma |W| (|L| 1)
        err = _gamma(W.shape[1]) * (np.abs(W) @ np.abs(self.L).sum(axis=1)) * (1 + _gamma(self.L.shape[1]))
        return _Symbolic(TM(y.space, y.c, y.rem + Interval._raw(-err, err)), L)

    def add_symbols(self) -> "_Symbolic":
        """Every row's interval remainder ``[m - w, m + w]`` becomes ``m`` in the constant and a new symbol ``w e``."""
        return _Symbolic(*to_symbols(self.tm, self.L))


def _saturate(act: str, lo: Array, hi: Array) -> tuple[Array, Array]:
    """``[sigma(lo), sigma(hi)]``, rounded outward: the range of a monotone activation on ``[lo, hi]``.

    A neuron whose remainder alone is wider than this (a saturated tanh or sigmoid on a
    wide input range, where a low-degree polynomial overshoots) is replaced by the
    constant model ``mid + [-half, half]`` of this interval."""
    f = _SMOOTH[act]
    flo, fhi = f(lo), f(hi)
    pad = 4 * EPS * (np.abs(flo) + np.abs(fhi)) + 1e-300
    return flo - pad, fhi + pad


def _horner(a: Array, s: TM) -> TM:
    """``sum_k a[:, k] s^k`` in Taylor-model arithmetic (one row of ``a`` per component of ``s``)."""
    d = a.shape[1] - 1
    acc = s.space.constant(a[:, d])
    for k in range(d - 1, -1, -1):
        acc = acc * s + a[:, k]
    return acc


def _interval_horner(a: Array, s: Interval) -> Interval:
    """``sum_k a[:, k] s^k`` on intervals ``s`` (one per row), outward rounded."""
    acc = Interval(a[:, -1].copy())
    for k in range(a.shape[1] - 2, -1, -1):
        acc = acc * s + a[:, k]
    return acc


def _passed_neurons(act: str, y: TM, lo: Array, hi: Array, c_out: Array, rlo: Array, rhi: Array) -> tuple[Array, Array]:
    """``(passed, todo)`` for an activation of ``y`` on input ranges ``[lo, hi]``.

    ReLU passes a neuron whose range is ``>= 0`` unchanged (its coefficients and remainder
    are copied into ``c_out``, ``rlo``, ``rhi``) and is identically 0 where ``hi <= 0``
    (the outputs stay 0); ``todo`` are the mixed-sign neurons, left to its polynomial.
    Other activations pass none: every neuron is to do.
    """
    if act != "relu":
        return np.zeros(len(lo), dtype=bool), np.arange(len(lo))
    on = lo >= 0
    c_out[on] = y.c[on]
    rlo[on], rhi[on] = y.rem.lo[on], y.rem.hi[on]
    return on, np.flatnonzero((lo < 0) & (hi > 0))


@dataclass(frozen=True)
class LayerwiseAbstraction(NetworkAbstraction):
    """Layer-by-layer Taylor-model abstraction (module docstring).

    degree: degree of each activation's polynomial (capped at the model's order).
    grid: samples of the 1-D error bound.
    symbolic: carry the remainders as symbols through the layers (module docstring),
        boxed only at the output; ``False``: one interval per neuron, boxed at once.
    saturate: a tanh or sigmoid neuron whose remainder alone spans its exact range
        ``[sigma(l), sigma(u)]`` becomes that interval (module docstring).
    """

    degree: int = 3
    grid: int = 257
    symbolic: bool = True
    saturate: bool = True

    def __post_init__(self):
        _count("LayerwiseAbstraction", "degree (each activation's polynomial)", self.degree, 1)
        _count("LayerwiseAbstraction", "grid (samples of the error bound)", self.grid, 3)
        _flag("LayerwiseAbstraction", "symbolic", self.symbolic)
        _flag("LayerwiseAbstraction", "saturate", self.saturate)

    def activation(self, act: str, y: TM) -> TM:
        """``act(y)`` for a TM vector ``y`` (one neuron per entry)."""
        if act == "linear":
            return y
        sp = y.space
        rng = y.range()
        lo, hi = rng.lo, rng.hi
        W = y.shape[0]
        c_out = np.zeros((W, sp.M))
        rlo, rhi = np.zeros(W), np.zeros(W)
        _, todo = _passed_neurons(act, y, lo, hi, c_out, rlo, rhi)
        if todo.size:
            d = max(1, min(self.degree, sp.order))
            a, c, r, elo, ehi = activation_polynomial(act, lo[todo], hi[todo], d, self.grid)
            ys = _select(y, todo)
            acc = _horner(a, (ys - c) * (1.0 / r))
            c_out[todo] = acc.c
            rem = acc.rem + Interval._raw(elo, ehi)
            rlo[todo], rhi[todo] = rem.lo, rem.hi
            if self.saturate and act in _SMOOTH:
                slo, shi = _saturate(act, lo[todo], hi[todo])
                wide = todo[rem.width >= (shi - slo)]
                _constant_rows(c_out, rlo, rhi, wide, *_saturate(act, lo[wide], hi[wide]))
        return TM(sp, c_out, Interval._raw(rlo, rhi))

    def activation_symbolic(self, act: str, z: _Symbolic, symbols: bool = True) -> _Symbolic:
        """``act(z)`` for ``z = p + L e + rho`` (module docstring, symbolic remainders); the
        result's remainders are made symbols (``symbols``), or kept as the interval ``rho``."""
        if act == "linear":
            return z
        y = z.tm
        sp = y.space
        spread = z.spread()
        rng = y.range() + Interval._raw(-spread, spread)
        lo, hi = rng.lo, rng.hi
        W = y.shape[0]
        c_out = np.zeros((W, sp.M))
        L_out = np.zeros_like(z.L)
        rlo, rhi = np.zeros(W), np.zeros(W)
        on, todo = _passed_neurons(act, y, lo, hi, c_out, rlo, rhi)
        L_out[on] = z.L[on]
        if todo.size:
            d = max(1, min(self.degree, sp.order))
            a, c, r, elo, ehi = activation_polynomial(act, lo[todo], hi[todo], d, self.grid)
            ys = _select(y, todo)
            P = TM(sp, ys.c, Interval(np.zeros(todo.size)))  # the polynomial alone
            acc = _horner(a, (P - c) * (1.0 / r))
            # slope of q over D = hull(s(range p), s([l, u])), divided by r
            inv = Interval(r).reciprocal()
            D = ((P.poly_range() - c) * inv).hull((rng[todo] - c) * inv)
            dq = Interval(a[:, d]) * float(d)  # q'(s) = sum_k k a_k s^(k-1)
            for k in range(d - 1, 0, -1):
                dq = dq * D + Interval(a[:, k]) * float(k)
            g = dq * inv
            gm = g.mid
            gd = np.maximum(g.hi - gm, gm - g.lo) * (1 + 4 * EPS)
            rho = ys.rem
            mag_s = (rho.mag + spread[todo]) * (1 + 4 * EPS)
            L_todo = z.L[todo] * gm[:, None]
            round_l = 2 * EPS * np.abs(L_todo).sum(axis=1)
            wobble = gd * mag_s * (1 + 4 * EPS) + round_l
            rem = acc.rem + rho * gm + Interval._raw(elo - wobble, ehi + wobble)
            # per neuron, the boxed form where it is narrower (a slope that varies much over a
            # wide range): Horner on p + [S] has the same polynomial, only its remainder differs
            accb = _horner(a, (TM(sp, ys.c, rho + Interval._raw(-spread[todo], spread[todo])) - c) * (1.0 / r))
            remb = accb.rem + Interval._raw(elo, ehi)
            boxed = remb.width <= rem.width
            L_todo[boxed] = 0.0
            rem = Interval._raw(np.where(boxed, remb.lo, rem.lo), np.where(boxed, remb.hi, rem.hi))
            poly_c = acc.c
            if act == "relu":
                # the linear relaxation relu(y) - lam y in [0, max(-lam l, (1 - lam) u)] on [l, u]
                # (any lam in [0, 1]; the chord's lam = u / (u - l)): the symbols pass scaled by
                # lam with nothing boxed; taken where its interval part is the narrower
                lt, ut = lo[todo], hi[todo]
                lam = np.clip(ut / (ut - lt), 0.0, 1.0)
                top = np.maximum(-lam * lt, (1.0 - lam) * ut) * (1 + 4 * EPS)
                ch = P * lam
                L_ch = z.L[todo] * lam[:, None]
                err = 2 * EPS * np.abs(L_ch).sum(axis=1)
                rem_ch = ch.rem + rho * lam + Interval._raw(-err, top + err)
                chord = rem_ch.width <= rem.width
                poly_c = np.where(chord[:, None], ch.c, acc.c)
                L_todo = np.where(chord[:, None], L_ch, L_todo)
                rem = Interval._raw(np.where(chord, rem_ch.lo, rem.lo), np.where(chord, rem_ch.hi, rem.hi))
            c_out[todo], L_out[todo] = poly_c, L_todo
            rlo[todo], rhi[todo] = rem.lo, rem.hi
            if self.saturate and act in _SMOOTH:
                slo, shi = _saturate(act, lo[todo], hi[todo])
                wide = todo[rem.width + 2.0 * np.abs(L_todo).sum(axis=1) >= (shi - slo)]
                _constant_rows(c_out, rlo, rhi, wide, *_saturate(act, lo[wide], hi[wide]))
                L_out[wide] = 0.0
        out = _Symbolic(TM(sp, c_out, Interval._raw(rlo, rhi)), L_out)
        return out.add_symbols() if symbols else out

    def abstract_symbolic(self, controller, x: TM, L: Array | None = None) -> _Symbolic:
        """The network's output as ``p + L e + rho`` before the symbols are boxed (symbolic remainders).

        The last activation's remainders stay intervals: only affine layers follow, which map
        an interval ``rho`` to ``|W| rad`` whether it is boxed or made symbols, so symbols there
        would cost a ``W x W`` matrix (500 x 500 on a 4-500-2 network) for nothing.

        ``L`` (n, s): the state is ``x + L e`` with the caller's symbols ``e`` (the symbolic flow
        of :mod:`engine.reach.taylor`); they are the output's first ``s`` symbol columns,
        followed by those of ``x``'s remainder and of the activations."""
        z = _Symbolic.of(x)
        if L is not None:
            z = _Symbolic(z.tm, np.hstack([np.asarray(L, dtype=float), z.L]))
        acts = [act for _, _, act in controller.layers]
        last = max((i for i, a in enumerate(acts) if a != "linear"), default=-1)
        for i, (W, b, act) in enumerate(controller.layers):
            checkpoint("layer", i + 1, len(acts))  # a wide network's layer can take long: say so
            z = self.activation_symbolic(act, z.affine(W, b), symbols=i != last)
        return z

    def abstract_with_symbols(self, controller, x: TM, L: Array) -> tuple[TM, Array]:
        """``(u, Lu)`` with ``controller(x(xi) + r + L e) in u(xi) + Lu e`` for every ``xi``, every ``r``
        in ``x``'s remainder and every ``e in [-1, 1]^s`` (``L``: (n, s)): the caller's symbols pass
        through the layers (module docstring), the others are boxed into ``u``'s remainder.
        Without symbolic remainders (or not a network) ``L e`` is boxed into ``x`` first and ``Lu = 0``."""
        L = np.asarray(L, dtype=float)
        s = L.shape[1]
        if not self.symbolic or getattr(controller, "layers", None) is None:
            u = self.abstract(controller, box_symbols(x, L))
            return u, np.zeros((u.shape[0], s))
        z = self.abstract_symbolic(controller, x, L)
        w = np.abs(z.L[:, s:]).sum(axis=1) * (1 + _gamma(z.L.shape[1])) if z.L.shape[1] > s else np.zeros(z.L.shape[0])
        return TM(z.tm.space, z.tm.c, z.tm.rem + Interval._raw(-w, w)), z.L[:, :s].copy()

    def abstract(self, controller, x: TM) -> TM:
        layers = getattr(controller, "layers", None)
        if layers is None:  # not a network: the global abstraction
            return BernsteinAbstraction().abstract(controller, x)
        if self.symbolic:
            return self.abstract_symbolic(controller, x).boxed()
        z = x
        for i, (W, b, act) in enumerate(layers):
            checkpoint("layer", i + 1, len(layers))
            z = self.activation(act, _affine_tm(W, b, z))
        return z


@dataclass(frozen=True)
class BernsteinAbstraction(NetworkAbstraction):
    """The global Bernstein abstraction on the box enclosing ``x`` (:mod:`engine.bernstein`).

    degree: the polynomial's degree per state, one for all or a tuple of one per state.
    grid: grid points per axis of the sampled error bound.
    """

    degree: int | tuple[int, ...] = 2
    grid: int = 32

    def __post_init__(self):
        if isinstance(self.degree, (tuple, list)):
            for d in self.degree:
                _count("BernsteinAbstraction", "each degree", d, 1)
            object.__setattr__(self, "degree", tuple(int(d) for d in self.degree))
        else:
            _count("BernsteinAbstraction", "degree", self.degree, 1)
            object.__setattr__(self, "degree", int(self.degree))  # bernstein_approx tells one degree by isinstance(int)
        _count("BernsteinAbstraction", "grid (points per axis of the sampled error)", self.grid, 2)

    def abstract(self, controller, x: TM) -> TM:
        from .bernstein import bernstein_approx

        box = x.range()
        approx = bernstein_approx(controller, box.lo, box.hi, self.degree, self.grid)
        u = approx.compose(x)
        return TM(u.space, u.c, u.rem + Interval(-approx.eps, approx.eps))

