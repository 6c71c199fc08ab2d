"""Sets in R^n: boxes, half-spaces and convex polytopes.

A set knows nothing of dynamics (docs/design.md, principle 1).  Three kinds cover
every scene so far:

* :class:`Box`        ``{x : lo <= x <= hi}``
* :class:`HalfSpace`  ``{x : a . x <= b}`` (unbounded; e.g. ACC's ``s <= 120``)
* :class:`Polytope`   ``conv(points)``, with vertices and an H-representation
  ``{x : A x <= b}`` built on demand by :func:`sound_hull`: both hold every point,
  flat and nearly flat sets included (Qhull alone drops extreme points of those).

The operations the metrics and verifiers need are free functions so that they
dispatch on both arguments: :func:`intersects`, :func:`contains`,
:func:`intersection_volume`, :func:`distance`.  In two dimensions they are
computed exactly with shapely; in higher dimensions with linear/quadratic
programs.  Every bounded set exposes ``vertices()`` for drawing.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property, lru_cache

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .hull import Facets as _Facets
from .hull import HullFailed as _HullFailed
from .hull import column_max as _column_max
from .hull import space_hull

Array = NDArray[np.float64]

__all__ = [
    "Box",
    "HalfSpace",
    "Polytope",
    "SetError",
    "Hull",
    "sound_hull",
    "support_points",
    "intersects",
    "intersection",
    "contains",
    "intersection_volume",
    "distance",
    "set_from_json",
]


class SetError(ValueError):
    """A set was defined with bad data (empty, unbounded where it must not be, NaN)."""


def cube_corners(n: int) -> Array:
    """The 2^n corners of [-1, 1]^n, shape (2^n, n) (a fresh array: callers may write to it)."""
    return _cube_corners(n).copy(order="K")


@lru_cache(maxsize=32)
def _cube_corners(n: int) -> Array:
    return np.array(np.meshgrid(*[[-1.0, 1.0]] * n, indexing="ij")).reshape(n, -1).T


def _finite(x: ArrayLike, what: str) -> Array:
    a = np.asarray(x, dtype=float)
    if not np.all(np.isfinite(a)):
        raise SetError(f"{what} must be finite numbers, got {a.tolist()}")
    return a


# --------------------------------------------------------------------------- sets


@dataclass(frozen=True, eq=False)
class Box:
    """Axis-aligned box ``[lo_1, hi_1] x ... x [lo_n, hi_n]``."""

    lo: Array
    hi: Array

    def __init__(self, lo: ArrayLike, hi: ArrayLike):
        lo_a = _finite(lo, "box lower bounds").reshape(-1)
        hi_a = _finite(hi, "box upper bounds").reshape(-1)
        if lo_a.shape != hi_a.shape or lo_a.size == 0:
            raise SetError(f"box bounds must have one shared length, got {lo_a.size} and {hi_a.size}")
        if np.any(lo_a > hi_a):
            raise SetError(f"box is empty: lower {lo_a.tolist()} exceeds upper {hi_a.tolist()}")
        object.__setattr__(self, "lo", lo_a)
        object.__setattr__(self, "hi", hi_a)

    bounded = True

    @property
    def dim(self) -> int:
        return self.lo.size

    @property
    def center(self) -> Array:
        return 0.5 * (self.lo + self.hi)

    @property
    def radius(self) -> Array:
        return 0.5 * (self.hi - self.lo)

    @property
    def volume(self) -> float:
        return float(np.prod(self.hi - self.lo))

    def halfspaces(self) -> tuple[Array, Array]:
        """H-representation ``A x <= b`` (2n rows)."""
        eye = np.eye(self.dim)
        return np.vstack([eye, -eye]), np.concatenate([self.hi, -self.lo])

    def vertices(self) -> Array:
        """The 2^n corners, shape (2^n, n).  In 2-D in counter-clockwise order."""
        if self.dim == 2:
            (x0, y0), (x1, y1) = self.lo, self.hi
            return np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]])
        return np.where(cube_corners(self.dim) > 0, self.hi, self.lo)  # exact bounds, no rounding

    def contains_points(self, x: ArrayLike, tol: float = 0.0) -> NDArray[np.bool_]:
        x = np.asarray(x, dtype=float)
        return np.all((x >= self.lo - tol) & (x <= self.hi + tol), axis=-1)

    def map_unit(self, u: ArrayLike) -> Array:
        """Map points of the unit cube [0, 1]^n affinely onto the box."""
        return self.lo + np.asarray(u, dtype=float) * (self.hi - self.lo)

    def sample(self, n: int, seed: int = 0) -> Array:
        """``n`` fixed quasi-random points, uniform on the box (scrambled Sobol)."""
        return self.map_unit(_sobol(self.dim, n, seed))

    def split(self, axis: int) -> tuple["Box", "Box"]:
        """Bisect along ``axis``."""
        mid = self.center[axis]
        hi1 = self.hi.copy()
        hi1[axis] = mid
        lo2 = self.lo.copy()
        lo2[axis] = mid
        return Box(self.lo, hi1), Box(lo2, self.hi)

    def to_polytope(self) -> "Polytope":
        return Polytope(self.vertices())

    def bounds(self) -> tuple[Array, Array]:
        return self.lo, self.hi

    def to_json(self) -> dict:
        return {"type": "box", "lo": self.lo.tolist(), "hi": self.hi.tolist()}

    def __repr__(self) -> str:
        return f"Box(lo={self.lo.tolist()}, hi={self.hi.tolist()})"


@dataclass(frozen=True, eq=False)
class HalfSpace:
    """Closed half-space ``{x : a . x <= b}``."""

    a: Array
    b: float

    def __init__(self, a: ArrayLike, b: float):
        a_arr = _finite(a, "half-space normal").reshape(-1)
        if not np.any(a_arr):
            raise SetError("half-space normal must be non-zero")
        object.__setattr__(self, "a", a_arr)
        object.__setattr__(self, "b", float(_finite(b, "half-space offset")))

    bounded = False

    @property
    def dim(self) -> int:
        return self.a.size

    @property
    def volume(self) -> float:
        return math.inf

    def halfspaces(self) -> tuple[Array, Array]:
        return self.a[None, :], np.array([self.b])

    def contains_points(self, x: ArrayLike, tol: float = 0.0) -> NDArray[np.bool_]:
        return np.asarray(x, dtype=float) @ self.a <= self.b + tol

    def signed_distance(self, x: ArrayLike) -> Array:
        """``(a . x - b) / |a|``: positive outside, negative inside."""
        return (np.asarray(x, dtype=float) @ self.a - self.b) / np.linalg.norm(self.a)

    def to_json(self) -> dict:
        return {"type": "halfspace", "a": self.a.tolist(), "b": self.b}

    def __repr__(self) -> str:
        return f"HalfSpace(a={self.a.tolist()}, b={self.b})"


class Polytope:
    """Bounded convex polytope ``conv(points)``.

    Constructed from any finite point set (duplicates and interior points are
    fine); :meth:`vertices` returns the extreme points (in 2-D, counter-clockwise).
    Degenerate (flat) polytopes are allowed; their volume is 0.
    """

    bounded = True

    def __init__(self, points: ArrayLike, pad: float = 0.0):
        pts = _finite(points, "polytope points")
        if pts.ndim != 2 or pts.shape[0] == 0:
            raise SetError("a polytope needs a non-empty (k, n) array of points")
        self._points = pts
        self._pad = float(pad)  # how far the hull lies outside the points (from_halfspaces' vertex error)

    @classmethod
    def from_halfspaces(cls, A: ArrayLike, b: ArrayLike) -> "Polytope":
        """A polytope holding ``{x : A x <= b}``.  Raises :class:`SetError` if empty or unbounded.

        Linear programs bound every coordinate (telling empty and unbounded sets apart)
        and find the Chebyshev centre.  Around a centre deeper than ``1e-9`` of the set's
        size, Qhull's half-space intersection gives the vertices; each is off its
        active inequalities by a residual, which over the smallest singular value of
        those rows bounds how far it is from the true vertex, and the hull is grown by the
        worst such distance (:func:`sound_hull`'s ``pad``).  A thin set, or one whose
        vertices cannot be bounded so, is the box of the coordinate bounds, widened by
        the linear programs' tolerance.
        """
        from scipy.optimize import linprog
        from scipy.spatial import HalfspaceIntersection, QhullError

        A = _finite(A, "H-representation matrix")
        b = _finite(b, "H-representation offsets").reshape(-1)
        if A.ndim != 2 or A.shape[0] != b.size:
            raise SetError("H-representation needs A of shape (k, n) and b of length k")
        n = A.shape[1]
        lo, hi = np.empty(n), np.empty(n)
        for i in range(n):  # boundedness: every coordinate has a finite max and min
            for sign in (1.0, -1.0):
                c = np.zeros(n)
                c[i] = -sign
                res = linprog(c, A_ub=A, b_ub=b, bounds=[(None, None)] * n, method="highs")
                if res.status == 2:
                    raise SetError("polytope is empty: the inequalities have no common point")
                if res.status == 3:
                    raise SetError("polytope is unbounded")
                (hi if sign > 0 else lo)[i] = sign * -res.fun
        norms = np.linalg.norm(A, axis=1)
        # max r  s.t.  A x + r |a_i| <= b
        res = linprog(np.r_[np.zeros(n), -1.0], A_ub=np.column_stack([A, norms]), b_ub=b,
                      bounds=[(None, None)] * n + [(0, None)], method="highs")
        if res.status != 0:
            raise SetError("polytope is empty: the inequalities have no common point")
        centre, radius = res.x[:n], res.x[n]
        size = float(np.max(hi - lo))
        if radius > 1e-9 * (1.0 + size):
            try:
                hs = HalfspaceIntersection(np.column_stack([A, -b]), centre)
                V = hs.intersections
                An, bn = A / norms[:, None], b / norms
                off = 0.0
                for v, rows in zip(V, hs.dual_facets):
                    r = An[rows] @ v - bn[rows]
                    smin = np.linalg.svd(An[rows], compute_uv=False)[-1] if len(rows) >= n else 0.0
                    off = max(off, np.inf if smin <= 0 else float(np.linalg.norm(r)) / smin)
                if off <= _MAX_GROWTH * (1.0 + size):
                    return cls(V, pad=2.0 * off)
            except (QhullError, ValueError, np.linalg.LinAlgError):
                pass
        tol = 1e-6 * (1.0 + np.maximum(np.abs(lo), np.abs(hi)))  # the programs' feasibility tolerance, and more
        return Box(lo - tol, hi + tol).to_polytope()

    @property
    def dim(self) -> int:
        return self._points.shape[1]

    @cached_property
    def _hull(self) -> "Hull":
        """The sound hull of the points (:func:`sound_hull`), built on first use."""
        return sound_hull(self._points, self._pad)

    def vertices(self) -> Array:
        """Vertices whose hull holds every point (in 2-D counter-clockwise); see :class:`Hull`.

        They may lie a rounding allowance outside the set: a run must start from
        :meth:`extreme_points` or :attr:`points` instead."""
        return self._hull.vertices

    def extreme_points(self) -> Array:
        """The given points at the set's corners (members of the set; see :class:`Hull`)."""
        return self._hull.extreme

    @property
    def points(self) -> Array:
        return self._points

    @property
    def flat(self) -> bool:
        """Whether the points' affine hull is lower-dimensional (to :class:`Hull`'s resolution)."""
        return self._hull.rank < self.dim

    @property
    def volume(self) -> float:
        return self._hull.volume

    def halfspaces(self) -> tuple[Array, Array]:
        """``A x <= b`` with unit-norm rows, holding every point (a thin slab around a flat polytope)."""
        h = self._hull
        return h.A, h.b

    def bounds(self) -> tuple[Array, Array]:
        return self._points.min(axis=0), self._points.max(axis=0)

    def covering_halfspaces(self, A: ArrayLike) -> tuple[Array, Array]:
        """``A x <= b`` holding the whole set for any directions ``A`` (rows made unit): each offset the
        points' largest ``a . x`` plus a bound on its rounding and the hull's growth (no hull is built)."""
        A = _finite(A, "half-space normals").reshape(-1, self.dim)
        A = A / np.linalg.norm(A, axis=1)[:, None]
        A, b = _cover(A, _column_max(self._points, A), self._points)
        return A, b + self._pad

    def bounding_box(self) -> Box:
        return Box(*self.bounds())

    def contains_points(self, x: ArrayLike, tol: float = 1e-12) -> NDArray[np.bool_]:
        """Points within ``tol`` of every inequality of :meth:`halfspaces`."""
        x = np.asarray(x, dtype=float)
        A, b = self.halfspaces()
        return np.all(x @ A.T <= b + tol, axis=-1)

    def affine_image(self, M: ArrayLike, m: ArrayLike) -> "Polytope":
        """``{M x + m : x in P}`` (exact: the hull of the vertex images)."""
        return Polytope(self.vertices() @ np.asarray(M, dtype=float).T + np.asarray(m, dtype=float))

    def sample(self, n: int, seed: int = 0) -> Array:
        """``n`` fixed quasi-random points, uniform on the polytope.

        Fan triangulation (2-D) or Delaunay (n-D) into simplices, a simplex chosen
        by cumulative volume from the first Sobol coordinate, the point inside it
        from the others (a continuous map from the unit cube, so that sample points
        move smoothly with the vertices).
        """
        verts = self.extreme_points()
        if self.dim == 2 and len(verts) >= 3:
            verts = _counter_clockwise(verts)  # in order round the set, for the fan
            simplices = np.stack([np.repeat(verts[:1], len(verts) - 2, 0), verts[1:-1], verts[2:]], axis=1)
        else:
            from scipy.spatial import Delaunay

            simplices = verts[Delaunay(verts).simplices]
        vols = np.abs(np.linalg.det(simplices[:, 1:] - simplices[:, :1]))
        if self.flat or vols.sum() <= 0:
            raise SetError("cannot sample uniformly from a flat polytope")
        cum = np.cumsum(vols) / vols.sum()
        u = _sobol(self.dim + 1, n, seed)
        idx = np.minimum(np.searchsorted(cum, u[:, 0]), len(cum) - 1)
        # Uniform barycentric coordinates from n uniforms: sorted-spacings method.
        s = np.sort(u[:, 1:], axis=1)
        lam = np.diff(np.concatenate([np.zeros((n, 1)), s, np.ones((n, 1))], axis=1), axis=1)
        return np.einsum("kj,kjd->kd", lam, simplices[idx])

    def to_json(self) -> dict:
        return {"type": "polytope", "vertices": self.vertices().tolist()}

    def __repr__(self) -> str:
        # no hull for a repr (a failing test's message): in 12-D qhull can take minutes
        hull = self.__dict__.get("_hull")
        if hull is not None:
            return f"Polytope({len(hull.vertices)} vertices in R^{self.dim})"
        return f"Polytope({len(self._points)} points in R^{self.dim})"


def _sobol(d: int, n: int, seed: int) -> Array:
    """Fixed scrambled Sobol points in [0, 1)^d (first ``n`` of a 2^k sequence)."""
    from scipy.stats import qmc  # imported on first use: scipy.stats costs ~0.3 s to import

    m = max(1, math.ceil(math.log2(max(n, 1))))
    return qmc.Sobol(d, scramble=True, seed=seed).random_base2(m)[:n]


# --------------------------------------------------------------- sound hulls

_EPS = float(np.finfo(float).eps)
_THIN = 1e-7  # a direction whose spread is below this fraction of the largest is thin (Qhull is not
# consistent on sets 1e-9 thick; enclosing such a direction by its extent loses at most that much)
_MAX_GROWTH = 1e-6  # a hull inflated by more than this fraction of its size is not trusted


@dataclass(frozen=True, eq=False)
class Hull:
    """A sound convex hull of a finite point set, in both representations.

    ``A x <= b`` holds for every input point (checked in floating point with a bound on
    the check's own rounding added to ``b``) and the hull of ``vertices`` holds every
    input point too (its faces lie outward of the points by more than the rounding of
    its construction).  ``rank`` is the dimension of the points' affine hull as far as
    it is resolved (spreads below ``1e-7`` of the largest count as thin); thin
    directions are enclosed by their whole extent plus outward rounding, so a flat or
    nearly flat set is a thin full-dimensional polytope here, never a dropped vertex.
    ``volume`` is 0 when ``rank < n``.  ``extreme`` are input points at the corners
    Qhull found (all of them where it was not trusted): members of the set, for sampling it
    and for starting runs in it; ``vertices`` may lie a rounding allowance outside it.
    """

    A: Array
    b: Array
    vertices: Array
    rank: int
    volume: float
    extreme: Array  # input points at the hull's corners (real members of the set, unlike ``vertices``)


def sound_hull(points: ArrayLike, pad: float = 0.0) -> Hull:
    """The hull of ``points`` that loses none of them (see :class:`Hull`), grown by ``pad``.

    Construction: the points' affine hull is found by an SVD of the centred points;
    their hull is taken by Qhull in that subspace and *checked*: every point against
    every facet, and every facet against its own vertices.  The facets then move
    outward (the vertices are scaled about their mean) by the worst of those residuals
    plus the rounding of the change of coordinates and ``pad``; where Qhull's facets are
    not consistent to ``1e-9`` of the set's size, or the move would exceed ``1e-6`` of
    it, the subspace's bounding box replaces the hull (its volume then the box's).  Thin
    directions get their extent plus the same allowance, inside a simplex that holds that
    box (d + 1 vertices for d thin directions).  Above 2,000 points, those deep inside the
    hull of a few extreme ones skip Qhull and the checks (:func:`_not_deep_inside`).  Last,
    ``b`` is raised to cover every checked point and every vertex, plus a bound on the
    rounding of ``a . x``.  A hull in a plane (``k = 2``) is taken by :func:`_plane_hull`
    instead of Qhull, one in space (``k = 3``) by :func:`engine.hull.space_hull` (Qhull where
    that fails or its facets fail the checks), each checked the same way: no scipy import, so a
    2-D or 3-D verification's output costs a fresh process no 0.35-0.6 s of scipy.spatial.
    In R^4 Qhull stays: there the Python hull is ~13x slower than Qhull on the verifier's sets.
    """
    P = np.unique(_finite(points, "polytope points"), axis=0)
    m, n = P.shape
    c = P.mean(axis=0)  # on the points' affine hull (a box's centre need not be)
    D = P - c
    size = float(np.abs(D).max())
    mag = float(np.abs(c).max()) + size
    # rounding of the change of coordinates and back, with room to spare
    mu = max(16.0 * (n + 2) * _EPS * mag, 1e-150) + float(pad)  # (a floor whose inverse squares in range)
    if size > 0.0:
        _, sv, vt = np.linalg.svd(D if m >= n else np.vstack([D, np.zeros((n - m, n))]), full_matrices=False)
        k = int(np.count_nonzero(sv > _THIN * sv[0]))
    else:
        vt, k = np.eye(n), 0
    U, W = vt[:k], vt[k:]
    Y, Z = D @ U.T, D @ W.T
    # ---- the hull in the k-dimensional subspace: vertices Yv, facets a . y <= beta
    volume = 0.0
    extreme = P
    if k == 0:
        Yv, a, beta = np.zeros((1, 0)), np.zeros((0, 0)), np.zeros(0)
        extreme = P[:1]
    elif k == 1:
        lo, hi = float(Y.min()) - mu, float(Y.max()) + mu
        Yv, a, beta = np.array([[lo], [hi]]), np.array([[-1.0], [1.0]]), np.array([-lo, hi])
        extreme = P[[int(np.argmin(Y)), int(np.argmax(Y))]]
    else:
        Yv = a = beta = None
        keep = _not_deep_inside(Y, size)
        Yk = Y[keep]
        for build in _HULLS.get(k, (_qhull,)):  # the first whose facets pass the checks
            try:
                hull = build(Yk)
            except (_HullFailed, ValueError):
                continue
            a, beta = hull.equations[:, :-1], -hull.equations[:, -1]
            resid = max(float((_column_max(Yk, a) - beta).max()),  # a point outside a facet
                        float(np.abs(np.einsum("fkd,fd->fk", Yk[hull.simplices], a) - beta[:, None]).max()))
            E = Yk[hull.vertices]
            g = E.mean(axis=0)
            depth = float((beta - a @ g).min())
            grow = (max(resid, 0.0) + mu) * 4.0 / depth if depth > 0 else np.inf
            if resid <= 1e-9 * size and grow <= _MAX_GROWTH:
                Yv = g + (1.0 + grow) * (E - g)
                beta = a @ g + (1.0 + grow) * (beta - a @ g)
                volume = float(hull.volume) if k == n else 0.0
                extreme = P[keep][hull.vertices]
                break
        if Yv is None:  # Qhull not to be trusted here: the subspace's bounding box
            lo, hi = Y.min(axis=0) - mu, Y.max(axis=0) + mu
            Yv = np.where(cube_corners(k) > 0, hi, lo)
            a, beta = np.vstack([np.eye(k), -np.eye(k)]), np.concatenate([hi, -lo])
            volume = float(np.prod(hi - lo)) if k == n else 0.0
    # ---- thin directions: their extent plus the allowance, inside a simplex
    # {u >= 0, sum u <= d}, u = (z - zlo) / (zhi - zlo), which holds that box with d + 1
    # vertices, not 2^d (a segment when d = 1)
    d = n - k
    if d:
        zlo, zhi = Z.min(axis=0) - mu, Z.max(axis=0) + mu
        w = zhi - zlo
        T = np.vstack([zlo, zlo + d * np.diag(w)])
        Ta = np.vstack([-np.eye(d), 1.0 / w])
        Tb = np.concatenate([-zlo, [d + float(np.sum(zlo / w))]])
    else:
        T, Ta, Tb = np.zeros((1, 0)), np.zeros((0, 0)), np.zeros(0)
    V = (c + Yv @ U)[:, None, :] + (T @ W)[None, :, :]
    V = V.reshape(-1, n)
    A = np.vstack([a @ U, Ta @ W])
    b = np.concatenate([beta, Tb])
    b = b + A @ c
    A, b = _cover(A, b, np.vstack([P if k < 2 else P[keep], V]))
    if n == 2 and len(V) > 2:
        V = _counter_clockwise(V)
    return Hull(A, b, V, k, volume, extreme)


def _qhull(Y: Array) -> _Facets:
    from scipy.spatial import ConvexHull, QhullError

    try:
        h = ConvexHull(Y)
    except QhullError as exc:
        raise _HullFailed(str(exc)) from None
    return _Facets(h.equations, h.simplices, h.vertices, float(h.volume))


def _plane_hull(Y: Array) -> _Facets:
    """The convex hull of points of the plane (m, 2) by Andrew's monotone chain, counter-clockwise.

    Floating-point turns may misjudge nearly collinear points; :func:`sound_hull` checks every
    point against every edge and every edge against its own ends, so such a hull is grown or
    replaced, never trusted.  Fewer than three corners: :class:`_HullFailed`."""
    order = np.lexsort((Y[:, 1], Y[:, 0]))
    pts = Y[order]

    def chain(idx):
        out: list[int] = []
        for i in idx:
            while len(out) >= 2:
                o, a = pts[out[-2]], pts[out[-1]]
                if (a[0] - o[0]) * (pts[i][1] - o[1]) - (a[1] - o[1]) * (pts[i][0] - o[0]) > 0.0:
                    break
                out.pop()
            out.append(i)
        return out

    m = len(pts)
    ring = chain(range(m))[:-1] + chain(range(m - 1, -1, -1))[:-1]
    if len(ring) < 3:
        raise _HullFailed("fewer than three corners")
    V = pts[ring]
    E = np.roll(V, -1, axis=0) - V
    normals = np.column_stack([E[:, 1], -E[:, 0]])  # outward for a counter-clockwise ring
    lengths = np.linalg.norm(normals, axis=1)
    if not np.all(lengths > 0.0):
        raise _HullFailed("a repeated corner")
    normals = normals / lengths[:, None]
    offsets = np.einsum("ij,ij->i", normals, V)
    simplices = np.column_stack([ring, np.roll(ring, -1)])
    area = 0.5 * float(np.sum(V[:, 0] * np.roll(V[:, 1], -1) - np.roll(V[:, 0], -1) * V[:, 1]))
    return _Facets(np.column_stack([normals, -offsets]), order[simplices], order[ring], area)


_HULLS = {2: (_plane_hull,), 3: (space_hull, _qhull)}
"""The hulls :func:`sound_hull` tries in a k-dimensional subspace, in turn (Qhull alone above 3)."""


def _counter_clockwise(P: Array) -> Array:
    """2-D points ordered by their angle about their mean (a convex polygon's vertices, counter-clockwise)."""
    ctr = P.mean(axis=0)
    return P[np.argsort(np.arctan2(P[:, 1] - ctr[1], P[:, 0] - ctr[0]))]


def _not_deep_inside(Y: Array, size: float) -> NDArray[np.bool_]:
    """A mask of the points of ``Y`` (m, k) that are not certainly interior (all of them for a small set).

    The points extreme along the axes and along 2^k diagonals (or 64 fixed random
    directions) are input points, so their hull ``Q`` lies in the points' hull; a point
    inside ``Q`` by ``1e-9`` of the set's size, well past the rounding of ``Q``'s facets
    (checked against ``Q``'s own points), is inside the points' hull and can change
    neither the hull nor any check of it.  What is left goes to Qhull and to every check.
    """
    m, k = Y.shape
    keep = np.ones(m, bool)
    if m < 2000:
        return keep
    dirs = cube_corners(k) if k <= 6 else np.random.default_rng(0).standard_normal((64, k))
    dirs = np.vstack([np.eye(k), -np.eye(k), dirs])
    proj = Y @ dirs.T
    idx = np.unique(np.concatenate([proj.argmax(axis=0), proj.argmin(axis=0)]))
    if len(idx) <= k:
        return keep
    q = None
    for build in _HULLS[3] if k == 3 else (_qhull,):
        try:
            q = build(Y[idx])
            break
        except (_HullFailed, ValueError):
            continue
    if q is None:
        return keep
    a, beta = q.equations[:, :-1], -q.equations[:, -1]
    margin = 1e-9 * size
    if float((Y[idx] @ a.T - beta).max()) > 1e-3 * margin:  # Q's facets are not consistent: prune nothing
        return keep
    keep = (Y @ a.T - beta).max(axis=1) > -margin
    keep[idx] = True
    return keep


def _cover(A: Array, b: Array, X: Array) -> tuple[Array, Array]:
    """Unit rows; each offset raised to the points' worst ``a . x``, plus a bound on that product's rounding.

    The float product ``a . x`` is within ``n u sum_j |a_j x_j| <= n u sqrt(n) max |x|`` of
    the exact one for a unit row; twice that (and the offset's own rounding) is added.
    """
    nrm = np.linalg.norm(A, axis=1)
    A = A / nrm[:, None]
    b = b / nrm
    n = A.shape[1]
    slack = 2.0 * (n + 2) * _EPS * (math.sqrt(n) * float(np.abs(X).max()) + np.abs(b))
    return A, np.maximum(b, _column_max(X, A)) + slack


AnySet = Box | HalfSpace | Polytope


def set_from_json(obj: dict) -> AnySet:
    """Inverse of ``to_json`` for every set kind."""
    kind = obj.get("type")
    if kind == "box":
        return Box(obj["lo"], obj["hi"])
    if kind == "halfspace":
        return HalfSpace(obj["a"], obj["b"])
    if kind == "polytope":
        return Polytope(obj["vertices"])
    raise SetError(f"unknown set type {kind!r}")


# ---------------------------------------------------------------- 2-D via shapely


def shapely_of(s: AnySet, window: tuple[Array, Array] | None = None):
    """A shapely geometry for ``s``; half-spaces are clipped to ``window`` (lo, hi)."""
    import shapely

    if isinstance(s, Box):
        return shapely.box(s.lo[0], s.lo[1], s.hi[0], s.hi[1])
    if isinstance(s, Polytope):
        v = s.vertices()
        if len(v) >= 3:
            return shapely.Polygon(v)
        if len(v) == 2:
            return shapely.LineString(v)
        return shapely.Point(v[0])
    assert window is not None, "a half-space needs a clipping window"
    lo, hi = window
    square = shapely.box(lo[0], lo[1], hi[0], hi[1])
    # Clip the window's corners against a . x <= b (Sutherland–Hodgman, one edge).
    return shapely.intersection(square, _halfplane_polygon(s, lo, hi))


def hulls_2d(point_sets: list[Array]):
    """Convex hulls of many 2-D point sets at once, as an array of shapely geometries.

    Each set goes in as one line string (a single C call per set, five times faster
    than building multipoints); the hull of a line string is the hull of its points.
    """
    import shapely

    sets = [p if len(p) >= 2 else np.repeat(p, 2, axis=0) for p in point_sets]
    counts = {len(p) for p in sets}
    if len(counts) == 1:
        lines = shapely.linestrings(np.stack(sets))
    else:
        idx = np.repeat(np.arange(len(sets)), [len(p) for p in sets])
        lines = shapely.linestrings(np.concatenate(sets), indices=idx)
    return shapely.convex_hull(lines)


def _halfplane_polygon(h: HalfSpace, lo: Array, hi: Array):
    import shapely

    corners = Box(lo, hi).vertices()
    val = corners @ h.a - h.b
    out = []
    for i in range(4):
        p, q = corners[i], corners[(i + 1) % 4]
        vp, vq = val[i], val[(i + 1) % 4]
        if vp <= 0:
            out.append(p)
        if (vp < 0 < vq) or (vq < 0 < vp):
            out.append(p + (q - p) * (vp / (vp - vq)))
    if len(out) < 3:
        return shapely.Polygon()
    return shapely.Polygon(out)


def window(*sets: AnySet) -> tuple[Array, Array]:
    """A box enclosing all bounded arguments, with margin."""
    los, his = zip(*[s.bounds() for s in sets if s.bounded])
    lo, hi = np.min(los, axis=0), np.max(his, axis=0)
    pad = 1.0 + (hi - lo)
    return lo - pad, hi + pad


# ------------------------------------------------------------------ binary ops


def support_points(s: AnySet) -> Array:
    """Points of ``s`` whose hull is ``s``: a box's corners, a polytope's own points (no hull is built)."""
    return s.points if isinstance(s, Polytope) else s.vertices()


def intersects(p: AnySet, q: AnySet) -> bool:
    """Whether two closed convex sets share a point (at least one must be bounded)."""
    if not p.bounded and not q.bounded:
        raise SetError("cannot intersect two unbounded sets")
    if not p.bounded:
        p, q = q, p
    if isinstance(q, HalfSpace):
        return bool(np.min(support_points(p) @ q.a) <= q.b)
    plo, phi = p.bounds()
    qlo, qhi = q.bounds()
    if np.any(plo > qhi) or np.any(qlo > phi):
        return False
    if isinstance(p, Box) and isinstance(q, Box):
        return True
    if p.dim == 2:
        return bool(shapely_of(p).intersects(shapely_of(q)))
    return _lp_intersects(p, q)


def _lp_intersects(p: AnySet, q: AnySet) -> bool:
    # Find x = V_p l with l in the simplex and A_q x <= b_q.
    if isinstance(p, Box):
        p, q = q, p
    from scipy.optimize import linprog

    V = support_points(p)
    A, b = q.halfspaces()
    k = len(V)
    res = linprog(
        np.zeros(k),
        A_ub=A @ V.T,
        b_ub=b,
        A_eq=np.ones((1, k)),
        b_eq=[1.0],
        bounds=[(0, None)] * k,
        method="highs",
    )
    return res.status == 0


def contains(outer: AnySet, inner: AnySet, margin: float = 0.0) -> bool:
    """Whether ``inner`` lies in ``outer`` with every inequality slack >= ``margin``."""
    if not inner.bounded:
        return False
    A, b = outer.halfspaces()
    if isinstance(outer, HalfSpace):
        A = A / np.linalg.norm(A)
        b = b / np.linalg.norm(outer.a)
    V = support_points(inner)
    return bool(np.all(V @ A.T <= b - margin))


def intersection(p: AnySet, q: AnySet) -> Polytope | None:
    """``p ∩ q`` as a polytope (``None`` when empty); at least one set must be bounded."""
    if not intersects(p, q):
        return None
    if p.dim == 2:
        w = window(p, q)
        geom = shapely_of(p, w).intersection(shapely_of(q, w))
        if geom.is_empty:
            return None
        import shapely

        return Polytope(shapely.get_coordinates(geom))
    A1, b1 = p.halfspaces()
    A2, b2 = q.halfspaces()
    try:
        return Polytope.from_halfspaces(np.vstack([A1, A2]), np.concatenate([b1, b2]))
    except SetError:
        return None


def intersection_volume(p: AnySet, q: AnySet) -> float:
    """Volume (area in 2-D) of ``p ∩ q``."""
    inter = intersection(p, q)
    return 0.0 if inter is None else inter.volume


def distance(p: AnySet, q: AnySet) -> float:
    """``inf { |x - y|_2 : x in p, y in q }`` (0 when they meet)."""
    if not p.bounded and not q.bounded:
        raise SetError("cannot measure the distance between two unbounded sets")
    if not p.bounded:
        p, q = q, p
    if isinstance(q, HalfSpace):
        return float(max(0.0, np.min(q.signed_distance(support_points(p)))))
    if isinstance(p, Box) and isinstance(q, Box):
        gap = np.maximum(0.0, np.maximum(p.lo - q.hi, q.lo - p.hi))
        return float(np.linalg.norm(gap))
    if p.dim == 2:
        return float(shapely_of(p).distance(shapely_of(q)))
    return _qp_distance(p.vertices(), q.vertices())


def _qp_distance(V: Array, W: Array) -> float:
    from scipy.optimize import minimize

    kv, kw = len(V), len(W)

    def f(z):
        d = z[:kv] @ V - z[kv:] @ W
        return d @ d, np.concatenate([2 * V @ d, -2 * W @ d])

    cons = [
        {"type": "eq", "fun": lambda z: z[:kv].sum() - 1.0, "jac": lambda z: np.r_[np.ones(kv), np.zeros(kw)]},
        {"type": "eq", "fun": lambda z: z[kv:].sum() - 1.0, "jac": lambda z: np.r_[np.zeros(kv), np.ones(kw)]},
    ]
    z0 = np.r_[np.full(kv, 1 / kv), np.full(kw, 1 / kw)]
    res = minimize(f, z0, jac=True, bounds=[(0, 1)] * (kv + kw), constraints=cons, method="SLSQP")
    return float(math.sqrt(max(0.0, res.fun)))
