"""Switched controllers and hybrid learning (network for safety, then a linear controller).

The switched controller's JSON form and period lookup; both verifiers' flowpipes of a
switched controller against those of its parts and against dense simulations; hybrid
learning on ACC end to end (proof, 500 simulations, the ``vitl learn`` record); the
stepper's failure path; and the options' validation.
"""

import json
import time

import numpy as np
import pytest

from engine.controllers import (
    AffineTemplate,
    ControllerError,
    LinearController,
    MLPTemplate,
    SwitchedController,
    SwitchedTemplate,
    controller_from_json,
)
from engine.formats import read_controller
from engine.hybrid import HybridLearner, HybridOptions, learn_hybrid
from engine.learn import LearnOptions
from engine.reach import REACH_AVOID, UNSAFE, AffineReachOptions, TaylorReachOptions, verify
from engine.reach.linear import reach_affine
from engine.sets import Box, Polytope
from engine.simulate import first_entry, rollout
from scenes import get_scene
from scenes.acc import make_problem

SIM_TOL = 1e-7
GOOD = LinearController([[0.868, -3.035]])  # proved on ACC over 120 periods
NET = MLPTemplate(sizes=(2, 4, 1), activations=("relu", "linear"))


@pytest.fixture(scope="module")
def run():
    """One ``vitl learn acc-hybrid`` run (seed 0) through the pipeline, with its wall time."""
    from engine.pipeline import run_learning

    scene = get_scene("acc-hybrid")
    t0 = time.perf_counter()
    result = run_learning(scene, scene.learn_options("geometric", seed=0), n_simulations=500)
    return scene, result, time.perf_counter() - t0


# ---------------------------------------------------------------- the controller


def test_switched_controller_json_round_trip_and_periods(tmp_path):
    net = NET.build(np.linspace(-1, 1, NET.size))
    sw = SwitchedController(net, GOOD, 6)
    assert (sw.n, sw.m, sw.is_affine) == (2, 1, False)
    assert all(sw.at(k) is net for k in range(6)) and all(sw.at(k) is GOOD for k in (6, 7, 119))
    assert GOOD.at(3) is GOOD and net.at(0) is net
    doc = json.loads(json.dumps(sw.to_json()))
    assert doc["type"] == "switched" and doc["switch"] == 6 and doc["first"]["type"] == "mlp" and doc["second"]["type"] == "linear"
    back = controller_from_json(doc)
    assert isinstance(back, SwitchedController) and back.switch == 6
    x = np.array([[123.0, 50.0], [121.5, 47.0]])
    for k in (0, 5, 6, 100):
        assert np.allclose(back.at(k)(x), sw.at(k)(x))
    f = tmp_path / "sw.json"
    f.write_text(json.dumps({"controller": sw.to_json(), "verdict": "x"}))  # a learn result file
    assert read_controller(f).to_json() == sw.to_json()
    assert "from period 6" in sw.describe(("s", "v")) and "u = 0.868 s" in sw.describe(("s", "v"))
    with pytest.raises(TypeError, match="at\\(k\\)"):
        sw(x)
    # two affine parts are affine; a nested schedule runs the second part on its own clock
    lin2 = SwitchedController(GOOD, LinearController([[0.1, -1.0]]), 3)
    assert lin2.is_affine
    nested = SwitchedController(net, lin2, 2)
    assert nested.at(1) is net and nested.at(2) is GOOD and nested.at(4) is GOOD and nested.at(5) is lin2.second
    assert controller_from_json(nested.to_json()).at(5).to_json() == lin2.second.to_json()


@pytest.mark.parametrize(
    "doc, needle",
    [
        ({"type": "switched", "switch": 6, "first": {"type": "linear", "K": [[1, 0]]}}, "needs"),
        ({"type": "switched", "switch": 0, "first": {"type": "linear", "K": [[1, 0]]}, "second": {"type": "linear", "K": [[1, 0]]}}, ">= 1"),
        ({"type": "switched", "switch": 2.5, "first": {"type": "linear", "K": [[1, 0]]}, "second": {"type": "linear", "K": [[1, 0]]}}, "integer"),
        ({"type": "switched", "switch": 2, "first": {"type": "linear", "K": [[1, 0]]}, "second": {"type": "linear", "K": [[1, 0, 0]]}}, "disagree"),
        ({"type": "switched", "switch": 2, "first": {"type": "linear", "K": [[1, 0]]}, "second": {"type": "linear", "K": [[1, 0]]}, "extra": 1}, "unknown key 'extra'"),
    ],
)
def test_malformed_switched_json(doc, needle):
    with pytest.raises(ControllerError, match=needle):
        controller_from_json(doc)


