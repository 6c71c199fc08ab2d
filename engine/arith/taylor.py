"""Taylor models: a polynomial over normalised variables plus an interval remainder.

A :class:`TM` encloses a function ``g`` on the domain ``D`` of a :class:`TMSpace`
(state variables ``xi_i in [-1, 1]``, optionally a time variable ``tau in [0, h]``
with ``h <= 1``):  ``g(z) in p(z) + I`` for every ``z in D``.

``p`` is dense over the monomials of total degree ``<= order``; coefficients live
in the last axis of ``c`` (shape ``(..., M)``), so one TM object holds a whole
vector of models (the state of a plant) and every operation broadcasts over the
leading axes.  Products of degree above ``order`` are bounded over ``D`` and moved
into the remainder; so is the floating-point error of every coefficient operation
(``gamma_n = n u`` bounds of recursive summation, with ``|monomial| <= 1`` on ``D``),
so that a proof is not broken by rounding.

Elementary functions use the Taylor expansion about the constant term with a
Lagrange remainder bounded by interval arithmetic.

Scaling with the dimension: the basis (``C(n_vars + order, order)`` monomials,
2,380 for 12 states and tau at order 4) and the kept pairs of a product are
enumerated directly, never from all ``(order + 1)^n_vars`` exponent vectors or the
``M x M`` pair table; in a space of more than ``_DENSE_PAIRS`` kept pairs a product
sums only the pairs of monomials present in each factor when fewer than half are (a
model after :meth:`TM.cutoff`, a plant whose equations touch few variables), in a
smaller one every pair (finding them costs more than it saves); :meth:`TM.cutoff`
moves negligible terms into the remainder (Flow*'s cutoff).

Remainders are computed when first read: ``+``, ``-``, ``*``, :meth:`TM.integrate`,
indexing and :meth:`TM.stack` compute the coefficients at once and leave the
remainder as a deferred computation (the same operations on the same operands, run
on the first read of ``rem`` and kept), so a model whose remainder is never read
(a Picard iterate, whose remainder is dropped) costs no remainder arithmetic.  These
remainder computations raise nothing; a chain of more than ``_MAX_DEFERRED``
deferred steps is evaluated at once (no deep recursion on the first read).
"""

from __future__ import annotations

import math
from functools import lru_cache

import numpy as np
from numpy.typing import NDArray

from .ops import MethodOps
from .interval import Interval, fadd, fmul, fscale

Array = NDArray[np.float64]
EPS = np.finfo(float).eps

__all__ = ["TMSpace", "TM", "TM_OPS", "space", "reexpand"]


