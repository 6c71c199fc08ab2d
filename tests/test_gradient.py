"""Reverse-mode gradients through the flowpipe (engine.gradient): against central differences of
the same function (remainders and choices frozen at theta, replayed from the tape), the torch
metric against the numpy one, learning with them, and the interface (options, CLI, document)."""

import json
import subprocess
import sys

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from engine.gradient import Tape, Unsupported, autodiff_scores, score_function, supports  # noqa: E402
from engine.learn import LearnOptions, learn  # noqa: E402
from engine.reach import REACH_AVOID, verify  # noqa: E402
from scenes import get_scene  # noqa: E402


def _check(scene, theta, rel=1e-6, scores=(0, 1)):
    metric = scene.learn_options("geometric").make_metric(scene.problem)
    values = metric.evaluate(verify(scene.problem, scene.template.build(theta), scene.learning_verifier))
    fn = score_function(scene.problem, scene.template, scene.learning_verifier, metric.goal)
    tape = Tape()
    th = torch.tensor(theta, dtype=torch.float64, requires_grad=True)
    s = fn(th, tape)
    # the torch evaluation is the numpy metric's value
    for got, want in zip(s, metric.scores(values)):
        assert float(got.detach()) == pytest.approx(want, rel=1e-7, abs=1e-12)  # sets.distance solves to ~1e-7
    for which in scores:
        (g,) = torch.autograd.grad(s[which], th, retain_graph=True, allow_unused=True)
        g = np.zeros_like(theta) if g is None else g.numpy()
        fd = np.zeros_like(theta)
        for i in range(theta.size):
            e = np.zeros_like(theta)
            e[i] = 1e-6 * max(1.0, abs(theta[i]))
            plus = float(fn(torch.tensor(theta + e), Tape(tape))[which])
            minus = float(fn(torch.tensor(theta - e), Tape(tape))[which])
            fd[i] = (plus - minus) / (2 * e[i])
        assert np.abs(g - fd).max() <= rel * np.abs(fd).max(), (which, g, fd)
        assert np.any(fd != 0)


@pytest.mark.parametrize("theta", [[0.3, 0.8, 0.5, 0.2, 0.9, 0.4], [1.1, 1.43, 0.73, -1.18, -1.21, -0.96]])
def test_oscillator_gradient_matches_central_differences(theta):
    """The paper's 2-2-1 network (6 weights), Bernstein abstraction, re-framed Taylor models."""
    _check(get_scene("oscillator"), np.array(theta))


@pytest.mark.parametrize("theta", [[0.5, -1.5], [0.868, -3.035]])
def test_acc_gradient_matches_central_differences(theta):
    """The exact affine verifier: one gain meets X_u (the union of the tube's overlaps), one is proved
    (its last set overlaps the goal by a sliver of 4e-8 whose vertices change within the differences'
    step: its safety score only)."""
    _check(get_scene("acc"), np.array(theta), scores=(0, 1) if theta[0] == 0.5 else (0,))


def test_autodiff_scores_are_the_metric_and_its_gradient():
    acc = get_scene("acc")
    metric = acc.learn_options("geometric").make_metric(acc.problem)
    (su, sg), gu, gg = autodiff_scores(acc.problem, acc.template, acc.verify_options, metric, np.array([0.5, -1.5]))
    v = metric.evaluate(verify(acc.problem, acc.template.build([0.5, -1.5])))
    assert su == pytest.approx(v["d_u"], rel=1e-9) and sg == pytest.approx(v["d_g"], rel=1e-7)
    assert gu.shape == gg.shape == (2,) and np.all(np.isfinite(gu)) and np.any(gu)


def test_unsupported_paths_say_why():
    acc = get_scene("acc")
    wass = acc.learn_options("wasserstein").make_metric(acc.problem)
    assert "geometric" in supports(acc.problem, acc.template, acc.verify_options, wass)
    with pytest.raises(Unsupported):
        autodiff_scores(acc.problem, acc.template, acc.verify_options, wass, np.array([0.5, -1.5]))
    with pytest.raises(ValueError, match="fd"):
        list(learn(acc.problem, acc.template, acc.learn_options("wasserstein", gradient="autodiff", max_iter=1)))


def test_gradient_option_is_validated_and_names_the_estimates():
    with pytest.raises(ValueError, match="gradient"):
        LearnOptions(gradient="newton")
    assert LearnOptions().gradient_kind == "fd"
    assert LearnOptions(perturbation_kind="sign").gradient_kind == "spsa"
    assert LearnOptions(gradient="spsa").perturbation_kind == "sign"
    assert LearnOptions(gradient="fd", perturbation_kind="sign").perturbation_kind == "uniform"
    assert LearnOptions(gradient="autodiff").gradient_kind == "autodiff"


def test_autodiff_learns_acc_to_a_proof():
    acc = get_scene("acc")
    recs = list(learn(acc.problem, acc.template, acc.learn_options("geometric", seed=0, gradient="autodiff"),
                      verify_options=acc.verify_options))
    final = recs[-1]
    assert final.proved, final.verdict.reason
    assert final.index <= 52  # today's central differences need 52 from this seed
    assert verify(acc.problem, acc.template.build(final.theta)).verdict.kind == REACH_AVOID


def _vitl(*args, timeout=600):
    return subprocess.run([sys.executable, "-m", "vitl_viz", *args], capture_output=True, text=True, timeout=timeout)


def test_cli_gradient_and_from_scratch(tmp_path):
    out = tmp_path / "r.json"
    r = _vitl("learn", "acc", "--gradient", "autodiff", "--max-iter", "1", "--xi-depth", "0", "--quiet", "--out", str(out))
    assert r.returncode in (0, 1), r.stderr
    first = r.stdout.splitlines()[0]
    assert "autodiff gradients" in first
    doc = json.loads(out.read_text())
    assert doc["gradient"] == "autodiff" and doc["template"] is None and doc["options"]["gradient"] == "autodiff"
    r = _vitl("learn", "oscillator", "--max-iter", "0", "--xi-depth", "0", "--quiet")
    assert "spsa gradients" in r.stdout.splitlines()[0]
    out2 = tmp_path / "s.json"
    r = _vitl("learn", "oscillator", "--from-scratch", "--template", "2-4-1", "--seed", "3", "--gradient", "autodiff",
              "--max-iter", "1", "--xi-depth", "0", "--quiet", "--out", str(out2))
    assert r.returncode in (0, 1), r.stderr
    assert "from scratch (2-4-1, 12 parameters, random init)" in r.stdout.splitlines()[0]
    doc = json.loads(out2.read_text())
    assert doc["template"] == "2-4-1" and "repair" not in doc and len(doc["theta"]) == 12


@pytest.mark.parametrize("args, words", [
    (["acc", "--from-scratch"], "no network template"),
    (["oscillator", "--from-scratch", "--template", "3-4-1"], "2 states"),
    (["oscillator", "--from-scratch", "--template", "2-x-1"], "layer sizes"),
    (["oscillator", "--template", "2-4-1"], "--from-scratch"),
    (["acc", "--metric", "wasserstein", "--gradient", "autodiff"], "geometric"),
    (["acc", "--gradient", "newton"], "invalid choice"),
])
def test_cli_refuses_bad_gradient_and_template_flags(args, words):
    r = _vitl("learn", *args, "--max-iter", "0", timeout=300)
    assert r.returncode == 2
    assert words in r.stderr and len(r.stderr.strip().splitlines()) == 1 and "Traceback" not in r.stderr
