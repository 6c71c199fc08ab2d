"""The ``vitl`` command line: outputs, exit codes, and one clear line for bad input."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from engine.sets import Polytope
from vitl_viz.cli import main

ROOT = Path(__file__).resolve().parents[1]
GOOD = "0.868,-3.035"


def run(capsys, *argv):
    code = main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


def test_scenes_lists_acc(capsys):
    code, out, _ = run(capsys, "scenes")
    assert code == 0 and out.startswith("acc")


def test_verify_exit_codes(capsys):
    code, out, _ = run(capsys, "verify", "acc", "--theta", GOOD)
    assert code == 0 and out.startswith("reach-avoid")
    code, out, _ = run(capsys, "verify", "acc", "--theta", "0.1,0")
    assert code == 1 and out.startswith("unsafe") and "counterexample" in out
    # the goal is reached after period 60: a shorter horizon is violated, by a run outside the goal at
    # every instant up to it (the fixed settings, which search the unsafe set only: unknown)
    code, out, _ = run(capsys, "verify", "acc", "--theta", GOOD, "--horizon", "60")
    assert code == 1 and out.startswith("violated") and "outside the goal at every allowed instant" in out
    code, out, _ = run(capsys, "verify", "acc", "--theta", GOOD, "--horizon", "60", "--strategy", "fixed")
    assert code == 1 and out.startswith("unknown")


def test_verify_json_sets_contain_simulations(capsys, tmp_path):
    code, out, _ = run(capsys, "verify", "acc", "--theta", GOOD, "--json")
    obj = json.loads(out)
    assert code == 0 and obj["verdict"] == "reach-avoid" and obj["reason"]
    assert len(obj["time_point_sets"]) == 121 and len(obj["time_interval_sets"]) == 120
    # anyone's simulator: the states at t = 5 s and during period 50 lie in the exported sets
    from engine.simulate import rollout
    from scenes import get_scene

    sc = get_scene("acc")
    ctrl = sc.template.build([0.868, -3.035])
    traj = rollout(sc.problem.system, ctrl, sc.problem.x0.sample(300, seed=2), 51, substeps=10, method="scipy")
    assert Polytope(obj["time_point_sets"][50]).contains_points(traj.samples[:, 50], tol=1e-6).all()
    seg = traj.states[:, 500:511].reshape(-1, 2)
    assert Polytope(obj["time_interval_sets"][50]).contains_points(seg, tol=1e-6).all()


def test_controller_file_and_learn_result_file(capsys, tmp_path):
    f = tmp_path / "c.json"
    f.write_text(json.dumps({"type": "linear", "K": [[0.868, -3.035]], "b": [0.0]}))
    code, out, _ = run(capsys, "verify", "acc", "--controller", str(f))
    assert code == 0
    code, out, _ = run(capsys, "simulate", "acc", "--controller", str(f), "--n", "200", "--json")
    assert code == 0 and json.loads(out) == {"safe_rate": 1.0, "goal_rate": 1.0, "n": 200, "diverged": 0}


def test_learn_writes_result_json(capsys, tmp_path):
    out_file = tmp_path / "r.json"
    code, out, _ = run(capsys, "learn", "acc", "--seed", "1", "--out", str(out_file))
    assert code == 0
    lines = out.splitlines()
    iter_lines = [l for l in lines if l.startswith("iter ")]
    assert iter_lines and "reach-avoid" in iter_lines[-1]
    assert any(l.startswith("| ours (geometric) |") and "100.0 %" in l for l in lines)
    r = json.loads(out_file.read_text())
    for key in ("scene", "metric", "seed", "iterations", "verdict", "theta", "controller", "x_i", "x_i_fraction",
                "safe_rate", "goal_rate", "history", "time_s"):
        assert key in r, key
    assert r["verdict"] == "reach-avoid" and r["iterations"] == len(r["history"]) - 1 == len(iter_lines) - 1
    assert r["x_i_fraction"] == 1.0 and r["x_i"] == [[[122.0, 48.0], [124.0, 52.0]]]
    assert np.allclose(r["controller"]["K"][0], r["theta"])
    # the saved controller verifies on its own
    code, _, _ = run(capsys, "verify", "acc", "--controller", str(out_file))
    assert code == 0


def test_learn_without_proof_exits_1(capsys):
    code, out, _ = run(capsys, "learn", "acc", "--max-iter", "2", "--quiet")
    assert code == 1 and "| ours (geometric) | > 2 |" in out


@pytest.mark.parametrize(
    "argv,needle",
    [
        (["verify", "nope", "--theta", "1,2"], "unknown scene 'nope'"),
        (["verify", "acc", "--theta", "1,2,3"], "needs 2 numbers"),
        (["verify", "acc", "--theta", "1,nan"], "finite"),
        (["verify", "acc", "--theta", "1,x"], "comma-separated numbers"),
        (["verify", "acc"], "exactly one of"),
        (["verify", "acc", "--theta", "1,2", "--horizon", "0"], "--horizon"),
        (["verify", "acc", "--controller", "/nonexistent.json"], "cannot read"),
        (["simulate", "acc", "--theta", "1,2", "--n", "0"], "--n"),
        (["learn", "acc", "--metric", "manhattan"], "invalid choice"),
        (["learn", "acc", "--out", "/no/such/dir/r.json"], "does not exist"),
        (["frobnicate"], "invalid choice"),
    ],
)
def test_bad_input_is_one_line_exit_2(capsys, argv, needle):
    code, out, err = run(capsys, *argv)
    assert code == 2
    assert needle in err
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err


@pytest.mark.parametrize(
    "content,needle",
    [
        ("not json", "not valid JSON"),
        ('{"type": "linear"}', "needs 'K'"),
        ('{"type": "linear", "K": [[1, 2, 3]]}', "maps 3 states"),
        ('{"type": "linear", "K": [[1, "a"]]}', "must be numbers"),
        ('{"type": "mlp", "layers": []}', "non-empty 'layers'"),
        ('{"type": "polynomial"}', "unknown controller type"),
        ('[1, 2]', "JSON object"),
        ('{"type": "linear", "K": [[1, 2]], "bias": [0]}', "unknown key 'bias' (allowed: K, b, note, type)"),
    ],
)
def test_malformed_controller_files(capsys, tmp_path, content, needle):
    f = tmp_path / "c.json"
    f.write_text(content)
    code, _, err = run(capsys, "verify", "acc", "--controller", str(f))
    assert code == 2 and needle in err and len(err.strip().splitlines()) == 1


SCENE_TEMPLATE = """
from engine.controllers import AffineTemplate
from engine.problem import ReachAvoidProblem
from engine.scene import Scene
from engine.sets import Box, HalfSpace, Polytope
from scenes.acc import make_system