def test_switched_template_builds_and_inverts():
    t = SwitchedTemplate(NET, AffineTemplate(n=2), 6)
    theta = np.arange(t.size, dtype=float) / 10
    sw = t.build(theta)
    assert isinstance(sw, SwitchedController) and sw.switch == 6 and np.array_equal(sw.second.K, [[1.7, 1.8]])
    assert np.array_equal(t.theta_of(sw), theta)
    with pytest.raises(ControllerError):
        t.build(theta[:-1])


# ---------------------------------------------------------------- verification


def _assert_enclosed(problem, fp, ctrl, x0s, substeps=20):
    """Dense scipy rollouts (``substeps`` states a period) lie in the flowpipe's sets."""
    H = fp.flowpipe.horizon
    traj = rollout(problem.system, ctrl, x0s, H, substeps=substeps, method="scipy", rtol=1e-10, atol=1e-12)
    assert traj.states.shape == (len(x0s), H * substeps + 1, problem.system.n) and np.isfinite(traj.states).all()
    for k in range(H):
        seg = traj.states[:, k * substeps : (k + 1) * substeps + 1].reshape(-1, problem.system.n)
        inside = fp.flowpipe.time_interval_sets[k].contains_points(seg, tol=SIM_TOL)
        assert inside.all(), f"period {k}: {np.count_nonzero(~inside)} states outside the time-interval set"
    for k in range(H + 1):
        assert fp.flowpipe.time_point_sets[k].contains_points(traj.samples[:, k], tol=SIM_TOL).all(), k


def _starts(box, n, seed=0):
    corners = box.vertices()
    return np.vstack([corners, box.center[None], box.sample(n, seed=seed)])


def test_exact_verifier_switches_gain():
    """Two affine parts: the exact flowpipe is the first part's, then the second's from the set at the switch."""
    problem = make_problem()
    slow = LinearController([[0.4, -1.4]])
    sw = SwitchedController(GOOD, slow, 30)
    fp = verify(problem, sw)
    assert "error_radius" in fp.info  # the exact verifier took it
    head = reach_affine(problem.with_horizon(30), GOOD)
    for k in range(31):
        assert np.allclose(fp.flowpipe.time_point_sets[k].points, head.flowpipe.time_point_sets[k].points, rtol=0, atol=1e-9)
    # from the exact image of X_0 at the switch (the set there is rounded outward, and would be again)
    x30 = Polytope(fp.push(problem.x0.vertices())[30])
    tail = reach_affine(problem.with_x0(x30).with_horizon(90), slow)
    for j in range(1, 91):  # (j = 0: the tail's X_0 is exact, the switched flowpipe's set 30 rounded)
        a, b = fp.flowpipe.time_point_sets[30 + j], tail.flowpipe.time_point_sets[j]
        assert np.allclose(a.bounds(), b.bounds(), atol=1e-8) and a.volume == pytest.approx(b.volume, rel=1e-9)
    # the point map and an exact rollout agree period by period
    x0s = problem.x0.sample(50, seed=3)
    traj = rollout(problem.system, sw, x0s, problem.horizon, substeps=4, method="exact")
    assert np.allclose(fp.push(x0s), traj.samples.transpose(1, 0, 2), atol=1e-8)
    # and differs from either part alone
    assert not np.allclose(verify(problem, slow).flowpipe.time_point_sets[60].points, fp.flowpipe.time_point_sets[60].points)


