"""Exact checks in rational arithmetic for the tests: a float is a rational, so these decide
"is the point inside" with no tolerance at all.

* :func:`rows_hold` -- ``a . x <= b`` for every row and point, by a floating-point filter
  (a slack beyond a rigorous bound on the dot product's rounding decides) and exact
  :class:`fractions.Fraction` sums where it does not.
* :func:`in_hull` -- ``x in conv(V)``, an exact linear program over every vertex: the
  simplex method in rationals (Bland's rule), warm-started at a basis that HiGHS finds
  (its barycentric coordinates, solved exactly, often settle it at once); it decides
  either way.
"""

from __future__ import annotations

from fractions import Fraction

import numpy as np

_EPS = float(np.finfo(float).eps)


def rows_hold(A, b, X) -> np.ndarray:
    """Per point of ``X``: whether ``A x <= b`` holds exactly (rationals) on every row."""
    A, b, X = np.asarray(A, float), np.asarray(b, float), np.asarray(X, float)
    n = A.shape[1]
    slack = b[None, :] - X @ A.T  # (m, f)
    bound = 2.0 * (n + 2) * _EPS * (np.abs(X) @ np.abs(A).T + np.abs(b)[None, :]) + 1e-300
    ok = slack > bound
    out = np.ones(len(X), bool)
    for i, j in zip(*np.nonzero(~ok)):
        if not out[i]:
            continue
        s = sum((Fraction(float(a)) * Fraction(float(x)) for a, x in zip(A[j], X[i])), Fraction(0))
        if s > Fraction(float(b[j])):
            out[i] = False
    return out


def _pivot(T: list[list[Fraction]], row: int, col: int) -> None:
    p = T[row][col]
    T[row] = [v / p for v in T[row]]
    for i in range(len(T)):
        if i != row and T[i][col] != 0:
            f = T[i][col]
            T[i] = [a - f * c for a, c in zip(T[i], T[row])]


def _minimise(T: list[list[Fraction]], basis: list[int], cost: list[Fraction]) -> Fraction:
    """The simplex method (Bland's rule, so it ends) on a tableau in canonical form for
    ``basis`` (last column the right-hand side, feasible); returns the minimum of ``cost``."""
    k, cols = len(T), len(T[0]) - 1
    while True:
        red = cost[:] + [Fraction(0)]
        for i in range(k):
            cb = cost[basis[i]]
            if cb:
                for j in range(cols + 1):
                    red[j] -= cb * T[i][j]
        enter = next((j for j in range(cols) if red[j] < 0), None)  # the lowest index
        if enter is None:
            return -red[cols]
        _, _, leave = min((T[i][cols] / T[i][enter], basis[i], i) for i in range(k) if T[i][enter] > 0)
        _pivot(T, leave, enter)
        basis[leave] = enter


def _rational(V, x) -> tuple[list[list[Fraction]], list[Fraction]]:
    """``[V^T; 1] lam = [x; 1]`` in rationals."""
    m, n = V.shape
    M = [[Fraction(float(V[j, i])) for j in range(m)] for i in range(n)] + [[Fraction(1)] * m]
    return M, [Fraction(float(v)) for v in x] + [Fraction(1)]


def _from_basis(x, V, basis: list[int]) -> bool | None:
    """Exact phase 1 warm-started at ``basis`` (n + 1 columns): None when the basis is singular.

    With ``lam_B = M_B^-1 r`` not all >= 0, one artificial column ``-u``, ``u = M_B 1``,
    makes ``lam = lam_B + t 1`` feasible at ``t = -min lam_B``; minimising ``t`` reaches 0
    exactly when ``x`` is in the hull.
    """
    M, r = _rational(V, x)
    k, m = len(M), len(M[0])
    u = [sum((M[i][j] for j in basis), Fraction(0)) for i in range(k)]
    T = [M[i] + [-u[i], r[i]] for i in range(k)]
    for row, col in enumerate(basis):  # canonical form for the basis
        piv = next((i for i in range(row, k) if T[i][col] != 0), None)
        if piv is None:
            return None
        T[row], T[piv] = T[piv], T[row]
        _pivot(T, row, col)
    lam = [T[i][m + 1] for i in range(k)]
    if all(v >= 0 for v in lam):
        return True
    out = min(range(k), key=lambda i: (lam[i], i))  # t enters, the most negative leaves
    _pivot(T, out, m)
    basis = basis[:]
    basis[out] = m
    cost = [Fraction(0)] * m + [Fraction(1)]
    return _minimise(T, basis, cost) == 0


def _bases(x, V, rng, tries: int = 3):
    """Bases of ``[V^T; 1] lam = [x; 1]`` from HiGHS on generic objectives."""
    from scipy.optimize import linprog

    m, n = V.shape
    # searched in whitened coordinates, where a thin direction is as wide as any (HiGHS's
    # tolerances cannot see 1e-14); what is decided is decided in rationals
    c = V.mean(axis=0)
    _, sv, vt = np.linalg.svd(V - c, full_matrices=False)
    Wt = vt.T / np.maximum(sv, 1e-300)
    Aw = np.vstack([((V - c) @ Wt).T, np.ones(m)])
    bw = np.r_[(x - c) @ Wt, 1.0]
    for _ in range(tries):
        res = linprog(rng.normal(size=m), A_eq=Aw, b_eq=bw, bounds=(0, None), method="highs-ds")
        if res.status != 0:
            continue
        basis: list[int] = []
        for j in np.argsort(-res.x):  # the solution's support first, then columns that keep full rank
            if np.linalg.matrix_rank(Aw[:, basis + [int(j)]]) == len(basis) + 1:
                basis.append(int(j))
            if len(basis) == n + 1:
                yield basis
                break


def _cold(x, V) -> bool:
    """Exact phase 1 from the artificial basis (every vertex a column)."""
    M, r = _rational(V, x)
    k, m = len(M), len(M[0])
    for i in range(k):
        if r[i] < 0:
            M[i], r[i] = [-v for v in M[i]], -r[i]
    T = [M[i] + [Fraction(int(i == a)) for a in range(k)] + [r[i]] for i in range(k)]
    cost = [Fraction(0)] * m + [Fraction(1)] * k
    return _minimise(T, [m + i for i in range(k)], cost) == 0


def _decide(x, V, rng) -> bool:
    bases = list(_bases(x, V, rng))
    # first on the vertices those bases use (inside their hull is inside V's; far fewer columns)
    cols = sorted({j for b in bases for j in b})
    where = {j: i for i, j in enumerate(cols)}
    for basis in bases:
        if _from_basis(x, V[cols], [where[j] for j in basis]):
            return True
    for basis in bases:
        verdict = _from_basis(x, V, basis)
        if verdict is not None:
            return verdict
    return _cold(x, V)


def in_hull(X, V, seed: int = 0) -> np.ndarray:
    """Per point of ``X``: whether it lies in ``conv(V)``, decided exactly."""
    X, V = np.atleast_2d(np.asarray(X, float)), np.asarray(V, float)
    rng = np.random.default_rng(seed)
    return np.array([_decide(x, V, rng) for x in X])
