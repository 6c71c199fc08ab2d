"""``vitl verify --json`` (schema 3): every set as its box and a sound H-representation, vertex lists
where they are affordable, Taylor models when asked; read back from the file the command wrote."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from engine.reach.result import JSON_SCHEMA, set_to_json
from engine.sets import Polytope, cube_corners
from engine.simulate import rollout
from scenes import get_scene

ROOT = Path(__file__).resolve().parents[1]
TOL = 1e-7  # the simulations' own error (rtol 1e-10 over a few periods), nothing of the sets'


def verify_json(tmp_path, *argv) -> dict:
    """``vitl verify ARGV --json`` in a fresh process, its output written to a file and read back."""
    out = tmp_path / "out.json"
    with open(out, "w") as f:
        p = subprocess.run([sys.executable, "-m", "vitl_viz", "verify", *argv, "--json"], cwd=ROOT, stdout=f,
                           stderr=subprocess.PIPE, text=True, timeout=900)
    assert p.returncode in (0, 1), p.stderr
    return json.loads(out.read_text())


def inside(enc: dict, x: np.ndarray) -> np.ndarray:
    A, b = np.asarray(enc["A"]), np.asarray(enc["b"])
    lo, hi = np.asarray(enc["lo"]), np.asarray(enc["hi"])
    in_h = np.all(x @ A.T <= b + TOL, axis=-1)
    in_box = np.all((x >= lo - TOL) & (x <= hi + TOL), axis=-1)
    return in_h & in_box


def dense_runs(name: str, horizon: int, n_runs: int = 200, substeps: int = 10):
    sc = get_scene(name)
    p = sc.problem
    x0 = np.vstack([p.x0.vertices(), p.x0.sample(n_runs, seed=3)])
    return rollout(p.system, sc.controller, x0, horizon, substeps=substeps, method="scipy"), substeps


@pytest.mark.parametrize("name, n, hull", [("reachnn-b1-relu", 2, "hull"), ("reachnn-b6-relu", 4, "hull"),
                                           ("arch-attitude", 6, "box")])
def test_dense_runs_inside_every_exported_set(tmp_path, name, n, hull):
    doc = verify_json(tmp_path, name)
    assert doc["schema"] == JSON_SCHEMA and doc["dimension"] == n
    assert doc["split"] is None  # proved on X_0 whole (a split's counts: test_workers.py)
    H = doc["horizon"]
    assert len(doc["time_point_enclosures"]) == H + 1 and len(doc["time_interval_enclosures"]) == H
    assert all(e["halfspaces"] == hull for e in doc["time_point_enclosures"] + doc["time_interval_enclosures"])
    # vertex lists for at most 4 states (other tools read them), none above
    assert doc["vertices"] == (n <= 4) and ("time_point_sets" in doc) == (n <= 4)
    traj, S = dense_runs(name, H)
    for k, enc in enumerate(doc["time_point_enclosures"]):
        assert inside(enc, traj.samples[:, k]).all(), f"instant {k}"
    for k, enc in enumerate(doc["time_interval_enclosures"]):
        seg = traj.states[:, k * S:(k + 1) * S + 1].reshape(-1, n)
        assert inside(enc, seg).all(), f"period {k}"
    if n <= 4:  # the vertex lists enclose the runs too
        for k, v in enumerate(doc["time_point_sets"]):
            assert Polytope(v).contains_points(traj.samples[:, k], tol=TOL).all()


def test_hull_rows_merged_and_sound_on_points_chosen_to_hurt():
    """Qhull splits a zonotope's facets into simplices; the export merges them back (7x fewer rows
    in 4-D) and still holds every point, the ones on the facets and the corners included."""
    rng = np.random.default_rng(5)
    G = np.eye(4, 5) + 0.1 * rng.normal(size=(4, 5))
    pts = ((cube_corners(5) @ G.T)[:, None] + 1e-3 * cube_corners(4)[None]).reshape(-1, 4) + 1e3
    P = Polytope(pts)
    enc = set_to_json(P)
    A, b = np.asarray(enc["A"]), np.asarray(enc["b"])
    assert enc["halfspaces"] == "hull" and len(A) < len(P.halfspaces()[0]) / 4
    assert np.all(pts @ A.T <= b), "a corner outside an exported facet"
    mids = 0.5 * (pts[:, None] + pts[None, :50]).reshape(-1, 4)  # points on edges and faces
    assert np.all(mids @ A.T <= b)
    assert np.all(pts >= np.asarray(enc["lo"])) and np.all(pts <= np.asarray(enc["hi"]))
    # the bounding box's rows where the hull is not built
    box = set_to_json(P, hull=False)
    assert box["halfspaces"] == "box" and len(box["A"]) == 8
    assert np.all(pts @ np.asarray(box["A"]).T <= np.asarray(box["b"]))


def test_padded_polytope_exports_its_growth():
    """A polytope from an H-representation lies a vertex error outside its computed vertices: the
    exported rows hold the true polytope's vertices, not only the computed ones."""
    A = np.array([[1.0, 1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, 1.0], [0.0, 0.0, -1.0], [0.3, -1.0, 0.2]])
    b = np.array([1.0, 0.0, 0.0, 1.0, 0.0, 0.7])
    P = Polytope.from_halfspaces(A, b)
    enc = set_to_json(P)
    true_vertices = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1], [1, 0, 1], [0, 1, 1]], float)
    ok = np.all(true_vertices @ A.T <= b + 1e-12, axis=1)
    v = true_vertices[ok]
    assert np.all(v @ np.asarray(enc["A"]).T <= np.asarray(enc["b"]))


def test_vertices_and_models_on_request(tmp_path):
    doc = verify_json(tmp_path, "reachnn-b1-relu", "--no-vertices", "--models")
    assert doc["vertices"] is False and "time_point_sets" not in doc
    assert len(doc["models"]) == doc["horizon"]
    sc = get_scene("reachnn-b1-relu")
    traj, S = dense_runs("reachnn-b1-relu", doc["horizon"], n_runs=50)
    m = doc["models"][0][-1]  # the last piece of period 0: its end is the state at instant 1
    E, C = np.asarray(m["exponents"]), np.asarray(m["coefficients"])
    R = np.asarray(m["remainder"])
    assert C.shape == (2, len(E)) and R.shape == (2, 2) and m["variables"] == E.shape[1]
    # the model's range over its domain (each monomial's bounds) encloses the runs at its end
    nx = m["variables"] - (1 if m["time"] else 0)
    z_lo = np.r_[np.full(nx, -1.0), [0.0] * m["time"]]
    z_hi = np.r_[np.ones(nx), [m["h"]] * m["time"]]
    corners = np.where(cube_corners(len(z_lo)) > 0, z_hi, z_lo)
    mono = np.prod(corners[:, None, :] ** E[None], axis=-1)  # monomials at the domain's corners
    assert sc.problem.system.n == 2
    # a coarse but sound range: sum |c_j| max |monomial_j| around the constant term
    const = C[:, 0]
    rad = np.abs(C[:, 1:]) @ np.abs(mono[:, 1:]).max(axis=0)
    assert np.all(traj.samples[:, 1] >= const - rad + R[:, 0] - TOL)
    assert np.all(traj.samples[:, 1] <= const + rad + R[:, 1] + TOL)
    with_v = verify_json(tmp_path, "reachnn-b1-relu")
    assert with_v["vertices"] is True and "models" not in with_v