class TMSpace:
    """Monomial basis of ``n_vars`` variables (``n_xi`` on [-1, 1], then ``tau`` on [0, h] if ``h``) up to ``order``."""

    def __init__(self, n_xi: int, order: int, h: float | None = None):
        if order < 1:
            raise ValueError("Taylor-model order must be >= 1")
        if h is not None and not 0 < h <= 1:
            raise ValueError("the time variable's range [0, h] needs 0 < h <= 1")
        self.n_xi, self.order, self.h = n_xi, order, h
        nv = n_xi + (1 if h is not None else 0)
        self.n_vars = nv
        exps = list(_exponents(nv, order))
        exps.sort(key=lambda e: (sum(e), tuple(-x for x in e)))
        self.exps = np.array(exps, dtype=int).reshape(-1, nv)
        self.M = len(exps)
        self.index = {tuple(e): k for k, e in enumerate(exps)}
        self.degree = self.exps.sum(axis=1)
        # Range of every monomial over the domain.
        lo = np.ones(self.M)
        hi = np.ones(self.M)
        for v in range(nv):
            e = self.exps[:, v]
            if h is not None and v == nv - 1:
                vlo, vhi = np.where(e > 0, 0.0, 1.0), np.where(e > 0, float(h) ** e, 1.0)
            else:
                vlo = np.where(e == 0, 1.0, np.where(e % 2 == 0, 0.0, -1.0))
                vhi = np.ones(self.M)
            cand = np.stack([lo * vlo, lo * vhi, hi * vlo, hi * vhi])
            lo, hi = cand.min(axis=0), cand.max(axis=0)
        self.mono_lo, self.mono_hi = lo, hi
        # Product tables: the kept pairs (deg i + deg j <= order) scatter into the basis, the
        # others are bounded by degree class (below).  The monomials are sorted by degree, so
        # the partners of a degree-d monomial are a prefix: those of degree <= order - d.  The
        # pairs are enumerated that way (never the M x M table: M = 8,568 at 12 states,
        # order 5 with tau, where only 169,911 pairs are kept).
        deg = self.degree
        self.deg_starts = np.concatenate([[0], np.flatnonzero(np.diff(deg)) + 1])
        upto = np.searchsorted(deg, np.arange(order + 1), side="right")  # monomials of degree <= d
        pI, pJ = [], []
        for d in range(order + 1):
            i = np.flatnonzero(deg == d)
            jm = upto[order - d]
            pI.append(np.repeat(i, jm))
            pJ.append(np.tile(np.arange(jm), i.size))
        self.pI, self.pJ = np.concatenate(pI), np.concatenate(pJ)
        self.has_truncation = bool(upto[order] * upto[order] > self.pI.size)
        mag = np.maximum(np.abs(self.mono_lo), np.abs(self.mono_hi))
        self.mono_mag = mag
        base = order + 2  # exponent vectors as integers in base order + 2 (sums stay <= order)
        weights = base ** np.arange(nv)[::-1]
        keys = self.exps @ weights
        order_keys = np.argsort(keys)
        self._keys, self._key_order, self._weights = keys[order_keys], order_keys, weights
        target = self.lookup((self.exps[self.pI] + self.exps[self.pJ]) @ weights)
        self.ptarget = target
        self.terms_per_coeff = int(np.bincount(target, minlength=self.M).max())
        # a product sums every kept pair (np.bincount, in pair order) unless the space is large
        # enough for the test of which pairs are present to pay
        self.dense_products = target.size <= _DENSE_PAIRS
        self._scatter_rows: dict[tuple[int, bool], Array] = {}
        # the rounding factors of a product's error bound (see TM.__mul__)
        self._k_sum = (self.terms_per_coeff + 2) * EPS
        self._k_trunc = 1 + 4 * (self.M + 2) * EPS
        self._k_poly = (self.M + 1) * EPS
        self._embed: dict[TMSpace, tuple[Array, Array]] = {}  # with_time / drop_time index maps, per space
        # truncated products by degree class:
        # sum_{deg i + deg j > order} |a_i| mag_i |b_j| mag_j = sum_{d + e > order} A_d B_e
        # with A_d the sum of |a_i| mag_i over the monomials of degree d
        dd = np.arange(order + 1)
        self.trunc_mask = (dd[:, None] + dd[None, :] > order).astype(float)
        # Linear monomials of each xi.
        self.linear = np.array([self.index[tuple(np.eye(nv, dtype=int)[v])] for v in range(n_xi)], dtype=int)
        if h is not None:
            t = nv - 1
            self.t_exp = self.exps[:, t]
            # integration in tau: monomial k -> k with t exponent + 1 (or truncated)
            up = self.exps.copy()
            up[:, t] += 1
            self.int_target = np.array([self.index.get(tuple(e), -1) for e in up], dtype=int)
            self.int_mag = float(h) ** up[:, t]  # |tau^(b+1)| <= h^(b+1)
            ok = self.int_target >= 0
            self._int_div = (self.t_exp + 1).astype(float)
            self._int_src, self._int_dst = np.flatnonzero(ok), self.int_target[ok]
            self._int_cut, self._int_cut_mag = np.flatnonzero(~ok), self.int_mag[~ok]
            # substitution tau = value -> the tau-free monomial
            base = self.exps.copy()
            base[:, t] = 0
            self.sub_target = np.array([self.index[tuple(e)] for e in base], dtype=int)

    def _embedding(self, other: "TMSpace") -> tuple[Array, Array]:
        """For a space ``other`` without tau (same xi, order <= this one's): the index here of each
        of its monomials (times tau^0), and the indices of the other monomials here."""
        got = self._embed.get(other)
        if got is None:
            idx = np.array([self.index[tuple(e) + (0,)] for e in other.exps], dtype=int)
            got = idx, np.setdiff1d(np.arange(self.M), idx)
            self._embed[other] = got
        return got

    def scatter(self, prod: Array, lead: tuple[int, ...], target: Array | None = None) -> Array:
        """Coefficients from terms (last axis) summed into the monomials ``target`` (default: the
        kept pairs' products into ``ptarget``), in the terms' order (np.bincount), shape ``lead + (M,)``."""
        M = self.M
        tgt = self.ptarget if target is None else target
        if not lead:
            return np.bincount(tgt, weights=prod, minlength=M)
        rows = prod.size // tgt.size
        key = (rows, target is None)
        idx = self._scatter_rows.get(key)
        if idx is None:
            idx = (np.arange(rows)[:, None] * M + tgt[None, :]).ravel()
            self._scatter_rows[key] = idx
        return np.bincount(idx, weights=prod.ravel(), minlength=rows * M).reshape(lead + (M,))

    def lookup(self, keys: Array) -> Array:
        """Basis indices of exponent vectors given as integer keys (``exps @ self._weights``)."""
        pos = np.searchsorted(self._keys, keys)
        return self._key_order[pos]

    def zero(self, shape: tuple[int, ...] = ()) -> "TM":
        return TM(self, np.zeros(shape + (self.M,)), Interval(np.zeros(shape)))

    def constant(self, value) -> "TM":
        v = np.asarray(value, dtype=float)
        c = np.zeros(v.shape + (self.M,))
        c[..., 0] = v
        z = np.zeros(v.shape)
        return TM(self, c, Interval._raw(z, z.copy()))

    def variables(self) -> "TM":
        """The identity TM vector ``(xi_1, ..., xi_n)`` (shape (n_xi,))."""
        c = np.zeros((self.n_xi, self.M))
        c[np.arange(self.n_xi), self.linear] = 1.0
        return TM(self, c, Interval(np.zeros(self.n_xi)))

    def time(self) -> "TM":
        if self.h is None:
            raise ValueError("this space has no time variable")
        c = np.zeros(self.M)
        c[self.index[tuple(np.eye(self.n_vars, dtype=int)[-1])]] = 1.0
        return TM(self, c, Interval(0.0))

    def monomials(self, z: Array) -> Array:
        """Values of every monomial at points ``z`` (shape (N, n_vars)) -> (N, M)."""
        z = np.asarray(z, dtype=float).reshape(-1, self.n_vars)
        return np.prod(z[:, None, :] ** self.exps[None, :, :], axis=2)


# Products over at most this many kept pairs sum them all (cheaper than finding the pairs
# present); 462 at 2 states, tau and order 5, 3,003 at 4 states, tau and order 5.
_DENSE_PAIRS = 1024


def _exponents(nv: int, order: int):
    """Every exponent vector of ``nv`` variables with total degree <= ``order`` (C(nv + order, order)
    of them; enumerating all ``(order + 1)^nv`` vectors and filtering took minutes at 13 variables)."""
    if nv == 0:
        yield ()
        return
    for first in range(order + 1):
        for rest in _exponents(nv - 1, order - first):
            yield (first,) + rest


