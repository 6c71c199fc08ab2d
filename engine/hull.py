"""Convex hulls of point sets in R^3 and R^4 without Qhull (numpy and plain floats).

:func:`space_hull` is Quickhull (Barber, Dobkin, Huhdanpaa 1996; beneath-beyond with a
conflict list): an initial simplex of far-apart points, each other point assigned to the facet
it lies farthest above, and, while a facet has points above it, its farthest one added: the
facets it sees (the connected region of them round that facet) are replaced by the cone from
it over their horizon.  Facets are simplices with outward unit normals (outward of the first
simplex's centroid, which stays inside).  Facet arithmetic is in plain floats: a facet is a few
dozen products, fewer than one numpy call costs, and the sets the verifier draws have tens of
vertices (a 3-D hull of 128 points: about 2.5 ms on the loaded 2-core machine, Qhull's 0.2 ms;
Qhull's import alone is 0.35-0.6 s).

A point within ``tol`` (a bound on the rounding of ``a . y - c``, relative to the set's size) of
a facet counts as on it and is never added: coplanar points (a zonotope's faces, a cube's
lattice) make no sliver facets.  Where a point's cone is not a disk round it (a pinched or
broken horizon, a sliver facet whose normal rounding loses, a fold: a neighbour's vertex above a
new facet) the facets it lies near are taken as seen too; where that fails as well, a point at
most ``1e-10`` of the size outside is left out (the caller's checks grow the hull over it), a
farther one raises :class:`HullFailed`.  Last, every point is checked against every facet (a fold no local test
saw raises :class:`HullFailed` too).  The hull is built in floating point, so
:func:`engine.sets.sound_hull` checks it again with its own rounding bounds and grows it or
gives it up; it tries Qhull where this raises.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

Array = NDArray[np.float64]

_EPS = float(np.finfo(float).eps)
_SLIVER = 1e-6  # a facet whose normal is shorter than this times its edges' product: its plane is not trusted
_LEAVE = 1e-10  # a point at most this far (of the set's size) outside may be left out (the checks grow the hull)


class HullFailed(Exception):
    """A hull algorithm gave no hull of these points (too flat, or not consistent in floating point)."""


@dataclass(frozen=True)
class Facets:
    """What :func:`engine.sets.sound_hull` reads of a hull: ``equations`` (a . y + c <= 0 rows, outward unit
    normals), ``simplices`` (each facet's vertex indices), ``vertices`` and ``volume``."""

    equations: Array
    simplices: NDArray[np.intp]
    vertices: NDArray[np.intp]
    volume: float


def column_max(X: Array, A: Array) -> Array:
    """``max_j A_i . x_j`` for every row ``A_i`` (in chunks of points: a few MB at a time)."""
    worst = np.full(len(A), -np.inf)
    step = max(1, 2 ** 22 // max(len(A), 1))
    for s in range(0, len(X), step):
        np.maximum(worst, (X[s:s + step] @ A.T).max(axis=0), out=worst)
    return worst


def _dot3(a, b) -> float:
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


def _dot4(a, b) -> float:
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2] + a[3] * b[3]


def _initial_simplex(Y: Array, tol: float) -> list[int]:
    """k + 1 points spanning R^k: the extremes of the widest coordinate, then each the farthest
    from the affine hull of those before.  A height below ``1e3 tol``: :class:`HullFailed`."""
    m, k = Y.shape
    axis = int(np.argmax(Y.max(axis=0) - Y.min(axis=0)))
    idx = [int(np.argmin(Y[:, axis])), int(np.argmax(Y[:, axis]))]
    basis = np.zeros((0, k))
    o = Y[idx[0]]
    while True:
        e = Y[idx[-1]] - o
        e = e - basis.T @ (basis @ e)
        ne = float(np.linalg.norm(e))
        if ne <= 1e3 * tol:
            raise HullFailed("the points span fewer than k dimensions")
        basis = np.vstack([basis, e / ne])
        if len(idx) == k + 1:
            return idx
        R = Y - o
        R = R - (R @ basis.T) @ basis
        idx.append(int(np.argmax(np.einsum("ij,ij->i", R, R))))


def _plane(P: list[list[float]], vs: tuple[int, ...], inner: list[float], tol: float):
    """The outward unit normal and offset of the facet with vertices ``vs`` (points of ``P``), or
    None for one of no area or passing within ``1e3 tol`` of ``inner`` (plain floats: a facet is
    a few dozen products, less than one numpy call costs)."""
    o = P[vs[0]]
    if len(vs) == 3:
        a, b = P[vs[1]], P[vs[2]]
        a0, a1, a2 = a = (a[0] - o[0], a[1] - o[1], a[2] - o[2])
        b0, b1, b2 = b = (b[0] - o[0], b[1] - o[1], b[2] - o[2])
        n = [a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0]
    else:
        a, b, c = P[vs[1]], P[vs[2]], P[vs[3]]
        a = [a[i] - o[i] for i in range(4)]
        b = [b[i] - o[i] for i in range(4)]
        c = [c[i] - o[i] for i in range(4)]
        m01, m02, m03 = b[0] * c[1] - b[1] * c[0], b[0] * c[2] - b[2] * c[0], b[0] * c[3] - b[3] * c[0]
        m12, m13, m23 = b[1] * c[2] - b[2] * c[1], b[1] * c[3] - b[3] * c[1], b[2] * c[3] - b[3] * c[2]
        n = [a[1] * m23 - a[2] * m13 + a[3] * m12, -(a[0] * m23 - a[2] * m03 + a[3] * m02),
             a[0] * m13 - a[1] * m03 + a[3] * m01, -(a[0] * m12 - a[1] * m02 + a[2] * m01)]
    dot = _dot3 if len(n) == 3 else _dot4
    norm = math.sqrt(dot(n, n))
    # a sliver's normal is lost to cancellation (its error is about eps |a| |b| (|c|) / norm
    # radians): nearly collinear corners of a tiny box round a vertex would fold the surface
    edges = math.sqrt(dot(a, a) * dot(b, b) * (1.0 if len(n) == 3 else dot(c, c)))
    if not norm > _SLIVER * edges:
        return None
    n = [x / norm for x in n]
    off = sum([dot(n, P[v]) for v in vs]) / len(vs)
    depth = off - dot(n, inner)
    if depth < 0.0:
        n, off, depth = [-x for x in n], -off, -depth
    if not depth > 1e3 * tol:
        return None
    return n, off


def space_hull(Y: Array) -> Facets:
    """The convex hull of points ``Y`` (m, k), k in (3, 4), as simplicial facets (see the module).

    :class:`HullFailed` where the points span fewer than k dimensions or the surface does not
    stay a closed sphere in floating point."""
    Y = np.asarray(Y, dtype=float)
    if Y.ndim != 2 or Y.shape[1] not in (3, 4):
        raise ValueError(f"space_hull takes points of R^3 or R^4, not of shape {Y.shape}")
    Y, first_row = np.unique(Y, axis=0, return_index=True)  # repeated points: one of each
    m, k = Y.shape
    if m <= k:
        raise HullFailed("fewer than k + 1 points")
    size = float(np.abs(Y - Y.mean(axis=0)).max())
    if not size > 0.0:
        raise HullFailed("a single point")
    tol = 64.0 * k * _EPS * max(size, float(np.abs(Y).max()))  # well past the rounding of a . y - c
    simplex = _initial_simplex(Y, tol)
    inner_a = Y[simplex].mean(axis=0)  # strictly inside every facet, now and later
    inner = inner_a.tolist()
    P = Y.tolist()
    dot = _dot3 if k == 3 else _dot4
    verts: list[tuple[int, ...]] = []
    normal: list[list[float]] = []
    offset: list[float] = []
    nbrs: list[list[int]] = []
    alive: list[bool] = []
    outside: list[list[int]] = []  # the points above each facet, the farthest first

    def dist(f: int, y: list[float]) -> float:
        return dot(normal[f], y) - offset[f]

    def assign(points: list[int], facets: list[int]) -> None:
        """Each point above some of ``facets`` by more than ``tol`` goes to the one it is farthest above."""
        if not points:
            return
        if len(points) * len(facets) > 128:
            D = Y[points] @ np.array([normal[f] for f in facets]).T - np.array([offset[f] for f in facets])
            best = np.argmax(D, axis=1)
            bd = D[np.arange(len(points)), best]
            pairs = zip(points, best.tolist(), bd.tolist())
        else:
            pairs = []
            for q in points:
                y = P[q]
                ds = [dist(f, y) for f in facets]
                j = max(range(len(ds)), key=ds.__getitem__)
                pairs.append((q, j, ds[j]))
        top: dict[int, float] = {}
        for q, j, d in pairs:
            if d > tol:
                f = facets[j]
                lst = outside[f]
                if lst and d > top[f]:
                    lst.insert(0, q)
                    top[f] = d
                else:
                    if not lst:
                        top[f] = d
                    lst.append(q)

    for w in simplex:
        vs = tuple(v for v in simplex if v != w)
        pl = _plane(P, vs, inner, tol)
        if pl is None:
            raise HullFailed("the first simplex is flat")
        verts.append(vs)
        normal.append(pl[0])
        offset.append(pl[1])
        alive.append(True)
        outside.append([])
    for f in range(k + 1):  # facet f omits simplex[f]; across its ridge without v lies the facet omitting v
        nbrs.append([simplex.index(v) for v in verts[f]])
    first = list(range(k + 1))
    assign(sorted(set(range(m)) - set(simplex)), first)
    pending = [f for f in first if outside[f]]
    while pending:
        f = pending.pop()
        if not alive[f] or not outside[f]:
            continue
        p = outside[f][0]
        y = P[p]
        for slack in (tol, -tol, -1e3 * tol):  # the facets p is near, too, where the horizon pinches
            visible = {f}
            stack = [f]
            while stack:  # the connected region of facets that see p, from f
                g = stack.pop()
                for h in nbrs[g]:
                    if h not in visible and dist(h, y) > slack:
                        visible.add(h)
                        stack.append(h)
            made = _cone(P, verts, nbrs, visible, p, inner, tol)
            if made is not None:
                break
        if made is None:  # no closed surface with this point: left out if it is that near
            if dist(f, y) > _LEAVE * size:
                raise HullFailed("a point far outside makes no closed surface")
            outside[f].pop(0)
            if outside[f]:
                rest = outside[f]
                j = max(range(len(rest)), key=lambda i: dist(f, P[rest[i]]))
                rest[0], rest[j] = rest[j], rest[0]
                pending.append(f)
            continue
        new_verts, planes, new_nbrs, relink = made
        start = len(verts)
        new = list(range(start, start + len(new_verts)))
        for vs, (n, o), nb in zip(new_verts, planes, new_nbrs):
            verts.append(vs)
            normal.append(n)
            offset.append(o)
            nbrs.append([start - 1 - x if x < 0 else x for x in nb])
            alive.append(True)
            outside.append([])
        for h, t, j in relink:
            nbrs[h][t] = start + j
        loose = []
        for g in visible:
            alive[g] = False
            loose.extend(outside[g])
            outside[g] = []
        loose.remove(p)
        assign(loose, new)
        pending.extend(nf for nf in new if outside[nf])
    live = [f for f in range(len(verts)) if alive[f]]
    F = np.array([verts[f] for f in live], dtype=np.intp)
    N = np.array([normal[f] for f in live])
    O = np.array([offset[f] for f in live])
    worst = column_max(Y, N) - O  # the farthest any point lies above each facet
    if float(worst.max()) > _LEAVE * size:  # a fold: facets that no longer bound the set
        raise HullFailed("points outside the facets")
    volume = float(np.abs(np.linalg.det(Y[F] - inner_a[None, None, :])).sum()) / math.factorial(k)
    F = first_row[F]  # rows of the points as given
    return Facets(np.column_stack([N, -O]), F, np.unique(F), volume)


def _cone(P, verts, nbrs, visible, p, inner, tol):
    """The facets from ``p`` over the horizon of ``visible``: their vertices, planes and neighbours
    (the j-th new one written ``-1 - j``), and the old facets' neighbour slots to point at them;
    None where that is no disk round ``p``: a bad plane, a ridge not in two new facets, the
    new facets in more than one piece, (in R^4) a horizon of Euler characteristic other than 2, or
    a fold: a vertex of a facet next to a new one above that one by more than ``1e3 tol``."""
    k = len(P[p])
    horizon = []  # (ridge without p, facet beyond it, its slot that points into the visible region)
    for g in visible:
        vg = verts[g]
        for t, h in enumerate(nbrs[g]):
            if h not in visible:
                horizon.append((vg[:t] + vg[t + 1:], h, nbrs[h].index(g)))
    new_verts, planes = [], []
    for r, _, _ in horizon:
        vs = r + (p,)
        pl = _plane(P, vs, inner, tol)
        if pl is None:
            return None
        new_verts.append(vs)
        planes.append(pl)
    H = len(horizon)
    new_nbrs = [[0] * k for _ in range(H)]
    sub: dict[tuple[int, ...], list[tuple[int, int]]] = {}
    for j, (r, h, _) in enumerate(horizon):
        new_nbrs[j][k - 1] = h  # opposite p: the facet beyond the horizon
        for t in range(k - 1):  # the ridge opposite r[t] holds p and r without r[t]
            sub.setdefault(tuple(sorted(r[:t] + r[t + 1:])), []).append((j, t))
    for pair in sub.values():
        if len(pair) != 2:
            return None
        (j1, t1), (j2, t2) = pair
        new_nbrs[j1][t1], new_nbrs[j2][t2] = -1 - j2, -1 - j1
    seen, stack = {0}, [0]
    while stack:
        j = stack.pop()
        for x in new_nbrs[j][: k - 1]:
            if -1 - x not in seen:
                seen.add(-1 - x)
                stack.append(-1 - x)
    if len(seen) != H:
        return None
    if k == 4 and len({v for r, _, _ in horizon for v in r}) - H // 2 != 2:  # V - 3T/2 + T
        return None
    fold = 1e3 * tol
    for j, ((n, o), nb, (r, h, _)) in enumerate(zip(planes, new_nbrs, horizon)):
        vs = new_verts[j]
        for t, x in enumerate(nb):  # the vertex beyond each ridge, of the neighbour there
            w = [v for v in (verts[h] if t == k - 1 else new_verts[-1 - x]) if v not in vs][0]
            if (_dot3 if k == 3 else _dot4)(n, P[w]) - o > fold:
                return None
    return new_verts, planes, new_nbrs, [(h, s, j) for j, (_, h, s) in enumerate(horizon)]
