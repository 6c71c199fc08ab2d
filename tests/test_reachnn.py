"""ReachNN benchmarks #1-#6 under their 24 shipped networks: verdicts against dense simulation.

For every case: 500+ simulated runs from X_0 (corners and edge midpoints included),
20 states a period, lie in every time-interval set and in every time-point set; a
proof ("reached") needs every simulated end state inside the target, and a
violation's counterexample is re-simulated independently and ends outside it.
"""

import json

import numpy as np
import pytest

from engine.problem import GOAL_LAST_STEP, ProblemError, ReachAvoidProblem
from engine.reach import REACHED, VIOLATED, verify
from engine.sets import Box
from engine.simulate import rollout, simulate
from scenes import REGISTRY, get_scene
from scenes.reachnn import CASES

# the four cases POLAR answers "No" for are really violated (issue 11); the rest are proved
VIOLATED_CASES = {"b3-relu_sigmoid", "b4-sigmoid", "b4-tanh", "b5-sigmoid"}


def test_registry_has_the_24_generated_scenes():
    names = sorted(n for n in REGISTRY if n.startswith("reachnn-"))
    assert len(names) == 24 and len(CASES) == 24
    assert "reachnn-b1-relu" in names and "reachnn-b6-relu_tanh" in names and "reachnn-b3-relu_sigmoid" in names
    assert "reachnn-b3-relu_tanh" not in names
    sc = get_scene("reachnn-b5-tanh")
    assert sc.problem.unsafe is None and sc.problem.goal_at == GOAL_LAST_STEP
    assert sc.controller.n == 3 and [W.shape[0] for W, _, _ in sc.controller.layers][:3] == [100, 100, 100]
    assert sc.template.theta_of(sc.controller).size == sc.template.size


def _starts(box, n, seed):
    rng = np.random.default_rng(seed)
    corners = box.vertices()
    mids = 0.5 * (corners + np.roll(corners, 1, axis=0))
    return np.vstack([corners, mids, box.center[None], box.lo + rng.random((n, box.dim)) * (box.hi - box.lo)])


