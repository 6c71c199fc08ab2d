"""The structure the rest relies on: scenes own their learner and settings, one metric list,
one result document both ways, stated controller capabilities, one reader registry."""

from __future__ import annotations

import ast
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from engine.controllers import (
    AffineTemplate,
    Controller,
    ControllerError,
    LinearController,
    MLPController,
    MLPTemplate,
    SwitchedController,
    SwitchedTemplate,
    Template,
    controller_from_json,
    register_json_reader,
    JSON_READERS,
)
from engine.formats import FORMATS, read_controller, write_controller
from engine.hybrid import HybridLearner
from engine.learn import Learner
from engine.metrics import METRICS
from engine.pipeline import LearnResult, ResultError, run_learning
from engine.reach import REACH_AVOID, Verdict, verify
from engine.scene import Scene, SceneError
from scenes import get_scene
from vitl_viz.cli import main

ROOT = Path(__file__).resolve().parents[1]


def test_engine_imports_no_scene_and_no_viewer():
    """The engine is handed scenes; it never finds them, and it never draws."""
    for path in (ROOT / "engine").rglob("*.py"):
        tree = ast.parse(path.read_text())
        for node in ast.walk(tree):
            names = []
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                names = [node.module]
            for name in names:
                assert name.split(".")[0] not in ("scenes", "vitl_viz", "viser"), f"{path.name} imports {name}"


def test_scene_learner_starts_from_the_scenes_initial_theta():
    sc = get_scene("reachnn1")
    shipped = read_controller(ROOT / "scenes" / "reachnn1_controller.json")
    learner = sc.make_learner(sc.learn_options())
    assert isinstance(learner, Learner)
    np.testing.assert_array_equal(learner.theta, sc.template.theta_of(shipped))
    rec = learner.step()  # the shipped network is proved: learning ends at once
    assert rec.proved and learner.done and rec.index == 0
    # a scene without one draws U[0, 1]^d from the seed
    acc = get_scene("acc")
    t = acc.make_learner(acc.learn_options(seed=3)).theta
    np.testing.assert_array_equal(t, np.random.default_rng(3).uniform(0.0, 1.0, 2))


def test_scene_rejects_an_initial_theta_of_the_wrong_size():
    acc = get_scene("acc")
    with pytest.raises(SceneError, match="initial_theta must be 2 finite numbers"):
        Scene("x", "x", acc.problem, acc.template, initial_theta=(1.0, 2.0, 3.0))
    with pytest.raises(SceneError, match="finite"):
        Scene("x", "x", acc.problem, acc.template, initial_theta=(1.0, float("nan")))


def test_hybrid_scene_makes_the_two_phase_learner():
    sc = get_scene("acc-hybrid")
    learner = sc.make_learner(sc.learn_options(seed=1))
    assert isinstance(learner, HybridLearner) and learner.phase == "first"
    assert learner.theta.size == sc.template.size
    assert Learner.report(get_scene("acc").make_learner(get_scene("acc").learn_options())) == {}


def test_one_metric_list_feeds_the_cli_and_the_learner(capsys):
    assert list(METRICS) == ["geometric", "wasserstein"]
    code = main(["learn", "acc", "--metric", "nope", "--quiet"])
    err = capsys.readouterr().err
    assert code == 2 and all(name in err for name in METRICS)
    acc = get_scene("acc")
    for name, cls in METRICS.items():
        opts = acc.learn_options(name)
        metric = opts.make_metric(acc.problem)
        assert isinstance(metric, cls) and metric.name == name
        res = verify(acc.problem, acc.template.build([0.65, -2.2]))
        values = metric.evaluate(res)
        assert set(values) == set(metric.keys) and all(np.isfinite(v) for v in values.values())
        w_u, w_g = metric.weights(3.0)
        assert 3.0 in (w_u, w_g) and 1.0 in (w_u, w_g)
    assert METRICS["geometric"].weights(3.0) == (1.0, 3.0) and METRICS["wasserstein"].weights(3.0) == (3.0, 1.0)


