"""Discrete-time plants, mode-switching controllers and the ARCH-COMP VCAS instances.

Soundness is tried the hard way: the verifier's boxes against exact iteration from dense
samples of X_0; the advisory enclosure against states next to argmax ties; a proof's sets
against every pilot choice sequence from a few initial states and random ones from many;
counterexamples replayed step by step with the inputs they name, each checked to be allowed.
"""

from __future__ import annotations

import itertools
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from engine.controllers import LinearController, MLPController, ModeSwitchingController, controller_from_json
from engine.problem import ReachAvoidProblem
from engine.reach import DiscreteReachOptions, TaylorReachOptions, verify
from engine.reach.discrete import box_minus, possible_modes, score_differences
from engine.sets import Box
from engine.simulate import rollout
from engine.system import System
from scenes import REGISTRY, catalog
from scenes import vcas
from scenes.arch import INSTANCES

ROOT = Path(__file__).resolve().parents[1]


def _in_some_box(points: np.ndarray, boxes) -> np.ndarray:
    """Per point: inside one of the boxes (closed)."""
    inside = np.zeros(points.shape[0], dtype=bool)
    for b in boxes:
        inside |= b.contains_points(points)
    return inside


def _instant_boxes(res, k: int):
    """The boxes of instant ``k`` (the last instant's boxes of period ``k - 1``'s pieces, which are
    instant ``k - 1``'s then instant ``k``'s; every piece is a superset, so the union is checked)."""
    return res.flowpipe.pieces(k - 1)


# ----------------------------------------------------------------------------- the plant


def _linear_discrete(n_steps=12):
    A = np.array([[1.0, 0.1], [-0.05, 0.97]])
    B = np.array([[0.0], [0.1]])
    system = System(n=2, m=1, period=0.1, dynamics=lambda x, u, ops: ops.stack(
        [A[0, 0] * x[..., 0] + A[0, 1] * x[..., 1], A[1, 0] * x[..., 0] + A[1, 1] * x[..., 1] + B[1, 0] * u[..., 0]]),
        discrete=True)
    problem = ReachAvoidProblem(system=system, x0=Box([0.9, -0.1], [1.1, 0.1]), unsafe=Box([3.0, -10], [4.0, 10]),
                                goal=None, horizon=n_steps)
    return problem, A, B


def test_discrete_plant_rollout_is_exact_iteration():
    problem, A, B = _linear_discrete()
    ctrl = LinearController([[-0.8, -0.4]], [0.05])
    x0s = problem.x0.sample(50, seed=3)
    traj = rollout(problem.system, ctrl, x0s, problem.horizon, substeps=20, method="scipy")
    assert traj.substeps == 1 and traj.states.shape == (50, problem.horizon + 1, 2)
    x = x0s.copy()
    for k in range(problem.horizon):
        x = x @ A.T + (x @ ctrl.K.T + ctrl.b) @ B.T
        np.testing.assert_allclose(traj.states[:, k + 1], x, rtol=1e-13, atol=1e-13)
    np.testing.assert_allclose(traj.times, 0.1 * np.arange(problem.horizon + 1))


@pytest.mark.parametrize("kind", ["linear", "network"])
def test_discrete_verifier_encloses_exact_iterates(kind):
    problem, A, B = _linear_discrete()
    rng = np.random.default_rng(0)
    ctrl = (LinearController([[-0.8, -0.4]], [0.05]) if kind == "linear" else
            MLPController([(rng.normal(size=(8, 2)), rng.normal(size=8), "tanh"), (rng.normal(size=(1, 8)) * 0.3, [0.1], "linear")]))
    res = verify(problem, ctrl)
    assert res.info["verifier"] == "discrete" and res.flowpipe.horizon == problem.horizon
    assert res.proved
    x0s = np.vstack([problem.x0.vertices(), problem.x0.sample(400, seed=1)])
    x = x0s.copy()
    for k in range(problem.horizon):
        x = x @ A.T + np.asarray(ctrl(x)).reshape(-1, 1) @ B.T
        boxes = _instant_boxes(res, k + 1)
        assert _in_some_box(x, boxes).all(), f"instant {k + 1}: an exact iterate lies outside every box"
        assert np.all(res.flowpipe.time_point_sets[k + 1].contains_points(x, tol=1e-9))
    # not vacuous: under the linear law one step of a box is the box hull of its corners' images
    # (boxes wrap from step to step; each step is tight)
    if kind == "linear":
        c = problem.x0.vertices()
        img = c @ A.T + (c @ ctrl.K.T + ctrl.b) @ B.T
        b = _instant_boxes(res, 1)[-1]
        np.testing.assert_allclose(b.lo, img.min(axis=0), atol=1e-12)
        np.testing.assert_allclose(b.hi, img.max(axis=0), atol=1e-12)


