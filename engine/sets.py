"""Sets in R^n: boxes, half-spaces and convex polytopes.

A set knows nothing of dynamics (docs/design.md, principle 1).  Three kinds cover
every scene so far:

* :class:`Box`        ``{x : lo <= x <= hi}``
* :class:`HalfSpace`  ``{x : a . x <= b}`` (unbounded; e.g. ACC's ``s <= 120``)
* :class:`Polytope`   ``conv(V)`` in V-representation, with the H-representation
  ``{x : A x <= b}`` computed on demand (scipy's Qhull, pypoman for the
  reverse direction).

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

Array = NDArray[np.float64]

__all__ = [
    "Box",
    "HalfSpace",
    "Polytope",
    "SetError",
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

    def __init__(self, points: ArrayLike):
        pts = _finite(points, "polytope points")
        if pts.ndim != 2 or pts.shape[0] == 0:
            raise SetError("a polytope needs a non-empty (k, n) array of points")
        self._points = pts

    @classmethod
    def from_halfspaces(cls, A: ArrayLike, b: ArrayLike) -> "Polytope":
        """Vertex enumeration of ``{x : A x <= b}``.  Raises :class:`SetError` if empty or unbounded.

        The Chebyshev centre (a linear program) tells empty from bounded and gives an
        interior point for scipy's half-space intersection (Qhull); a polytope too thin
        for that is enumerated by pypoman (cdd) instead.
        """
        from scipy.optimize import linprog
        from scipy.spatial import HalfspaceIntersection, QhullError

        A = _finite(A, "H-representation matrix")
        b = _finite(b, "H-representation offsets").reshape(-1)
        if A.ndim != 2 or A.shape[0] != b.size:
            raise SetError("H-representation needs A of shape (k, n) and b of length k")
        n = A.shape[1]
        for i in range(n):  # boundedness: every coordinate has a finite max and min
            for sign in (1.0, -1.0):
                c = np.zeros(n)
                c[i] = -sign
                res = linprog(c, A_ub=A, b_ub=b, bounds=[(None, None)] * n, method="highs")
                if res.status == 2:
                    raise SetError("polytope is empty: the inequalities have no common point")
                if res.status == 3:
                    raise SetError("polytope is unbounded")
        norms = np.linalg.norm(A, axis=1)
        # max r  s.t.  A x + r |a_i| <= b
        res = linprog(np.r_[np.zeros(n), -1.0], A_ub=np.column_stack([A, norms]), b_ub=b,
                      bounds=[(None, None)] * n + [(0, None)], method="highs")
        if res.status != 0:
            raise SetError("polytope is empty: the inequalities have no common point")
        centre, radius = res.x[:n], res.x[n]
        scale = 1.0 + np.abs(centre).max()
        if radius > 1e-9 * scale:
            try:
                hs = HalfspaceIntersection(np.column_stack([A, -b]), centre)
                return cls(hs.intersections)
            except QhullError:
                pass
        import pypoman  # thin or degenerate: exact-ish enumeration by cdd

        try:
            verts = np.array(pypoman.compute_polytope_vertices(A, b), dtype=float)
        except RuntimeError:
            verts = centre[None, :]  # cdd gave up on a numerically flat set: its centre
        if verts.size == 0:
            raise SetError("polytope is empty: the inequalities have no common point")
        return cls(verts)

    @property
    def dim(self) -> int:
        return self._points.shape[1]

    @cached_property
    def _hull(self):
        """scipy's ``ConvexHull`` of the points, or None for a flat polytope."""
        # imported on first use: scipy.spatial costs ~0.4 s, a quarter of the viewer's start-up
        from scipy.spatial import ConvexHull, QhullError

        if self._points.shape[0] <= self.dim:
            return None
        try:
            return ConvexHull(self._points)
        except QhullError:
            return None  # flat polytope

    def vertices(self) -> Array:
        hull = self._hull
        if hull is not None:
            return self._points[hull.vertices]  # CCW in 2-D
        if self.dim == 2:
            return _flat_vertices_2d(self._points)
        return np.unique(self._points, axis=0)

    @property
    def points(self) -> Array:
        return self._points

    @property
    def volume(self) -> float:
        hull = self._hull
        return float(hull.volume) if hull is not None else 0.0

    def halfspaces(self) -> tuple[Array, Array]:
        """``A x <= b`` with unit-norm rows.  Only for full-dimensional polytopes."""
        hull = self._hull
        if hull is None:
            raise SetError("flat polytope has no full-dimensional H-representation")
        eq = hull.equations
        return eq[:, :-1], -eq[:, -1]

    def bounds(self) -> tuple[Array, Array]:
        return self._points.min(axis=0), self._points.max(axis=0)

    def bounding_box(self) -> Box:
        return Box(*self.bounds())

    def contains_points(self, x: ArrayLike, tol: float = 1e-12) -> NDArray[np.bool_]:
        """Points within ``tol`` of the polytope (per inequality; for flat ones, of its affine hull)."""
        x = np.asarray(x, dtype=float)
        if self._hull is not None:
            A, b = self.halfspaces()
            return np.all(x @ A.T <= b + tol, axis=-1)
        # Flat: coordinates in the polytope's affine hull, residual orthogonal to it.
        c = self._points.mean(axis=0)
        _, sv, vt = np.linalg.svd(self._points - c, full_matrices=False)
        basis = vt[sv > 1e-12 * max(1.0, sv.max(initial=0.0))]
        d = x.reshape(-1, self.dim) - c
        coords = d @ basis.T
        resid = np.linalg.norm(d - coords @ basis, axis=1)
        ok = resid <= tol
        if basis.shape[0] == 0:
            return ok.reshape(x.shape[:-1])
        pc = (self._points - c) @ basis.T
        if basis.shape[0] == 1:
            inside = (coords[:, 0] >= pc.min() - tol) & (coords[:, 0] <= pc.max() + tol)
        else:
            inside = Polytope(pc).contains_points(coords, tol)
        return (ok & inside).reshape(x.shape[:-1])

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
        verts = self.vertices()
        if self.dim == 2 and len(verts) >= 3:
            simplices = np.stack([np.repeat(verts[:1], len(verts) - 2, 0), verts[1:-1], verts[2:]], axis=1)
        else:
            from scipy.spatial import Delaunay

            simplices = verts[Delaunay(verts).simplices]
        vols = np.abs(np.linalg.det(simplices[:, 1:] - simplices[:, :1]))
        if vols.sum() <= 0:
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


