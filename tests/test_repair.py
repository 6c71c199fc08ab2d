"""Repair by learning: learning on the property kinds beyond reach-avoid, from a given network theta_0.

The small scene: the unstable plant x1' = x1 + u, x2' = -x2 under a 2-3-1 tanh network
started from weights that push x1 outward (theta_0), with the property "stay inside
[-1, 1] x [-1, 1]" for 2 s.  theta_0 is violated (x1 runs out past 1); learning the
network repairs it to a proof in a few iterations.
"""

import json

import numpy as np
import pytest

from engine.controllers import AffineTemplate, MLPTemplate
from engine.learn import LearnOptions, PartitionOptions, free_parameters
from engine.metrics import WassersteinMetric, geometric_distances, transport_slack
from engine.pipeline import LearnResult, run_learning
from engine.problem import INSIDE, Condition, ReachAvoidProblem
from engine.reach import PROVED, VIOLATED, TaylorReachOptions, verify
from engine.repair import layer_changes, output_change_bound, output_change_samples, repair_report
from engine.scene import Scene
from engine.sets import Box, HalfSpace
from engine.simulate import property_violations, rollout
from engine.system import System
from vitl_viz.cli import main

TEMPLATE = MLPTemplate(sizes=(2, 3, 1), activations=("tanh", "linear"))
SAFE = Box([-1.0, -1.0], [1.0, 1.0])
OPTS = TaylorReachOptions(order=3, substeps=1)


def _plant(x, u, ops):
    return ops.stack([x[..., 0] + u[..., 0], -x[..., 1]])


def _theta0() -> np.ndarray:
    W1 = np.array([[0.5, 0.0], [0.0, 0.3], [0.2, 0.2]])
    b1 = np.array([0.0, 0.1, -0.1])
    W2 = np.array([[0.4, 0.1, 0.2]])  # u ~ +0.2 x1: x1' ~ 1.2 x1, out of the box before t = 1
    b2 = np.array([0.05])
    return np.concatenate([W1.ravel(), b1, W2.ravel(), b2])


def _problem(**kw) -> ReachAvoidProblem:
    kw.setdefault("safe", SAFE)
    return ReachAvoidProblem(System(2, 1, 0.2, _plant), Box([0.4, -0.1], [0.5, 0.1]), None, kw.pop("goal", None), horizon=10, **kw)


def _scene(**kw) -> Scene:
    opts = LearnOptions(alpha=2.0, perturbation=0.05, perturbation_kind="sign", max_step=0.5, max_iter=40)
    return Scene("repair-toy", "toy repair", _problem(**kw), TEMPLATE, {"geometric": opts, "wasserstein": opts.replace(metric="wasserstein")},
                 OPTS, PartitionOptions(max_depth=1), initial_theta=tuple(_theta0()))


def _scene_file(tmp_path):
    f = tmp_path / "toy.py"
    f.write_text(
        "import sys\n"
        f"sys.path.insert(0, {str(__import__('pathlib').Path(__file__).parent)!r})\n"
        "from test_repair import _scene\n"
        "def make_scene():\n    return _scene()\n"
    )
    return f


# ------------------------------------------------------------------ learning on a new kind


def test_start_is_violated():
    res = verify(_problem(), TEMPLATE.build(_theta0()), OPTS)
    assert res.verdict.kind == VIOLATED, res.verdict.reason


@pytest.mark.parametrize("metric", ["geometric", "wasserstein"])
def test_learning_repairs_to_a_proof_and_the_proof_holds_under_dense_simulation(metric):
    scene = _scene()
    result = run_learning(scene, scene.learn_options(metric), n_simulations=50)
    final = result.final
    assert final.proved and final.verdict_kind == PROVED, final.verdict.reason
    assert not result.history[0].proved and final.index > 0
    # re-verified from the document, and the proof holds for dense runs (corners, 1000 Sobol points, 40 states a period)
    doc = json.loads(json.dumps(result.to_json()))
    back = LearnResult.from_json(doc, scene)
    assert back.final.reach.verdict.kind == PROVED
    p, ctrl = scene.problem, back.controller
    x0s = np.vstack([p.x0.vertices(), p.x0.sample(1000, seed=7)])
    traj = rollout(p.system, ctrl, x0s, p.horizon, substeps=40, method="scipy")
    assert all(v is None for v in property_violations(p, traj))
    assert np.all(traj.states <= 1.0) and np.all(traj.states >= -1.0)
    for k, S in enumerate(back.final.reach.flowpipe.time_interval_sets):  # every run inside each time-interval set
        seg = traj.states[:, k * 40 : (k + 1) * 40 + 1].reshape(-1, 2)
        assert S.contains_points(seg, tol=1e-8).all(), k
    # the X_I search counts proved cells of the new kind
    assert result.partition.proved_fraction == 1.0