def test_discrete_plant_needs_the_discrete_verifier():
    problem, _, _ = _linear_discrete()
    ctrl = LinearController([[-0.8, -0.4]])
    with pytest.raises(ValueError, match="discrete-time plant needs DiscreteReachOptions"):
        verify(problem, ctrl, TaylorReachOptions())
    cont = System(n=2, m=1, period=0.1, dynamics=lambda x, u, ops: ops.stack([x[..., 1], u[..., 0]]))
    with pytest.raises(ValueError, match="need a discrete-time plant"):
        verify(ReachAvoidProblem(cont, problem.x0, problem.unsafe, None, 3), ctrl, DiscreteReachOptions())
    with pytest.raises(ValueError, match="whole number"):
        DiscreteReachOptions(max_cells=0)
    with pytest.raises(ValueError, match="discrete must be"):
        System(n=1, m=1, period=1.0, dynamics=lambda x, u, ops: x, discrete="yes")


def test_box_minus_covers_the_box():
    lo, hi = np.array([0.0, 0.0, 0.0]), np.array([1.0, 2.0, 3.0])
    rlo, rhi = np.array([0.2, -5.0, 1.0]), np.array([0.5, 1.0, 9.0])
    inside, outside = box_minus(lo, hi, rlo, rhi)
    pts = Box(lo, hi).sample(4000, seed=2)
    inr = Box(rlo, rhi).contains_points(pts)
    assert np.all(Box(*inside).contains_points(pts[inr]))
    assert _in_some_box(pts[~inr], [Box(a, b) for a, b in outside]).all()
    none, whole = box_minus(lo, hi, hi + 1, hi + 2)
    assert none is None and len(whole) == 1 and np.array_equal(whole[0][0], lo) and np.array_equal(whole[0][1], hi)


# ----------------------------------------------------------------------------- the controller


def test_mode_switching_controller_json_round_trip():
    ctrl = vcas.controller("worst")
    back = controller_from_json(ctrl.to_json())
    assert isinstance(back, ModeSwitchingController)
    X = np.column_stack([np.random.default_rng(1).uniform(-300, 300, 64), np.random.default_rng(2).uniform(-40, 40, 64),
                         np.full(64, 20.0), np.random.default_rng(3).integers(0, 9, 64)])
    for a, b in zip(ctrl.input_choices(X), back.input_choices(X)):
        np.testing.assert_array_equal(a, b)
    assert "9 networks" in ctrl.describe(("h", "hdot0", "tau", "adv"))


def test_folded_networks_match_the_statements_normalisation():
    from engine.formats import read_controller

    rng = np.random.default_rng(4)
    X = np.column_stack([rng.uniform(-1000, 1000, 200), rng.uniform(-50, 50, 200), rng.uniform(0, 40, 200), np.zeros(200)])
    for i, net in enumerate(vcas.networks()):
        raw = read_controller(vcas.DATA / f"VertCAS_noResp_pra0{i + 1}_v9_20HU_200.onnx")
        ref = raw((X[:, :3] - vcas.SCALE_MEAN) / vcas.SCALE_RANGE)
        np.testing.assert_allclose(net(X), ref, rtol=1e-9, atol=1e-9)


