"""Vectorised interval arithmetic with outward rounding.

An :class:`Interval` holds arrays ``lo <= hi`` of one shape; every operation
returns an enclosure of ``{f(x) : x in X}`` for all elements at once.  Rounding:
each result bound is moved outward by one ulp per elementary operation
(``np.nextafter``), two for library transcendental functions, so that the
enclosure survives round-to-nearest.

Scalar intervals (0-d bounds, the remainders of scalar Taylor models) take a fast
path in Python floats for ``+`` and ``*``: the same IEEE double operations and the
same ``nextafter`` rounding as the array code (``math.nextafter``), hence the same
bounds bit for bit, without a numpy call per operation; a product with a NaN
(``0 * inf``) goes back to the array code.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike, NDArray

Array = NDArray[np.float64]

__all__ = ["Interval"]

_INF = np.inf


def _down(x: Array, n: int = 1) -> Array:
    for _ in range(n):
        x = np.nextafter(x, -_INF)
    return x


def _up(x: Array, n: int = 1) -> Array:
    for _ in range(n):
        x = np.nextafter(x, _INF)
    return x


_nextafter = math.nextafter


def fadd(al: float, ah: float, bl: float, bh: float) -> tuple[float, float]:
    """``[al, ah] + [bl, bh]`` on Python floats, rounded outward as :meth:`Interval.__add__`."""
    return _nextafter(al + bl, -_INF), _nextafter(ah + bh, _INF)


def fmul(al: float, ah: float, bl: float, bh: float) -> tuple[float, float] | None:
    """``[al, ah] * [bl, bh]`` on Python floats, as :meth:`Interval.__mul__`; None when a product is NaN.

    Without NaNs the min and max of the four products are those of the array code
    (up to the sign of a zero, which the outward rounding erases)."""
    a, b, c, d = al * bl, al * bh, ah * bl, ah * bh
    lo, hi = min(a, b, c, d), max(a, b, c, d)
    if a != a or b != b or c != c or d != d:
        return None
    return _nextafter(lo, -_INF), _nextafter(hi, _INF)


def fscale(al: float, ah: float, k: float) -> tuple[float, float]:
    """``[al, ah] * k`` for a float ``k``, as :meth:`Interval.__mul__` with a number (NaNs propagate as there)."""
    a, b = al * k, ah * k
    if a != a or b != b:
        return math.nan, math.nan
    return _nextafter(min(a, b), -_INF), _nextafter(max(a, b), _INF)


class Interval:
    """Interval vector/array ``[lo, hi]`` (elementwise)."""

    __slots__ = ("lo", "hi")
    __array_ufunc__ = None  # numpy scalars and arrays defer to our reflected operators

    def __init__(self, lo: ArrayLike, hi: ArrayLike | None = None):
        lo_a = np.asarray(lo, dtype=float)
        hi_a = lo_a if hi is None else np.asarray(hi, dtype=float)
        if lo_a.shape != hi_a.shape:
            lo_a, hi_a = np.broadcast_arrays(lo_a, hi_a)
        if (lo_a > hi_a).any():
            raise ValueError("interval with lo > hi")
        self.lo = np.array(lo_a)
        self.hi = np.array(hi_a)

    # ---------------------------------------------------------------- basics
    @classmethod
    def _raw(cls, lo: Array, hi: Array) -> "Interval":
        """Construct without checks (internal: results of sound operations)."""
        iv = object.__new__(cls)
        iv.lo, iv.hi = lo, hi
        return iv

    @classmethod
    def point(cls, x: ArrayLike) -> "Interval":
        return cls(x, x)

    @staticmethod
    def _wrap(x) -> "Interval":
        return x if isinstance(x, Interval) else Interval(x, x)

    @property
    def shape(self) -> tuple[int, ...]:
        return self.lo.shape

    @property
    def mid(self) -> Array:
        return 0.5 * (self.lo + self.hi)

    @property
    def rad(self) -> Array:
        return _up(0.5 * (self.hi - self.lo))

    @property
    def width(self) -> Array:
        return self.hi - self.lo

    @property
    def mag(self) -> Array:
        """``max |x|`` over the interval."""
        return np.maximum(np.abs(self.lo), np.abs(self.hi))

    def contains(self, x: ArrayLike) -> NDArray[np.bool_]:
        x = np.asarray(x, dtype=float)
        return (self.lo <= x) & (x <= self.hi)

    def subset(self, other: "Interval") -> NDArray[np.bool_]:
        return (other.lo <= self.lo) & (self.hi <= other.hi)

    def hull(self, other: "Interval") -> "Interval":
        return Interval._raw(np.minimum(self.lo, other.lo), np.maximum(self.hi, other.hi))  # lo <= hi: no check

    def __getitem__(self, idx) -> "Interval":
        return Interval._raw(self.lo[idx], self.hi[idx])

    def __repr__(self) -> str:
        return f"Interval({self.lo.tolist()}, {self.hi.tolist()})"

    # ------------------------------------------------------------ arithmetic
    def __neg__(self) -> "Interval":
        return Interval._raw(-self.hi, -self.lo)

    def __add__(self, other) -> "Interval":
        if isinstance(other, Interval) and self.lo.ndim == 0 and other.lo.ndim == 0:
            lo, hi = fadd(float(self.lo), float(self.hi), float(other.lo), float(other.hi))
            return Interval._raw(np.array(lo), np.array(hi))
        if not isinstance(other, Interval):
            o = np.asarray(other, dtype=float)
            return Interval._raw(_down(self.lo + o), _up(self.hi + o))
        return Interval._raw(_down(self.lo + other.lo), _up(self.hi + other.hi))

    __radd__ = __add__

    def __sub__(self, other) -> "Interval":
        o = self._wrap(other)
        return Interval._raw(_down(self.lo - o.hi), _up(self.hi - o.lo))

    def __rsub__(self, other) -> "Interval":
        return self._wrap(other) - self

    def __mul__(self, other) -> "Interval":
        if isinstance(other, Interval) and self.lo.ndim == 0 and other.lo.ndim == 0:
            r = fmul(float(self.lo), float(self.hi), float(other.lo), float(other.hi))
            if r is not None:
                return Interval._raw(np.array(r[0]), np.array(r[1]))
        if not isinstance(other, Interval):
            k = np.asarray(other, dtype=float)
            a, b = self.lo * k, self.hi * k
            return Interval._raw(_down(np.minimum(a, b)), _up(np.maximum(a, b)))
        a, b, c, d = self.lo * other.lo, self.lo * other.hi, self.hi * other.lo, self.hi * other.hi
        lo = np.minimum(np.minimum(a, b), np.minimum(c, d))
        hi = np.maximum(np.maximum(a, b), np.maximum(c, d))
        if np.isnan(lo).any() or np.isnan(hi).any():  # 0 * inf: the product of a point zero
            p = np.nan_to_num(np.stack(np.broadcast_arrays(a, b, c, d)), nan=0.0)
            lo, hi = p.min(axis=0), p.max(axis=0)
        return Interval._raw(_down(lo), _up(hi))

    __rmul__ = __mul__

    def reciprocal(self) -> "Interval":
        """``1 / X``; X must not contain 0."""
        if np.any((self.lo <= 0) & (self.hi >= 0)):
            raise ZeroDivisionError("interval division by an interval containing 0")
        with np.errstate(over="ignore"):  # 1 / tiny = inf is the right (sound) bound
            return Interval._raw(_down(1.0 / self.hi), _up(1.0 / self.lo))

    def __truediv__(self, other) -> "Interval":
        return self * self._wrap(other).reciprocal()

    def __rtruediv__(self, other) -> "Interval":
        return self._wrap(other) * self.reciprocal()

    def __pow__(self, k: int) -> "Interval":
        if not isinstance(k, (int, np.integer)) or k < 0:
            raise ValueError("interval powers take integers >= 0")
        if k == 0:
            return Interval._raw(np.ones(self.shape), np.ones(self.shape))
        a, b = self.lo**k, self.hi**k
        if k % 2 == 1:
            return Interval._raw(_down(a, k), _up(b, k))
        lo = np.where((self.lo <= 0) & (self.hi >= 0), 0.0, np.minimum(a, b))
        return Interval._raw(np.maximum(_down(lo, k), 0.0), _up(np.maximum(a, b), k))

    def sqr(self) -> "Interval":
        return self**2

    # ------------------------------------------------ elementary functions
    def exp(self) -> "Interval":
        return Interval._raw(np.maximum(_down(np.exp(self.lo), 2), 0.0), _up(np.exp(self.hi), 2))

    def log(self) -> "Interval":
        if np.any(self.lo <= 0):
            raise ValueError("log of an interval reaching 0 or below")
        return Interval._raw(_down(np.log(self.lo), 2), _up(np.log(self.hi), 2))

    def sqrt(self) -> "Interval":
        if np.any(self.lo < 0):
            raise ValueError("sqrt of an interval reaching below 0")
        return Interval._raw(np.maximum(_down(np.sqrt(self.lo), 2), 0.0), _up(np.sqrt(self.hi), 2))

    def tanh(self) -> "Interval":
        return Interval._raw(np.maximum(_down(np.tanh(self.lo), 2), -1.0), np.minimum(_up(np.tanh(self.hi), 2), 1.0))

    def sigmoid(self) -> "Interval":
        def s(x):  # 1 / (1 + e^-x) without cancellation on either side: a few ulps relative
            e = np.exp(-np.abs(x))
            return np.where(x >= 0, 1.0 / (1.0 + e), e / (1.0 + e))

        rel = 8 * np.finfo(float).eps
        return Interval._raw(np.maximum(s(self.lo) * (1 - rel), 0.0), np.minimum(s(self.hi) * (1 + rel), 1.0))

    def relu(self) -> "Interval":
        return Interval._raw(np.maximum(self.lo, 0.0), np.maximum(self.hi, 0.0))

    def sin(self) -> "Interval":
        return (self - np.pi / 2).cos()

    def cos(self) -> "Interval":
        """Exact extrema: the maxima of cos are at 2 k pi, the minima at (2 k + 1) pi."""
        lo, hi = self.lo, self.hi
        a, b = np.cos(lo), np.cos(hi)
        out_lo = _down(np.minimum(a, b), 2)
        out_hi = _up(np.maximum(a, b), 2)
        # Is a maximum 2 k pi (a minimum (2 k + 1) pi) inside [lo, hi]?  The slack makes
        # the test err towards "yes" near the boundaries, which only widens the result.
        slack_lo = 1e-12 * (1.0 + np.abs(lo))
        slack_hi = 1e-12 * (1.0 + np.abs(hi))
        k_max = np.ceil((lo - slack_lo) / (2 * np.pi))
        has_max = k_max * 2 * np.pi <= hi + slack_hi
        k_min = np.ceil((lo - np.pi - slack_lo) / (2 * np.pi))
        has_min = k_min * 2 * np.pi + np.pi <= hi + slack_hi
        wide = (hi - lo) >= 2 * np.pi
        out_hi = np.where(has_max | wide, 1.0, out_hi)
        out_lo = np.where(has_min | wide, -1.0, out_lo)
        return Interval._raw(np.maximum(out_lo, -1.0), np.minimum(out_hi, 1.0))


def as_interval(x) -> Interval:
    return x if isinstance(x, Interval) else Interval(x, x)
