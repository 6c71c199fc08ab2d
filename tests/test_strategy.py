"""The automatic strategy (engine/reach/strategy.py) on problems it was never tuned on, its
settings records, its budgets in work units, and the verdicts it gives the benchmarks.

Held-out problems are written here (plants and small random networks that are in no scene):
each verdict is confirmed by dense simulation: proofs by runs that stay inside the sets,
violations by the counterexample's own run.
"""

import json
import time

import numpy as np
import pytest

from engine.controllers import MLPController
from engine.problem import GOAL_LAST_STEP, ReachAvoidProblem
from engine.reach import (AdaptiveSplitOptions, AffineReachOptions, AutoReachOptions, SplitReachOptions,
                          TaylorReachOptions, VerifierChoice, settings_from_json, settings_to_json, verify)
from engine.abstraction import BernsteinAbstraction, LayerwiseAbstraction
from engine.sets import Box
from engine.simulate import property_miss, rollout
from engine.system import System


def _net(seed: int, sizes, acts, scale=0.5):
    rng = np.random.default_rng(seed)
    layers = []
    for k, (a, b) in enumerate(zip(sizes[:-1], sizes[1:])):
        layers.append((rng.normal(0.0, scale / np.sqrt(a), (b, a)), rng.normal(0.0, 0.05, b), acts[k]))
    return MLPController(layers)


def _pendulum(x, u, ops):  # a damped pendulum with a torque input
    return ops.stack([x[..., 1], -ops.sin(x[..., 0]) - 0.6 * x[..., 1] + 0.4 * u[..., 0]])


def pendulum_problem(safe_lo=-1.0, horizon=25) -> ReachAvoidProblem:
    system = System(n=2, m=1, period=0.1, dynamics=_pendulum)
    return ReachAvoidProblem(system, x0=Box([0.4, -0.1], [0.5, 0.0]), unsafe=None, goal=None, horizon=horizon,
                             safe=Box([safe_lo, -1.0], [1.0, 1.0]))


PENDULUM_NET = _net(3, (2, 8, 1), ("tanh", "tanh"))


def _three(x, u, ops):  # a stable third-order plant with a quadratic term
    return ops.stack([x[..., 1], x[..., 2], -x[..., 0] - 2.0 * x[..., 1] - 2.0 * x[..., 2] + 0.3 * x[..., 0] * x[..., 0] + u[..., 0]])


def three_problem(period=0.2, horizon=30) -> ReachAvoidProblem:
    system = System(n=3, m=1, period=period, dynamics=_three)
    return ReachAvoidProblem(system, x0=Box([0.2, 0.2, 0.2], [0.26, 0.26, 0.26]), unsafe=None,
                             goal=Box([-0.15] * 3, [0.15] * 3), horizon=horizon, goal_at=GOAL_LAST_STEP)


THREE_NET = _net(5, (3, 6, 1), ("relu", "linear"), scale=0.3)


def assert_runs_inside(problem, controller, res, n=48, substeps=20):
    """Dense runs from X_0 (its corners and samples) lie in every time-point set, and in each period's set
    over the whole period (the sets are enclosures over continuous time)."""
    x0 = problem.x0
    starts = np.vstack([x0.vertices(), x0.sample(n, seed=11)])
    traj = rollout(problem.system, controller, starts, problem.horizon, substeps=substeps)
    fp = res.flowpipe
    assert fp.horizon == problem.horizon
    tol = 1e-9
    for k in range(problem.horizon + 1):
        assert fp.time_point_sets[k].contains_points(traj.states[:, k * substeps], tol=tol).all(), k
    for k in range(problem.horizon):
        seg = traj.states[:, k * substeps:(k + 1) * substeps + 1].reshape(-1, problem.system.n)
        assert fp.time_interval_sets[k].contains_points(seg, tol=tol).all(), k


# ------------------------------------------------------------------ held-out problems


def test_held_out_pendulum_under_a_random_tanh_network_is_proved_and_runs_stay_inside():
    problem = pendulum_problem()
    res = verify(problem, PENDULUM_NET, AutoReachOptions())
    assert res.proved, res.verdict.reason
    assert_runs_inside(problem, PENDULUM_NET, res)
    assert res.info["settings"]["type"] in ("taylor", "split", "adaptive-split")
    # the recorded settings repeat the verdict on their own
    again = verify(problem, PENDULUM_NET, settings_from_json(res.info["settings"]))
    assert again.proved