def _near_ties(net, rng, n=20000):
    """States whose two best scores of ``net`` are nearly equal (argmax flips near them)."""
    X = np.column_stack([rng.uniform(-2000, 2000, n), rng.uniform(-60, 60, n), rng.uniform(0, 40, n), np.zeros(n)])
    S = np.sort(net(X), axis=1)
    gap = S[:, -1] - S[:, -2]
    return X[np.argsort(gap)[:12]]


@pytest.mark.parametrize("q", range(9))
def test_advisory_enclosure_is_sound_near_ties(q):
    ctrl = vcas.controller("middle")
    net = ctrl.networks[q]
    rng = np.random.default_rng(10 + q)
    for x in _near_ties(net, rng):
        for radius in (np.array([0.5, 0.05, 0.0, 0.0]), np.array([8.0, 1.0, 0.5, 0.0])):
            lo, hi = x - radius, x + radius
            lo[3] = hi[3] = q
            pts = np.vstack([Box(lo, hi).vertices(), Box(lo, hi).sample(512, seed=q)])
            S = net(pts)
            allowed = possible_modes(ctrl, q, lo, hi)
            assert set(np.argmax(S, axis=1)) <= set(allowed)
            j, i, lower = score_differences(net, lo, hi)
            assert np.all((S[:, j] - S[:, i]).min(axis=0) >= lower)
    # and it decides: at a point the enclosure is a single advisory
    x = _near_ties(net, rng)[-1]
    x[3] = q
    assert len(possible_modes(ctrl, q, x, x)) == 1


# ----------------------------------------------------------------------------- the eight instances


def test_vcas_names_are_registered_and_in_the_suite_table():
    assert catalog.VCAS_NAMES == vcas.NAMES
    for name in vcas.NAMES:
        assert REGISTRY[f"arch-{name}"] == f"scenes.vcas:{name}"
        assert INSTANCES[name].known == vcas.KNOWN[name]
    assert [INSTANCES[n].known for n in vcas.NAMES].count("verified") == 3


@pytest.fixture(scope="module")
def results():
    out = {}
    for name in vcas.NAMES:
        scene = vcas.make_scene(name)
        out[name] = (scene, verify(scene.problem, scene.controller, scene.verify_options))
    return out


@pytest.mark.parametrize("name", vcas.NAMES)
def test_vcas_verdict_is_the_known_outcome(results, name):
    scene, res = results[name]
    want = vcas.KNOWN[name]
    assert (res.proved if want == "verified" else res.violated), res.verdict.reason
    if res.violated:
        assert len(res.info["counterexample_inputs"]) == scene.problem.horizon


def _all_choice_runs(ctrl, x0s, horizon):
    """Every input choice sequence from each of ``x0s``: the states (runs, horizon + 1, n).

    Breadth-first: each step every run branches on each of its allowed inputs."""
    X = np.array(x0s, dtype=float)
    states = [X]
    history = np.zeros((X.shape[0], 0, X.shape[1]))
    for _ in range(horizon):
        U, count = ctrl.input_choices(X)
        rows = [(r, c) for r in range(X.shape[0]) for c in range(count[r])]
        r_idx = np.array([r for r, _ in rows])
        c_idx = np.array([c for _, c in rows])
        nxt = vcas.system().f(X[r_idx], U[r_idx, c_idx])
        history = np.concatenate([history[r_idx], X[r_idx][:, None]], axis=1)
        X = nxt
    return np.concatenate([history, X[:, None]], axis=1)


@pytest.mark.parametrize("name", ["vcas-worst-19.5", "vcas-middle-22.5", "vcas-middle-19.5"])
def test_a_proofs_sets_hold_every_pilot_choice(results, name):
    scene, res = results[name]
    problem, ctrl = scene.problem, scene.controller
    assert res.proved
    # every choice sequence from X_0's ends and centre (3^k branches where the pilot has 3 choices)
    lo, hi = problem.x0.bounds()
    ends = np.array([lo, 0.5 * (lo + hi), hi])
    runs = _all_choice_runs(ctrl, ends, problem.horizon)
    # random choices from many initial states
    x0s = np.vstack([problem.x0.sample(300, seed=5), lo[None], hi[None]])
    rng = np.random.default_rng(6)
    rand = [rollout(problem.system, ctrl, x0s, problem.horizon, choices=rng.integers(0, 6, (len(x0s), problem.horizon))).states
            for _ in range(10)]
    for X in [runs] + rand:
        assert not np.any(np.abs(X[:, 1:, 0]) <= 100.0), "a run reaches the NMAC under a proof"
        for k in range(1, problem.horizon + 1):
            assert _in_some_box(X[:, k], _instant_boxes(res, k)).all(), f"{name}: instant {k} has a state outside the sets"
    if name.startswith("vcas-worst"):
        assert runs.shape[0] > 3 * 3 ** 3  # the pilot's choices were branched on