def test_unsafe_after_the_switch_is_found_with_the_switched_controller():
    """A gain that speeds up after period 10: the counterexample enters X_u after the switch, and only under the switch."""
    problem = make_problem()
    sw = SwitchedController(GOOD, LinearController([[0.0, 0.0]], [30.0]), 10)  # full throttle after 1 s
    for opts in (AffineReachOptions(), TaylorReachOptions()):
        fp = verify(problem, sw, opts)
        assert fp.verdict.kind == UNSAFE and fp.verdict.unsafe_step >= 10, (opts, fp.verdict.reason)
        hit = first_entry(problem, sw, fp.verdict.counterexample[None], problem.horizon)
        assert hit is not None and hit[1] > 10 * problem.system.period
        assert first_entry(problem, GOOD, fp.verdict.counterexample[None], problem.horizon) is None
    assert verify(problem, GOOD).verdict.kind == REACH_AVOID


def test_taylor_flowpipe_of_switched_network_concatenates_its_parts(run):
    """First ``switch`` sets: those of the network alone, bit for bit; after it: those of the exact
    flowpipe of the linear part from the bounding box of the set at the switch (the sets phase 2 proved)."""
    scene, result, _ = run
    sw, fp = result.controller, result.learner.result().reach
    s, H = sw.switch, scene.problem.horizon
    head = verify(scene.problem.with_horizon(s), sw.first, scene.verify_options)
    assert fp.flowpipe.horizon == H and head.flowpipe.horizon == s
    for k in range(s + 1):
        assert np.array_equal(fp.flowpipe.time_point_sets[k].points, head.flowpipe.time_point_sets[k].points), k
    for k in range(s):
        assert np.array_equal(fp.flowpipe.time_interval_sets[k].points, head.flowpipe.time_interval_sets[k].points), k
        assert np.array_equal(fp.flowpipe.controls[k], head.flowpipe.controls[k])
    box = Box(*fp.flowpipe.time_point_sets[s].bounds())
    assert np.allclose(box.lo, result.learner.result().x0_switch.lo) and np.allclose(box.hi, result.learner.result().x0_switch.hi)
    tail = verify(scene.problem.with_x0(box).with_horizon(H - s), sw.second)
    assert tail.verdict.kind == REACH_AVOID
    for j in range(H - s + 1):
        # the end-to-end sets follow the exact ones from the box: inside their bounding boxes (they start
        # from the Taylor model, a subset of the box) up to the wrapping of the Taylor model's nonlinear
        # terms and remainder (the layer-wise network abstraction leaves some: 4e-4 at most here), and
        # within Taylor's remainder (1e-3) of the exact sets, which flatten as the loop contracts
        mine, exact = fp.flowpipe.time_point_sets[s + j], tail.flowpipe.time_point_sets[j]
        (lo, hi), (elo, ehi) = mine.bounds(), exact.bounds()
        assert np.all(lo >= elo - 1e-3) and np.all(hi <= ehi + 1e-3), j
        assert exact.contains_points(mine.vertices(), tol=1e-3).all(), j
    # so the goal (a box) holds the end-to-end set no later than phase 2's proof says
    assert fp.verdict.goal_step is not None and s <= fp.verdict.goal_step <= s + tail.verdict.goal_step
    # after the switch the control is the linear part's K x over a set inside the tail's (up to the
    # same 1e-3 of wrapping in the state, times |K|: 1.1e-3 here)
    tol = 1e-3 * np.abs(sw.second.K).sum()
    assert np.all(fp.flowpipe.controls[s:, :, 0] >= tail.flowpipe.controls[:, :, 0] - tol)
    assert np.all(fp.flowpipe.controls[s:, :, 1] <= tail.flowpipe.controls[:, :, 1] + tol)


def test_switched_flowpipe_contains_dense_simulations(run):
    """Soundness: trajectories from X_0 under the switched controller (scipy, 20 states a period)."""
    scene, result, _ = run
    fp = result.learner.result().reach
    _assert_enclosed(scene.problem, fp, result.controller, _starts(scene.problem.x0, 300))


# ---------------------------------------------------------------- hybrid learning


