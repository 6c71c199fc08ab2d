"""Bad input as a user types it: ``python -m vitl_viz ...`` in a subprocess, its exit status and stderr.

Every user error gets one line on stderr naming what is wrong and exit status 2;
nothing hangs (each command runs under a timeout); nothing learned is lost.
"""

import json
import re
import signal
import subprocess
import sys
import time
from pathlib import Path
from urllib.request import urlopen

import numpy as np
import pytest
from conftest import limit

ROOT = Path(__file__).resolve().parents[1]
GOOD = "0.868,-3.035"


def vitl(*args, timeout: float = 60, env: dict | None = None) -> subprocess.CompletedProcess:
    import os

    return subprocess.run([sys.executable, "-m", "vitl_viz", *args], capture_output=True, text=True, cwd=ROOT, timeout=limit(timeout),
                          env=None if env is None else {**os.environ, **env})


def assert_one_line_error(p: subprocess.CompletedProcess, *needles: str) -> str:
    assert p.returncode == 2, (p.returncode, p.stdout[-2000:], p.stderr[-2000:])
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("vitl: error: "), p.stderr[-3000:]
    for needle in needles:
        assert needle in lines[0], (needle, lines[0])
    return lines[0]


SCENE = '''import numpy as np
from engine.controllers import AffineTemplate
from engine.problem import ReachAvoidProblem
from engine.scene import Scene
from engine.sets import Box
from engine.system import System


def dyn(x, u, ops):
{body}


def make_scene():
    system = System(n=2, m=1, period={period}, dynamics=dyn)
    problem = ReachAvoidProblem(system, x0={x0}, unsafe=Box([0.3, 0.1], [0.5, 0.3]),
                                goal=Box([-0.2, -0.2], [0.2, 0.2]), horizon={horizon})
    return Scene(name="test-scene", title="a user's scene", problem=problem, template=AffineTemplate(n=2))
'''
DYN_LINE = 10  # the line of the body's first statement in SCENE
OK_BODY = "    return ops.stack([x[..., 1], -x[..., 0] + u[..., 0]])"


def scene_file(tmp_path, name="scene.py", body=OK_BODY, period="0.1", x0="Box([0.8, 0.5], [0.9, 0.6])", horizon="20"):
    f = tmp_path / name
    f.write_text(SCENE.format(body=body, period=period, x0=x0, horizon=horizon))
    assert f.read_text().splitlines()[DYN_LINE - 1].startswith("    ")
    return str(f)


def write(tmp_path, name, obj) -> str:
    f = tmp_path / name
    f.write_text(obj if isinstance(obj, str) else json.dumps(obj))
    return str(f)


# ------------------------------------------------------------------------------ hangs

NAN_NET = {"type": "mlp", "layers": [{"W": [[1e300, 0], [1e300, 0]], "activation": "linear"},
                                     {"W": [[1e300, -1e300]], "activation": "linear"}]}  # -inf + inf = NaN


def test_simulate_with_a_nan_controller_returns_and_says_diverged(tmp_path):
    c = write(tmp_path, "nan.json", NAN_NET)
    p = vitl("simulate", "oscillator", "--controller", c, "--n", "5", timeout=60)
    assert p.returncode == 0 and p.stderr == "", p.stderr[-2000:]
    assert "safe rate 0.0 %" in p.stdout and "5 diverged" in p.stdout
    p = vitl("simulate", "oscillator", "--controller", c, "--n", "5", "--json", timeout=60)
    assert json.loads(p.stdout) == {"safe_rate": 0.0, "goal_rate": 0.0, "n": 5, "diverged": 5}


def test_simulate_with_nan_dynamics_returns(tmp_path):
    f = scene_file(tmp_path, body="    return ops.stack([x[..., 1], x[..., 0] * float('nan') + u[..., 0]])")
    p = vitl("simulate", f, "--theta", "-1,-1", "--n", "4", timeout=60)
    assert p.returncode == 0 and "4 diverged" in p.stdout, (p.stdout, p.stderr[-2000:])


def test_finite_escape_is_diverged_not_an_error():
    """u = 50 on ReachNN #1: x2' = 50 x2^2 - x1 escapes to infinity within the first period."""
    theta = ",".join(["0"] * 32 + ["50"])
    p = vitl("simulate", "reachnn1", "--theta", theta, "--n", "3", timeout=60)
    assert p.returncode == 0 and "safe rate 0.0 %" in p.stdout and "3 diverged" in p.stdout, p.stderr[-2000:]
    p = vitl("verify", "reachnn1", "--theta", theta, "--strategy", "fixed", timeout=60)  # the scene's settings once
    assert p.returncode == 1 and p.stdout.startswith("unknown: the flowpipe stops after period 0") and p.stderr == ""


