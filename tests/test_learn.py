"""Algorithm 1 and 2 on ACC end to end, with real verification and simulation."""

import numpy as np
import pytest

from engine.baselines.lqr import lqr_controller
from engine.controllers import LinearController
from engine.learn import LearnOptions, PartitionOptions, iter_initial_set, learn, search_initial_set
from engine.reach import REACH_AVOID, UNSAFE, verify
from engine.simulate import simulate


@pytest.mark.parametrize("metric", ["geometric", "wasserstein"])
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_learning_proves_acc(acc, metric, seed):
    records = list(learn(acc.problem, acc.template, acc.learn_options(metric, seed=seed), verify_options=acc.verify_options))
    final = records[-1]
    assert final.proved, f"{metric} seed {seed}: {final.verdict.reason}"
    assert [r.index for r in records] == list(range(len(records)))
    assert all(not r.proved for r in records[:-1])
    # the record's verdict is an independent re-verification's verdict
    ctrl = acc.template.build(final.theta)
    assert verify(acc.problem, ctrl).verdict.kind == REACH_AVOID
    sim = simulate(acc.problem, ctrl, n=500, seed=seed)
    assert sim.safe_rate == 1.0 and sim.goal_rate == 1.0
    assert set(final.values) == ({"d_u", "d_g"} if metric == "geometric" else {"W_u", "W_g"})


def test_learning_is_reproducible(acc):
    a = [r.theta for r in learn(acc.problem, acc.template, acc.learn_options(seed=5, max_iter=10))]
    b = [r.theta for r in learn(acc.problem, acc.template, acc.learn_options(seed=5, max_iter=10))]
    assert np.array_equal(np.array(a), np.array(b))


def test_learning_stops_at_max_iter(acc):
    records = list(learn(acc.problem, acc.template, acc.learn_options(seed=0, max_iter=3)))
    assert len(records) == 4 and not records[-1].proved


def test_update_follows_the_paper_rule(acc):
    """theta_{i+1} - theta_i equals alpha grad s_u + lambda beta grad s_g (no trust-region clip here)."""
    opts = acc.learn_options("geometric", seed=1, max_iter=2, max_step=None, alpha=1e-7, beta=2e-7, lam=0.5)
    recs = list(learn(acc.problem, acc.template, opts))
    g = recs[0].gradient
    expected = recs[0].theta + 1e-7 * g["u"] + 0.5 * 2e-7 * g["g"]
    assert np.allclose(recs[1].theta, expected)


def test_options_reject_unknown_and_bad_values(acc):
    with pytest.raises(TypeError, match="unknown learning option"):
        acc.learn_options(alpah=1.0)
    with pytest.raises(ValueError):
        LearnOptions(metric="manhattan")
    with pytest.raises(ValueError):
        LearnOptions(alpha=float("nan"))
    with pytest.raises(ValueError):
        LearnOptions(perturbation=0.0)


def test_lqr_baseline_matches_paper_and_is_not_proved(acc):
    ctrl = lqr_controller(acc.problem)
    assert np.allclose(ctrl.K, [[0.3162, -0.6789]], atol=1e-4)
    assert ctrl.b[0] == pytest.approx(-12.3, abs=0.05)
    fp = verify(acc.problem, ctrl)
    assert fp.verdict.kind == UNSAFE
    sim = simulate(acc.problem, ctrl, n=500)
    assert sim.safe_rate < 1.0


def test_initial_set_search_partial_proof(acc):
    """A controller proved on part of X_0 only: the cells cover X_0, and proved cells are real proofs."""
    ctrl = LinearController([[0.4658, -1.5]])  # brakes too late from the fast, close corner of X_0
    assert verify(acc.problem, ctrl).verdict.kind != REACH_AVOID
    rounds = list(iter_initial_set(acc.problem, ctrl, PartitionOptions(max_depth=6)))
    part = rounds[-1]
    assert [r.depth for r in rounds] == list(range(len(rounds)))
    vols = sum(c.box.volume for c in part.cells)
    assert vols == pytest.approx(acc.problem.x0.volume)
    assert 0.0 < part.proved_fraction < 1.0
    fractions = [r.proved_fraction for r in rounds]
    assert fractions == sorted(fractions)  # X_I only grows
    for box in part.proved:
        sub = acc.problem.with_x0(box)
        assert verify(sub, ctrl).verdict.kind == REACH_AVOID
        sim = simulate(sub, ctrl, n=100)
        assert sim.safe_rate == 1.0 and sim.goal_rate == 1.0
    # cells are pairwise disjoint (interiors)
    boxes = [c.box for c in part.cells]
    for i, a in enumerate(boxes):
        for b in boxes[i + 1 :]:
            overlap = np.minimum(a.hi, b.hi) - np.maximum(a.lo, b.lo)
            assert np.any(overlap <= 1e-12)


def test_initial_set_search_full_proof_is_one_cell(acc):
    part = search_initial_set(acc.problem, LinearController([[0.868, -3.035]]))
    assert part.complete and part.proved_fraction == 1.0 and len(part.cells) == 1