def test_cli_learns_a_new_kind_scene_and_prints_the_distance(tmp_path, capsys):
    out = tmp_path / "r.json"
    code = main(["learn", str(_scene_file(tmp_path)), "--out", str(out), "--quiet"])
    text, err = capsys.readouterr()
    assert code == 0, err
    assert "proved" in text and "distance from the scene's network" in text and "layer 2: relative change" in text
    doc = json.loads(out.read_text())
    assert doc["verdict"] == PROVED and doc["repair"]["proved"] is True
    assert doc["repair"]["iterations"] == doc["iterations"] > 0


def test_windowed_inside_condition_learns_to_a_proof():
    # "x1 in [-0.6, 0.6] for t in [1, 2]" (a time-window condition, as Single Pendulum's): theta_0 misses it
    cond = Condition(INSIDE, Box([-0.6, -1e6], [0.6, 1e6]), 1.0, 2.0)
    _learn_to_proof(_scene(safe=None, conditions=(cond,)))


def _learn_to_proof(scene):
    """Learning from theta_0 (violated, a negative safety score) to a proof; the last record."""
    learner = scene.make_learner(scene.learn_options("geometric"))
    first = learner.step()
    assert first.verdict_kind == VIOLATED and first.values["d_u"] < 0
    while not learner.done:
        last = learner.step()
    assert last.proved and last.verdict_kind == PROVED, last.verdict.reason
    return last


def test_a_new_property_kind_is_one_class_and_one_registry_line(monkeypatch):
    """A kind the engine has never seen, defined here: "|x_i| <= c at all times" from its set check and its
    slack alone.  The Taylor verifier proves it or finds the violation, the simulator's rates and dense
    runs judge runs by it, and learning (the geometric metric's default term from the slack) repairs
    theta_0 to a proof that dense runs confirm."""
    from dataclasses import dataclass

    from engine.properties import PART_KINDS, Part
    from engine.simulate import check_trajectories

    @dataclass(frozen=True, eq=False)
    class AbsBelow(Part):
        index: int
        bound: float
        kind = "abs-below"

        @property
        def label(self):
            return f"|x{self.index + 1}| <= {self.bound:g}"

        def holds_on(self, s):
            lo, hi = s.bounds()
            return max(-lo[self.index], hi[self.index]) <= self.bound

        def slack(self, problem, X, times):
            return self.bound - np.abs(np.asarray(X)[..., self.index])

    monkeypatch.setitem(PART_KINDS, "abs-below", AbsBelow)
    part = AbsBelow(0, 1.0)
    p = _problem(safe=None, extra_parts=(part,))
    assert p.kind == "abs-below" and not p.classic and p.parts == (part,)
    ctrl0 = TEMPLATE.build(_theta0())
    bad = verify(p, ctrl0, OPTS)
    assert bad.verdict.kind == VIOLATED and "violates |x1| <= 1" in bad.verdict.reason, bad.verdict.reason
    x0s = np.vstack([p.x0.vertices(), p.x0.sample(200, seed=2)])
    runs = rollout(p.system, ctrl0, x0s, p.horizon, substeps=40, method="scipy")
    safe, _ = check_trajectories(p, runs)
    assert not safe.all() and np.all(safe == (np.abs(runs.states[..., 0]) <= 1.0).all(axis=1))
    # an unregistered part is refused
    monkeypatch.delitem(PART_KINDS, "abs-below")
    with pytest.raises(ValueError, match="registered kind"):
        _problem(safe=None, extra_parts=(part,))
    monkeypatch.setitem(PART_KINDS, "abs-below", AbsBelow)
    last = _learn_to_proof(_scene(safe=None, extra_parts=(part,)))
    ctrl = TEMPLATE.build(last.theta)
    runs = rollout(p.system, ctrl, x0s, p.horizon, substeps=40, method="scipy", rtol=1e-10, atol=1e-12)
    assert all(v is None for v in property_violations(p, runs)) and np.abs(runs.states[..., 0]).max() <= 1.0
    for k, S in enumerate(last.flowpipe.time_interval_sets):  # every run inside each time-interval set
        assert S.contains_points(runs.states[:, k * 40 : (k + 1) * 40 + 1].reshape(-1, 2), tol=1e-8).all(), k