def test_overflowing_network_is_a_verdict_without_warnings(tmp_path):
    big = {"type": "mlp", "layers": [{"W": [[1e300, 1e300], [1e300, 1e300]], "activation": "relu"},
                                     {"W": [[1e300, 1e300]], "activation": "tanh"}]}
    p = vitl("verify", "oscillator", "--controller", write(tmp_path, "big.json", big), "--strategy", "fixed")
    assert p.returncode == 1 and p.stderr == "", p.stderr[-2000:]
    assert p.stdout.startswith("unknown: the flowpipe stops after period 0") and "not finite" in p.stdout


@pytest.mark.parametrize("host,needle", [
    ("8.8.8.8", "cannot listen on 8.8.8.8"),
    ("999.1.1.1", "is not an address of this machine"),
    ("no-such-host.invalid", "is not an address of this machine"),
    ("255.255.255.255", "is a broadcast address"),
    ("224.0.0.1", "is a multicast address"),
    ("ff02::1", "is a multicast address"),
])
def test_viz_with_an_address_that_cannot_be_bound(host, needle):
    # it used to hang (> 20 s): the refusal takes about as long as any refusal, most of it Python's
    # start-up; compared with one that needs no address (a bad port) timed beside it, so a loaded
    # machine slows both
    t0 = time.perf_counter()
    assert vitl("viz", "--port", "70000", timeout=20).returncode == 2
    baseline = time.perf_counter() - t0
    t0 = time.perf_counter()
    p = vitl("viz", "--host", host, "--port", "18555", timeout=20)
    elapsed = time.perf_counter() - t0
    assert_one_line_error(p, f"--host '{host}'", needle)
    assert elapsed < 4 * baseline + 2.0, (elapsed, baseline)


