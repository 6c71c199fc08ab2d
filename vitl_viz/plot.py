"""Data coordinates to viser's world units, axes with ticks, and polygon meshes.

viser has no 2-D plot: the scene is drawn in the z = 0 plane seen from +z.  A
parent frame's scale does not scale its children, so data coordinates (ACC: s in
[115, 158] m, v in [22, 57] m/s) are mapped here to a ``width x height`` rectangle
centred at the origin.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

Array = NDArray[np.float64]


def nice_ticks(lo: float, hi: float, target: int = 6) -> Array:
    """Round tick values (1, 2, 5 x 10^k steps) inside [lo, hi]."""
    span = hi - lo
    if not span > 0:
        return np.array([lo])
    raw = span / max(target - 1, 1)
    mag = 10 ** math.floor(math.log10(raw))
    step = min((m * mag for m in (1, 2, 5, 10) if m * mag >= raw), default=10 * mag)
    first = math.ceil(lo / step) * step
    return np.arange(first, hi + 1e-9 * span, step)


def fan_faces(k: int) -> NDArray[np.uint32]:
    """Triangles of a convex polygon with ``k`` vertices (a fan from vertex 0)."""
    if k < 3:
        return np.zeros((0, 3), dtype=np.uint32)
    i = np.arange(1, k - 1, dtype=np.uint32)
    return np.stack([np.zeros_like(i), i, i + 1], axis=1)


def closed_edges(poly: Array) -> Array:
    """Segments (k, 2, 2) of a closed polygon outline."""
    return np.stack([poly, np.roll(poly, -1, axis=0)], axis=1)


class PlotFrame:
    """Affine map from the data window ``[lo, hi]`` (2-D) onto a ``width x height`` rectangle."""

    def __init__(self, lo: Array, hi: Array, width: float = 2.0, height: float = 1.5):
        self.lo = np.asarray(lo, dtype=float)
        self.hi = np.asarray(hi, dtype=float)
        self.width, self.height = width, height
        ext = np.maximum(self.hi - self.lo, 1e-12)
        self.scale = np.array([width, height]) / ext

    def world(self, xy: Array, z: float = 0.0) -> NDArray[np.float32]:
        """(k, 2) data points to (k, 3) world points, clipped to 50 widths (float32 precision)."""
        xy = np.asarray(xy, dtype=float).reshape(-1, 2)
        w = (xy - self.lo) * self.scale - np.array([self.width, self.height]) / 2
        w = np.clip(w, -50 * self.width, 50 * self.width)
        return np.column_stack([w, np.full(len(w), z)]).astype(np.float32)

    def data(self, world_xy: Array) -> Array:
        """Inverse of :meth:`world` (in the plane): world (k, 2) to data coordinates."""
        w = np.asarray(world_xy, dtype=float).reshape(-1, 2)
        return (w + np.array([self.width, self.height]) / 2) / self.scale + self.lo

    def world_segments(self, seg: Array, z: float = 0.0) -> NDArray[np.float32]:
        """(k, 2, 2) data segments to (k, 2, 3) world segments."""
        return self.world(seg.reshape(-1, 2), z).reshape(-1, 2, 3)

    def axes(self, n_ticks: int = 6) -> tuple[Array, list[tuple[str, Array, str]]]:
        """Frame and tick segments (data coordinates) and tick labels ``(text, position, anchor)``."""
        (x0, y0), (x1, y1) = self.lo, self.hi
        box = np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]])
        segs = [closed_edges(box)]
        labels: list[tuple[str, Array, str]] = []
        tx = (y1 - y0) * 0.015
        ty = (x1 - x0) * 0.015
        for x in nice_ticks(x0, x1, n_ticks):
            segs.append(np.array([[[x, y0], [x, y0 + tx]]]))
            labels.append((f"{x:g}", np.array([x, y0 - tx]), "top-center"))
        for y in nice_ticks(y0, y1, n_ticks):
            segs.append(np.array([[[x0, y], [x0 + ty, y]]]))
            labels.append((f"{y:g}", np.array([x0 - ty, y]), "center-right"))
        return np.concatenate(segs), labels


VIRIDIS = np.array([[68, 1, 84], [59, 82, 139], [33, 145, 140], [94, 201, 98], [253, 231, 37]], dtype=float)


def time_colour(s) -> NDArray[np.uint8]:
    """Colours for fractions ``s`` in [0, 1] of the horizon, early (deep blue) to late (yellow), viridis-like.

    The colour runs on a square-root scale of time: a flowpipe's early periods are its
    large, well-separated sets and the late ones shrink into the goal, so a linear
    scale spent most of its hues on sets a few pixels wide while the visible part of
    the tube showed one purple (the colour bar in the legend is drawn on a linear time
    axis with these colours, so it reads true).
    """
    t = np.sqrt(np.clip(np.asarray(s, dtype=float).reshape(-1), 0.0, 1.0))
    pos = t * (len(VIRIDIS) - 1)
    i = np.minimum(pos.astype(int), len(VIRIDIS) - 2)
    f = (pos - i)[:, None]
    return ((1 - f) * VIRIDIS[i] + f * VIRIDIS[i + 1]).astype(np.uint8)


def time_colours(n: int) -> NDArray[np.uint8]:
    """``n`` colours for the periods ``0..n-1`` (:func:`time_colour` of ``k / (n - 1)``)."""
    return time_colour(np.linspace(0, 1, max(n, 1)))


def clip_segments(seg: Array, lo: Array, hi: Array) -> Array:
    """Segments (k, 2, 2) clipped to the rectangle ``[lo, hi]`` (Liang-Barsky); those wholly
    outside, or with a non-finite end, are dropped.

    A segment ``p + t d``, ``t in [0, 1]``, is inside where ``lo <= p + t d <= hi``: each of
    the four inequalities bounds ``t`` from below (entering) or above (leaving).
    """
    seg = np.asarray(seg, dtype=float).reshape(-1, 2, 2)
    seg = seg[np.all(np.isfinite(seg), axis=(1, 2))]
    p, d = seg[:, 0], seg[:, 1] - seg[:, 0]
    t0, t1 = np.zeros(len(seg)), np.ones(len(seg))
    keep = np.ones(len(seg), bool)
    with np.errstate(divide="ignore", invalid="ignore"):
        for q, r in ((-d, p - lo), (d, hi - p)):  # q t <= r per axis
            for ax in range(2):
                qa, ra = q[:, ax], r[:, ax]
                par = qa == 0
                keep &= ~(par & (ra < 0))
                t = ra / qa
                t0 = np.where(~par & (qa < 0), np.maximum(t0, t), t0)
                t1 = np.where(~par & (qa > 0), np.minimum(t1, t), t1)
    keep &= t0 <= t1
    p, d, t0, t1 = p[keep], d[keep], t0[keep], t1[keep]
    return np.stack([p + t0[:, None] * d, p + t1[:, None] * d], axis=1)


def in_convex(poly: Array, point: Array, tol: float = 1e-12) -> bool:
    """Whether ``point`` lies in the convex CCW polygon ``poly`` (edges' cross products >= 0)."""
    poly = np.asarray(poly, dtype=float)
    if len(poly) < 3:
        return False
    e = np.roll(poly, -1, axis=0) - poly
    w = np.asarray(point, dtype=float) - poly
    scale = max(float(np.max(np.abs(e))), 1e-300) ** 2
    return bool(np.all(e[:, 0] * w[:, 1] - e[:, 1] * w[:, 0] >= -tol * scale))


def screen_to_plane(u: float, v: float, position: Array, wxyz: Array, fov: float, aspect: float) -> Array | None:
    """World point on z = 0 under the screen point ``(u, v)`` (0..1, OpenCV image convention).

    viser's camera looks along its local +z with +y down; a pixel's ray in the camera frame
    is ``((2u - 1) tan(fov/2) aspect, (2v - 1) tan(fov/2), 1)`` for the vertical ``fov``.
    """
    w, x, y, z = (float(c) for c in wxyz)
    R = np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ])
    t = math.tan(fov / 2)
    d = R @ np.array([(2 * u - 1) * t * aspect, (2 * v - 1) * t, 1.0])
    o = np.asarray(position, dtype=float)
    if abs(d[2]) < 1e-12:
        return None
    s = -o[2] / d[2]
    return None if s < 0 else (o + s * d)[:2]


def rgb_css(c) -> str:
    return f"rgb({int(c[0])}, {int(c[1])}, {int(c[2])})"