def test_initial_set_search_takes_a_known_root_verdict(acc, monkeypatch):
    """``root``: X_0's verdict already known (learning's last verification); round 0 takes it and
    verifies nothing, later rounds verify their cells; the pipeline passes the last iteration's."""
    import engine.learn as learn_mod
    from engine.pipeline import run_learning
    from scenes import get_scene

    ctrl = LinearController([[0.4658, -1.5]])  # proved on part of X_0 only
    calls = []
    real = learn_mod.verify
    monkeypatch.setattr(learn_mod, "verify", lambda p, c, o=None: calls.append(p.x0) or real(p, c, o))
    rounds = iter_initial_set(acc.problem, ctrl, PartitionOptions(max_depth=2), root=("unknown", "from learning"))
    first = next(rounds)
    assert calls == [] and first.cells[0].reason == "from learning" and first.cells[0].verdict == "unknown"
    second = next(rounds)
    assert len(calls) == 2 and all(c.reason != "from learning" for c in second.cells)
    monkeypatch.setattr(learn_mod, "verify", real)
    sc = get_scene("acc")
    res = run_learning(sc, sc.learn_options("geometric", seed=0), n_simulations=10)
    root = res.partition.cells[0] if res.partition.depth == 0 else None
    last = res.history[-1]
    assert last.proved and root is not None and root.reason == last.verdict.reason


def test_simulation_rates_of_a_diverging_loop(acc):
    """Runs that overflow are counted neither safe nor goal-reaching (nothing is known of them)."""
    sim = simulate(acc.problem, LinearController([[0.0, 1e4]], [-6e5]), n=50)  # v grows ~1000x a period
    assert not np.isfinite(sim.trajectories.states).all()
    assert sim.safe_rate == 0.0 and sim.goal_rate == 0.0


def test_sign_perturbations_are_plus_minus_r(acc):
    """SPSA-style perturbations: every component of theta_{i+1} - theta_i comes from p = +-r."""
    opts = acc.learn_options("geometric", seed=3, max_iter=3, perturbation_kind="sign", perturbation=0.25)
    from engine.learn import Learner

    learner = Learner(acc.problem, acc.template, opts)
    draws = [learner._perturbation(0.25, 2) for _ in range(20)]
    assert all(set(np.abs(d)) == {0.25} for d in draws)
    recs = list(learn(acc.problem, acc.template, opts))
    assert len(recs) == 4 and all(np.all(np.isfinite(r.theta)) for r in recs)
    with pytest.raises(ValueError):
        LearnOptions(perturbation_kind="gaussian")


def test_paper_stop_criterion_then_initial_set_search(acc):
    """stop="safe-meets-goal": the loop ends once safety is proved and the last set meets the goal."""
    opts = acc.learn_options("geometric", seed=0, stop="safe-meets-goal")
    recs = list(learn(acc.problem, acc.template, opts, verify_options=acc.verify_options))
    final = recs[-1].reach
    assert final.verdict.unsafe_step is None and final.flowpipe.horizon == acc.problem.horizon
    from engine.sets import intersects

    assert intersects(final.flowpipe.last, acc.problem.goal)
    assert all(not (r.verdict.unsafe_step is None and intersects(r.flowpipe.last, acc.problem.goal)) for r in recs[:-1])
    assert len(recs) <= len(list(learn(acc.problem, acc.template, acc.learn_options("geometric", seed=0), verify_options=acc.verify_options)))
    part = search_initial_set(acc.problem, acc.template.build(recs[-1].theta), PartitionOptions(max_depth=4))
    for box in part.proved:
        assert verify(acc.problem.with_x0(box), acc.template.build(recs[-1].theta)).verdict.kind == REACH_AVOID


def test_lqr_on_a_nonlinear_plant_linearises_at_the_goal():
    """Van der Pol at the origin: A = [[0, 1], [-1, gamma]], B = [0, 1]', u* = 0."""
    from scipy.linalg import solve_continuous_are

    from engine.baselines.lqr import linearise
    from scenes import get_scene

    sc = get_scene("oscillator")
    A, B, u = linearise(sc.problem.system, np.zeros(2))
    assert np.allclose(A, [[0, 1], [-1, 1]], atol=1e-6) and np.allclose(B, [[0], [1]], atol=1e-6)
    assert np.allclose(u, 0, atol=1e-12)
    ctrl = lqr_controller(sc.problem)
    P = solve_continuous_are(np.array([[0.0, 1], [-1, 1]]), np.array([[0.0], [1]]), np.eye(2), 10 * np.eye(1))
    assert np.allclose(ctrl.K, -(np.array([[0.0, 1]]) @ P) / 10, atol=1e-5) and np.allclose(ctrl.b, 0, atol=1e-9)
    # the linearisation is only locally good: our verifier and simulations judge it
    fp = verify(sc.problem, ctrl, sc.verify_options)
    assert fp.verdict.kind in ("reach-avoid", "unsafe", "unknown") and fp.flowpipe.horizon >= 1


def test_initial_set_search_in_a_process_pool_is_the_same(acc):
    from engine.executors import PoolExecutor

    ctrl = LinearController([[0.4658, -1.5]])
    here = search_initial_set(acc.problem, ctrl, PartitionOptions(max_depth=4))
    with PoolExecutor(2) as pool:
        there = search_initial_set(acc.problem, ctrl, PartitionOptions(max_depth=4), executor=pool)
    assert [c.to_json() for c in there.cells] == [c.to_json() for c in here.cells]
    assert there.verifications == here.verifications and 0 < there.proved_fraction < 1