def test_viz_opens_a_scene_that_cannot_be_learned():
    """A ReachNN scene (no unsafe set) exited 3 after its URL, then 2 with a sentence; now it opens
    (Verify checks its shipped network, the status says why it cannot learn) and stops on Ctrl-C."""
    hook = ("import sys, vitl_viz.app as a; init = a.ViewerApp.__init__\n"
            "def opened(self, *args, **kw):\n"
            "    init(self, *args, **kw); print('opened:', self.worker.state.scene.name, '|', self.worker.state.cannot_learn, flush=True)\n"
            "a.ViewerApp.__init__ = opened\n"
            "from vitl_viz.cli import main; sys.exit(main(sys.argv[1:]))")
    p = subprocess.Popen([sys.executable, "-c", hook, "viz", "--scene", "reachnn-b6-relu", "--port", "0"], cwd=ROOT,
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        first = line = p.stdout.readline()
        assert "http://127.0.0.1:" in first, (first, p.poll())
        while line and not line.startswith("opened:"):
            line = p.stdout.readline()
        assert line.startswith("opened: reachnn-b6-relu |") and "no unsafe set" in line, (line, p.poll())
    finally:
        p.send_signal(2)
        out, err = p.communicate(timeout=30)
    assert p.returncode == 0 and "Traceback" not in err, err[-2000:]


def test_viz_on_every_interface_and_port_0_says_what_was_bound():
    proc = subprocess.Popen([sys.executable, "-m", "vitl_viz", "viz", "--host", "", "--port", "0"], cwd=ROOT,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        first = proc.stdout.readline()
        m = re.search(r"listening on every interface, port (\d+): http://127\.0\.0\.1:(\d+)", first)
        assert m and m.group(1) == m.group(2) and int(m.group(1)) > 0, first
        port = int(m.group(1))  # port 0: one the system chose, free on every address
        assert b"html" in urlopen(f"http://127.0.0.1:{port}", timeout=limit(10)).read().lower()
    finally:
        proc.send_signal(signal.SIGTERM)
        out, err = proc.communicate(timeout=limit(30))
    assert proc.returncode == 0 and "Traceback" not in err, err[-2000:]


# ---------------------------------------------------------------- sizes beyond what fits


@pytest.mark.parametrize("argv,needle", [
    (["verify", "acc", "--theta", GOOD, "--horizon", "1000000", "--json"], "beyond the limit of 100,000"),
    (["simulate", "acc", "--theta", GOOD, "--horizon", "1000000"], "beyond the limit of 100,000"),
    (["simulate", "acc", "--theta", GOOD, "--n", "1000000"], "the limit is 2 GiB (at most --n 55900 here)"),  # 2 GiB / (2401 x 2 x 8 B)
])
def test_huge_horizons_and_counts_are_refused_with_the_limit(argv, needle):
    assert_one_line_error(vitl(*argv, timeout=30), needle)


# ----------------------------------------------------------------------- nothing lost


def test_out_is_checked_before_learning(tmp_path):
    for out, needle in [(str(tmp_path), "is a folder"), ("/proc/vitl-result.json", "cannot write /proc/vitl-result.json")]:
        p = vitl("learn", "acc", "--out", out)
        assert_one_line_error(p, needle)
        assert "iter " not in p.stdout  # refused before any learning
    existing = tmp_path / "r.json"
    existing.write_text("keep me")
    p = vitl("learn", "acc", "--out", str(existing))
    assert_one_line_error(p, "exists; add --force to overwrite it")
    assert existing.read_text() == "keep me"
    p = vitl("learn", "acc", "--seed", "1", "--quiet", "--out", str(existing), "--force")  # proves in ~2 s
    assert p.returncode == 0 and json.loads(existing.read_text())["scene"] == "acc"


def test_a_result_that_cannot_be_written_goes_somewhere_safe(tmp_path, monkeypatch):
    """The write after learning fails (here: a folder that vanished): the result goes next to
    the path, or to the temporary folder, and the caller is told where and why."""
    import tempfile

    from vitl_viz.cli import _write_result

    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path))
    where, why = _write_result(str(tmp_path / "gone" / "r.json"), {"scene": "acc", "theta": [1.0, 2.0]})
    assert why == "No such file or directory"
    assert Path(where).parent == tmp_path and Path(where).name.startswith("r.json.")
    assert json.loads(Path(where).read_text()) == {"scene": "acc", "theta": [1.0, 2.0]}
    where, why = _write_result(str(tmp_path / "ok.json"), {"a": 1})
    assert (where, why) == (str(tmp_path / "ok.json"), None)


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_an_interrupted_learn_keeps_its_iterations(tmp_path, sig):
    out = tmp_path / "r.json"
    # started as from a terminal, SIGINT at its default (a test worker's children inherit it ignored)
    proc = subprocess.Popen([sys.executable, "-m", "vitl_viz", "learn", "oscillator", "--out", str(out)], cwd=ROOT,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    try:
        line = proc.stdout.readline()
        while line and not line.startswith("iter    1"):
            line = proc.stdout.readline()
        proc.send_signal(sig)
        _, err = proc.communicate(timeout=limit(60))
    finally:
        proc.kill()
    assert proc.returncode == 130 and f"what it had is in {out}" in err, err[-2000:]
    r = json.loads(out.read_text())
    assert r["scene"] == "oscillator" and r["complete"] is False and r["error"] == "interrupted"
    assert len(r["history"]) >= 2 and r["theta"] == r["history"][-1]["theta"]
    assert vitl("verify", "oscillator", "--controller", str(out)).returncode in (0, 1)  # its last controller


# ------------------------------------------------------- exit 2 and a sentence for each


def test_user_errors_exit_2(tmp_path):
    cases = [
        (["learn", "acc", "--seed", "-1"], ["--seed must be in 0..4294967295, got -1"]),
        (["simulate", "acc", "--theta", GOOD, "--seed", "-1"], ["--seed"]),
        (["verify", "acc", "--theta", "1_0,2"], ["comma-separated numbers, got '1_0'"]),
        (["verify", "acc", "--controller", write(tmp_path, "deep.json", "[" * 100_000 + "]" * 100_000)],
         ["nested too deeply"]),
        (["experiment", "acc", "--scheduler", "notanaddress", "--seeds", "1", "--methods", "lqr", "--out", str(tmp_path / "e")],
         ["--scheduler 'notanaddress' is not a scheduler address"]),
    ]
    for argv, needles in cases:
        assert_one_line_error(vitl(*argv, timeout=30), *needles)


def test_theta_may_start_with_a_minus_sign():
    p = vitl("verify", "acc", "--theta", "-1,2")
    assert p.returncode == 1 and p.stdout.startswith(("unsafe", "unknown")), p.stderr
    p = vitl("verify", "acc", "--theta", "1e-1,-3e0")
    assert p.returncode == 1 and p.stderr == ""


@pytest.mark.parametrize("kwargs,command,needles", [
    (dict(horizon="2.5"), "verify", ["horizon must be a whole number of periods, got 2.5"]),
    (dict(period="float('nan')"), "simulate", ["control period must be a finite number > 0, got nan"]),
    (dict(body="    return ops.stack([x[..., 1]])"), "simulate", ["must return 2 derivatives", "got shape (1, 1)"]),
    (dict(body="    raise ValueError('oops')"), "verify", ["ValueError: oops", f"line {DYN_LINE}"]),
    (dict(body="    return ops.stack([x[..., 1], -np.sin(x[..., 0]) + u[..., 0]])"), "verify",
     ["the dynamics raised TypeError", f"line {DYN_LINE}", "not numpy functions"]),
    # every ops function exists for floats and Taylor models alike (sqrt included); one that is
    # in neither is the user's error, named with the line
    (dict(body="    return ops.stack([x[..., 1], -ops.cbrt(x[..., 0] + 2) + u[..., 0]])"), "verify",
     ["no attribute 'cbrt'", f"line {DYN_LINE}", "ops.tanh"]),
    (dict(x0="Box([0.8, 0.5], [0.8, 0.6])"), "learn", ["X_0 is flat (zero volume)"]),
    (dict(x0="Box([0.8, 0.5], [0.8, 0.5])"), "learn", ["X_0 is flat (zero volume)"]),
    (dict(x0="Box([0.35, 0.15], [0.4, 0.2])"), "learn", ["X_0 lies inside the unsafe set X_u", "no controller can help"]),
])
def test_scene_file_errors_exit_2(tmp_path, kwargs, command, needles):
    f = scene_file(tmp_path, **kwargs)
    argv = [command, f] + (["--theta", "-1,-1"] if command != "learn" else [])
    p = vitl(*argv, timeout=30)
    assert_one_line_error(p, f, *needles)
    assert "iter " not in p.stdout


def test_dynamics_that_raise_only_in_the_verifier_are_the_scenes_error(tmp_path):
    """Floats work (simulate), Taylor models do not: an error in the scene, not an 'unknown' verdict."""
    body = "    if not isinstance(x, np.ndarray):\n        raise ValueError('oops')\n" + OK_BODY
    f = scene_file(tmp_path, body=body)
    assert vitl("simulate", f, "--theta", "-1,-1", "--n", "3").returncode == 0
    assert_one_line_error(vitl("verify", f, "--theta", "-1,-1"), "the dynamics raised ValueError: oops", f"{f}, line {DYN_LINE + 1}")


def test_syntax_error_is_reported_at_the_users_line(tmp_path):
    f = tmp_path / "broken.py"
    f.write_text("x = 1\n\ndef make_scene(:\n")
    line = assert_one_line_error(vitl("verify", str(f), "--theta", "1,2"), f"{f}, line 3: SyntaxError")
    assert "241" not in line


def test_long_periods_get_sub_steps(tmp_path):
    """A 2 s period: the Taylor-model verifier splits it (it needs steps <= 1) instead of failing."""
    p = vitl("verify", scene_file(tmp_path, period="2.0"), "--theta", "-1,-1", "--json", "--strategy", "fixed", timeout=60)
    assert p.returncode == 1 and p.stderr == "", p.stderr[-2000:]
    obj = json.loads(p.stdout)
    assert obj["verdict"] in ("unsafe", "unknown") and len(obj["time_interval_sets"]) >= 1
    assert "no contracting remainder" not in obj["reason"]


def test_a_result_file_is_refused_on_another_scene(tmp_path):
    out = tmp_path / "acc-result.json"
    assert vitl("learn", "acc", "--seed", "1", "--quiet", "--out", str(out)).returncode == 0
    # acc's u = K x fits the oscillator's 2 states and 1 input: only the scene's name tells them apart
    assert_one_line_error(vitl("verify", "oscillator", "--controller", str(out)), "learned on scene 'acc', not 'oscillator'")
    assert vitl("verify", "acc", "--controller", str(out)).returncode == 0


# -------------------------------------------------- complete where it is cheap


def test_counterexample_search_simulates_the_whole_horizon():
    """ReachNN #1 with the shipped weights perturbed: under the global Bernstein abstraction the
    first flagged period is 26, and the trajectory that proves the controller unsafe enters X_u
    after period 28, which the old search (first flagged period + 2) never simulated.  (The
    layer-wise abstraction, the default, flags a later period: the CLI run shows the verdict.)"""
    sys.path.insert(0, str(ROOT))
    from dataclasses import replace

    from engine.abstraction import BernsteinAbstraction
    from engine.reach import UNSAFE, verify
    from scenes import get_scene
    from scenes.reachnn1 import PERIOD, shipped_controller

    sc = get_scene("reachnn1")
    rng = np.random.default_rng(0)
    rng.standard_normal(33)
    theta = sc.template.theta_of(shipped_controller()) + 0.6 * rng.standard_normal(33)
    res = verify(sc.problem, sc.template.build(theta), replace(sc.verify_options, abstraction=BernsteinAbstraction(degree=2, grid=32)))
    assert res.verdict.kind == UNSAFE, res.verdict.reason
    t_hit = float(re.search(r"at t = ([0-9.]+)", res.verdict.reason).group(1))
    assert t_hit > (res.verdict.unsafe_step + 2) * PERIOD
    p = vitl("verify", "reachnn1", "--theta", ",".join(repr(float(t)) for t in theta), "--json", timeout=120)
    obj = json.loads(p.stdout)
    assert p.returncode == 1 and obj["verdict"] == "unsafe" and obj["violated"] is True, obj["reason"]


def test_a_cell_whose_verification_fails_is_unknown_and_the_search_goes_on():
    """A numerical failure in one X_I cell (here injected into the counterexample rollout of the
    cells that start above v = 50) makes that cell unknown; the other cells keep their verdicts."""
    sys.path.insert(0, str(ROOT))
    from engine.controllers import LinearController
    from engine.learn import PartitionOptions, search_initial_set
    from scenes import get_scene

    class FailsAbove50(LinearController):
        """u = K x, except that its rollouts fail from initial states above v = 50."""

        period = None

        def at(self, k):
            c = FailsAbove50(self.K, self.b)
            object.__setattr__(c, "period", k)
            return c

        def __call__(self, x):
            if self.period == 0 and np.any(np.asarray(x)[..., 1] > 50.0):
                raise RuntimeError("integration failed in period 2")
            return super().__call__(x)

    sc = get_scene("acc")
    part = search_initial_set(sc.problem, FailsAbove50([[0.1, 0.0]]), PartitionOptions(max_depth=2), sc.verify_options)
    assert part.depth == 2 and len(part.cells) == 4  # the last split is along v, at 50
    for c in part.cells:
        if c.box.lo[1] >= 50.0:
            assert c.verdict == "unknown" and "integration failed in period 2" in c.reason
        else:
            assert c.box.hi[1] <= 50.0 and c.verdict == "unsafe" and "counterexample" in c.reason


# ------------------------------------------------- a scene file cannot fake a success

EXITING = {
    "load": "import sys\nsys.exit(0)\n",
    "make_scene": "def make_scene():\n    import sys\n    sys.exit(0)\n",
    "interrupt": "def make_scene():\n    raise KeyboardInterrupt\n",
}


@pytest.mark.parametrize("how", sorted(EXITING))
def test_a_scene_file_that_exits_is_an_error_not_a_proof(tmp_path, how):
    f = write(tmp_path, "sysexit.py", EXITING[how])
    assert_one_line_error(vitl("verify", f, "--theta", "0,0"), f"scene file {f}")
    out = tmp_path / "r.json"
    assert_one_line_error(vitl("learn", f, "--out", str(out)), f"scene file {f}")
    assert not out.exists()


def test_dynamics_that_exit_during_verification_are_an_error(tmp_path):
    body = ("    import sys\n    if not isinstance(x, np.ndarray):\n        sys.exit(0)\n" + OK_BODY)
    f = scene_file(tmp_path, body=body)
    assert_one_line_error(vitl("verify", f, "--theta", "0,0"), f, "sys.exit(0)", "'verify'")


# ---------------------------------------------- an interrupted write keeps the old file


def test_an_interrupted_write_leaves_the_old_file_and_no_stray_one(tmp_path, monkeypatch):
    import dataclasses

    from engine.atomic import replacing, write_text
    from engine.controllers import controller_from_json
    from engine.formats import FORMATS, write_controller

    target = tmp_path / "net.json"
    write_text(target, "old contents")
    ctrl = controller_from_json({"type": "linear", "K": [[1.0, 2.0]]})
    def dies_half_way(controller, path):
        Path(path).write_text('{"type": "lin')
        raise KeyboardInterrupt

    with monkeypatch.context() as m:
        m.setitem(FORMATS, "json", dataclasses.replace(FORMATS["json"], write=dies_half_way))
        with pytest.raises(KeyboardInterrupt):
            write_controller(ctrl, target)
    assert target.read_text() == "old contents"
    assert [p.name for p in tmp_path.iterdir()] == ["net.json"]
    write_controller(ctrl, target)  # and a whole write replaces it, keeping its permissions
    assert json.loads(target.read_text())["type"] == "linear"
    target.chmod(0o640)
    with replacing(target) as tmp:
        tmp.write_text("new")
    assert target.read_text() == "new" and (target.stat().st_mode & 0o777) == 0o640


def _big_network(tmp_path) -> Path:
    rng = np.random.default_rng(0)
    net = {"type": "mlp", "layers": [{"W": rng.normal(size=(600, 2)).tolist(), "b": [0.0] * 600, "activation": "relu"},
                                     {"W": rng.normal(size=(600, 600)).tolist(), "b": [0.0] * 600, "activation": "relu"},
                                     {"W": rng.normal(size=(1, 600)).tolist(), "b": [0.0], "activation": "linear"}]}
    return Path(write(tmp_path, "big.json", net))


@pytest.mark.parametrize("delay", [0.5, 0.9, 1.3])
def test_sigterm_during_convert_keeps_a_whole_file(tmp_path, delay):
    """Whenever SIGTERM lands (reading, writing, after), the output is the old file or the new
    one; an interrupted run says so and exits 130.  (The command takes ~1.5 s; one that lands
    in the interpreter's start-up, before any of vitl runs, ends it by the default action,
    with nothing written.)"""
    src = _big_network(tmp_path)
    out = tmp_path / "o.polar"
    out.write_text("# the old file\n")
    proc = subprocess.Popen([sys.executable, "-m", "vitl_viz", "convert", str(src), str(out), "--force"], cwd=ROOT,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    time.sleep(delay)
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=limit(60))
    text = out.read_text()
    assert proc.returncode in (0, 130, -signal.SIGTERM), err
    if proc.returncode == 130:
        assert err.strip() == "vitl: interrupted"
    if proc.returncode == -signal.SIGTERM:
        assert err == "" and text == "# the old file\n"
    if text != "# the old file\n":
        from engine.formats import read_controller

        assert read_controller(out).describe()  # the whole new file
    assert sorted(p.name for p in tmp_path.iterdir()) == ["big.json", "o.polar"]


@pytest.mark.parametrize("after_s", [0.0, 0.05, 0.1, 0.2])
def test_sigterm_stops_a_suite_with_a_message(tmp_path, after_s):
    """Wherever the signal lands (an import, compiled code that swallows exceptions, the work):
    exit 130 and "interrupted" as the last line (before: exit -2 from inside an import, or the
    suite finishing as if no signal came)."""
    proc = subprocess.Popen([sys.executable, "-m", "vitl_viz", "suite", "arch-comp", "--only", "tora,acc",
                             "--out", str(tmp_path / "s")], cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    line = proc.stderr.readline()  # "suite arch-comp: 2 instances ...": TORA (seconds) is under way
    assert line.startswith("suite arch-comp: 2 instances"), line
    time.sleep(after_s)
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=limit(60))
    assert proc.returncode == 130, (proc.returncode, err)
    assert err.strip().splitlines()[-1] == "vitl: interrupted"


# ------------------------------------------------------ a resumed folder is checked


@pytest.fixture(scope="module")
def acc_suite(tmp_path_factory):
    """One finished ``vitl suite arch-comp --only acc`` folder, copied by each test that spoils it."""
    out = tmp_path_factory.mktemp("suite") / "s"
    p = vitl("suite", "arch-comp", "--only", "acc", "--out", str(out), timeout=120)
    assert p.returncode == 0, p.stderr[-2000:]
    return out


@pytest.mark.parametrize("contents,why", [
    ("[]", "holds a JSON list, not a record"),
    ('{"spec": SPEC, "time_s": "x"}', "no 'scene'"),
    ("EDIT time_s x", "'time_s' is 'x', not a finite number"),
    ("EDIT verdict maybe", "'verdict' is 'maybe', not one of"),
    ('{"spec": ', "not readable JSON"),
])
def test_resume_recomputes_a_run_file_that_is_not_a_record(tmp_path, acc_suite, contents, why):
    import shutil

    out = tmp_path / "s"
    shutil.copytree(acc_suite, out)
    f = out / "runs" / "arch-acc.json"
    rec = json.loads(f.read_text())
    if contents.startswith("EDIT"):
        _, key, value = contents.split()
        f.write_text(json.dumps({**rec, key: value}))
    else:
        f.write_text(contents.replace("SPEC", json.dumps(rec["spec"])))
    p = vitl("suite", "arch-comp", "--only", "acc", "--out", str(out), "--resume", timeout=120)
    assert p.returncode == 0, p.stderr[-2000:]
    assert f"{f} is not a finished instance" in p.stderr and why in p.stderr, p.stderr[-2000:]
    again = json.loads(f.read_text())
    assert again["verdict"] == rec["verdict"] == "proved" and isinstance(again["time_s"], float)
    assert "| acc | proved |" in p.stdout and "1 proved, 0 violated, 0 unknown" in p.stdout


# ------------------------------------------------------------------ one-line refusals


def test_convert_refuses_an_extension_that_contradicts_to(tmp_path):
    src = write(tmp_path, "lin.json", {"type": "linear", "K": [[1.0, 2.0]]})
    out = tmp_path / "o.json"
    assert_one_line_error(vitl("convert", src, str(out), "--to", "onnx"), "json extension '.json'", "--to is onnx", ".onnx")
    assert not out.exists()
    assert vitl("convert", src, str(tmp_path / "o.onnx"), "--to", "onnx").returncode == 0


@pytest.mark.parametrize("theta,position", [("1,,2", 2), (",1,2", 1), ("1,2,", 3)])
def test_an_empty_theta_field_is_named(theta, position):
    assert_one_line_error(vitl("verify", "acc", "--theta", theta), f"empty field at position {position}")


# ------------------------------------------------------------- long work says where it is


def test_verify_reports_its_periods_on_stderr():
    """Every period is a line once the first report is due (VITL_PROGRESS_S=0: at once); stdout
    is the verdict alone, as without the reports."""
    p = vitl("verify", "arch-tora-relu-tanh", env={"VITL_PROGRESS_S": "0"})
    assert p.returncode == 0, p.stderr[-2000:]
    lines = [ln.split("  (")[0] for ln in p.stderr.strip().splitlines()]
    # each period, then each of its network's five layers inside it
    assert lines == [f"vitl: period {k} of 10" + tail for k in range(1, 11) for tail in [""] + [f" · layer {i} of 5" for i in range(1, 6)]]
    assert p.stdout.startswith("reached: proved")
    quiet = vitl("verify", "arch-tora-relu-tanh")  # before the first report is due: nothing
    assert quiet.stderr == "" and quiet.stdout == p.stdout


def test_the_first_progress_line_waits_10_s_off_a_terminal_and_3_s_on_one(monkeypatch):
    import io

    from vitl_viz.cli import Progress

    monkeypatch.delenv("VITL_PROGRESS_S")

    class Terminal(io.StringIO):
        def isatty(self):
            return True

    assert Progress(io.StringIO()).every == 10.0 and Progress(Terminal()).every == 3.0


def test_the_xi_search_reports_its_cells_and_is_capped_by_xi_depth():
    p = vitl("lqr", "oscillator", "--xi-depth", "1", env={"VITL_PROGRESS_S": "0"}, timeout=300)
    assert p.returncode == 0, p.stderr[-2000:]
    assert "vitl: X_I depth 1: cell 2 of 2 · period 15 of 15" in p.stderr  # (a linear controller: no layers)
    assert "X_I depth 2" not in p.stderr
    assert_one_line_error(vitl("lqr", "oscillator", "--xi-depth", "21"), "--xi-depth must be in 0..20, got 21")
    assert_one_line_error(vitl("verify", "acc", "--theta", GOOD, env={"VITL_PROGRESS_S": "soon"}), "VITL_PROGRESS_S")


@pytest.mark.parametrize("argv,needles", [
    (["bench", "reachnn", "--only", ",,"], ["--only ',,' names no case"]),
    (["bench", "reachnn", "--out", "/proc/x", "--only", "b1-relu"], ["cannot create the folder /proc/x"]),
    (["suite", "arch-comp", "--out", "/proc/x", "--only", "acc"], ["cannot create the folder /proc/x"]),
    (["experiment", "acc", "--out", "/proc/e06", "--seeds", "1", "--methods", "lqr"], ["cannot create the folder /proc/e06"]),
    (["suite", "arch-comp", "--only", "acc", "--seed", "-1", "--out", "OUT"], ["--seed must be in 0..4294967295, got -1"]),
    (["suite", "arch-comp", "--only", ",", "--out", "OUT"], ["--only ',' names no instance"]),
    (["suite", "arch-comp", "--only", "acc", "--falsify", "1000000000", "--out", "OUT"], ["beyond the limit of 1,000,000"]),
    (["lqr", "arch-tora"], ["arch-tora: the LQR baseline is taken about the goal's centre", "no bounded goal"]),
    (["lqr", "arch-docking"], ["arch-docking: the LQR baseline"]),
    (["convert", "/dev/zero", "TMP/o.json"], ["/dev/zero is not a regular file"]),
    (["verify", "acc", "--controller", "/dev/zero"], ["/dev/zero is not a regular file"]),
    (["convert", "HUGE", "TMP/h.json"], ["declare 24,000,000,045 numbers", "cannot hold them"]),
])
def test_the_new_commands_refuse_bad_input_in_one_line(tmp_path, argv, needles):
    """Each was an internal error (exit 3), a MemoryError or a command that never returned."""
    huge = tmp_path / "huge.nnet"
    huge.write_text("2,1000000000,1,1000000000,\n1000000000,20,1\n0\n0\n0\n0\n0\n")  # a header claiming 10^9 inputs
    argv = [a.replace("OUT", str(tmp_path / "out")).replace("TMP", str(tmp_path)).replace("HUGE", str(huge)) for a in argv]
    assert_one_line_error(vitl(*argv, timeout=60), *needles)


# ------------------------------------------------------------------ the verifier's settings (issue 20)

@pytest.mark.parametrize("args, needles", [
    (["verify", "reachnn-b1-relu", "--order", "0"], ["--order", "whole number >= 1, got '0'"]),
    (["verify", "reachnn-b1-relu", "--substeps", "two"], ["--substeps", "'two'"]),
    (["verify", "reachnn-b1-relu", "--degree", "1.5"], ["--degree"]),
    (["verify", "reachnn-b1-relu", "--time-pieces", "-3"], ["--time-pieces"]),
    (["verify", "reachnn-b1-relu", "--order", "40"], ["--order must be at most 12"]),
    (["verify", "reachnn-b1-relu", "--split", "2,x"], ["--split", "cell counts"]),
    (["verify", "reachnn-b1-relu", "--split", ",,"], ["--split"]),
    (["verify", "reachnn-b1-relu", "--split", "2,2,2"], ["--split gives 3 cell counts for 2 states"]),
    (["verify", "reachnn-b1-relu", "--split", "1000,1000,1000"], ["1,000,000"]),
    (["verify", "reachnn-b1-relu", "--budget", "0"], ["--budget"]),
    (["verify", "reachnn-b1-relu", "--time-limit", "nan"], ["--time-limit", "seconds > 0"]),
    (["verify", "reachnn-b1-relu", "--time-limit", "0"], ["--time-limit"]),
    (["verify", "reachnn-b1-relu", "--abstraction", "exact"], ["--abstraction", "invalid choice"]),
    (["verify", "reachnn-b1-relu", "--strategy", "best"], ["--strategy", "invalid choice"]),
    (["verify", "reachnn-b1-relu", "--settings", "/nonexistent.json"], ["--settings: cannot read /nonexistent.json"]),
    (["verify", "reachnn-b1-relu", "--strategy", "fixed", "--budget", "100"], ["--budget and --time-limit limit a search"]),
    (["learn", "acc", "--order", "x"], ["--order"]),
    (["suite", "arch-comp", "--split", "0"], ["--split"]),
    (["bench", "reachnn", "--budget", "-1"], ["--budget"]),
])
def test_bad_verifier_settings_get_one_line(args, needles):
    assert_one_line_error(vitl(*args), *needles)


@pytest.mark.parametrize("content, needle", [
    ("{", "is not JSON"),
    ('{"type": "taylor", "oder": 3}', "no 'oder'"),
    ('{"type": "quantum"}', "unknown settings type 'quantum'"),
    ('{"type": "taylor", "order": -1}', "order and substeps must be >= 1"),
    ('[1, 2]', "settings must be an object"),
])
def test_bad_settings_files_get_one_line(tmp_path, content, needle):
    f = write(tmp_path, "settings.json", content)
    assert_one_line_error(vitl("verify", "reachnn-b1-relu", "--settings", f), needle)


def test_a_large_network_is_written_by_the_fast_encoder_and_reads_back_the_same(tmp_path):
    """`vitl convert` of a 2-5000-5000-1 ONNX network took 168 s, nearly all of it json's indenting
    encoder (pure Python); a file past the indent limit is written on one line by the C encoder."""
    from engine.controllers import MLPController
    from engine.formats import INDENT_LIMIT, read_controller, write_controller

    rng = np.random.default_rng(0)
    sizes = (2, 300, 300, 1)  # 90,900 weights: ~1.8 MB of JSON
    big = MLPController([(rng.normal(size=(o, i)), rng.normal(size=o), "relu" if k < 2 else "linear")
                         for k, (i, o) in enumerate(zip(sizes[:-1], sizes[1:]))])
    src = tmp_path / "big.onnx"
    write_controller(big, src)
    p = vitl("convert", str(src), str(tmp_path / "big.json"), timeout=300)
    assert p.returncode == 0, p.stderr
    text = (tmp_path / "big.json").read_text()
    assert len(text) > INDENT_LIMIT and text.count("\n") == 1
    back, onnx = read_controller(tmp_path / "big.json"), read_controller(src)
    assert len(back.layers) == len(onnx.layers) == 3
    for (W, b, act), (W2, b2, act2) in zip(onnx.layers, back.layers):
        assert act == act2 and np.array_equal(W, W2) and np.array_equal(b, b2)
    small = MLPController([(rng.normal(size=(3, 2)), rng.normal(size=3), "tanh"), (rng.normal(size=(1, 3)), np.zeros(1), "linear")])
    write_controller(small, tmp_path / "small.json")
    assert (tmp_path / "small.json").read_text().count("\n") > 10  # small files stay readable
