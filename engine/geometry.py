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

__all__ = ["polygon", "hull_polygons", "flowpipe_polygons", "scene_window", "clip_polygons"]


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
