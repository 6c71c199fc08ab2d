"""Geometry for drawing: 2-D polygons of sets and flowpipes (docs/design.md, principle 9).

The viewer turns these vertex arrays into scene nodes and holds no set math of its
own.  Sets of more than two dimensions are drawn as projections onto a chosen pair
of coordinates ``dims``.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from .reach.result import Flowpipe
from .sets import AnySet, Box, HalfSpace, _halfplane_polygon, hulls_2d

Array = NDArray[np.float64]

__all__ = ["polygon", "hull_polygons", "flowpipe_polygons", "scene_window", "clip_polygons"]


def _ccw_rings(geoms, keep_degenerate: bool) -> list[Array]:
    """Vertices (CCW, not closed) of shapely polygons; other geometries give their
    coordinates when ``keep_degenerate``, else an empty (0, 2) array."""
    import shapely

    n = len(geoms)
    is_poly = shapely.get_type_id(geoms) == 3
    ccw = np.ones(n, dtype=bool)
    if is_poly.any():
        ccw[is_poly] = shapely.is_ccw(shapely.get_exterior_ring(geoms[is_poly]))
    coords, index = shapely.get_coordinates(geoms, return_index=True)
    parts = np.split(coords, np.cumsum(np.bincount(index, minlength=n))[:-1])
    out = []
    for k, ring in enumerate(parts):
        if is_poly[k]:
            ring = ring[:-1] if ccw[k] else ring[:-1][::-1]  # drop the closing point
        elif not keep_degenerate:
            ring = np.zeros((0, 2))
        out.append(ring)
    return out


def hull_polygons(point_sets: list[Array]) -> list[Array]:
    """Counter-clockwise hull vertices (not closed) of many 2-D point sets, batched."""
    if not point_sets:
        return []
    return _ccw_rings(hulls_2d(point_sets), keep_degenerate=True)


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



def clip_polygons(polys: list[Array], window: tuple[Array, Array]) -> list[Array]:
    """Convex polygons clipped to the rectangle ``window = (lo, hi)`` (batched; CCW, not closed).

    A polygon entirely outside comes back empty (shape (0, 2)).
    """
    import shapely

    if not polys:
        return []
    (x0, y0), (x1, y1) = (np.asarray(w, dtype=float) for w in window)
    geoms = hulls_2d([p if len(p) else np.zeros((1, 2)) for p in polys])
    rings = _ccw_rings(shapely.clip_by_rect(geoms, x0, y0, x1, y1), keep_degenerate=False)
    return [r if len(p) else np.zeros((0, 2)) for r, p in zip(rings, polys)]