# ------------------------------------------------------------------ training some layers


def test_frozen_layers_stay_bit_identical():
    scene = _scene()
    theta0 = _theta0()
    learner = scene.make_learner(scene.learn_options("geometric", train_layers=(2,), max_iter=3))
    records = [learner.step() for _ in range(3)]
    first = TEMPLATE.layer_slices()[0]
    for theta in [it.theta for it in records] + [learner.theta]:
        assert theta[first].tobytes() == theta0[first].tobytes()
    assert not np.array_equal(learner.theta[TEMPLATE.layer_slices()[1]], theta0[TEMPLATE.layer_slices()[1]])
    assert np.all(records[0].gradient["u"][first] == 0.0)


def test_layer_numbers_are_checked(tmp_path, capsys):
    assert free_parameters(TEMPLATE, (2,)).tolist() == list(range(9, 13))
    with pytest.raises(ValueError, match="layer 3 does not exist: the network has layers 1..2"):
        free_parameters(TEMPLATE, (3,))
    with pytest.raises(ValueError, match="no layers"):
        free_parameters(AffineTemplate(2, 1), (1,))
    with pytest.raises(ValueError, match="layer numbers >= 1"):
        LearnOptions(train_layers=(0,))
    f = _scene_file(tmp_path)
    for bad in ("3", "0", "x", "1,1"):
        code = main(["learn", str(f), "--train-layers", bad, "--max-iter", "0"])
        _, err = capsys.readouterr()
        assert code == 2 and err.count("\n") == 1 and "--train-layers" in err, (bad, err)
    code = main(["learn", str(f), "--train-layers", "last", "--quiet"])
    text, _ = capsys.readouterr()
    assert code == 0 and "layer 1: relative change 0 " in text and "[frozen]" in text


def test_biases_only_keeps_every_weight_bit_identical(tmp_path, capsys):
    """``train_biases``: only the biases (of the trained layers) move; the weights keep their bytes."""
    assert free_parameters(TEMPLATE, None, biases=True).tolist() == [6, 7, 8, 12]
    assert free_parameters(TEMPLATE, (2,), biases=True).tolist() == [12]
    with pytest.raises(ValueError, match="needs a network with biases"):
        free_parameters(MLPTemplate(sizes=(2, 3, 1), activations=("tanh", "linear"), bias=False), None, biases=True)
    with pytest.raises(ValueError, match="train_biases"):
        LearnOptions(train_biases="yes")
    scene = _scene()
    theta0 = _theta0()
    learner = scene.make_learner(scene.learn_options("geometric", train_biases=True, max_iter=3))
    records = [learner.step() for _ in range(3)]
    free = np.zeros(TEMPLATE.size, dtype=bool)
    free[[6, 7, 8, 12]] = True
    for theta in [it.theta for it in records] + [learner.theta]:
        assert theta[~free].tobytes() == theta0[~free].tobytes()
    assert not np.array_equal(learner.theta[free], theta0[free])
    assert np.all(records[0].gradient["u"][~free] == 0.0)
    # the CLI: --biases-only (with --train-layers: those layers' biases); the report says so
    out = tmp_path / "r.json"
    code = main(["learn", str(_scene_file(tmp_path)), "--train-layers", "last", "--biases-only", "--quiet", "--out", str(out)])
    text, _ = capsys.readouterr()
    assert code in (0, 1) and "[biases only]" in text and "[frozen]" in text
    rep = json.loads(out.read_text())["repair"]
    assert rep["trained_biases_only"] is True and rep["trained_layers"] == [2]
    assert rep["layers"][0]["relative_change"] == 0.0 and rep["layers"][1]["weights_relative_change"] == 0.0
    code = main(["learn", "acc", "--biases-only", "--max-iter", "0"])
    _, err = capsys.readouterr()
    assert code == 2 and err.count("\n") == 1 and "network" in err, err


# ------------------------------------------------------------------ the distance report