def test_held_out_violation_is_confirmed_by_the_counterexample_run():
    problem = pendulum_problem(safe_lo=0.3)  # the pendulum swings below 0.3 within the horizon
    res = verify(problem, PENDULUM_NET, AutoReachOptions())
    assert res.violated, res.verdict.reason
    x0 = np.asarray(res.verdict.counterexample)
    assert problem.x0.contains_points(x0[None]).all()
    assert property_miss(problem, PENDULUM_NET, x0[None]) is not None


def test_held_out_three_states_goal_is_reached_and_runs_end_in_the_goal():
    problem = three_problem()
    res = verify(problem, THREE_NET, AutoReachOptions())
    assert res.proved, res.verdict.reason
    assert_runs_inside(problem, THREE_NET, res)
    traj = rollout(problem.system, THREE_NET, problem.x0.sample(64, seed=2), problem.horizon)
    assert problem.goal.contains_points(traj.samples[:, -1]).all()


def test_the_ladder_climbs_where_the_defaults_do_not_decide_and_says_why():
    """A 0.8 s period: one sub-step of the defaults stops (the remainder does not contract, or the
    set is too wide), the strategy takes more sub-steps and proves it."""
    problem = three_problem(period=0.8, horizon=8)
    first = verify(problem, THREE_NET, TaylorReachOptions(counterexample=False))
    res = verify(problem, THREE_NET, AutoReachOptions())
    assert res.proved, res.verdict.reason
    tries = res.info["strategy"]["tries"]
    if not first.proved:
        assert len(tries) >= 2 and tries[0]["why"] in ("stopped", "width", "time")
    assert_runs_inside(problem, THREE_NET, res)


# ------------------------------------------------------------------ settings as data


@pytest.mark.parametrize("options", [
    TaylorReachOptions(order=3, substeps=2, time_pieces=4),
    TaylorReachOptions(abstraction=BernsteinAbstraction(degree=(2, 3), grid=16)),
    AffineReachOptions(substeps=8),
    SplitReachOptions(TaylorReachOptions(order=3), (2, 2, 1, 1)),
    AdaptiveSplitOptions(TaylorReachOptions(order=4, substeps=4, refine=3), cells=(2, 1, 1, 1), max_depth=6, max_work=100),
    AutoReachOptions(start=TaylorReachOptions(abstraction=LayerwiseAbstraction(degree=2)), budget=500),
])
def test_settings_round_trip_through_json(options):
    doc = json.loads(json.dumps(settings_to_json(options)))
    assert settings_from_json(doc) == options


def test_settings_with_unknown_keys_or_types_are_refused():
    doc = settings_to_json(TaylorReachOptions())
    with pytest.raises(ValueError, match="no 'oder'"):
        settings_from_json({**doc, "oder": 3})
    with pytest.raises(ValueError, match="unknown settings type"):
        settings_from_json({"type": "magic"})
    with pytest.raises(ValueError, match="order and substeps"):
        settings_from_json({**doc, "order": 0})


def test_the_choice_builds_what_the_flags_say():
    scene_opts = AdaptiveSplitOptions(TaylorReachOptions(order=3, substeps=2), cells=(2, 2, 1, 1))
    fixed = VerifierChoice(strategy="fixed").options(scene_opts)
    assert fixed == scene_opts  # --strategy fixed --settings scene: exactly the scene's
    o = VerifierChoice(strategy="fixed", order=5, split=(1, 2, 1, 1), budget=99).options(scene_opts)
    assert o.base.order == 5 and o.base.substeps == 2 and o.cells == (1, 2, 1, 1) and o.max_work == 99
    auto = VerifierChoice(settings="auto", degree=2, time_limit=3.0).options(scene_opts)
    assert isinstance(auto, AutoReachOptions) and auto.time_limit == 3.0
    assert isinstance(auto.start, TaylorReachOptions) and auto.start.abstraction.degree == 2
    b = VerifierChoice(strategy="fixed", abstraction="bernstein").options(TaylorReachOptions(order=3))
    assert isinstance(b.abstraction, BernsteinAbstraction) and b.order == 3


# ------------------------------------------------------------------ deterministic budgets


