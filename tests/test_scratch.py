"""Learning a network from scratch to a proof (``vitl learn SCENE --from-scratch``): the trim
initialisation, the curriculum of horizons, the learning iterations' verifier and the proof by the
scene's own verifier at the end, each proof confirmed by dense simulation."""

from __future__ import annotations

import dataclasses
import json
import subprocess
import sys

import numpy as np
import pytest

from engine.learn import Learner, LearnOptions
from engine.pipeline import LearnResult
from engine.reach import UNKNOWN, TaylorReachOptions, Verdict, verify
from engine.simulate import property_violations, rollout
from scenes import get_scene


def _vitl(*args, timeout=600):
    return subprocess.run([sys.executable, "-m", "vitl_viz", *args], capture_output=True, text=True, timeout=timeout)


def _short(name: str, periods: int):
    """The scene over its first ``periods`` periods (a short-horizon variant of the same problem)."""
    sc = get_scene(name)
    return dataclasses.replace(sc, problem=sc.problem.with_horizon(periods))


def _dense_violations(problem, controller) -> int:
    """Runs from X_0's corners and 500 Sobol points, 40 states a period, that break the property."""
    x0s = np.vstack([problem.x0.vertices(), problem.x0.sample(500, seed=3)])
    traj = rollout(problem.system, controller, x0s, problem.horizon, substeps=40)
    return sum(v is not None for v in property_violations(problem, traj))


def _learn(scene, options):
    learner = scene.make_learner(options)
    records = []
    while not learner.done:
        records.append(learner.step())
    return records


def test_trim_init_is_the_random_init_with_the_equilibrium_input_as_output_biases():
    tora, uni = get_scene("arch-tora"), get_scene("arch-unicycle")
    np.testing.assert_allclose(tora.trim_input(), [10.0], atol=1e-9)  # x4' = u - 10 at the safe set's centre 0
    np.testing.assert_allclose(uni.trim_input(), [20.0, 20.0], atol=1e-9)  # x3' = u2 - 20, x4' = u1 - 20 at the goal's centre
    a, b = tora.from_scratch("4-8-1", seed=4, init="random"), tora.from_scratch("4-8-1", seed=4, init="trim")
    assert (a.init, b.init, b.template_spec) == ("random", "trim", "4-8-1")
    out = b.template.bias_slices()[-1]
    ta, tb = np.array(a.initial_theta), np.array(b.initial_theta)
    assert tb[out].tolist() == [10.0] and abs(ta[out][0]) <= 1 / np.sqrt(8)
    keep = np.ones(ta.size, bool)
    keep[out] = False
    np.testing.assert_array_equal(ta[keep], tb[keep])
    # the scene's from-scratch defaults: its template, init, learning options and learning verifier
    c = tora.from_scratch(seed=0)
    assert (c.template_spec, c.init) == (tora.scratch.template, tora.scratch.init)
    assert c.learn_options().curriculum == (5, 10) and c.learn_verify_options == tora.scratch.verify
    assert tora.learn_options().curriculum == ()  # the repair's defaults are untouched
    with pytest.raises(ValueError, match="init must be one of random, trim"):
        tora.from_scratch(init="lqr")


def test_curriculum_options_are_checked():
    with pytest.raises(ValueError, match="increasing"):
        LearnOptions(curriculum=(10, 5))
    with pytest.raises(ValueError, match="increasing"):
        LearnOptions(curriculum=(0,))
    sc = _short("arch-tora", 4)
    with pytest.raises(ValueError, match="curriculum horizon 4 is not shorter than the problem's"):
        Learner(sc.problem, sc.template, LearnOptions(curriculum=(2, 4)))


def test_from_scratch_learning_reaches_a_proof_that_dense_runs_confirm():
    """TORA over its first 3 periods, a 4-8-1 network from the trim init, learned on 2 periods first:
    each stage's record holds its shorter horizon and is not counted as proved; the last record's
    proof is the scene's verifier's (the adaptive split), and dense runs confirm it."""
    sc = _short("arch-tora", 3).from_scratch("4-8-1", seed=0)
    options = sc.learn_options(curriculum=(2,), max_iter=60)
    records = _learn(sc, options)
    final = records[-1]
    assert final.proved and final.horizon is None, final.verdict.reason
    staged = [r for r in records if r.horizon is not None]
    assert staged and all(r.horizon == 2 and not r.proved for r in staged)
    assert staged[-1].verdict_kind == "proved" and staged[-1].to_json()["horizon"] == 2
    assert "adaptive split" in final.verdict.reason  # the scene's verifier, not the learning one (X_0 whole)
    ctrl = sc.template.build(final.theta)
    again = verify(sc.problem, ctrl, sc.verify_options)
    assert again.proved
    assert _dense_violations(sc.problem, ctrl) == 0
    # a record of a stage reads back with its horizon
    doc = LearnResult(sc, options, records, None, None, 0.0).to_json()
    back = LearnResult.from_json(doc, sc, reverify=False)
    assert [r.horizon for r in back.history] == [r.horizon for r in records]