def test_distance_report_on_a_known_perturbation():
    theta0 = _theta0()
    W2 = TEMPLATE.layer_slices()[1]
    theta = theta0.copy()
    theta[W2.start : W2.start + 3] *= 1.1  # the output layer's weights scaled by 1.1: relative change 0.1
    c0, c1 = TEMPLATE.build(theta0), TEMPLATE.build(theta)
    ch = layer_changes(c0, c1)
    assert ch[0]["relative_change"] == 0.0 and ch[0]["weights_change"] == 0.0
    assert ch[1]["weights_relative_change"] == pytest.approx(0.1, rel=1e-12)
    assert ch[1]["biases_relative_change"] == 0.0
    w, b = np.linalg.norm(theta0[W2.start : W2.start + 3]), 0.05
    assert ch[1]["relative_change"] == pytest.approx(0.1 * w / np.hypot(w, b), rel=1e-12)
    # u1 - u0 = 0.1 W2 h(x) exactly: its largest size over X_0 from a fine grid
    x0 = Box([-1.0, -1.0], [1.0, 1.0])
    g = np.stack(np.meshgrid(np.linspace(-1, 1, 401), np.linspace(-1, 1, 401)), -1).reshape(-1, 2)
    true_max = float(np.max(np.abs(c1(g) - c0(g))))
    lower = output_change_samples(c0, c1, x0)
    upper = output_change_bound(c0, c1, x0)
    assert lower <= true_max * (1 + 1e-12) and true_max <= upper
    assert lower > 0.95 * true_max and upper < 1.2 * true_max
    assert output_change_bound(c0, c0, x0) < 1e-300  # no change, no bound
    rep = repair_report(TEMPLATE, theta0, theta, x0, iterations=3, time_s=1.5, layers=(2,), proved=True)
    assert rep["max_output_change_over_x0"]["upper_bound"] == upper and rep["trained_layers"] == [2]


def test_output_bound_is_sound_for_relu_and_sigmoid():
    rng = np.random.default_rng(1)
    x0 = Box([-0.5, 0.0, -1.0], [0.5, 0.3, 1.0])
    for act in ("relu", "sigmoid"):
        t = MLPTemplate(sizes=(3, 8, 8, 2), activations=(act, act, "linear"))
        th0 = rng.normal(size=t.size)
        th1 = th0 + 0.05 * rng.normal(size=t.size)
        c0, c1 = t.build(th0), t.build(th1)
        x = np.vstack([x0.sample(20000, seed=2), x0.vertices()])
        sampled = float(np.max(np.abs(c1(x) - c0(x))))
        assert output_change_samples(c0, c1, x0) <= sampled + 1e-15 <= output_change_bound(c0, c1, x0)


def test_repair_report_round_trips_through_the_document():
    scene = _scene()
    result = run_learning(scene, scene.learn_options("geometric", max_iter=2), n_simulations=10)
    rep = result.extra["repair"]
    assert rep["iterations"] == result.final.index and rep["layers"][0]["layer"] == 1
    th0, th = np.asarray(scene.initial_theta), result.final.theta
    assert rep["theta_relative_change"] == pytest.approx(np.linalg.norm(th - th0) / np.linalg.norm(th0))
    doc = json.loads(json.dumps(result.to_json()))
    back = LearnResult.from_json(doc, scene, reverify=False)
    assert back.extra["repair"] == rep
    assert json.loads(json.dumps(back.to_json()))["repair"] == doc["repair"]


# ------------------------------------------------------------------ Wasserstein terms of the new kinds


@pytest.mark.parametrize("cost", ["euclidean", "sqeuclidean"])
def test_transport_slack_sign_and_monotonicity(cost):
    pts = Box([-0.1, -0.1], [0.1, 0.1]).sample(64, seed=0)
    box, half = Box([-1.0, -1.0], [1.0, 1.0]), HalfSpace([1.0, 0.0], 1.0)
    for region in (box, half):
        vals = [transport_slack(pts + [s, 0.0], region, cost) for s in np.linspace(0.0, 2.0, 41)]
        inside = [bool(np.all(pts[:, 0] + s < 1.0)) for s in np.linspace(0.0, 2.0, 41)]
        assert [v > 0 for v in vals] == inside  # positive iff every sample is inside
        assert all(b < a for a, b in zip(vals, vals[1:]) if a > 0 and b > 0)  # decreasing as it nears the boundary
        assert all(b < a for a, b in zip(vals, vals[1:]) if a < 0)  # and farther out
    # the centred cloud: W_1 to the complement of the box is the mean distance to its nearest face
    expected = np.mean(1.0 - np.abs(pts).max(axis=1))
    exp = expected if cost == "euclidean" else np.mean((1.0 - np.abs(pts).max(axis=1)) ** 2)
    assert transport_slack(pts, box, cost) == pytest.approx(exp)
    # avoid: the sign flips with the side
    assert transport_slack(pts + [3.0, 0.0], box, cost, inside=False) > 0 > transport_slack(pts, box, cost, inside=False)


