"""Batched 2-D convex polygons: hulls of point sets and clipping to a rectangle.

Set math the verifiers need (the Taylor verifier's 2-D enclosures) and the drawing
code reuses; it lives here, below :mod:`engine.reach`, so that verifiers do not
import drawing code (:mod:`engine.geometry` re-exports these).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from .sets import hulls_2d

Array = NDArray[np.float64]

__all__ = ["hull_polygons", "clip_polygons", "polygon_area"]


def _ccw_rings(geoms, keep_degenerate: bool) -> list[Array]:
    """Vertices (CCW, not closed) of shapely polygons; other geometries give their
    coordinates when ``keep_degenerate``, else an empty (0, 2) array."""
    import shapely

    n = len(geoms)
    if n == 1:  # one geometry (a verifier's enclosure): the same rings without the batch bookkeeping
        coords = shapely.get_coordinates(geoms)
        if shapely.get_type_id(geoms)[0] == 3:
            return [coords[:-1] if shapely.is_ccw(shapely.get_exterior_ring(geoms))[0] else coords[:-1][::-1]]
        return [coords if keep_degenerate else np.zeros((0, 2))]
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


def polygon_area(ring: Array) -> float:
    """Area of a simple polygon given by its vertices in order (the shoelace formula; 0 below 3 vertices)."""
    r = np.asarray(ring, dtype=float).reshape(-1, 2)
    if len(r) < 3:
        return 0.0
    x, y = r[:, 0] - r[0, 0], r[:, 1] - r[0, 1]  # about the first vertex: less cancellation far from 0
    xn, yn = np.concatenate((x[1:], x[:1])), np.concatenate((y[1:], y[:1]))  # np.roll(., -1), without its overhead
    return float(0.5 * abs(np.dot(x, yn) - np.dot(y, xn)))
