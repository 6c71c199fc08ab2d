"""Bernstein-polynomial abstraction of a controller with a sound error bound (ReachNN style).

On a box ``X = [lo, hi]`` with normalised coordinates ``y = (x - lo) / (hi - lo)``,

    B(y) = sum_{0 <= a <= d} kappa(lo + (a / d)(hi - lo)) prod_i C(d_i, a_i) y_i^a_i (1 - y_i)^(d_i - a_i)

(the paper's Definition of the Bernstein approximator).  Error bound: for any ``x``
in a cell of a uniform grid of ``G`` points per axis with nearest grid point ``g``,

    |kappa(x) - B(x)| <= |kappa(g) - B(g)| + (L_kappa + L_B) |x - g|_2

with ``L_kappa`` a Lipschitz constant of the controller (for a network: the product
of the layers' spectral norms times the activations' slopes) and ``L_B`` one of the
polynomial: ``|dB/dy_i| <= d_i max |c_{a+e_i} - c_a|`` (a Bernstein derivative is a
convex combination of coefficient differences), so ``L_B <= |(d_i max|Delta_i c| /
w_i)_i|_2``.  Hence ``eps = max_g |kappa(g) - B(g)| + (L_kappa + L_B) r`` with ``r``
the half-diagonal of a grid cell bounds the error everywhere on ``X``.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache
from itertools import product as iproduct
from math import comb

import numpy as np
from numpy.typing import NDArray

Array = NDArray[np.float64]

__all__ = ["BernsteinApprox", "bernstein_approx"]


@lru_cache(maxsize=16)
def _bernstein_to_centered(d: int) -> Array:
    """T with b_{a,d}((1 + z) / 2) = sum_j T[a, j] z^j (z in [-1, 1]).

    The centred power basis keeps coefficients of the size of the function's
    variation, so that interval range bounds of the composed model stay tight (the
    basis in y in [0, 1] has large alternating coefficients).
    """
    from numpy.polynomial import polynomial as P

    T = np.zeros((d + 1, d + 1))
    for a in range(d + 1):
        poly = np.array([comb(d, a)], dtype=float)
        for _ in range(a):
            poly = P.polymul(poly, [0.5, 0.5])
        for _ in range(d - a):
            poly = P.polymul(poly, [0.5, -0.5])
        T[a, : len(poly)] = poly
    T.flags.writeable = False  # cached: shared by every call
    return T


@lru_cache(maxsize=16)
def _nodes(deg: tuple[int, ...]) -> tuple[Array, tuple[Array, ...]]:
    """The multi-indices ``a`` of the Bernstein basis (P, n) in ``iproduct`` order, and per axis
    the binomials ``C(d_i, a_i)`` of each node."""
    nodes = np.array(list(iproduct(*[range(d + 1) for d in deg])), dtype=int).reshape(-1, len(deg))
    combs = tuple(np.array([float(comb(d, int(a))) for a in nodes[:, i]]) for i, d in enumerate(deg))
    for a in (nodes, *combs):
        a.flags.writeable = False
    return nodes, combs


@lru_cache(maxsize=16)
def _unit_axis(grid: int) -> Array:
    """``np.linspace(0, 1, grid)``, cached (read-only)."""
    g = np.linspace(0, 1, grid)
    g.flags.writeable = False
    return g


@lru_cache(maxsize=16)
def _unit_grid(grid: int, n: int) -> Array:
    """The ``grid^n`` points of the uniform grid on [0, 1]^n (C order), shape (grid^n, n)."""
    g = np.stack(np.meshgrid(*[np.linspace(0, 1, grid)] * n, indexing="ij"), axis=-1).reshape(-1, n)
    g.flags.writeable = False
    return g


@dataclass(frozen=True, eq=False)
class BernsteinApprox:
    """``kappa(x) in B(x) + [-eps, eps]`` on the box ``[lo, hi]``; one polynomial per control input.

    ``coeffs`` has shape (m, d_1 + 1, ..., d_n + 1) (Bernstein coefficients, i.e. the
    controller at the grid ``lo + (a / d)(hi - lo)``); ``power`` the same polynomials
    in the monomial basis of the centred ``z = 2 y - 1 in [-1, 1]``.
    """

    lo: Array
    hi: Array
    degree: tuple[int, ...]
    coeffs: Array
    power: Array
    eps: Array
    sampled_error: Array
    lipschitz: float

    def y(self, x: Array) -> Array:
        return (np.asarray(x, dtype=float) - self.lo) / (self.hi - self.lo)

    def __call__(self, x: Array) -> Array:
        """B(x) for points ``x`` (N, n) -> (N, m)."""
        x = np.atleast_2d(np.asarray(x, dtype=float))
        nodes, combs = _nodes(self.degree)
        # every basis function at once: per axis C(d_i, a_i) y_i^a_i (1 - y_i)^(d_i - a_i),
        # multiplied in axis order (the powers computed once per axis and exponent); the
        # points run along the last axis (an (N, 2) array's rows are too short for numpy)
        basis = np.ones((len(nodes), len(x)))
        for i, d in enumerate(self.degree):
            yi = (x[:, i] - self.lo[i]) / (self.hi[i] - self.lo[i])
            up = np.stack([yi**a for a in range(d + 1)])
            down = np.stack([(1 - yi) ** (d - a) for a in range(d + 1)])
            basis = basis * combs[i][:, None] * up[nodes[:, i]] * down[nodes[:, i]]
        coeffs = self.coeffs.reshape(self.coeffs.shape[0], -1)  # (m, P), nodes in iproduct order
        out = np.zeros((coeffs.shape[0], len(x)))
        for k in range(len(nodes)):  # summed in node order
            out += coeffs[:, k][:, None] * basis[k][None, :]
        return out.T

    def on_grid(self, axes: list[Array]) -> Array:
        """B at every point of the tensor grid ``axes[0] x axes[1] x ...`` (C order, as
        :func:`_unit_grid`), shape (prod len(axes_i), m): the values of :meth:`__call__` at
        those points, bit for bit (the same operations on each point, each factor of an
        axis computed once per coordinate instead of once per point)."""
        nodes, combs = _nodes(self.degree)
        basis = np.ones((len(nodes), 1))
        for i, d in enumerate(self.degree):
            yi = (np.asarray(axes[i], dtype=float) - self.lo[i]) / (self.hi[i] - self.lo[i])
            up = np.stack([yi**a for a in range(d + 1)])[nodes[:, i]]
            down = np.stack([(1 - yi) ** (d - a) for a in range(d + 1)])[nodes[:, i]]
            scaled = basis * combs[i][:, None]
            basis = ((scaled[:, :, None] * up[:, None, :]) * down[:, None, :]).reshape(len(nodes), -1)
        coeffs = self.coeffs.reshape(self.coeffs.shape[0], -1)
        out = np.zeros((coeffs.shape[0], basis.shape[1]))
        for k in range(len(nodes)):
            out += coeffs[:, k][:, None] * basis[k][None, :]
        return out.T

    def compose(self, x):
        """B(x) for a Taylor-model state ``x`` (shape (n,)): a TM of shape (m,), without eps."""
        from .arith.taylor import TM

        n = len(self.degree)
        mid, half = 0.5 * (self.lo + self.hi), 0.5 * (self.hi - self.lo)
        ys = [(x[i] - float(mid[i])) * (1.0 / float(half[i])) for i in range(n)]
        powers = []
        for i in range(n):
            p = [x.space.constant(1.0)]
            for _ in range(self.degree[i]):
                p.append(p[-1] * ys[i])
            powers.append(p)
        outs = []
        for k in range(self.power.shape[0]):
            acc = x.space.constant(0.0)
            for j in iproduct(*[range(d + 1) for d in self.degree]):
                c = float(self.power[(k,) + j])
                if c == 0.0:
                    continue
                term = powers[0][j[0]]
                for i in range(1, n):
                    term = term * powers[i][j[i]]
                acc = acc + term * c
            outs.append(acc)
        return TM.stack(outs)


def bernstein_approx(controller, lo: Array, hi: Array, degree: int | tuple[int, ...] = 2, grid: int = 12) -> BernsteinApprox:
    """Bernstein approximation of ``controller`` on ``[lo, hi]`` with the error bound above.

    ``controller(x)`` maps (N, n) to (N, m) and ``controller.lipschitz()`` bounds its
    2-norm Lipschitz constant.  Degenerate (zero-width) axes are widened by 1e-12.
    """
    lo = np.asarray(lo, dtype=float)
    hi = np.asarray(hi, dtype=float)
    width = np.maximum(hi - lo, 1e-12)
    hi = lo + width
    n = lo.size
    deg = (degree,) * n if isinstance(degree, int) else tuple(int(d) for d in degree)
    if len(deg) != n or min(deg) < 1:
        raise ValueError(f"Bernstein degree needs {n} entries >= 1, got {degree}")
    nodes = np.array(list(iproduct(*[range(d + 1) for d in deg])), dtype=float)
    pts = lo + nodes / np.array(deg) * width
    vals = np.asarray(controller(pts), dtype=float).reshape(len(pts), -1)  # (P, m)
    m = vals.shape[1]
    coeffs = vals.T.reshape((m,) + tuple(d + 1 for d in deg))
    power = coeffs.copy()
    for i, d in enumerate(deg):
        T = _bernstein_to_centered(d)
        power = np.moveaxis(np.tensordot(power, T, axes=([i + 1], [0])), -1, i + 1)
    approx = BernsteinApprox(lo, hi, deg, coeffs, power, np.zeros(m), np.zeros(m), 0.0)
    # sampled error on a grid, then the Lipschitz term for the gaps between grid points
    axes = [lo[i] + _unit_axis(grid) * width[i] for i in range(n)]  # the grid's coordinates, axis by axis
    gx = np.empty((grid**n, n))  # lo + _unit_grid(grid, n) * width, a column at a time
    unit = _unit_grid(grid, n)
    for i in range(n):
        gx[:, i] = lo[i] + unit[:, i] * width[i]
    sampled = np.abs(np.asarray(controller(gx), dtype=float).reshape(len(gx), m) - approx.on_grid(axes)).max(axis=0)
    try:
        L_kappa = float(controller.lipschitz(lo, hi))  # local bound on the box, when the controller has one
    except TypeError:
        L_kappa = float(controller.lipschitz())
    L_B = np.zeros(m)
    for k in range(m):
        parts = []
        for i, d in enumerate(deg):
            diff = np.diff(coeffs[k], axis=i)
            parts.append(d * np.abs(diff).max() / width[i])
        L_B[k] = np.linalg.norm(parts)
    half_diag = 0.5 * np.linalg.norm(width / (grid - 1))
    scale = 1.0 + np.abs(vals).max()
    eps = sampled + (L_kappa + L_B) * half_diag * (1 + 1e-9) + 1e-12 * scale
    return BernsteinApprox(lo, hi, deg, coeffs, power, eps, sampled, L_kappa)