@pytest.fixture(scope="module")
def acc_result():
    acc = get_scene("acc")
    return run_learning(acc, acc.learn_options("geometric", seed=1), n_simulations=50)


def test_result_document_round_trips(acc_result):
    acc = acc_result.scene
    doc = json.loads(json.dumps(acc_result.to_json()))
    back = LearnResult.from_json(doc, acc)
    assert back.to_json() == doc  # the final theta re-verified gives the same flowpipe and verdict
    assert back.final.proved and back.final.reach is not None
    assert all(it.reach is None for it in back.history[:-1])  # not re-verified: no flowpipe to show
    assert [it.verdict_kind for it in back.history] == [it.verdict.kind for it in acc_result.history]
    assert back.partition.proved_fraction == acc_result.partition.proved_fraction
    assert back.simulation.n == 50 and back.simulation.safe_rate == acc_result.simulation.safe_rate
    # the same document through the CLI's loader: its controller
    assert controller_from_json(doc["controller"]).to_json() == acc_result.controller.to_json()


def test_result_document_refuses_another_scene_and_a_forged_controller(acc_result):
    doc = json.loads(json.dumps(acc_result.to_json()))
    with pytest.raises(ResultError, match="learned on scene 'acc', not 'oscillator'"):
        LearnResult.from_json(doc, get_scene("oscillator"))
    doc["controller"]["K"] = [[1.0, -3.0]]
    with pytest.raises(ResultError, match="not the controller that 'theta' builds"):
        LearnResult.from_json(doc, acc_result.scene)
    with pytest.raises(ResultError, match="missing keys"):
        LearnResult.from_json({"scene": "acc"}, acc_result.scene)


def test_controllers_and_templates_state_their_capabilities():
    lin = LinearController([[1.0, 2.0]])
    net = MLPTemplate((2, 3, 1), ("relu", "tanh")).build(np.zeros(13))
    sw = SwitchedController(net, lin, 4)
    for c, affine, network in ((lin, True, False), (net, False, True), (sw, False, True), (SwitchedController(lin, lin, 2), True, False)):
        assert isinstance(c, Controller) and (c.is_affine, c.is_network) == (affine, network)
    for t, network in ((AffineTemplate(2), False), (MLPTemplate((2, 3, 1), ("relu", "tanh")), True),
                       (SwitchedTemplate(MLPTemplate((2, 3, 1), ("relu", "tanh")), AffineTemplate(2), 4), True)):
        assert isinstance(t, Template) and t.is_network == network
    with pytest.raises(ControllerError, match="must be a controller"):
        SwitchedController(lambda x: x, lin, 2)


def test_json_readers_are_a_registry():
    assert set(JSON_READERS) >= {"linear", "mlp", "switched"}
    register_json_reader("gain", lambda obj: LinearController([[obj["k"], 0.0]]))
    try:
        c = controller_from_json({"type": "gain", "k": 2.5})
        np.testing.assert_array_equal(c.K, [[2.5, 0.0]])
    finally:
        del JSON_READERS["gain"]
    with pytest.raises(ControllerError, match="unknown controller type 'gain'"):
        controller_from_json({"type": "gain", "k": 2.5})


@pytest.mark.parametrize(
    "doc, message",
    [
        ({"type": "mlp", "layers": [{"W": [[1.0, 2.0]], "bias": [1.0]}]}, "mlp layer 0: unknown key 'bias' (allowed: W, activation, b, note)"),
        ({"type": "linear", "K": [[1.0, 2.0]], "offset": [0.0]}, "unknown key 'offset'"),
        ({"type": "switched", "switch": 2, "first": {"type": "linear", "K": [[1, 2]]}, "second": {"type": "linear", "K": [[1, 2]]}, "at": 3}, "unknown key 'at'"),
        ({"type": "linear", "K": [[True, False]]}, "controller gain K must be numbers, got True"),
        ({"type": "linear", "K": [["1", 2]]}, "must be numbers, got '1'"),
        ({"type": "mlp", "layers": [{"W": [[1.0, 2.0]], "b": [False]}]}, "layer 0 bias must be numbers"),
        ({"type": "mlp", "layers": [{"W": [[1.0, 2.0]], "activation": ["relu"]}]}, "'activation' must be one name"),
        ({"type": "mlp", "layers": [[[1.0, 2.0]]]}, "mlp layer 0 must be an object"),
        ({"type": "mlp", "layers": [{"b": [1.0]}]}, "mlp layer 0 needs 'W'"),
        ({"type": "linear", "K": [[1.0, 2.0]], "note": 5}, "'note' must be text"),
    ],
)
def test_controller_json_is_strict(doc, message):
    with pytest.raises(ControllerError) as exc:
        controller_from_json(doc)
    assert message in str(exc.value)