@lru_cache(maxsize=32)
def space(n_xi: int, order: int, h: float | None = None) -> TMSpace:
    """Cached :class:`TMSpace`."""
    return TMSpace(n_xi, order, h)


def _sum_abs(x: Array) -> Array:
    return np.abs(x).sum(axis=-1)


def _sym(r: Array) -> Interval:
    r = np.asarray(r, dtype=float)
    return Interval._raw(-r, r)


_ZERO_REM = Interval._raw(np.zeros(()), np.zeros(()))  # a remainder no one reads (a range of the polynomial only)


class _Deferred:
    """A remainder not computed yet: ``fn()`` computes it (once); ``depth`` is the length of the chain."""

    __slots__ = ("fn", "depth", "value")

    def __init__(self, fn, depth: int):
        self.fn, self.depth, self.value = fn, depth, None

    def force(self) -> Interval:
        fn = self.fn
        if fn is not None:  # (two threads may both compute it: the same value)
            self.value = fn()
            self.fn = None
        return self.value


_MAX_DEFERRED = 24


def _deferred(sp: "TMSpace", c: Array, fn, *operands: "TM") -> "TM":
    """The model ``c`` + ``fn()``, the remainder computed on first read (at once past _MAX_DEFERRED)."""
    depth = 1
    for o in operands:
        r = o._rem
        if r.__class__ is _Deferred and r.fn is not None and r.depth >= depth:
            depth = r.depth + 1
    if depth > _MAX_DEFERRED:
        return TM(sp, c, fn())
    return TM(sp, c, _Deferred(fn, depth))


def _iv(bounds: tuple[float, float]) -> Interval:
    """A scalar interval from float bounds."""
    return Interval._raw(np.array(bounds[0]), np.array(bounds[1]))