@pytest.mark.parametrize("name", [n for n in vcas.NAMES if vcas.KNOWN[n] == "violated"])
def test_counterexample_replays(results, name):
    scene, res = results[name]
    problem, ctrl = scene.problem, scene.controller
    x = np.asarray(res.verdict.counterexample, dtype=float)
    assert problem.x0.contains_points(x[None])[0]
    inputs = np.asarray(res.info["counterexample_inputs"])
    hit = None
    for k, u in enumerate(inputs):
        U, count = ctrl.input_choices(x[None])
        assert any(np.array_equal(u, U[0, c]) for c in range(count[0])), f"step {k}: input {u} is not allowed"
        x = vcas.system().f(x[None], u[None])[0]
        if abs(x[0]) <= 100.0 and hit is None:
            hit = k + 1
    assert hit is not None, "the replayed run never reaches the NMAC"


def test_middle_pilot_runs_are_the_statement_iteration():
    """The controller and plant against a plain re-implementation of the statement."""
    ctrl = vcas.controller("middle")
    x0s = vcas.problem(22.5).x0.sample(20, seed=9)
    traj = rollout(vcas.system(), ctrl, x0s, 10)
    for i, (h, hd, tau, adv) in enumerate(x0s):
        adv = int(adv)
        for k in range(10):
            s = vcas.networks()[adv](np.array([[h, hd, tau, 0.0]]))[0]
            new = int(np.argmax(s))
            lo, hi = vcas.COMPLY[new] if vcas.COMPLY[new] else (1.0, -1.0)
            acc = vcas.ACCELERATIONS[new]
            a = 0.0 if new == adv and lo <= hd <= hi else acc[len(acc) // 2]
            h, hd, tau, adv = h - hd - a / 2, hd + a, tau - 1, new
            np.testing.assert_allclose(traj.states[i, k + 1], [h, hd, tau, adv], rtol=1e-14, atol=1e-12)


def test_vitl_verify_vcas():
    proved = subprocess.run([sys.executable, "-m", "vitl_viz", "verify", "arch-vcas-middle-19.5"], cwd=ROOT,
                            capture_output=True, text=True, timeout=300)
    assert proved.returncode == 0 and proved.stdout.startswith("proved"), proved.stderr
    bad = subprocess.run([sys.executable, "-m", "vitl_viz", "verify", "arch-vcas-worst-22.5"], cwd=ROOT,
                         capture_output=True, text=True, timeout=300)
    assert bad.returncode == 1 and bad.stdout.startswith("violated") and "inputs applied" in bad.stdout, bad.stderr
    # the continuous verifiers' settings are refused in one line, not ignored
    flag = subprocess.run([sys.executable, "-m", "vitl_viz", "verify", "arch-vcas-middle-19.5", "--order", "3"], cwd=ROOT,
                          capture_output=True, text=True, timeout=300)
    assert flag.returncode == 2 and "--order: not a setting of the discrete-time verifier" in flag.stderr, flag.stderr
    assert flag.stderr.count("\n") == 1


def test_the_suite_decides_vcas():
    from engine.suite import SuiteSpec, run_instance
    from scenes import get_scene

    for name in ("vcas-worst-19.5", "vcas-worst-28.5"):
        rec = run_instance(SuiteSpec(f"arch-{name}", 0, 64, vcas.KNOWN[name]), get_scene)
        assert rec["verdict"] == {"verified": "proved", "violated": "violated"}[vcas.KNOWN[name]], rec["reason"]