def test_network_description_counts_what_it_has():
    assert MLPTemplate((2, 2, 1), ("relu", "tanh"), bias=False).build(np.ones(6)).describe() == "2-2-1 network (relu, tanh), 6 weights, no biases"
    assert MLPTemplate((2, 2, 1), ("relu", "tanh")).build(np.ones(9)).describe() == "2-2-1 network (relu, tanh), 6 weights and 3 biases"


def test_controller_files_through_the_format_registry(tmp_path, acc_result):
    assert "json" in FORMATS
    net = MLPTemplate((2, 3, 1), ("relu", "tanh")).build(np.linspace(-1, 1, 13))
    write_controller(net, tmp_path / "net.json")
    back = read_controller(tmp_path / "net.json")
    x = np.random.default_rng(0).normal(size=(20, 2))
    np.testing.assert_array_equal(back(x), net(x))
    (tmp_path / "noext").write_text(json.dumps(net.to_json()))  # no extension: sniffed as JSON
    np.testing.assert_array_equal(read_controller(tmp_path / "noext")(x), net(x))
    (tmp_path / "result.json").write_text(json.dumps(acc_result.to_json()))  # a result file: its controller
    assert read_controller(tmp_path / "result.json").to_json() == acc_result.controller.to_json()
    with pytest.raises(ControllerError, match="cannot tell the format"):
        write_controller(net, tmp_path / "net.xyz")
    with pytest.raises(ControllerError, match="is a folder"):
        read_controller(tmp_path)
    (tmp_path / "deep.json").write_text("[" * 100000 + "]" * 100000)
    with pytest.raises(ControllerError, match="nested too deeply"):
        read_controller(tmp_path / "deep.json")


def test_a_verdict_is_not_a_string():
    v = Verdict(REACH_AVOID, "proved")
    assert v.kind == REACH_AVOID and v.proved
    with pytest.raises(TypeError, match="verdict.kind"):
        _ = v == REACH_AVOID
    with pytest.raises(ValueError, match="unknown verdict"):
        Verdict("safe", "")


def test_the_degree_control_changes_the_abstractions_own_degree():
    from dataclasses import replace

    from engine.abstraction import BernsteinAbstraction, LayerwiseAbstraction
    from engine.reach import TaylorReachOptions

    # each activation's degree under the layer-wise abstraction (the default); nothing else changes
    o = TaylorReachOptions(order=5, substeps=2, abstraction=LayerwiseAbstraction(grid=65, symbolic=False))
    assert o.with_degree(4) == replace(o, abstraction=LayerwiseAbstraction(degree=4, grid=65, symbolic=False))
    assert get_scene("reachnn1").verify_options.with_degree(2).abstraction == LayerwiseAbstraction(degree=2)
    # the global Bernstein polynomial's under that one (one degree for every state)
    osc = get_scene("oscillator").learning_verifier  # learning: the global Bernstein abstraction
    assert osc.with_degree(1) == replace(osc, abstraction=BernsteinAbstraction(degree=1, grid=32))
    assert BernsteinAbstraction(degree=(2, 3)).with_degree(4).degree == 4
    # validated like a constructor's degree; an abstraction without a degree says so
    with pytest.raises(ValueError, match="degree .*must be an integer >= 1, not 0"):
        o.with_degree(0)

    class Fixed:
        def abstract(self, controller, x):  # pragma: no cover - never called
            raise AssertionError

    with pytest.raises(ValueError, match="has no degree to change"):
        TaylorReachOptions(abstraction=Fixed()).with_degree(2)


