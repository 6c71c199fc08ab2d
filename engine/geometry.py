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

__all__ = ["polygon", "hull_polygons", "flowpipe_polygons", "scene_window", "clip_polygons", "set_bounds", "sets_bounds", "flowpipe_bounds"]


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
