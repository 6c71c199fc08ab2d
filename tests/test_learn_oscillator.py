"""Algorithm 1 on the Van der Pol oscillator: network controllers proved reach-avoid.

The scene's defaults are the paper's step lengths and perturbation widths with
safety treated as the constraint it is in the paper's problem (``safety="until-safe"``),
restarts from dead networks, and (geometric) the goal overlap as a fraction of the
last set.  ``benchmarks/bench_oscillator.py --learn`` reports all five seeds.
"""

import numpy as np
import pytest

from engine.controllers import MLPTemplate
from engine.learn import Learner, LearnOptions
from engine.pipeline import run_learning
from engine.reach import REACH_AVOID, verify
from scenes import get_scene
from test_reach_taylor import _assert_enclosed, _starts


@pytest.fixture(scope="module")
def osc():
    return get_scene("oscillator")


@pytest.mark.slow  # 25-45 s each idle: the second stage (make test-slow)
@pytest.mark.parametrize("metric, seed", [("geometric", 1), ("geometric", 3), ("wasserstein", 0), ("wasserstein", 3)])
def test_learning_proves_the_oscillator(osc, metric, seed):
    r = run_learning(osc, osc.learn_options(metric, seed=seed), n_simulations=500)
    final = r.final
    assert final.verdict.kind == REACH_AVOID, final.verdict.reason
    assert final.index <= 150
    ctrl = r.controller
    # the proof stands on its own: verify the returned controller again from scratch
    fp = verify(osc.problem, ctrl, osc.verify_options)
    assert fp.verdict.kind == REACH_AVOID
    assert r.partition.complete and r.partition.proved_fraction == 1.0
    assert r.simulation.safe_rate == 1.0 and r.simulation.goal_rate == 1.0
    assert r.simulation.safe.size == 500
    # dense trajectories (scipy, 25 states a period) lie in the proved flowpipe
    _assert_enclosed(osc.problem, fp, ctrl, _starts(osc.problem.x0, 300, seed))


def test_until_safe_skips_the_safety_probes_once_safe(osc):
    """Safe theta: only theta and the goal probes are verified (3 verifications, not 5)."""
    theta = np.array([1.1, 1.43, 0.73, -1.18, -1.21, -0.96])  # safe over 15 steps, not yet in the goal
    fp = verify(osc.problem, osc.template.build(theta), osc.learning_verifier)
    assert fp.verdict.unsafe_step is None and fp.verdict.kind != REACH_AVOID
    counts = {}
    for mode in ("always", "until-safe"):
        learner = Learner(osc.problem, osc.template, osc.learn_options("wasserstein", safety=mode), theta0=theta,
                          verify_options=osc.learning_verifier)
        calls = []
        orig = learner._scores
        learner._scores = lambda th, orig=orig: calls.append(1) or orig(th)
        rec = learner.step()
        counts[mode] = len(calls)
        if mode == "until-safe":
            assert not np.any(rec.gradient["u"])
    assert counts == {"always": 4, "until-safe": 2}


def test_a_dead_network_restarts(osc):
    """Both ReLUs off over every reachable state: u is constant, no gradient; theta is redrawn."""
    theta = np.array([0.05, -0.75, 0.08, -0.77, 0.43, 0.5])
    ctrl = osc.template.build(theta)
    fp = verify(osc.problem, ctrl, osc.verify_options)
    lo = np.min([s.bounds()[0] for s in fp.flowpipe.time_interval_sets], axis=0)
    hi = np.max([s.bounds()[1] for s in fp.flowpipe.time_interval_sets], axis=0)
    assert ctrl.lipschitz(lo, hi) < 1e-12
    for restart, expect in ((True, True), (False, False)):
        learner = Learner(osc.problem, osc.template, osc.learn_options("geometric", seed=3, restart=restart),
                          theta0=theta, verify_options=osc.verify_options)
        rec = learner.step()
        assert rec.restarted is expect
        moved = np.abs(learner.theta - theta).max()
        if expect:
            assert np.all((learner.theta >= 0) & (learner.theta <= 1)) and moved > 0.1  # a fresh U[0, 1] draw
        else:
            assert moved < 0.01  # the tiny gradient of a nearly flat neighbourhood


def test_new_options_are_validated():
    with pytest.raises(ValueError, match="safety"):
        LearnOptions(safety="sometimes")
    with pytest.raises(ValueError, match="geometric_goal"):
        LearnOptions(geometric_goal="volume")
    assert MLPTemplate(sizes=(2, 2, 1), activations=("relu", "tanh"), bias=False).size == 6


def test_patience_counts_iterations_without_goal_progress(osc):
    """Progress resets the count; 1 % short of the best for `patience` iterations restarts."""
    learner = Learner(osc.problem, osc.template, osc.learn_options("wasserstein", patience=3), verify_options=osc.verify_options)
    scores = iter([-1.0, -0.5, -0.499, -0.498, -0.497, -0.2])
    learner._metric = type(
        "M", (), {"scores": lambda self, v: (0.0, next(scores)), "evaluate": lambda self, fp: {}, "weights": lambda self, lam: (lam, 1.0)}
    )()
    learner._constant_control = lambda theta, fp: False
    learner._probe = lambda r, w: (np.full(6, 0.1), (0.0, 0.0), (0.0, 0.0), False)
    restarted = [learner.step().restarted for _ in range(6)]
    assert restarted == [False, False, False, False, True, False]


def test_a_safe_geometric_iteration_spends_the_safety_probe_on_the_goal(osc):
    theta = np.array([1.1, 1.43, 0.73, -1.18, -1.21, -0.96])  # proved safe, not in the goal
    opts = osc.learn_options("geometric")
    assert opts.reuse_safety_probe and opts.safety == "until-safe"
    learner = Learner(osc.problem, osc.template, opts, theta0=theta, verify_options=osc.verify_options)
    calls = []
    orig = learner._scores
    learner._scores = lambda th: calls.append(th.copy()) or orig(th)
    rec = learner.step()
    assert len(calls) == 4 and not np.any(rec.gradient["u"])
    # two different goal probes, each a +-q pair around theta
    assert np.allclose(calls[0] + calls[1], 2 * theta) and np.allclose(calls[2] + calls[3], 2 * theta)
    assert np.allclose(np.abs(calls[0] - theta), 0.1) and np.allclose(np.abs(calls[2] - theta), 0.1)
