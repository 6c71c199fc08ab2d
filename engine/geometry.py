"""Geometry for drawing: 2-D polygons of sets and flowpipes (docs/design.md, principle 9).

The viewer turns these vertex arrays into scene nodes and holds no set math of its
own.  Sets of more than two dimensions are drawn as projections onto a chosen pair
of coordinates ``dims``.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from .polygons import clip_polygons, hull_polygons  # clip_polygons: re-exported for the viewer
from .reach.result import Flowpipe
from .sets import AnySet, Box, HalfSpace, _halfplane_polygon

Array = NDArray[np.float64]

__all__ = ["polygon", "hull_polygons", "flowpipe_polygons", "scene_window", "clip_polygons", "set_bounds", "sets_bounds", "flowpipe_bounds",
           "slice_grid", "level_polygons"]


def polygon(s: AnySet, dims: tuple[int, int] = (0, 1), window: tuple[Array, Array] | None = None) -> Array:
    """The projection of ``s`` onto coordinates ``dims`` as CCW vertices.

    A half-space is clipped to ``window = (lo, hi)`` (2-D bounds in ``dims``); one
    whose normal has components outside ``dims`` projects onto the whole plane.
    """
    i, j = dims
    if isinstance(s, HalfSpace):
        if window is None:
            raise ValueError("a half-space needs a window to be drawn")
        a = s.a
        others = np.delete(a, [i, j])
        lo, hi = (np.asarray(w, dtype=float) for w in window)
        if np.any(others != 0):
            return Box(lo, hi).vertices()
        import shapely

        poly = _halfplane_polygon(HalfSpace(a[[i, j]], s.b), lo, hi)
        if poly.is_empty:
            return np.zeros((0, 2))
        return hull_polygons([shapely.get_coordinates(poly)])[0]
    pts = s.vertices() if isinstance(s, Box) else s.points
    return hull_polygons([pts[:, [i, j]]])[0]


def flowpipe_polygons(fp: Flowpipe, kind: str = "interval", dims: tuple[int, int] = (0, 1)) -> list[Array]:
    """Polygons of every time-interval (``kind="interval"``) or time-point set."""
    sets = fp.time_interval_sets if kind == "interval" else fp.time_point_sets
    i, j = dims
    return hull_polygons([s.points[:, [i, j]] for s in sets])


def scene_window(sets: list[AnySet], dims: tuple[int, int] = (0, 1), pad: float = 0.08) -> tuple[Array, Array]:
    """Bounds in ``dims`` enclosing the bounded ``sets``, padded by ``pad`` of the extent."""
    i, j = dims
    boxes = [s.bounds() for s in sets if s.bounded]
    lo = np.min([b[0][[i, j]] for b in boxes], axis=0)
    hi = np.max([b[1][[i, j]] for b in boxes], axis=0)
    ext = np.maximum(hi - lo, 1e-9)
    return lo - pad * ext, hi + pad * ext


def set_bounds(s: AnySet) -> tuple[Array, Array]:
    """Bounds ``lo <= x <= hi`` (each shape (n,)) holding every point of ``s``, per coordinate.

    A box gives its own; a polytope the offsets of its covering half-spaces ``+-e_i``
    (:meth:`engine.sets.Polytope.covering_halfspaces`: no point of the set lies outside, its
    rounding allowance included, the box :func:`engine.reach.result.set_to_json` writes); a
    half-space ``a . x <= b`` bounds ``x_i`` on one side when ``a`` is ``a_i e_i`` and no
    coordinate otherwise.  ``-inf`` / ``+inf`` where ``s`` leaves a side free."""
    if isinstance(s, Box):
        return s.lo.copy(), s.hi.copy()
    n = s.dim
    if isinstance(s, HalfSpace):
        lo, hi = np.full(n, -np.inf), np.full(n, np.inf)
        nz = np.flatnonzero(s.a)
        if len(nz) == 1:
            i = int(nz[0])
            (hi if s.a[i] > 0 else lo)[i] = s.b / s.a[i]
        return lo, hi
    eye = np.eye(n)
    _, b = s.covering_halfspaces(np.vstack([eye, -eye]))
    return -b[n:], b[:n]


def flowpipe_bounds(fp: Flowpipe, kind: str = "interval") -> tuple[Array, Array]:
    """Every state's bounds per period: ``lo[k], hi[k]`` (shape (H, n)) hold the time-interval set
    of period ``k`` (``kind="interval"``: every state over ``[k T, (k + 1) T]``), or, for
    ``kind="point"``, the time-point set of instant ``k`` (shape (H + 1, n)); :func:`set_bounds`
    of each set, so the band of a state over time encloses it soundly (the field's time plot)."""
    return sets_bounds(fp.time_interval_sets if kind == "interval" else fp.time_point_sets, fp.time_point_sets[0].dim)


def sets_bounds(sets: list[AnySet], n: int) -> tuple[Array, Array]:
    """:func:`set_bounds` of each of ``sets`` (of ``n`` states) stacked: ``lo, hi`` of shape (len(sets), n)."""
    if not sets:
        return np.zeros((0, n)), np.zeros((0, n))
    lo, hi = zip(*(set_bounds(s) for s in sets))
    return np.array(lo), np.array(hi)


def slice_grid(h, dims: tuple[int, int], window: tuple[Array, Array], at: Array, n: int = 121) -> tuple[Array, Array, Array]:
    """``h`` (a function of states ``(..., N)`` giving one value per state) on an ``n x n`` grid of the
    2-D ``window = (lo, hi)`` in coordinates ``dims``, every other state at the slice point ``at`` (N,):
    ``xs`` (n,), ``ys`` (n,) and ``values[r, c] = h(x)`` with ``x_dims = (xs[c], ys[r])`` (NaN where ``h``
    is undefined or not finite)."""
    lo, hi = (np.asarray(w, dtype=float) for w in window)
    xs, ys = np.linspace(lo[0], hi[0], n), np.linspace(lo[1], hi[1], n)
    X = np.broadcast_to(np.asarray(at, dtype=float), (n, n, len(at))).copy()
    X[..., dims[0]] = xs[None, :]
    X[..., dims[1]] = ys[:, None]
    with np.errstate(all="ignore"):
        v = np.asarray(h(X), dtype=float)
    return xs, ys, np.where(np.isfinite(v), v, np.nan)


def level_polygons(values: Array, xs: Array, ys: Array) -> tuple[list[Array], Array]:
    """The region ``values > 0`` of a grid (:func:`slice_grid`) as convex polygons, and its boundary.

    Marching squares with linear interpolation along the cells' edges: in a cell, the region is the
    polygon through its positive corners and the points where an edge changes sign (its vertices lie
    on the cell's boundary in cyclic order, so it is convex; a saddle joins the positive corners); the
    boundary is each such polygon's edges between two sign changes (segments ``(M, 2, 2)``).  Runs of
    cells positive at every corner are merged into one rectangle per grid row.  NaN counts as not
    positive.  The boundary lies within one cell of the true level set ``h = 0`` wherever ``h`` is
    continuous (each end of a segment is on an edge whose ends have opposite signs)."""
    v = np.asarray(values, dtype=float)
    pos = v > 0  # NaN: False
    corners = np.stack([pos[:-1, :-1], pos[:-1, 1:], pos[1:, 1:], pos[1:, :-1]])  # (4, ny-1, nx-1), CCW
    full, some = corners.all(axis=0), corners.any(axis=0)
    polys: list[Array] = []
    for r in range(full.shape[0]):  # rows of full cells: one rectangle per run
        row = np.concatenate([[False], full[r], [False]]).astype(np.int8)
        d = np.diff(row)
        for c0, c1 in zip(np.flatnonzero(d == 1), np.flatnonzero(d == -1)):
            polys.append(np.array([[xs[c0], ys[r]], [xs[c1], ys[r]], [xs[c1], ys[r + 1]], [xs[c0], ys[r + 1]]]))
    segs = []
    offsets = ((0, 0), (0, 1), (1, 1), (1, 0))  # (row, column) of corners 0..3
    for r, c in zip(*np.nonzero(some & ~full)):
        pts = [np.array([xs[c + dc], ys[r + dr]]) for dr, dc in offsets]
        val = [v[r + dr, c + dc] for dr, dc in offsets]
        sgn = [bool(pos[r + dr, c + dc]) for dr, dc in offsets]
        poly, crossing = [], []
        for a in range(4):
            b = (a + 1) % 4
            if sgn[a]:
                poly.append(pts[a])
                crossing.append(False)
            if sgn[a] != sgn[b]:
                va, vb = val[a], val[b]
                t = va / (va - vb) if np.isfinite(va) and np.isfinite(vb) and va != vb else 0.5
                poly.append(pts[a] + min(max(t, 0.0), 1.0) * (pts[b] - pts[a]))
                crossing.append(True)
        polys.append(np.array(poly))
        m = len(poly)
        segs += [(poly[k], poly[(k + 1) % m]) for k in range(m) if crossing[k] and crossing[(k + 1) % m]]
    return polys, np.array(segs, dtype=float).reshape(-1, 2, 2)