def _flat_vertices_2d(pts: Array) -> Array:
    """Extreme points of a flat (segment or point) 2-D point set."""
    c = pts.mean(axis=0)
    d = pts - c
    if np.allclose(d, 0):
        return pts[:1]
    axis = d[np.argmax(np.linalg.norm(d, axis=1))]
    proj = d @ axis
    return pts[[np.argmin(proj), np.argmax(proj)]]


def _sobol(d: int, n: int, seed: int) -> Array:
    """Fixed scrambled Sobol points in [0, 1)^d (first ``n`` of a 2^k sequence)."""
    from scipy.stats import qmc  # imported on first use: scipy.stats costs ~0.3 s to import

    m = max(1, math.ceil(math.log2(max(n, 1))))
    return qmc.Sobol(d, scramble=True, seed=seed).random_base2(m)[:n]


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


def _support_points(s: AnySet) -> Array:
    """Points whose hull is ``s`` (cheaper than its vertices for a point-cloud polytope)."""
    return s.points if isinstance(s, Polytope) else s.vertices()


def intersects(p: AnySet, q: AnySet) -> bool:
    """Whether two closed convex sets share a point (at least one must be bounded)."""
    if not p.bounded and not q.bounded:
        raise SetError("cannot intersect two unbounded sets")
    if not p.bounded:
        p, q = q, p
    if isinstance(q, HalfSpace):
        return bool(np.min(_support_points(p) @ q.a) <= q.b)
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

    V = _support_points(p)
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
    V = _support_points(inner)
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
        return float(max(0.0, np.min(q.signed_distance(_support_points(p)))))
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