class TM:
    """Taylor model ``p(z) + rem`` (see the module docstring)."""

    __slots__ = ("space", "c", "_rem", "_pr", "_dc")
    __array_ufunc__ = None  # numpy scalars and arrays defer to our reflected operators

    def __init__(self, space: TMSpace, c: Array, rem: Interval):
        self.space = space
        self.c = np.asarray(c, dtype=float)
        self._rem = rem  # an Interval, or a _Deferred one (module docstring)
        self._pr = None  # poly_range, computed once (a model's coefficients are not changed after use)
        self._dc = None  # the degree-class sums of a product's truncation bound, likewise

    @property
    def rem(self) -> Interval:
        """The remainder interval (computed now if it was deferred)."""
        r = self._rem
        if r.__class__ is _Deferred:
            r = self._rem = r.force()
        return r

    @rem.setter
    def rem(self, value: Interval) -> None:
        self._rem = value

    def __reduce__(self):
        return (TM, (self.space, self.c, self.rem))

    # ---------------------------------------------------------------- shape
    @property
    def shape(self) -> tuple[int, ...]:
        return self.c.shape[:-1]

    def __getitem__(self, idx) -> "TM":
        if isinstance(idx, tuple) and len(idx) and idx[0] is Ellipsis:
            idx = idx[1:] if len(idx) > 1 else ()
            idx = idx[0] if len(idx) == 1 else idx
        if self._rem.__class__ is _Deferred:
            return _deferred(self.space, self.c[idx], lambda: self.rem[idx], self)
        return TM(self.space, self.c[idx], self._rem[idx])

    def __len__(self) -> int:
        return self.shape[0]

    @staticmethod
    def stack(items: list["TM"]) -> "TM":
        items = list(items)
        sp = items[0].space
        # np.array of equal-shaped arrays is np.stack without its checks (a ragged list still raises)
        c = np.array([t.c for t in items], dtype=float)

        def rem():
            return Interval._raw(np.array([t.rem.lo for t in items], dtype=float), np.array([t.rem.hi for t in items], dtype=float))

        return _deferred(sp, c, rem, *items)

    # -------------------------------------------------------- evaluation
    def poly_range(self) -> Interval:
        """Enclosure of the polynomial part over the domain (interval evaluation by monomial)."""
        if self._pr is None:
            sp, c = self.space, self.c
            a, b = c * sp.mono_lo, c * sp.mono_hi
            lo, hi = np.minimum(a, b).sum(axis=-1), np.maximum(a, b).sum(axis=-1)
            slack = sp._k_poly * _sum_abs(c)
            self._pr = Interval._raw(lo - slack, hi + slack)
        return self._pr

    def _degree_sums(self) -> Array:
        """``A_d = sum_{deg k = d} |c_k| sup|m_k|`` (shape self.shape + (order + 1,)), computed once."""
        if self._dc is None:
            sp = self.space
            self._dc = np.add.reduceat(np.abs(self.c) * sp.mono_mag, sp.deg_starts, axis=-1)
        return self._dc

    def range(self) -> Interval:
        """Enclosure of the model over its domain."""
        return self.poly_range() + self.rem

    def tight_range(self, max_cells: int = 64, tol: float = 0.02) -> Interval:
        """A tighter enclosure of the model over its domain than :meth:`range`: the polynomial
        bounded cell by cell (branch and bound), plus the remainder.

        :meth:`range` bounds every monomial on its own, so a polynomial whose extremum lies
        inside the domain (``-(a . xi)^2``: its cross terms each count ``|a_i a_j|``) is
        overestimated by the size of its nonlinear part.  Here the domain is cut into cells:
        on a cell ``z_v = m_v + w_v eta_v`` (``eta in [-1, 1]^vars``) the polynomial is
        re-expanded one variable at a time (``z^j = sum_k C(j, k) m^(j-k) w^k eta^k``) and
        bounded monomial by monomial (``[0, 1]`` for a monomial whose exponents are all
        even, ``[-1, 1]`` otherwise), so its nonlinear terms shrink with the cell (by ``2^-d``
        per halving for degree ``d``).  The cell with the lowest lower (highest upper) bound
        is halved along the variable with the largest ``sum_k e_kv |c_k|`` until both ends
        are within ``tol`` of the range's width of a value the polynomial takes (a cell's
        centre, its constant term), or ``max_cells`` cells are made.  The time variable is
        first mapped onto ``[-1, 1]`` (``tau = h/2 + h/2 eta``).

        Sound under rounding: each re-expansion's computed coefficients are within
        ``gamma sum |c_src| |weight|`` (``gamma = (2 order + 8) u``) of the exact ones in
        total, and a coefficient error ``delta_k`` moves the value on a cell by at most
        ``|delta_k|`` (``|eta| <= 1``); these bounds add up over a cell's re-expansions.
        The result is intersected with :meth:`range` (both enclose the model).
        """
        sp = self.space
        flat_c = self.c.reshape(-1, sp.M)
        lo = np.empty(len(flat_c))
        hi = np.empty(len(flat_c))
        for row, c in enumerate(flat_c):
            if np.all(np.isfinite(c)):
                lo[row], hi[row] = _branch_and_bound(sp, c, max_cells, tol)
            else:  # nothing to bound: the result is what range() says of it
                lo[row], hi[row] = -np.inf, np.inf
        poly = Interval._raw(lo.reshape(self.shape), hi.reshape(self.shape))
        cheap = self.poly_range()
        poly = Interval._raw(np.maximum(poly.lo, cheap.lo), np.minimum(poly.hi, cheap.hi))
        return poly + self.rem

    def range_without(self, idx) -> Interval:
        """Range of the model with the coefficients ``idx`` (and the constant term) left out."""
        c = self.c.copy()
        c[..., list(idx)] = 0.0
        c[..., 0] = 0.0
        return TM(self.space, c, self.rem).range()

    def eval_poly(self, z: Array) -> Array:
        """Polynomial part at points ``z`` of the domain: shape (N,) + self.shape."""
        return np.einsum("nm,...m->n...", self.space.monomials(z), self.c)

    def linear_part(self) -> Array:
        """Coefficients of ``xi_1 .. xi_n`` (shape self.shape + (n_xi,))."""
        return self.c[..., self.space.linear]

    def constant_term(self) -> Array:
        return self.c[..., 0]

    # -------------------------------------------------------- arithmetic
    def _coerce(self, other) -> "TM":
        if isinstance(other, TM):
            return other
        if isinstance(other, Interval):
            t = self.space.constant(other.mid)
            t.rem = other - other.mid
            return t
        return self.space.constant(other)

    def __neg__(self) -> "TM":
        if self._rem.__class__ is _Deferred:
            return _deferred(self.space, -self.c, lambda: -self.rem, self)
        return TM(self.space, -self.c, -self._rem)

    def __add__(self, other) -> "TM":
        sp = self.space
        if not isinstance(other, (TM, Interval)):
            c = self.c.copy()
            c[..., 0] = c[..., 0] + other

            def rem():
                r = self.rem
                err = EPS * np.abs(c[..., 0])
                if c.ndim == 1 and r.lo.ndim == 0:  # a scalar model: the remainder in floats
                    e = float(err)
                    return _iv(fadd(float(r.lo), float(r.hi), -e, e))
                return r + _sym(err)

            return _deferred(sp, c, rem, self)
        o = self._coerce(other)
        c = self.c + o.c

        def rem():
            r, q = self.rem, o.rem
            err = EPS * _sum_abs(c)
            if c.ndim == 1 and r.lo.ndim == 0 and q.lo.ndim == 0:
                e = float(err)
                lo, hi = fadd(float(r.lo), float(r.hi), float(q.lo), float(q.hi))
                return _iv(fadd(lo, hi, -e, e))
            return r + q + _sym(err)

        return _deferred(sp, c, rem, self, o)

    __radd__ = __add__

    def __sub__(self, other) -> "TM":
        return self + (-other)

    def __rsub__(self, other) -> "TM":
        return (-self) + other

    def __mul__(self, other) -> "TM":
        """Product: the kept pairs' products summed into their monomials, the truncated pairs
        and the rounding into the remainder.

        With ``p = a + I`` and ``q = b + J`` (polynomials ``a``, ``b`` over the domain ``D``):
        ``p q = (a b)_{<= order} + (a b)_{> order} + a J + I b + I J``.  The kept part is
        computed in floats, each coefficient a sum of at most ``T = terms_per_coeff``
        products (error ``<= (T + 2) u sum |a_i b_j|`` with ``|monomial| <= 1`` on ``D``); the
        truncated part is bounded by degree class (``sum_{d + e > order} A_d B_e`` with
        ``A_d = sum_{deg i = d} |a_i| sup|m_i|``, rounding: ``(1 + 4 (M + 2) u)``); ``a J``
        and ``I b`` use the interval ranges of ``a`` and ``b``.  A scalar model does the
        interval part in floats (:func:`engine.arith.interval.fmul`: the same bounds)."""
        sp = self.space
        if isinstance(other, Interval):
            return self._mul_interval(other)
        if not isinstance(other, TM):
            k = np.asarray(other, dtype=float)
            c = self.c * k[..., None] if k.ndim else self.c * k

            def rem():
                err = EPS * _sum_abs(c)
                r = self.rem
                if k.ndim == 0 and c.ndim == 1 and r.lo.ndim == 0:
                    e = float(err)
                    lo, hi = fscale(float(r.lo), float(r.hi), float(k))
                    return _iv(fadd(lo, hi, -e, e))
                return r * k + _sym(err)

            return _deferred(sp, c, rem, self)
        a, b = self.c, other.c
        lead = a.shape[:-1] if a.shape == b.shape else np.broadcast_shapes(a.shape[:-1], b.shape[:-1])
        prod = None
        if not sp.dense_products:
            # sparse product: only the pairs of monomials present in some row of each factor (a
            # cutoff model, a 12-state plant whose equations touch few variables); both paths sum
            # the same products, at most terms_per_coeff of them per coefficient
            nza = np.any(a != 0, axis=tuple(range(a.ndim - 1))) if a.ndim > 1 else a != 0
            nzb = np.any(b != 0, axis=tuple(range(b.ndim - 1))) if b.ndim > 1 else b != 0
            sel = nza[sp.pI] & nzb[sp.pJ]
            n_sel = int(np.count_nonzero(sel))
            if n_sel < 0.5 * sel.size:
                pI, pJ, tgt = sp.pI[sel], sp.pJ[sel], sp.ptarget[sel]
                prod = a[..., pI] * b[..., pJ]
                flat = prod.reshape(int(np.prod(lead, dtype=int)), n_sel)
                rows = flat.shape[0]
                idx = (np.arange(rows)[:, None] * sp.M + tgt[None, :]).ravel()
                c = np.bincount(idx, weights=flat.ravel(), minlength=rows * sp.M).reshape(lead + (sp.M,))
        if prod is None:
            prod = a.take(sp.pI, axis=-1) * b.take(sp.pJ, axis=-1)
            c = sp.scatter(prod, lead)
        return _deferred(sp, c, lambda: self._product_remainder(other, prod, lead), self, other)

    def _product_remainder(self, other: "TM", prod: Array, lead: tuple[int, ...]) -> Interval:
        """The remainder of ``self * other`` (see :meth:`__mul__`), ``prod`` the kept pairs' products."""
        sp = self.space
        if sp.has_truncation:
            A, B = self._degree_sums(), other._degree_sums()
            if A.shape != B.shape:
                A, B = np.broadcast_arrays(A, B)
            trunc = np.einsum("...d,de,...e->...", A, sp.trunc_mask, B)
        else:
            trunc = np.zeros(lead)
        err = sp._k_sum * _sum_abs(prod) * 1.01 + trunc * sp._k_trunc
        ra = self.poly_range()
        rb = ra if other is self else other.poly_range()
        I, J = self.rem, other.rem
        if not lead and I.lo.ndim == 0 and J.lo.ndim == 0:
            # a J + I b + I J + [-err, err] in floats, in the order of the interval code
            il, ih, jl, jh = float(I.lo), float(I.hi), float(J.lo), float(J.hi)
            p1 = fmul(float(ra.lo), float(ra.hi), jl, jh)
            p2 = fmul(il, ih, float(rb.lo), float(rb.hi))
            p3 = fmul(il, ih, jl, jh)
            if p1 is not None and p2 is not None and p3 is not None:
                e = float(err)
                lo, hi = fadd(*p1, *p2)
                lo, hi = fadd(lo, hi, *p3)
                return _iv(fadd(lo, hi, -e, e))
        return ra * J + I * rb + I * J + _sym(err)

    __rmul__ = __mul__

    def _mul_interval(self, iv: Interval) -> "TM":
        m = iv.mid
        scaled = self * m
        return TM(self.space, scaled.c, scaled.rem + self.range() * (iv - m))

    def __truediv__(self, other) -> "TM":
        if isinstance(other, TM):
            return self * other.reciprocal()
        if isinstance(other, Interval):
            return self._mul_interval(other.reciprocal())
        return self * Interval(np.asarray(other, dtype=float)).reciprocal()

    def __rtruediv__(self, other) -> "TM":
        return self.reciprocal() * other

    def __pow__(self, k: int) -> "TM":
        if not isinstance(k, (int, np.integer)) or k < 0:
            raise ValueError("Taylor-model powers take integers >= 0")
        result = self.space.constant(np.ones(self.shape))
        base = self
        while k:
            if k & 1:
                result = result * base
            k >>= 1
            if k:
                base = base * base
        return result

    # -------------------------------------------------- time variable
    def integrate(self) -> "TM":
        """``z -> int_0^tau g(xi, s) ds`` (needs a time variable)."""
        sp = self.space
        coef = self.c / sp._int_div
        c = np.zeros_like(self.c)
        c[..., sp._int_dst] = coef[..., sp._int_src]  # distinct targets: a copy
        return _deferred(sp, c, lambda: self._integral_remainder(coef), self)

    def _integral_remainder(self, coef: Array) -> Interval:
        """The remainder of :meth:`integrate` (``coef``: the coefficients divided by the tau exponents + 1)."""
        sp = self.space
        trunc = _sum_abs(coef[..., sp._int_cut] * sp._int_cut_mag) if sp._int_cut.size else np.zeros(self.shape)
        err = 2 * EPS * _sum_abs(coef) + trunc * (1 + 4 * EPS)
        r = self.rem
        # int_0^tau J ds in [min(0, h lo), max(0, h hi)], times [1, 1 + 4u] for the rounding of
        # h lo, h hi: for lo <= 0 <= hi that product's bounds are lo (1 + 4u) and hi (1 + 4u).
        # Both bounds in one array as (-lo, hi), rounded up (nextafter is odd: -down(x) = up(-x)).
        v = np.maximum(0.0, np.array([-r.lo, r.hi]) * sp.h)
        if np.isnan(v).any():  # a NaN remainder: the interval code's treatment
            rem_int = Interval(-v[0], v[1]) * Interval(1.0, 1.0 + 4 * EPS)
            return rem_int + _sym(err)
        v = np.nextafter(np.nextafter(v * (1.0 + 4 * EPS), np.inf) + err, np.inf)
        return Interval._raw(-v[0], v[1])

    def at_time(self, value: float, target: TMSpace | None = None) -> "TM":
        """Substitute ``tau = value`` (``0 <= value <= h``); the result lives in ``target`` (a space without tau)."""
        sp = self.space
        powers = float(value) ** sp.t_exp
        scaled = self.c * powers
        c = sp.scatter(scaled, self.shape, sp.sub_target)  # tau^b -> tau^0, summed in monomial order
        err = (sp.order + 2) * EPS * _sum_abs(scaled)
        out = TM(sp, c, self.rem + _sym(err))
        return out.drop_time(target) if target is not None else out

    def drop_time(self, target: TMSpace) -> "TM":
        """Move a tau-free model into ``target`` (same xi variables, no tau, order <= this one's)."""
        sp = self.space
        idx, rest = sp._embedding(target)
        if np.any(np.abs(self.c[..., rest]) > 0):
            raise ValueError("model still depends on tau")
        return TM(target, self.c[..., idx], self._rem)

    def with_time(self, target: TMSpace) -> "TM":
        """Embed a tau-free model into ``target`` (same xi, with tau, order >= this one's)."""
        c = np.zeros(self.shape + (target.M,))
        c[..., target._embedding(self.space)[0]] = self.c
        return TM(target, c, self._rem)

    def truncate_remainder_to(self, order: int) -> "TM":
        """Move the terms of degree above ``order`` into the remainder."""
        sp = self.space
        high = sp.degree > order
        c = self.c.copy()
        moved = TM(sp, np.where(high, c, 0.0), _ZERO_REM).poly_range()
        c[..., high] = 0.0
        return TM(sp, c, self.rem + moved)

    def cutoff(self, threshold: float) -> "TM":
        """Move the negligible terms into the remainder (Flow*'s cutoff).

        A non-constant term ``c_k m_k`` with ``|c_k| sup|m_k| < threshold`` (``sup`` over
        the domain) is dropped from the polynomial; the interval range of the dropped
        terms (rounded outward, as :meth:`poly_range`) is added to the remainder, so the
        model still encloses what it did.  ``threshold <= 0``: the model itself."""
        if threshold <= 0:
            return self
        sp = self.space
        small = np.abs(self.c) * sp.mono_mag < threshold
        small[..., 0] = False
        if not small.any():
            return self
        moved = TM(sp, np.where(small, self.c, 0.0), _ZERO_REM).poly_range()
        return TM(sp, np.where(small, 0.0, self.c), self.rem + moved)

    # ------------------------------------------- elementary functions
    def centred(self) -> "TM":
        """The same set of functions with the remainder's midpoint moved into the constant term.

        The elementary functions expand ``g(p + r)`` about the constant term
        ``c0 = p(0)`` and bound the Lagrange term ``g^(K+1)(zeta)`` for ``zeta`` between
        ``c0`` and the model's values, over :meth:`range`.  That needs ``c0`` in the range,
        which holds when the remainder contains 0 (``p(0)`` lies in ``p``'s range); a
        remainder such as ``[1, 1.5]`` (a saturated neuron, a cut-off constant) would
        otherwise leave ``zeta`` outside the interval bounded.  With ``m`` the midpoint,
        ``p + r = (p + m) + (r - m)``: the new remainder is ``r - m`` rounded outward plus
        the rounding of ``c0 + m`` (at most ``EPS |c0 + m|``), and it contains 0.
        """
        m = self.rem.mid
        if not np.any(m):
            return self
        c = self.c.copy()
        c[..., 0] = c[..., 0] + m
        rem = (self.rem - m) + _sym(EPS * np.abs(c[..., 0]))
        return TM(self.space, c, rem)

    def _series(self, derivs_at_c: list[Array], lagrange: Interval, yr: Interval | None = None) -> "TM":
        """``sum_k d_k / k! y^k + lagrange * y^(K+1) / (K+1)!`` with ``y = self - c0``.

        ``yr``: an enclosure of ``y``'s values (default: the model ``y``'s :meth:`range`).
        Called on a :meth:`centred` model, so that ``c0`` lies in the range that the
        callers bound ``lagrange`` over."""
        sp = self.space
        K = sp.order
        c0 = self.constant_term()
        y = self - c0
        y = TM(sp, np.concatenate([np.zeros(self.shape + (1,)), y.c[..., 1:]], axis=-1), y.rem + _sym(EPS * np.abs(c0)))
        result = sp.constant(derivs_at_c[0])
        power = sp.constant(np.ones(self.shape))
        for k in range(1, K + 1):
            power = power * y
            result = result + power * (derivs_at_c[k] / math.factorial(k))
        yr = y.range() if yr is None else yr
        tail = lagrange * (yr ** (K + 1)) * Interval(1.0 / math.factorial(K + 1))
        # the derivative values themselves carry a few ulps of error
        mag = yr.mag
        coef_err = 8 * EPS * sum(np.abs(d) / math.factorial(k) * mag**k for k, d in enumerate(derivs_at_c))
        return TM(sp, result.c, result.rem + tail + _sym(coef_err))

    def exp(self) -> "TM":
        self = self.centred()  # the expansion point within the range (see centred)
        K = self.space.order
        e = np.exp(self.constant_term())
        return self._series([e] * (K + 1), self.range().exp())

    def sin(self) -> "TM":
        self = self.centred()  # the expansion point within the range (see centred)
        K = self.space.order
        c0 = self.constant_term()
        cyc = [np.sin(c0), np.cos(c0), -np.sin(c0), -np.cos(c0)]
        r = self.range()
        lag = [r.sin(), r.cos(), -r.sin(), -r.cos()][(K + 1) % 4]
        return self._series([cyc[k % 4] for k in range(K + 1)], lag)

    def cos(self) -> "TM":
        self = self.centred()  # the expansion point within the range (see centred)
        K = self.space.order
        c0 = self.constant_term()
        cyc = [np.cos(c0), -np.sin(c0), -np.cos(c0), np.sin(c0)]
        r = self.range()
        lag = [r.cos(), -r.sin(), -r.cos(), r.sin()][(K + 1) % 4]
        return self._series([cyc[k % 4] for k in range(K + 1)], lag)

    def tanh(self) -> "TM":
        self = self.centred()  # the expansion point within the range (see centred)
        # d^k tanh = P_k(tanh), P_0 = t, P_{k+1} = P_k'(t) (1 - t^2)
        polys = _derivative_polys("tanh", self.space.order + 1)
        c0 = self.constant_term()
        t0 = np.tanh(c0)
        derivs = [np.polyval(p, t0) for p in polys[:-1]]
        lag = _interval_polyval(polys[-1], self.range().tanh())
        return self._series(derivs, lag)

    def sigmoid(self) -> "TM":
        self = self.centred()  # the expansion point within the range (see centred)
        # d^k sigma = Q_k(sigma), Q_0 = s, Q_{k+1} = Q_k'(s) (s - s^2)
        polys = _derivative_polys("sigmoid", self.space.order + 1)
        c0 = self.constant_term()
        e = np.exp(-np.abs(c0))
        s0 = np.where(c0 >= 0, 1.0 / (1.0 + e), e / (1.0 + e))
        derivs = [np.polyval(p, s0) for p in polys[:-1]]
        lag = _interval_polyval(polys[-1], self.range().sigmoid())
        return self._series(derivs, lag)

    def sqrt(self) -> "TM":
        """``sqrt`` of a model whose range is positive: d^k sqrt(y) = (1/2)(1/2 - 1)...(1/2 - k + 1) y^(1/2 - k)."""
        self = self.centred()  # the expansion point within the range (see centred)
        r = self.range()
        if np.any(r.lo <= 0):
            raise ValueError("Taylor-model sqrt of a model whose range reaches 0 or below")
        K = self.space.order
        c0 = self.constant_term()
        falling = [1.0]
        for k in range(K + 1):
            falling.append(falling[-1] * (0.5 - k))
        derivs = [falling[k] * c0 ** (0.5 - k) for k in range(K + 1)]
        # f^(K+1)(y) = falling[K+1] sqrt(y) / y^(K+1) on the range
        lag = Interval(falling[K + 1]) * r.sqrt() * (r ** (K + 1)).reciprocal()
        return self._series(derivs, lag)

    def reciprocal(self) -> "TM":
        """``1 / self`` (Taylor series about the constant term ``c0``, Lagrange remainder on the range).

        When :meth:`range` (monomial by monomial) reaches 0, :meth:`tight_range` decides:
        a model whose value keeps its sign is divided, with that range (hulled with ``c0``,
        the expansion point) in the Lagrange term and ``range - c0`` as the enclosure of
        ``y = self - c0`` in the tail.  Otherwise ZeroDivisionError.
        """
        self = self.centred()  # the expansion point within the range (see centred)
        r = self.range()
        yr = None
        c0 = self.constant_term()
        if np.any((r.lo <= 0) & (r.hi >= 0)):
            r = self.tight_range().hull(Interval(c0))
            if np.any(((r.lo <= 0) & (r.hi >= 0)) | ~np.isfinite(r.lo) | ~np.isfinite(r.hi)):
                raise ZeroDivisionError("Taylor-model division by a model whose range contains 0")
            # y's values: the model's minus c0, within the EPS |c0| that _series adds to y's remainder
            yr = (r - c0) + _sym(2 * EPS * np.abs(c0))
        K = self.space.order
        derivs = [((-1) ** k) * math.factorial(k) / c0 ** (k + 1) for k in range(K + 1)]
        lag = Interval(float((-1) ** (K + 1) * math.factorial(K + 1))) * (r ** (K + 2)).reciprocal()
        return self._series(derivs, lag, yr)

    def __repr__(self) -> str:
        return f"TM(shape={self.shape}, order={self.space.order}, rem={self.rem})"