@pytest.mark.parametrize("case", CASES)
def test_case_verdict_and_enclosure(case):
    sc = get_scene(f"reachnn-{case}")
    p, ctrl = sc.problem, sc.controller
    fp = verify(p, ctrl, sc.verify_options)
    want = VIOLATED if case in VIOLATED_CASES else REACHED
    assert fp.verdict.kind == want, fp.verdict.reason
    assert fp.flowpipe.horizon == p.horizon
    x0s = _starts(p.x0, 500, seed=len(case))
    sub = 20
    traj = rollout(p.system, ctrl, x0s, p.horizon, substeps=sub, method="scipy", rtol=1e-10, atol=1e-12)
    for k in range(p.horizon):
        seg = traj.states[:, k * sub : (k + 1) * sub + 1].reshape(-1, p.system.n)
        inside = fp.flowpipe.time_interval_sets[k].contains_points(seg, tol=1e-7)
        assert inside.all(), f"period {k}: {np.count_nonzero(~inside)} states outside the time-interval set"
    for k in (0, p.horizon // 2, p.horizon):
        assert fp.flowpipe.time_point_sets[k].contains_points(traj.samples[:, k], tol=1e-7).all(), k
    ends = traj.samples[:, -1]
    if want == REACHED:
        assert p.goal.contains_points(ends).all()
    else:
        assert fp.violated and fp.verdict.counterexample is not None
        assert p.x0.contains_points(fp.verdict.counterexample[None])[0]
        again = rollout(p.system, ctrl, fp.verdict.counterexample[None], p.horizon, substeps=50, method="scipy", rtol=1e-12, atol=1e-13)
        assert not p.goal.contains_points(again.samples[:, -1])[0]


def test_problem_property_kinds():
    sc = get_scene("reachnn-b2-relu")
    p = sc.problem
    assert p.kind == "reach" and list(p.goal_steps()) == [10]
    assert list(p.with_horizon(4).goal_steps()) == [4]
    win = ReachAvoidProblem(p.system, p.x0, None, p.goal, 10, goal_at=(3, 6))
    assert list(win.goal_steps()) == [3, 4, 5, 6]
    for bad, msg in [("sometime", "goal_at must be"), ((5, 11), "window"), ((4, 2), "window"), ((True, 2), "window")]:
        with pytest.raises(ProblemError, match=msg):
            ReachAvoidProblem(p.system, p.x0, None, p.goal, 10, goal_at=bad)
    with pytest.raises(ProblemError, match="unsafe_bounded needs an unsafe set"):
        ReachAvoidProblem(p.system, p.x0, None, p.goal, 10, unsafe_bounded=Box([0, 0], [1, 1]))
    # simulation: no unsafe set means every finite run is safe; the goal is checked after the last period
    res = simulate(p, sc.controller, n=50)
    assert res.safe_rate == 1.0 and res.goal_rate == 1.0


def test_time_window_goal_is_checked_at_its_instants():
    """The same network, the target required at steps 0-1 only: not provable, and a run confirms it."""
    sc = get_scene("reachnn-b2-relu")
    p = sc.problem
    early = ReachAvoidProblem(p.system, p.x0, None, p.goal, p.horizon, goal_at=(0, 1))
    fp = verify(early, sc.controller, sc.verify_options)
    assert fp.verdict.kind == VIOLATED and fp.verdict.goal_step is None


def test_cli_verifies_the_shipped_network(capsys):
    from vitl_viz.cli import main

    assert main(["verify", "reachnn-b2-relu", "--json"]) == 0
    obj = json.loads(capsys.readouterr().out)
    assert obj["proved"] is True and obj["violated"] is False and obj["verdict"] == "reached"
    assert 0 < obj["time_s"] < 60 and obj["horizon"] == 10 and "time_point_sets" in obj
    assert main(["verify", "reachnn-b4-sigmoid"]) == 1
    out = capsys.readouterr().out
    assert out.startswith("violated: counterexample")


def test_cli_reads_polar_controller_files(capsys):
    from pathlib import Path

    from vitl_viz.cli import main

    f = Path(__file__).resolve().parent.parent / "scenes" / "data" / "reachnn" / "benchmark2" / "nn_2_relu"
    assert main(["verify", "reachnn-b2-relu", "--controller", str(f), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["proved"] is True


def test_acc_json_gains_the_new_keys(capsys):
    from vitl_viz.cli import main

    assert main(["verify", "acc", "--theta", "0.868,-3.035", "--json"]) == 0
    obj = json.loads(capsys.readouterr().out)
    assert obj["verdict"] == "reach-avoid" and obj["proved"] is True and obj["violated"] is False and obj["time_s"] > 0


def test_bench_reachnn_table(capsys, tmp_path):
    import csv

    from vitl_viz.cli import main

    out = tmp_path / "bench"
    from vitl_viz.bench import select_cases

    # a prefix selects a benchmark's cases, in the table's order (two cases run: one reached, one violated)
    assert select_cases("b2-relu,b4") == ["b2-relu", "b4-relu", "b4-sigmoid", "b4-tanh", "b4-relu_tanh"]
    assert main(["bench", "reachnn", "--only", "b2-relu,b4-sigmoid", "--out", str(out)]) == 0
    cap = capsys.readouterr()
    assert "| b2-relu | reached |" in cap.out and "| b4-sigmoid | violated |" in cap.out and "**sum**" in cap.out
    assert "2/2 done" in cap.err and "reachnn-b4-sigmoid ..." in cap.err
    rows = list(csv.DictReader(open(out / "reachnn.csv")))
    assert [r["case"] for r in rows] == ["b2-relu", "b4-sigmoid"]
    assert rows[0]["polar_time_s"] == "0.15" and float(rows[0]["time_s"]) > 0 and 0 < float(rows[0]["width_x0"]) < 0.4
    assert (out / "reachnn.md").read_text().startswith("| case |")
    assert main(["bench", "reachnn", "--only", "b9"]) == 2
    assert "no ReachNN case matches 'b9'" in capsys.readouterr().err


def test_options_select_their_backend():
    """verify() asks options.reach(problem, controller): any object with it is a backend."""
    from engine.controllers import LinearController
    from engine.reach import AffinePointMap, AffineReachOptions, PolynomialPointMap, TaylorReachOptions

    acc = get_scene("acc")
    lin = LinearController([[0.868, -3.035]])
    assert isinstance(AffineReachOptions().reach(acc.problem, lin).point_map, AffinePointMap)
    assert isinstance(verify(acc.problem, lin).point_map, AffinePointMap)
    sc = get_scene("reachnn-b2-relu")
    # affine options on a network / goal-only problem: Taylor models take it
    assert isinstance(AffineReachOptions().reach(sc.problem, sc.controller).point_map, PolynomialPointMap)

    class Recording:
        calls = []

        def reach(self, problem, controller):
            Recording.calls.append(problem.horizon)
            return TaylorReachOptions(order=4, counterexample=False).reach(problem, controller)

    res = verify(sc.problem.with_horizon(3), sc.controller, Recording())
    assert Recording.calls == [3] and res.flowpipe.horizon == 3


def test_tora_with_a_wide_relu_network_keeps_going_and_encloses():
    """TORA's dynamics under a 4-100-100-100-1 ReLU network: the Picard remainder search widens each
    component on its own (widening all together kept x2's remainder at h times x3's and stopped
    this flowpipe after one period); dense simulations lie in every set."""
    from dataclasses import replace

    from engine.controllers import MLPController

    sc = get_scene("reachnn-b6-relu")
    rng = np.random.default_rng(0)
    sizes = (4, 100, 100, 100)
    layers = [(rng.normal(0, np.sqrt(2 / i), (o, i)), rng.normal(0, 0.05, o), "relu") for i, o in zip(sizes[:-1], sizes[1:])]
    layers.append((rng.normal(0, 0.02, (1, 100)), np.zeros(1), "linear"))
    net = MLPController(layers)
    p = sc.problem.with_horizon(4)
    res = verify(p, net, replace(sc.verify_options, substeps=5, counterexample=False))
    assert res.flowpipe.horizon == 4, res.verdict.reason
    x0s = _starts(p.x0, 500, seed=3)
    traj = rollout(p.system, net, x0s, 4, substeps=20, method="scipy", rtol=1e-10, atol=1e-12)
    for k in range(4):
        seg = traj.states[:, k * 20 : (k + 1) * 20 + 1].reshape(-1, 4)
        assert res.flowpipe.time_interval_sets[k].contains_points(seg, tol=1e-7).all(), k


def test_learning_a_goal_only_scene_is_refused_in_one_line(capsys):
    from engine.scene import SceneError
    from vitl_viz.cli import main

    sc = get_scene("reachnn-b2-relu")
    with pytest.raises(SceneError, match="no unsafe set"):
        sc.make_learner(None)
    assert main(["learn", "reachnn-b2-relu"]) == 2
    err = capsys.readouterr().err
    assert "no unsafe set, which learning needs" in err and err.count("\n") == 1


def test_a_diverging_network_is_unknown_quickly(monkeypatch):
    """Random weights on #2: the flowpipe stops early, and the goal's counterexample search (tight-tolerance
    rollouts of a stiff loop, minutes) is not run over a flowpipe that stopped."""
    import engine.reach.taylor as taylor
    from engine.controllers import MLPController

    def no_search(*args, **kwargs):
        raise AssertionError("the goal's counterexample search ran over an incomplete flowpipe")

    monkeypatch.setattr(taylor, "goal_counterexample", no_search)
    sc = get_scene("reachnn-b2-relu")
    rng = np.random.default_rng(0)
    tpl = sc.template
    net = tpl.build(rng.uniform(0, 1, tpl.size))
    assert isinstance(net, MLPController)
    res = verify(sc.problem, net, sc.verify_options)
    assert res.flowpipe.horizon < sc.problem.horizon, res.verdict.reason
    assert res.verdict.kind in ("unknown", "violated") and not res.proved