@pytest.mark.parametrize("env, expected", [
    ({}, 1),  # the default: one BLAS thread
    ({"VITL_BLAS_THREADS": "2"}, 2),
    ({"OPENBLAS_NUM_THREADS": "2"}, 2),  # the user's own choice is kept
])
def test_engine_limits_blas_threads_unless_the_user_chose(env, expected):
    """numpy imported first (its BLAS already loaded), then the engine: the limit applies at run time."""
    import os
    import subprocess
    import sys

    clean = {k: v for k, v in os.environ.items() if k not in ("OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "OMP_NUM_THREADS", "VITL_BLAS_THREADS")}
    code = ("import numpy, engine, threadpoolctl; "
            "print(max(i['num_threads'] for i in threadpoolctl.threadpool_info() if i['user_api'] == 'blas'))")
    out = subprocess.run([sys.executable, "-c", code], env={**clean, **env}, capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert int(out.stdout.strip()) == expected


def test_a_bad_blas_thread_count_is_one_clear_error():
    import os
    import subprocess
    import sys

    clean = {k: v for k, v in os.environ.items() if k not in ("OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "OMP_NUM_THREADS")}
    out = subprocess.run([sys.executable, "-c", "import engine"], env={**clean, "VITL_BLAS_THREADS": "many"}, capture_output=True, text=True, timeout=60)
    assert out.returncode != 0 and "VITL_BLAS_THREADS must be a whole number of threads, got 'many'" in out.stderr
    cli = subprocess.run([sys.executable, "-m", "vitl_viz", "scenes"], env={**clean, "VITL_BLAS_THREADS": "0"}, capture_output=True, text=True, timeout=60)
    assert cli.returncode == 2 and cli.stderr.strip() == "vitl: error: VITL_BLAS_THREADS must be >= 1, got 0"


def test_the_catalog_lists_exactly_the_scene_modules_names_and_imports_nothing():
    import scenes.arch
    import scenes.arch_variants
    import scenes.reachnn
    from scenes import catalog

    assert catalog.ARCH_NAMES == scenes.arch.NAMES
    assert catalog.REACHNN_CASES == scenes.reachnn.CASES
    assert catalog.ARCH_VARIANTS == scenes.arch_variants.VARIANTS
    tree = ast.parse(Path(catalog.__file__).read_text())
    assert not [n for n in ast.walk(tree) if isinstance(n, (ast.Import, ast.ImportFrom)) and getattr(n, "module", "") != "__future__"]
    # a fresh interpreter: `vitl viz` on a registered name imports no engine module before its URL
    code = ("import sys; import vitl_viz.cli as c; from scenes.catalog import REGISTRY; "
            "assert 'acc' in REGISTRY; print(sorted(m for m in sys.modules if m.startswith(('engine.', 'scenes.'))))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, check=True).stdout
    assert out.strip() == "['scenes.catalog']"


def test_viz_checks_a_scene_name_before_its_server_starts_and_the_url_comes_before_the_engine(tmp_path):
    bad = subprocess.run([sys.executable, "-m", "vitl_viz", "viz", "--scene", "arch-nope", "--port", "0"],
                         capture_output=True, text=True, cwd=ROOT, timeout=60)
    assert bad.returncode == 2 and "unknown scene 'arch-nope'" in bad.stderr and "http" not in bad.stdout
    broken = tmp_path / "broken.py"
    broken.write_text("raise RuntimeError('no scene here')\n")
    bad = subprocess.run([sys.executable, "-m", "vitl_viz", "viz", "--scene", str(broken), "--port", "0"],
                         capture_output=True, text=True, cwd=ROOT, timeout=60)
    assert bad.returncode == 2 and "no scene here" in bad.stderr and "http" not in bad.stdout


def _imported_modules(path: Path) -> set[str]:
    """Every module ``path`` imports, at its top or inside functions, relative imports resolved
    (``from .jobs import run_jobs`` in engine/: ``engine.jobs`` and ``engine.jobs.run_jobs``)."""
    package = list(path.relative_to(ROOT).parts[:-1])
    names = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            names |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom):
            base = package[: len(package) - node.level + 1] if node.level else []
            module = ".".join(base + ([node.module] if node.module else []))
            names |= {module} | {f"{module}.{a.name}" for a in node.names}
    return names


def _engine_import_graph() -> dict[str, set[str]]:
    """Module -> the engine modules it imports (at the top or inside functions), from the source."""
    mods = {}
    for path in (ROOT / "engine").rglob("*.py"):
        parts = list(path.relative_to(ROOT).with_suffix("").parts)
        mods[".".join(parts[:-1] if parts[-1] == "__init__" else parts)] = path
    return {m: {t for t in _imported_modules(path) if t in mods and t != m} for m, path in mods.items()}


def test_engine_modules_import_each_other_without_a_circle():
    """Lazy imports included: a circle hides which module builds on which (controllers and
    formats were one, through a five-line load_controller)."""
    graph = _engine_import_graph()
    assert "engine.controllers" in graph["engine.formats"] and "engine.arith.interval" in graph["engine.arith.ops"]
    state: dict[str, int] = {}

    def visit(m, path):
        state[m] = 1
        for t in sorted(graph[m]):
            assert state.get(t) != 1, "import circle: " + " -> ".join(path + [m, t])
            if t not in state:
                visit(t, path + [m])
        state[m] = 2

    for m in sorted(graph):
        if m not in state:
            visit(m, [])


def test_the_number_types_import_nothing_else_of_the_engine():
    """engine.arith (intervals, Taylor models, their ops namespaces) is the bottom layer."""
    graph = _engine_import_graph()
    for m, targets in graph.items():
        if m.startswith("engine.arith"):
            assert all(t.startswith("engine.arith") for t in targets), (m, sorted(targets))


def test_help_answers_without_the_engine_or_numpy():
    """``vitl --help`` (and a subcommand's that lists no engine names) parses its arguments before
    anything heavy is imported (``--metric`` and ``--to`` read their choices when asked)."""
    for argv in (["--help"], ["verify", "--help"], ["suite", "--help"]):
        code = ("import sys, runpy; sys.argv = ['vitl'] + %r\n"
                "try:\n    runpy.run_module('vitl_viz', run_name='__main__')\nexcept SystemExit:\n    pass\n"
                "print(sorted(m for m in sys.modules if m == 'numpy' or m.startswith('engine')), file=sys.stderr)") % argv
        p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, timeout=60)
        assert "usage: vitl" in p.stdout and p.stderr.strip().splitlines()[-1] == "[]", (argv, p.stderr[-500:])
    listed = subprocess.run([sys.executable, "-m", "vitl_viz", "convert", "--help"], capture_output=True, text=True, cwd=ROOT)
    assert "format to write: json, polar, onnx, nnet" in listed.stdout


def test_the_cli_parses_calls_and_prints_and_opens_no_socket():
    """Whether ``vitl viz`` can listen where asked is the viewer's server's question
    (``vitl_viz.serve.check_bindable``), not the command line's."""
    cli = _imported_modules(ROOT / "vitl_viz" / "cli.py")
    assert not {m for m in cli if m == "socket" or m.startswith("socket.")}, sorted(cli)
    # what the engine builds is built there: a stopped run's document, the baselines' evaluation
    assert {"engine.pipeline.partial_result", "engine.experiment.evaluate_controller"} <= cli
    assert "engine.learn.search_initial_set" not in cli
    assert "socket" in _imported_modules(ROOT / "vitl_viz" / "serve.py")
    from vitl_viz import serve

    with pytest.raises(serve.BindError, match="is a multicast address"):
        serve.check_bindable("224.0.0.1", 0)
    assert serve.check_bindable("127.0.0.1", 0) > 0  # port 0: the one the system chose


def test_bench_runs_its_cases_through_the_one_job_runner(tmp_path, monkeypatch):
    """``vitl bench`` is engine.jobs.run_jobs with its own records, as sweeps and suites are."""
    import engine.jobs
    import vitl_viz.bench as bench

    for module in ("engine/experiment.py", "engine/suite.py", "vitl_viz/bench.py"):
        assert "engine.jobs.run_jobs" in _imported_modules(ROOT / module), module
    assert bench.run_jobs is engine.jobs.run_jobs
    calls = []

    def recording(specs, out_dir, run, *args, **kwargs):
        calls.append((list(specs), run))
        return engine.jobs.run_jobs(specs, out_dir, run, *args, **kwargs)

    monkeypatch.setattr(bench, "run_jobs", recording)
    monkeypatch.setattr(bench, "process_run", lambda case: {"process_s": 1.0, "process_verdict": "reached", "process_verify_s": 0.5})
    assert main(["bench", "reachnn", "--only", "b4-relu", "--out", str(tmp_path)]) == 0
    assert calls == [([bench.BenchSpec("b4-relu")], bench.run_case)]
    assert json.loads((tmp_path / "runs" / "b4-relu.json").read_text())["verdict"] == "reached"


def test_engine_first_limits_blas_threads_without_threadpoolctl():
    """The engine imported before numpy (as the CLI does) limits BLAS by the environment alone."""
    import os

    clean = {k: v for k, v in os.environ.items() if k not in ("OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "OMP_NUM_THREADS", "VITL_BLAS_THREADS")}
    code = ("import sys, engine; assert 'threadpoolctl' not in sys.modules; import numpy, threadpoolctl; "
            "print(max(i['num_threads'] for i in threadpoolctl.threadpool_info() if i['user_api'] == 'blas'))")
    out = subprocess.run([sys.executable, "-c", code], env=clean, capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert int(out.stdout.strip()) == 1


HEAVY = ("torch", "matplotlib", "ot", "dask", "viser")


@pytest.mark.parametrize("case, also", [("reachnn-b1-relu", ()), ("reachnn-b6-relu", ("shapely",))])
def test_verify_imports_nothing_heavy_it_does_not_use(case, also):
    """``vitl verify`` of a shipped network loads none of torch, matplotlib, POT, dask, viser (nor,
    above 2 states, shapely: the 2-D enclosures clip polygons with it), read from ``-X importtime``;
    its ``time_s`` leaves out the first imports made during the verification (``import_s``)."""
    p = subprocess.run([sys.executable, "-X", "importtime", "-m", "vitl_viz", "verify", case, "--json"],
                       capture_output=True, text=True, cwd=ROOT, timeout=600)
    assert p.returncode == 0, p.stderr[-2000:]
    loaded = {ln.rsplit("|", 1)[-1].strip() for ln in p.stderr.splitlines() if ln.startswith("import time:")}
    assert "numpy" in loaded and "engine.reach" in loaded  # the log is read right
    top = {m.split(".")[0] for m in loaded}
    assert not top & set(HEAVY + also), sorted(top & set(HEAVY + also))
    doc = json.loads(p.stdout)
    assert doc["time_s"] >= 0 and doc["import_s"] >= 0


def test_work_clock_leaves_out_first_imports(tmp_path, monkeypatch):
    """An import that loads a module (here one that takes 0.3 s to load) is counted apart; one of a
    module already loaded is work like any other statement."""
    import time

    from engine.clock import work_clock

    (tmp_path / "slow_module_for_clock.py").write_text("import time\ntime.sleep(0.3)\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    with work_clock() as clock:
        import slow_module_for_clock  # noqa: F401
        import slow_module_for_clock  # noqa: F401,F811  (loaded: nothing to leave out)
        t = time.perf_counter()
        while time.perf_counter() - t < 0.05:
            pass
    assert clock.imports_s >= 0.3 and clock.wall_s >= clock.imports_s + 0.05
    assert 0.05 <= clock.work_s < clock.wall_s
    sys.modules.pop("slow_module_for_clock", None)
