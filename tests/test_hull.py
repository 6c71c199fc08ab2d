"""The Python hull in R^3 and R^4 (engine.hull.space_hull) against Qhull, and sound_hull with it.

Every case is one where geometry libraries go wrong: points on a sphere, lattices of
coplanar points (a cube's faces), repeated points, nearly flat sets, many points inside.
``space_hull`` must give Qhull's hull (volume to 1e-9, every point inside its facets to the
rounding) or raise ``HullFailed``; ``sound_hull`` must hold every point exactly (rationals,
tests/exact.py) in both of its representations, and must not fall back to its box.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial import ConvexHull

from engine.hull import HullFailed, space_hull
from engine.sets import Polytope, sound_hull
from exact import in_hull, rows_hold

ROOT = Path(__file__).resolve().parents[1]


def _same_as_qhull(P: np.ndarray):
    h = space_hull(P)
    q = ConvexHull(P)
    assert h.volume == pytest.approx(q.volume, rel=1e-9)
    a, c = h.equations[:, :-1], h.equations[:, -1]
    assert np.allclose(np.linalg.norm(a, axis=1), 1.0)
    size = np.abs(P - P.mean(axis=0)).max()
    assert (P @ a.T + c).max() <= 1e-11 * size  # every point inside every facet
    # each facet's own vertices lie on it, and the facets are simplices of the points
    assert h.simplices.shape[1] == P.shape[1]
    assert np.abs(np.einsum("fkd,fd->fk", P[h.simplices], a) + c[:, None]).max() <= 1e-11 * size
    corners = {tuple(v) for v in P[h.vertices]}
    assert {tuple(v) for v in P[q.vertices]} <= corners  # Qhull's corners are corners here too (as points: repeats)
    return h


def _sound(P: np.ndarray):
    """sound_hull holds every point exactly and is not the box it falls back to."""
    h = sound_hull(P)
    assert rows_hold(h.A, h.b, P).all()
    # the exact linear programs: the farthest points from the centre and a sample
    far = np.argsort(-np.linalg.norm(P - P.mean(axis=0), axis=1))[:60]
    some = np.random.default_rng(0).choice(len(P), min(len(P), 40), replace=False)
    assert in_hull(P[np.r_[far, some]], h.vertices).all()
    assert h.volume == pytest.approx(ConvexHull(P).volume, rel=1e-6)
    return h


@pytest.mark.parametrize("k", [3, 4])
@pytest.mark.parametrize("m", [5, 12, 60, 400])
def test_random_clouds_match_qhull(k, m):
    rng = np.random.default_rng(10 * k + m)
    for scale, shift in ((1.0, 0.0), (1e-3, 50.0), (1e4, -3e4)):
        P = rng.normal(size=(m, k)) * scale + shift
        h = _same_as_qhull(P)
        assert sorted(h.vertices) == sorted(ConvexHull(P).vertices)  # general position: the same corners


@pytest.mark.parametrize("k", [3, 4])
def test_points_on_a_sphere_and_many_inside(k):
    rng = np.random.default_rng(k)
    S = rng.normal(size=(300, k))
    S /= np.linalg.norm(S, axis=1)[:, None]
    inside = rng.uniform(-0.45, 0.45, size=(2000 if k == 3 else 300, k))  # a cube within the sphere
    P = np.vstack([inside, S, S[:50]])  # cospherical, with repeats and a crowd inside
    h = _same_as_qhull(P)
    assert len(h.vertices) == 300  # every sphere point is a corner, each once, none inside
    if k == 3:
        _sound(P)


@pytest.mark.parametrize("k", [3, 4])
@pytest.mark.parametrize("steps", [2, 3, 5])
def test_lattice_cubes_coplanar_points_are_not_corners(k, steps):
    """A cube's lattice: every face holds a grid of coplanar points, its edges collinear ones."""
    g = np.linspace(-1.0, 1.0, steps)
    P = np.array(np.meshgrid(*[g] * k, indexing="ij")).reshape(k, -1).T * [1.0, 2.0, 0.5, 3.0][:k] + 7.0
    h = _same_as_qhull(P)
    on_boundary = np.isin(np.arange(steps), [0, steps - 1])[np.array(np.unravel_index(h.vertices, [steps] * k))]
    assert on_boundary.any(axis=0).all()  # no point inside is a vertex (one on a face may be: no facets merged)
    assert h.volume == pytest.approx(np.prod(np.array([2.0, 4.0, 1.0, 6.0])[:k]), rel=1e-12)
    if k == 3:
        _sound(P)


@pytest.mark.parametrize("k", [3, 4])
def test_simplices_and_cross_polytopes(k):
    simplex = np.vstack([np.zeros(k), np.eye(k)])
    h = _same_as_qhull(simplex)
    assert h.volume == pytest.approx(1.0 / [1, 1, 2, 6, 24][k])
    cross = np.vstack([np.eye(k), -np.eye(k)])
    w = np.random.default_rng(0).dirichlet(np.ones(2 * k), size=30)
    P = np.vstack([cross, w @ cross, 0.5 * (cross[:1] + cross[1:2])])  # inside, and on an edge
    h = _same_as_qhull(P)
    assert set(range(2 * k)) <= set(h.vertices) <= set(range(2 * k)) | {len(P) - 1}  # the corners (and the edge's point)
    if k == 3:
        _sound(simplex)
        _sound(P)