class _Refuses:
    """A verifier that never proves (its sets are the Taylor verifier's, its verdict unknown)."""

    def reach(self, problem, controller):
        res = TaylorReachOptions(order=4, substeps=4, counterexample=False).reach(problem, controller)
        return dataclasses.replace(res, verdict=Verdict(UNKNOWN, "this verifier proves nothing"))


def test_a_proof_by_the_learning_verifier_alone_does_not_end_learning():
    sc = _short("arch-tora", 1).from_scratch("4-8-1", seed=0)
    theta0 = np.array(sc.initial_theta)
    assert verify(sc.problem, sc.template.build(theta0), sc.learn_verify_options).proved  # one period: proved at once
    learner = Learner(sc.problem, sc.template, sc.learn_options(max_iter=2, curriculum=()), theta0=theta0,
                      verify_options=_Refuses(), screen_options=sc.learn_verify_options)
    first = learner.step()
    assert not first.proved and first.verdict.reason == "this verifier proves nothing" and not learner.done
    assert np.any(learner.theta != theta0)  # learning went on


def test_cli_from_scratch_names_its_init_and_curriculum(tmp_path):
    out = tmp_path / "r.json"
    r = _vitl("learn", "arch-tora", "--from-scratch", "--max-iter", "0", "--xi-depth", "0", "--quiet", "--out", str(out))
    assert r.returncode in (0, 1), r.stderr
    first = r.stdout.splitlines()[0]
    assert "from scratch (4-16-1, 97 parameters, trim init: output biases at the equilibrium input u* = [10])" in first
    assert "curriculum 5/10 periods first" in first
    doc = json.loads(out.read_text())
    assert doc["template"] == "4-16-1" and doc["history"][0]["horizon"] == 5 and doc["options"]["curriculum"] == [5, 10]
    r = _vitl("learn", "arch-tora", "--init", "trim", "--max-iter", "0", timeout=300)
    assert r.returncode == 2 and "--init goes with --from-scratch" in r.stderr and "Traceback" not in r.stderr


def _full_run(name: str, seed: int = 0):
    sc = get_scene(name).from_scratch(seed=seed)
    records = _learn(sc, sc.learn_options(seed=seed))
    final = records[-1]
    assert final.proved, final.verdict.reason
    ctrl = sc.template.build(final.theta)
    assert verify(sc.problem, ctrl, sc.verify_options).proved
    assert _dense_violations(sc.problem, ctrl) == 0
    return records


@pytest.mark.slow
def test_tora_from_scratch_to_a_proof():
    """ARCH-COMP TORA (Benchmark 9) with the scene's from-scratch defaults: a 4-16-1 network from the trim
    init proved over 20 periods by the scene's verifier (14 iterations; 26 s on a quiet machine, 45-80 s
    on the loaded one), confirmed by dense runs."""
    _full_run("arch-tora")


def test_backtrack_undoes_an_update_that_threw_theta_off_a_cliff(acc):
    """ACC with far too long steps: each backtracked record's objective fell by more than its own size
    from the theta its update came from (ACC's flowpipes all reach the horizon), and the next theta is
    half that update from there (or that theta itself)."""
    opts = acc.learn_options("geometric", seed=0, max_iter=30, max_step=20.0, backtrack=2)
    learner = acc.make_learner(opts)
    records = []
    while not learner.done:
        records.append(learner.step())
    objective = [r.values["d_u"] + opts.lam * r.values["d_g"] for r in records]
    back = [k for k, r in enumerate(records) if r.backtracked]
    assert back, "no update threw theta off a cliff"
    for k in back:
        came = max(j for j in range(k) if not records[j].backtracked)
        assert objective[k] < objective[came] - abs(objective[came])
        step = records[k].theta - records[came].theta
        nxt = (records[k + 1].theta if k + 1 < len(records) else learner.theta) - records[came].theta
        assert np.allclose(nxt, 0.5 * step) or np.allclose(nxt, 0.0)
    for k, r in enumerate(records[1:], 1):
        if not r.backtracked and not records[k - 1].backtracked:
            assert not objective[k] < objective[k - 1] - abs(objective[k - 1])  # kept updates lost less
    assert records[back[0]].to_json()["backtracked"] is True and "backtracked" not in records[0].to_json()
    with pytest.raises(ValueError, match="backtrack must be an integer >= 0"):
        LearnOptions(backtrack=-1)