def test_hybrid_learning_proves_acc_end_to_end(run):
    scene, result, wall = run
    hyb = result.learner.result()
    assert isinstance(result.learner, HybridLearner) and hyb.options.switch == scene.hybrid.switch == 6
    assert hyb.proved and result.final.proved and result.final.reach is hyb.reach
    assert hyb.reach.flowpipe.horizon == scene.problem.horizon == 120
    # phase 1: the last record is proved safe over the switch periods, none before it
    assert hyb.first_safe and all(r.flowpipe.horizon == 6 for r in hyb.first)
    assert hyb.first[-1].verdict.unsafe_step is None
    assert not any(r.verdict.unsafe_step is None and r.flowpipe.horizon == 6 for r in hyb.first[:-1])
    # phase 2: Algorithm 1 from X_0' over the rest, ending in its own proof
    assert hyb.second[-1].proved and all(r.flowpipe.horizon == 114 for r in hyb.second)
    assert [r.index for r in result.history] == list(range(len(hyb.first) + len(hyb.second) + 1))
    assert all(r.theta.size == scene.template.size for r in result.history)
    # the record's verdict is an independent re-verification's, and simulations agree
    assert verify(scene.problem, scene.template.build(result.final.theta), scene.verify_options).verdict.kind == REACH_AVOID
    assert result.simulation.safe_rate == 1.0 and result.simulation.goal_rate == 1.0 and result.simulation.safe.size == 500
    assert result.partition.complete and result.partition.proved_fraction == 1.0
    doc = json.loads(json.dumps(result.to_json()))
    assert doc["controller"]["type"] == "switched" and doc["controller"]["switch"] == 6
    assert doc["verdict"] == REACH_AVOID and doc["hybrid"]["first_iterations"] == len(hyb.first)
    assert controller_from_json(doc["controller"]).to_json() == result.controller.to_json()


def test_stepper_failure_path_ends_with_the_end_to_end_verdict():
    """Phase 1 out of iterations: no phase 2, and the last step verifies the switched controller anyway."""
    acc = get_scene("acc")
    opts = HybridOptions(first=HybridOptions().first.replace(max_iter=0))
    learner = HybridLearner(acc.problem, acc.template, acc.learn_options(seed=0), opts)
    assert learner.phase == "first" and learner.theta.size == NET.size + 2
    first = learner.step()
    assert first.flowpipe.horizon == 6 and first.verdict.unsafe_step is not None
    assert learner.phase == "end-to-end" and not learner.done
    last = learner.step()
    assert learner.done and last.index == 1 and not last.proved
    # the network's first periods are the same flowpipe: the same unsafe period, now confirmed
    assert last.verdict.kind == UNSAFE and last.verdict.unsafe_step == first.verdict.unsafe_step < 6
    assert np.array_equal(last.theta, first.theta)
    with pytest.raises(StopIteration):
        learner.step()
    res = learner.result()
    assert not res.proved and not res.first_safe and res.second == [] and res.x0_switch is None


@pytest.mark.parametrize(
    "kwargs, needle",
    [
        ({"switch": 0}, "switch"),
        ({"switch": True}, "switch"),
        ({"switch": 2.0}, "switch"),
        ({"sizes": (2,)}, "sizes"),
        ({"sizes": (2, 0, 1)}, "sizes"),
        ({"activations": ("relu",)}, "one activation per layer"),
        ({"activations": ("relu", "swish")}, "unknown activation"),
        ({"first": LearnOptions(beta=1e-4)}, "beta must be 0"),
        ({"verify": AffineReachOptions()}, "TaylorReachOptions"),
        ({"second": "geometric"}, "second"),
    ],
)
def test_bad_hybrid_options_raise(kwargs, needle):
    with pytest.raises(ValueError, match=needle):
        HybridOptions(**kwargs)


def test_hybrid_options_must_fit_the_problem():
    acc = get_scene("acc")
    with pytest.raises(ValueError, match="below the horizon"):
        learn_hybrid(acc, HybridOptions(switch=120))
    with pytest.raises(ValueError, match="plant has 2 states"):
        HybridLearner(acc.problem, acc.template, acc.learn_options(), HybridOptions(sizes=(3, 4, 1)))
    with pytest.raises(ValueError, match="disagrees"):
        scene = get_scene("acc-hybrid")
        HybridLearner(scene.problem, scene.template, scene.learn_options(), HybridOptions(switch=5))