def make_scene():
    return Scene(
        name="mine",
        title="my ACC variant",
        problem=ReachAvoidProblem(make_system(), {x0}, HalfSpace([1, 0], 120), Box([145, 39.5], [155, 40.5]), 120),
        template=AffineTemplate(2),
    )
"""


def test_user_scene_file(capsys, tmp_path):
    f = tmp_path / "my_scene.py"
    f.write_text(SCENE_TEMPLATE.format(x0="Box([122.5, 49], [123.5, 51])"))
    code, out, _ = run(capsys, "verify", str(f), "--theta", GOOD)
    assert code == 0 and out.startswith("reach-avoid")


@pytest.mark.parametrize(
    "x0,needle",
    [
        ("Box([124, 48], [122, 52])", "box is empty"),
        ("HalfSpace([1, 0], 130)", "must be bounded"),
        ("Polytope.from_halfspaces([[-1, 0], [0, -1]], [0, 0])", "unbounded"),
        ("Polytope([[122, 48], [124, 48], [123, 48]])", "flat"),
    ],
)
def test_bad_initial_sets_in_scene_files(capsys, tmp_path, x0, needle):
    f = tmp_path / "bad_scene.py"
    f.write_text(SCENE_TEMPLATE.format(x0=x0))
    code, _, err = run(capsys, "verify", str(f), "--theta", GOOD)
    assert code == 2 and needle in err and str(f) in err and len(err.strip().splitlines()) == 1


def test_broken_scene_files(capsys, tmp_path):
    f = tmp_path / "broken.py"
    f.write_text("def make_scene(:\n")
    code, _, err = run(capsys, "learn", str(f))
    assert code == 2 and "SyntaxError" in err and str(f) in err
    g = tmp_path / "empty.py"
    g.write_text("x = 1\n")
    code, _, err = run(capsys, "learn", str(g))
    assert code == 2 and "no make_scene()" in err
    code, _, err = run(capsys, "learn", str(tmp_path / "missing.py"))
    assert code == 2 and "does not exist" in err


def test_console_script_end_to_end():
    """The installed ``vitl`` entry point (via ``python -m``): exit status and no traceback."""
    p = subprocess.run([sys.executable, "-m", "vitl_viz", "verify", "acc", "--theta", "1"], capture_output=True, text=True, cwd=ROOT)
    assert p.returncode == 2 and "Traceback" not in p.stderr and "needs 2 numbers" in p.stderr
    p = subprocess.run([sys.executable, "-m", "vitl_viz", "verify", "acc", "--theta", GOOD, "--json"], capture_output=True, text=True, cwd=ROOT)
    assert p.returncode == 0 and json.loads(p.stdout)["verdict"] == "reach-avoid"


def test_lqr_row(capsys, tmp_path):
    out_file = tmp_path / "lqr.json"
    code, out, _ = run(capsys, "lqr", "acc", "--out", str(out_file))
    assert code == 0 and "u = 0.3162 s -0.6789 v -12.28" in out
    assert "| LQR | - |" in out and "| unsafe |" in out
    assert json.loads(out_file.read_text())["type"] == "linear"