def test_wasserstein_metric_on_a_stay_inside_problem_tracks_the_verdict():
    p = _problem()
    m = WassersteinMetric(p)
    bad = verify(p, TEMPLATE.build(_theta0()), OPTS)
    theta = _theta0()
    theta[TEMPLATE.layer_slices()[1]][:3] *= -5.0  # u ~ -x1: stable, stays inside
    good = verify(p, TEMPLATE.build(theta), OPTS)
    assert good.verdict.kind == PROVED
    w_bad, w_good = m.evaluate(bad), m.evaluate(good)
    assert w_good["W_u"] > 0 > w_bad["W_u"] and w_good["W_g"] == 0.0
    assert geometric_distances(p, good.flowpipe)["d_u"] > 0 > geometric_distances(p, bad.flowpipe)["d_u"]


def test_vitl_learn_runs_on_an_arch_scene_from_its_shipped_network(capsys):
    # the shipped Single Pendulum network is proved as it is: learning stops at iteration 0, nothing moved
    code = main(["learn", "arch-single-pendulum", "--quiet"])
    text, err = capsys.readouterr()
    assert code == 0, err
    assert "proved: proved on each of the 4 cells" in text and "| 0 |" in text
    assert "|theta - theta0| / |theta0| = 0;" in text


def test_goal_restricted_in_time_is_measured_at_its_instants():
    # goal "x in [-0.3, 0.3]^2 at some instant 4..6" under a stabilising network: both metrics measure
    # the allowed instants, the best one counting, not the last set
    goal = Box([-0.3, -0.3], [0.3, 0.3])
    p = _problem(safe=None, goal=goal, goal_at=(4, 6))
    theta = _theta0()
    theta[TEMPLATE.layer_slices()[1]][:3] *= -5.0
    res = verify(p, TEMPLATE.build(theta), OPTS)
    pts = res.flowpipe.time_point_sets
    from engine.metrics import _goal_term, goal_instants

    assert goal_instants(p, res.flowpipe) == [4, 5, 6]
    assert geometric_distances(p, res.flowpipe)["d_g"] == max(_goal_term(pts[k], goal, "area") for k in (4, 5, 6))
    m = WassersteinMetric(p)
    r = res.push(m._x0)
    from engine.metrics import wasserstein

    assert m.evaluate(res)["W_g"] == pytest.approx(min(wasserstein(r[k], m._goal) for k in (4, 5, 6)))
    assert len(pts) == 11 and m.evaluate(res)["W_g"] != pytest.approx(wasserstein(r[-1], m._goal))  # not the last set's


def test_runs_beyond_measure_where_the_flowpipe_stopped():
    # theta_0's flowpipe cut after 2 periods is still inside the box: the enclosed part alone says "safe";
    # the fixed runs from X_0 after t = 0.4 leave it (x1 > 1), and runs_beyond makes d_u (and W_u) say so
    from engine.metrics import GeometricMetric
    from engine.reach import Flowpipe, ReachResult
    from engine.simulate import outside_depth

    p, ctrl = _problem(), TEMPLATE.build(_theta0())
    full = verify(p, ctrl, TaylorReachOptions(order=3, substeps=1, counterexample=False))
    fp = full.flowpipe
    cut = Flowpipe(fp.time_point_sets[:3], fp.time_interval_sets[:2], fp.controls[:2], fp.period)

    class CutMap:  # the point map of the cut flowpipe: images at instants 0..2
        def push(self, x):
            return full.point_map.push(x)[:3]

    res = ReachResult(cut, full.verdict, CutMap())
    plain, beyond = GeometricMetric(p), GeometricMetric(p, runs_beyond=16)
    assert plain.evaluate(res, ctrl)["d_u"] > 0
    d_u = beyond.evaluate(res, ctrl)["d_u"]
    runs = rollout(p.system, ctrl, beyond._runs_x0, p.horizon, substeps=20)
    after = runs.times >= 0.4 - 1e-12
    depth = float(outside_depth(SAFE, runs.states[:, after]).max())
    assert depth > 0 and d_u == pytest.approx(-depth * depth)
    assert len(beyond._runs_x0) == 4 + 16  # the corners and the Sobol points
    assert beyond.evaluate(res)["d_u"] == plain.evaluate(res)["d_u"]  # no controller, no runs
    w_plain, w_beyond = WassersteinMetric(p), WassersteinMetric(p, runs_beyond=16)
    assert w_plain.evaluate(res, ctrl)["W_u"] > 0 > w_beyond.evaluate(res, ctrl)["W_u"]