def _jumping_clock(monkeypatch):
    """time.perf_counter and time.monotonic jump 1000 s at every call (a machine loaded without end)."""
    state = {"t": 0.0}

    def tick():
        state["t"] += 1000.0
        return state["t"]

    monkeypatch.setattr(time, "perf_counter", tick)
    monkeypatch.setattr(time, "monotonic", tick)


def _split_problem():
    """One that the strategy proves only by splitting X_0 (a wide X_0 of the pendulum; the bound on the
    rate 2 % above the largest simulated, 0.714)."""
    system = System(n=2, m=1, period=0.1, dynamics=_pendulum)
    return ReachAvoidProblem(system, x0=Box([-0.6, -0.6], [0.9, 0.6]), unsafe=None, goal=None, horizon=12,
                             safe=Box([-1.5, -0.73], [1.5, 0.73]))


def test_a_jumping_clock_does_not_change_the_verdict(monkeypatch):
    problem = _split_problem()
    opts = AutoReachOptions(start=TaylorReachOptions(order=3), max_order=3, max_substeps=1, max_time_pieces=1, max_degree=1)
    calm = verify(problem, PENDULUM_NET, opts)
    assert calm.proved, calm.verdict.reason
    assert_runs_inside(problem, PENDULUM_NET, calm)
    assert calm.info["settings"]["type"] == "adaptive-split"  # the adaptive split's limits were exercised
    _jumping_clock(monkeypatch)
    busy = verify(problem, PENDULUM_NET, opts)
    assert busy.verdict.kind == calm.verdict.kind
    assert busy.info["settings"] == calm.info["settings"]
    assert busy.info["strategy"]["work"] == calm.info["strategy"]["work"]
    # a limit in seconds, asked for, is what a busy machine can cut, and the verdict says so
    cut = verify(problem, PENDULUM_NET, AutoReachOptions(start=opts.start, max_order=3, max_substeps=1, max_time_pieces=1,
                                                         max_degree=1, time_limit=10.0))
    assert cut.verdict.kind == "unknown" and "time limit of 10 s" in cut.verdict.reason
    assert "time limit" in cut.info["cut_by"]


def test_the_budget_is_work_units_and_a_verdict_cut_by_it_says_so():
    problem = _split_problem()
    opts = AutoReachOptions(start=TaylorReachOptions(order=3), max_order=3, max_substeps=1, max_time_pieces=1,
                            max_degree=1, budget=3 * problem.horizon)
    res = verify(problem, PENDULUM_NET, opts)
    assert res.verdict.kind == "unknown"
    assert "budget of 36 work units" in res.verdict.reason and "36 work units" in res.info["cut_by"]
    assert res.info["strategy"]["work"] <= 3 * problem.horizon


# ------------------------------------------------------------------ the benchmarks, untuned


def _verify_cli(capsys, *args):
    from vitl_viz.cli import main

    code = main(["verify", *args, "--json"])
    doc = json.loads(capsys.readouterr().out)
    return code, doc


@pytest.mark.parametrize("scene, verdict", [
    ("reachnn-b1-relu", "reached"), ("reachnn-b2-tanh", "reached"), ("reachnn-b4-relu", "reached"),
    ("reachnn-b6-relu", "reached"), ("reachnn-b4-tanh", "violated"),
    ("arch-tora-relu-tanh", "reached"), ("arch-single-pendulum", "proved"),
])
def test_untuned_strategy_decides_the_benchmarks_as_their_tuned_settings(capsys, scene, verdict):
    code, doc = _verify_cli(capsys, scene, "--strategy", "auto", "--settings", "auto")
    assert doc["verdict"] == verdict, doc["reason"]
    assert code == (0 if verdict != "violated" else 1)
    assert isinstance(doc["settings"], dict) and doc["settings"]["type"]


