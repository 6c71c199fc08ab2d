"""Sets from Taylor models: the polytopes a verifier draws and checks, each enclosing every state
of its model (a parallelotope of the linear part plus a box of the rest, clipped by the range;
cell by cell where asked), and a sub-step's model cut into time pieces."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from ..arith.interval import Interval
from ..arith.taylor import TM, reexpand, space
from ..sets import Box, Polytope, cube_corners

Array = NDArray[np.float64]
EPS = np.finfo(float).eps

__all__ = ["enclosure", "time_pieces", "cell_models", "subdivided_box", "subdivided_points", "hull_in_box"]


def cell_models(t: TM, with_time: bool, k: int):
    """The polynomial of ``t`` re-expanded on each of ``k^vars`` cells of its domain.

    A cell is ``z_v = c_v + r_v eta_v`` with ``eta in [-1, 1]^vars`` (xi: ``[-1, 1]``
    cut in ``k``; tau: ``[0, h]`` cut in ``k``), one :func:`engine.arith.taylor.reexpand` per
    variable for all cells at once (its error bound carried from variable to variable; here
    ``|c_v| + r_v <= 1``, so it only adds).  Returns ``(const (C, n), lin (C, n, vars),
    rest_lo, rest_hi (C, n))``, where ``rest`` bounds the terms of degree >= 2 over
    ``eta in [-1, 1]^vars`` plus the re-expansion's error; the model's remainder is not included.
    """
    sp = t.space
    nv, n = sp.n_vars, t.shape[0]
    cells = np.stack(np.meshgrid(*[np.arange(k)] * nv, indexing="ij"), axis=-1).reshape(-1, nv)
    C = len(cells)
    q = np.broadcast_to(t.c, (C,) + t.c.shape)
    err = np.zeros((C, n))
    for v in range(nv):
        if with_time and v == nv - 1:
            c = sp.h * (2 * cells[:, v] + 1) / (2 * k)
            r = np.full(C, sp.h / (2 * k))
        else:
            c = -1.0 + (2 * cells[:, v] + 1) / k
            r = np.full(C, 1.0 / k)
        q, err = reexpand(sp, q, v, c[:, None], r[:, None], err)
    const = q[:, :, 0]
    lin = q[:, :, [sp.index[tuple(e)] for e in np.eye(nv, dtype=int)]]  # every variable's, tau's too
    high = sp.degree >= 2
    even = np.all(sp.exps % 2 == 0, axis=1)
    mlo = np.where(even, 0.0, -1.0)[high]
    qh = q[:, :, high]
    slack = (sp.M + 1) * EPS * np.abs(qh).sum(axis=-1)  # the sums below, rounded
    rest_lo = np.minimum(qh * mlo, qh).sum(axis=-1)
    rest_hi = np.maximum(qh * mlo, qh).sum(axis=-1)
    return const, lin, rest_lo - err - slack, rest_hi + err + slack


def time_pieces(t: TM, k: int) -> list[TM]:
    """``t`` (a model in ``(xi, tau)``, ``tau in [0, h]``) as ``k`` models, piece ``j`` in ``(xi, s)``
    with ``tau = j h / k + s``, ``s in [0, h / k]``: the same polynomial re-expanded
    (:func:`engine.arith.taylor.reexpand`), the same remainder (valid on all of ``[0, h]``) widened
    by the re-expansion's error bound (every monomial is at most 1 on the piece's domain, so the
    coefficients' summed error bounds the value's).
    """
    sp = t.space
    if k == 1:
        return [t]
    sub = space(sp.n_xi, sp.order, sp.h / k)
    flat = t.c.reshape(-1, sp.M)
    out = []
    for j in range(k):
        c, err = reexpand(sp, flat, sp.n_vars - 1, j * sp.h / k, 1.0)
        rem = t.rem + Interval._raw(-err.reshape(t.shape), err.reshape(t.shape))
        out.append(TM(sub, c.reshape(t.shape + (sub.M,)), rem))
    return out


def subdivided_box(t: TM, with_time: bool, k: int):
    """A box enclosing ``t`` over its domain: the hull of the per-cell interval bounds (tighter than ``t.range()``)."""
    const, lin, rlo, rhi = cell_models(t, with_time, k)
    g = np.abs(lin).sum(axis=-1)
    lo = (const - g + rlo).min(axis=0) + t.rem.lo
    hi = (const + g + rhi).max(axis=0) + t.rem.hi
    slack = 4 * EPS * (np.abs(lo) + np.abs(hi))
    return lo - slack, hi + slack


def subdivided_points(t: TM, with_time: bool, k: int) -> Array:
    """Points whose convex hull encloses ``t``: per cell, the corners of its parallelotope plus the box of the rest."""
    const, lin, rlo, rhi = cell_models(t, with_time, k)
    C, n, nv = lin.shape
    signs = cube_corners(nv)
    box = np.where(cube_corners(n)[None, :, :] > 0, (rhi + t.rem.hi)[:, None, :], (rlo + t.rem.lo)[:, None, :])  # (C, 2^n, n)
    par = const[:, None, :] + np.einsum("sv,cnv->csn", signs, lin)  # (C, 2^nv, n)
    pts = (par[:, :, None, :] + box[:, None, :, :]).reshape(-1, n)
    mag = np.abs(pts).max(axis=0)
    return pts, 8 * EPS * (mag + 1.0)


def enclosure(t: TM, with_time: bool, cells: int = 1) -> Polytope:
    """Polytope enclosure of a TM vector: parallelotope of its linear part ⊕ box, clipped by its range.

    ``cells > 1``: the domain is cut into ``k^vars`` cells (``k <= cells``, at most 64
    cells) and the model re-expanded on each (:func:`cell_models`); the box is then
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
        slo, shi = subdivided_box(t, with_time, k)
        lo, hi = np.maximum(lo, slo), np.minimum(hi, shi)
        if n == 2:
            pts, slack = subdivided_points(t, with_time, k)
            pts = (pts[:, None, :] + np.array([[-1, -1], [-1, 1], [1, -1], [1, 1]]) * slack).reshape(-1, 2)
    if n == 2:
        from ..polygons import clip_polygons, hull_polygons, polygon_area

        clipped = clip_polygons(hull_polygons([pts]), (lo, hi))[0]
        if polygon_area(clipped) > 0:  # not flat (the shoelace: a convex hull here cost a tenth of learning)
            return Polytope(clipped)
        return Box(lo, hi).to_polytope()
    if k == 1 or (np.all(pts.min(axis=0) >= lo) and np.all(pts.max(axis=0) <= hi)):
        return Polytope(pts)  # the range box holds the parallelotope: nothing to cut
    return hull_in_box(pts, lo, hi)


def hull_in_box(pts: Array, lo: Array, hi: Array) -> Polytope:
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