@lru_cache(maxsize=64)
def _shift_pairs(sp: TMSpace, v: int):
    """Re-expanding variable ``v`` (``z_v = m + w eta_v``): for every monomial ``e`` and ``k <= e_v``,
    the source index, the target index (``e`` with ``e_v = k``), ``j = e_v``, ``k`` and ``C(j, k)``."""
    e = sp.exps
    src, dst, jj, kk = [], [], [], []
    for k in range(sp.order + 1):
        sel = np.flatnonzero(e[:, v] >= k)
        tgt = e[sel].copy()
        tgt[:, v] = k
        src.append(sel)
        dst.append(sp.lookup(tgt @ sp._weights))
        jj.append(e[sel, v])
        kk.append(np.full(sel.size, k))
    src, dst, jj, kk = (np.concatenate(a) for a in (src, dst, jj, kk))
    binom = np.array([math.comb(int(a), int(b)) for a, b in zip(jj, kk)], dtype=float)
    # the monomials whose exponents are all even (and the constant): [0, 1] on [-1, 1]^vars
    even = np.all(e % 2 == 0, axis=1)
    return src, dst, (jj - kk).astype(float), kk.astype(float), binom, even


def reexpand(sp: TMSpace, c: Array, v: int, m, w, err=0.0) -> tuple[Array, Array]:
    """The polynomial ``c`` (coefficients over ``sp``'s monomials in the last axis) with its variable
    ``v`` replaced by ``m + w eta``, as coefficients over the same monomials (``eta`` in ``v``'s place),
    and a bound on their error: the one re-expansion of a model onto a sub-domain (a cell of the
    domain, a piece of the time interval, a branch of branch and bound).

    ``m`` and ``w`` are numbers, or arrays that broadcast against ``c``'s leading axes (one
    substitution per cell).  Exactly, ``z^j = sum_k C(j, k) m^(j-k) w^k eta^k``.  Returns
    ``(out, bound)``, ``bound`` (``c``'s leading shape) on ``sum_t |out_t - exact_t|``, where ``exact``
    is the exact substitution applied to exact coefficients within ``err`` (summed) of ``c``:

    * rounding: a weight ``C(j, k) m^(j-k) w^k`` is two powers and two products (within ``4 u``),
      a term one more product, and a target coefficient a sum of at most ``order + 1`` terms
      (within ``order u`` of their absolute sum), so each target is within ``(order + 5) u`` of
      its exact value times the sum of ``|terms|``; the bound uses ``(2 order + 8) u``, times 1.01
      for the second-order terms and the rounding of that sum;
    * the input's error: the substitution maps a coefficient of ``z^j`` to coefficients summing in
      absolute value to ``(|m| + |w|)^j`` times it, so ``err`` grows by ``max(1, |m| + |w|)^order``.

    On a domain where every monomial is at most 1 in absolute value (``[-1, 1]^vars``, ``[0, h]``
    with ``h <= 1``) the bound bounds the error of the polynomial's value too.
    """
    src, dst, jmk, kk, binom, _ = _shift_pairs(sp, v)
    m, w = np.asarray(m, dtype=float), np.asarray(w, dtype=float)
    wt = binom * m[..., None] ** jmk * w[..., None] ** kk
    terms = c[..., src] * wt
    if terms.ndim == 1:
        out = np.bincount(dst, weights=terms, minlength=sp.M)
    else:
        out_t = np.zeros((sp.M,) + terms.shape[:-1])
        np.add.at(out_t, dst, np.moveaxis(terms, -1, 0))
        out = np.moveaxis(out_t, 0, -1)
    bound = (2 * sp.order + 8) * EPS * np.abs(terms).sum(axis=-1) * 1.01
    if np.any(np.asarray(err) != 0):
        bound = bound + np.asarray(err) * np.maximum(1.0, np.abs(m) + np.abs(w)) ** sp.order * (1 + 4 * sp.order * EPS)
    return out, bound