@pytest.mark.slow
@pytest.mark.parametrize("scene, verdict", [
    ("arch-acc", "proved"),
    # from the defaults: 2, 4, 8 sub-steps (the flowpipe stops at periods 12 and 17), then the split (~25 s)
    ("arch-tora", "proved"),
    # the first try's flowpipe stops at period 6; its search finds the run that leaves the box (before
    # the search came first: 7 tries up to order 6 and 16 sub-steps, 3.4x the tuned settings' time)
    ("arch-double-pendulum-more", "violated"),
])
def test_untuned_strategy_decides_the_slower_arch_instances(capsys, scene, verdict):
    code, doc = _verify_cli(capsys, scene, "--strategy", "auto", "--settings", "auto")
    assert doc["verdict"] == verdict, doc["reason"]
    if verdict == "violated":  # decided by the first try's search: no tighter settings were tried
        st = doc["settings"]  # the first try's: order 4 (four states), one sub-step, with the search
        assert (st["type"], st["order"], st["substeps"], st["counterexample"]) == ("taylor", 4, 1, True)
        from engine.simulate import rollout
        from scenes import get_scene

        sc = get_scene(scene)
        x0 = np.asarray(doc["counterexample"], float)
        assert sc.problem.x0.contains_points(x0[None], tol=0.0).all()
        run = rollout(sc.problem.system, sc.controller, x0[None], sc.problem.horizon, substeps=50, method="scipy",
                      rtol=1e-11, atol=1e-12)
        assert not sc.problem.safe.contains_points(run.states[0], tol=0.0).all()  # the run leaves the box


def test_a_json_record_repeats_the_verdict_with_fixed_settings(capsys, tmp_path):
    code, doc = _verify_cli(capsys, "reachnn-b2-tanh", "--settings", "auto")
    f = tmp_path / "run.json"
    f.write_text(json.dumps(doc))
    code2, doc2 = _verify_cli(capsys, "reachnn-b2-tanh", "--strategy", "fixed", "--settings", str(f))
    assert (code2, doc2["verdict"], doc2["settings"]) == (code, doc["verdict"], doc["settings"])
    assert doc2["time_point_sets"] == doc["time_point_sets"]


# ------------------------------------------------------------------ the oscillator as a user verifies it


def test_the_paper_network_verified_with_the_defaults_is_tight_and_its_goal_miss_is_confirmed(capsys, tmp_path):
    """`vitl verify oscillator --controller F --horizon 15`: the scene's verification settings (layer-wise,
    order 4, two sub-steps; learning keeps its Bernstein ones) give a last box within 1.05x / 1.02x of the
    densely simulated hull and holding it; the sets are safe but miss the goal, and the strategy
    confirms the miss by a run outside the goal at every instant (before: unknown after its budget)."""
    from scenes import get_scene
    from scenes.oscillator import PAPER_NETWORK

    sc = get_scene("oscillator")
    assert sc.verify_options.abstraction == LayerwiseAbstraction() and sc.verify_options.substeps == 2
    assert isinstance(sc.learning_verifier.abstraction, BernsteinAbstraction)
    path = tmp_path / "paper.json"
    path.write_text(json.dumps(PAPER_NETWORK.to_json()))
    code, doc = _verify_cli(capsys, "oscillator", "--controller", str(path), "--horizon", "15")
    assert code == 1 and doc["verdict"] == "violated", doc["reason"]
    assert "outside the goal at every allowed instant" in doc["reason"]
    p = sc.problem
    x0s = np.vstack([p.x0.vertices(), p.x0.sample(400, seed=0)])
    runs = rollout(p.system, PAPER_NETWORK, x0s, 15, substeps=20, method="scipy", rtol=1e-10, atol=1e-12).samples
    lo, hi = runs[:, -1].min(axis=0), runs[:, -1].max(axis=0)
    box = doc["time_point_enclosures"][-1]
    assert np.all(np.array(box["lo"]) <= lo) and np.all(np.array(box["hi"]) >= hi)  # sound
    ratio = (np.array(box["hi"]) - np.array(box["lo"])) / (hi - lo)
    assert ratio[0] <= 1.05 and ratio[1] <= 1.02, ratio  # tight: the figure
    # the counterexample: a run from a point of X_0 that is outside the goal at every instant
    x0 = np.array(doc["counterexample"]["x0"] if isinstance(doc["counterexample"], dict) else doc["counterexample"])
    assert np.all(p.x0.lo <= x0) and np.all(x0 <= p.x0.hi)
    run = rollout(p.system, PAPER_NETWORK, x0[None], 15, substeps=40, method="scipy", rtol=1e-11, atol=1e-12).samples[0]
    assert not np.any(np.all(np.abs(run) <= 0.05, axis=1))