def test_zonotopes_like_the_verifier_makes():
    """The verifier's sets: a parallelotope's corners plus a box's, many points on each face."""
    rng = np.random.default_rng(3)
    for _ in range(3):
        G = rng.normal(size=(3, 3)) * 0.1
        signs = np.array(np.meshgrid(*[[-1.0, 1.0]] * 3, indexing="ij")).reshape(3, -1).T
        box = signs * rng.uniform(1e-4, 1e-2, 3)
        P = (rng.normal(size=3) + signs @ G.T)[:, None, :] + box[None]
        P = P.reshape(-1, 3)
        _same_as_qhull(P)
        _sound(P)


@pytest.mark.parametrize("thick", [1e-3, 1e-5, 1e-6])
def test_nearly_flat_sets_keep_every_point(thick):
    """Thin sets above sound_hull's 1e-7 resolution reach the hull full-dimensional."""
    rng = np.random.default_rng(int(1 / thick))
    Q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    base = rng.uniform(-1, 1, size=(200, 3)) * [1.0, 1.0, thick]
    P = base @ Q.T + 5.0
    try:
        _same_as_qhull(P)
    except HullFailed:
        pass  # allowed; sound_hull then takes Qhull's
    h = _sound(P)
    assert h.rank == 3


def test_flat_and_tiny_inputs_raise():
    plane = np.column_stack([np.random.default_rng(1).uniform(size=(20, 2)), np.zeros(20)])
    with pytest.raises(HullFailed):
        space_hull(plane)
    with pytest.raises(HullFailed):
        space_hull(np.ones((6, 3)))  # one point, repeated
    with pytest.raises(HullFailed):
        space_hull(np.eye(3))  # three points
    with pytest.raises(ValueError):
        space_hull(np.zeros((10, 5)))


def test_sound_hull_takes_qhull_where_the_python_hull_fails(monkeypatch):
    import engine.hull
    import engine.sets as sets

    def fail(Y):
        raise HullFailed("no")

    monkeypatch.setitem(sets._HULLS, 3, (fail, sets._qhull))
    P = np.random.default_rng(2).normal(size=(50, 3))
    h = _sound(P)
    assert len(h.vertices) == len(ConvexHull(P).vertices)
    assert engine.hull.space_hull is space_hull


def test_a_large_cloud_is_pruned_with_the_python_hull():
    from engine.sets import _not_deep_inside

    rng = np.random.default_rng(8)
    P = rng.normal(size=(3000, 3))
    Y = P - P.mean(axis=0)
    keep = _not_deep_inside(Y, float(np.abs(Y).max()))
    assert 0 < keep.sum() < 0.5 * len(P)
    assert set(ConvexHull(P).vertices) <= set(np.flatnonzero(keep))
    _sound(P)
    assert Polytope(P).volume == pytest.approx(ConvexHull(P).volume, rel=1e-9)


@pytest.mark.parametrize("case", ["b4-relu", "b5-relu"])
def test_a_3d_verification_with_vertices_imports_no_scipy_spatial(case):
    """``vitl verify reachnn-b4-relu --json`` (3 states: every set's hull for its vertex lists)
    never imports scipy.spatial (0.35-0.6 s of a fresh process's start)."""
    out = subprocess.run([sys.executable, "-X", "importtime", "-m", "vitl_viz", "verify", f"reachnn-{case}", "--json"],
                         cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stderr[-2000:]
    assert json.loads(out.stdout)["vertices"] is True
    imported = [line.rsplit("|", 1)[-1].strip() for line in out.stderr.splitlines() if line.startswith("import time:")]
    assert "scipy" in imported or "numpy" in imported  # the import log is there
    assert not [name for name in imported if name.startswith("scipy.spatial")]


def test_clusters_of_nearly_equal_points_round_each_corner():
    """The verifier's sets with a tiny remainder box: each corner of the parallelotope a cluster of
    eight points 1e-10 apart (nearly collinear triples: sliver facets whose normals rounding
    loses).  reachnn-b5-relu's second set folded the surface by 14% of its size before."""
    rng = np.random.default_rng(5)
    for radius in (1e-8, 1e-10, 1e-12):
        G = rng.normal(size=(3, 3)) * 0.01
        signs = np.array(np.meshgrid(*[[-1.0, 1.0]] * 3, indexing="ij")).reshape(3, -1).T
        P = ((signs @ G.T)[:, None, :] + (signs * radius)[None]).reshape(-1, 3) + [-1e-3, 0.012, -5e-3]
        try:
            h = space_hull(P)
        except HullFailed:
            h = None
        if h is not None:
            size = np.abs(P - P.mean(axis=0)).max()
            assert (P @ h.equations[:, :-1].T + h.equations[:, -1]).max() <= 1e-10 * size
            assert h.volume == pytest.approx(ConvexHull(P).volume, rel=1e-9)
        _sound(P)


@pytest.mark.parametrize("case", ["b4-relu", "b5-relu"])
def test_every_set_a_3d_verification_hulls_takes_the_python_hull(case):
    """The sets sound_hull receives for ``vitl verify reachnn-CASE --json``: none falls back to
    Qhull, each of the same volume (to 1e-9) with every point inside."""
    from benchmarks.bench_hull import recorded_sets, subspace

    sets_ = recorded_sets(f"reachnn-{case}")
    assert len(sets_) == 21
    for pts in sets_:
        Y = subspace(pts)
        assert Y.shape[1] == 3
        h = space_hull(Y)
        size = np.abs(Y).max()
        assert (Y @ h.equations[:, :-1].T + h.equations[:, -1]).max() <= 1e-10 * size
        assert h.volume == pytest.approx(ConvexHull(Y).volume, rel=1e-9)