def _cell_bound(sp: TMSpace, c: Array, err: float) -> tuple[float, float]:
    """Bounds of ``sum_k c_k eta^e_k`` over ``eta in [-1, 1]^vars``, widened by ``err`` and the sums' rounding."""
    even = _shift_pairs(sp, 0)[5]
    rest = c[1:]
    ev = even[1:]
    lo = c[0] + np.where(ev, np.minimum(rest, 0.0), -np.abs(rest)).sum()
    hi = c[0] + np.where(ev, np.maximum(rest, 0.0), np.abs(rest)).sum()
    slack = (sp.M + 1) * EPS * float(np.abs(c).sum()) + err
    return lo - slack, hi + slack


def _branch_and_bound(sp: TMSpace, c: Array, max_cells: int, tol: float) -> tuple[float, float]:
    """The polynomial ``c``'s range over ``sp``'s domain, bounded cell by cell (see :meth:`TM.tight_range`)."""
    err = 0.0
    if sp.h is not None:  # tau = h/2 + h/2 eta: every variable on [-1, 1]
        c, err = reexpand(sp, c, sp.n_vars - 1, 0.5 * sp.h, 0.5 * sp.h)
        err = float(err)
    lo0, hi0 = _cell_bound(sp, c, err)
    cells = [(c, err, lo0, hi0)]
    weights = sp.exps.astype(float)
    while len(cells) < max_cells:
        los = np.array([x[2] for x in cells])
        his = np.array([x[3] for x in cells])
        vals = np.array([x[0][0] for x in cells])
        L, U = los.min(), his.max()
        gap_lo, gap_hi = vals.min() - L, U - vals.max()
        if max(gap_lo, gap_hi) <= tol * max(U - L, 1e-300):
            break
        i = int(np.argmin(los)) if gap_lo >= gap_hi else int(np.argmax(his))
        ci, ei, _, _ = cells.pop(i)
        v = int(np.argmax(np.abs(ci) @ weights))
        for m in (-0.5, 0.5):
            cc, e = reexpand(sp, ci, v, m, 0.5)
            e = float(e)
            e += ei
            cells.append((cc, e) + _cell_bound(sp, cc, e))
    return min(x[2] for x in cells), max(x[3] for x in cells)


@lru_cache(maxsize=8)
def _derivative_polys(kind: str, n: int) -> list[Array]:
    """Coefficients (numpy.polyval order) of the first ``n + 1`` derivatives as polynomials in f."""
    t = np.array([1.0, 0.0])  # P_0(t) = t
    factor = np.array([-1.0, 0.0, 1.0]) if kind == "tanh" else np.array([-1.0, 1.0, 0.0])  # 1 - t^2 | s - s^2
    out = [t]
    for _ in range(n):
        out.append(np.polymul(np.polyder(out[-1]), factor))
    return out


def _interval_polyval(p: Array, x: Interval) -> Interval:
    """Horner evaluation of a polynomial on an interval (sound, not tight)."""
    acc = Interval(np.full(x.shape, p[0]))
    for coef in p[1:]:
        acc = acc * x + float(coef)
    return acc


class _TMOps(MethodOps):
    """The ``ops`` namespace (:class:`engine.system.Ops`) for dynamics functions evaluated on Taylor models."""

    @staticmethod
    def stack(items):
        return TM.stack(list(items))


TM_OPS = _TMOps()
