"""An adaptive split's cells on workers (``AdaptiveSplitOptions.executor``, ``vitl verify --workers``,
``--scheduler``): the same result as in one process, bit for bit, whatever the number of workers
and the order the cells finish in.

The problems are test_split's: ARCH-COMP ACC over 8 periods with boxed network remainders (X_0 whole
stops after period 6, a few bisections prove it; a work budget cuts it), and a rotation that leaves
its safe set from every start (violated, at a failed leaf or right after the grid).
"""

import json
from dataclasses import replace

import numpy as np
import pytest
from conftest import free_port
from test_bad_input import assert_one_line_error, vitl

from engine.abstraction import LayerwiseAbstraction
from engine.cancel import reporting
from engine.controllers import LinearController
from engine.executors import Executor, InlineExecutor, PoolExecutor, make_executor
from engine.problem import ReachAvoidProblem
from engine.reach import PROVED, UNKNOWN, VIOLATED, AdaptiveSplitOptions, AutoReachOptions, TaylorReachOptions, verify
from engine.reach.split import _Cells, split_summary
from engine.reach.strategy import on_executor, settings_from_json, settings_to_json
from engine.sets import Box
from engine.system import System
from scenes import get_scene

BASE = TaylorReachOptions(order=3, substeps=1, abstraction=LayerwiseAbstraction(symbolic=False))


def _acc8():
    sc = get_scene("arch-acc")
    return sc.problem.with_horizon(8), sc.controller


def _rot(x, u, ops):
    return ops.stack([x[..., 1], -x[..., 0] + u[..., 0]])


def _rotation():
    p = ReachAvoidProblem(System(2, 1, 0.25, _rot), Box([0.9, -0.05], [1.0, 0.05]), None, None, horizon=8,
                          safe=Box([-1.2, -0.5], [1.2, 1.2]))
    return p, LinearController([[0.0, 0.0]])


@pytest.fixture(scope="module")
def pool():
    """Two local processes, started once for the module (a pool is kept for a split, never a process a cell)."""
    with PoolExecutor(2) as ex:
        yield ex


def _same_array(a, b) -> bool:
    if a is None or b is None:
        return a is None and b is None
    a, b = np.asarray(a), np.asarray(b)
    return a.shape == b.shape and a.dtype == b.dtype and np.array_equal(a, b, equal_nan=True)


def assert_same(a, b):
    """``a`` and ``b`` are the same result: verdict, reason, steps, counterexample, every set's points,
    the controls, the leaves (boxes and verdicts, in order) and the counts of the split."""
    va, vb = a.verdict, b.verdict
    assert (va.kind, va.reason, va.goal_step, va.unsafe_step) == (vb.kind, vb.reason, vb.goal_step, vb.unsafe_step)
    assert _same_array(va.counterexample, vb.counterexample)
    fa, fb = a.flowpipe, b.flowpipe
    assert fa.horizon == fb.horizon
    for sa, sb in zip(fa.time_point_sets + fa.time_interval_sets, fb.time_point_sets + fb.time_interval_sets, strict=True):
        assert _same_array(sa.points, sb.points)
    assert _same_array(fa.controls, fb.controls) and _same_array(fa.meets_unsafe, fb.meets_unsafe)
    for key in ("cells", "proved_cells", "work", "cell_paths", "cut_by"):
        assert a.info.get(key) == b.info.get(key), key
    la, lb = a.info["leaves"], b.info["leaves"]
    assert len(la) == len(lb)
    for (ca, ka), (cb, kb) in zip(la, lb):
        assert ka == kb and _same_array(ca.lo, cb.lo) and _same_array(ca.hi, cb.hi)
    assert len(a.info["cell_s"]) == a.info["cells"] == len(a.info["cell_paths"])


def _both(options, problem, controller, pool):
    one = verify(problem, controller, options)
    two = verify(problem, controller, on_executor(options, pool))
    assert_same(one, two)
    return one


@pytest.fixture(scope="module")
def acc8_split():
    """ACC over 8 periods, its adaptive split and the split's result in this process."""
    p, ctrl = _acc8()
    options = AdaptiveSplitOptions(BASE)
    return p, ctrl, options, verify(p, ctrl, options)


def test_a_proof_is_the_same_on_one_and_two_workers_and_says_its_cells(acc8_split, pool):
    p, ctrl, options, one = acc8_split
    assert one.verdict.kind == PROVED and one.info["cells"] > 1
    seen = []
    with reporting(seen.append):
        two = verify(p, ctrl, on_executor(options, pool))
    assert_same(one, two)
    # the progress names every cell, as in one process
    cells = {s.split(" (")[0] for s in seen if s.startswith("cell ")}
    assert cells == {f"cell {i}" for i in range(1, one.info["cells"] + 1)}, sorted(cells)
    # the tree: every path but the grid's is a half of a path verified before it
    paths = one.info["cell_paths"]
    assert paths[0] == "0" and all(q.rsplit(".", 1)[0] in paths[:i] for i, q in enumerate(paths) if "." in q)
    # an inline executor is one worker: the cells are verified here, when the search asks
    assert not _Cells(options, BASE, p, ctrl, InlineExecutor()).parallel


def test_verify_json_counts_the_split_and_lists_its_leaves_when_asked(acc8_split, tmp_path, capsys):
    """``vitl verify --json``'s ``"split"``: the adaptive split in counts (the cells verified, proved, the
    leaves the proof rests on, the tree's levels, the work); with ``--leaves`` each leaf's box and verdict:
    the engine's, bit for bit, a full bisection tree of X_0 that covers it."""
    from vitl_viz.cli import main

    p, ctrl, options, one = acc8_split
    settings = tmp_path / "split.json"
    settings.write_text(json.dumps(settings_to_json(options)))
    argv = ["verify", "arch-acc", "--horizon", "8", "--strategy", "fixed", "--settings", str(settings), "--json"]
    assert main(argv + ["--leaves", "--no-vertices"]) == 0
    doc = json.loads(capsys.readouterr().out)
    split = doc["split"]
    leaves = split.pop("leaf_cells")
    assert split == split_summary(one.info)
    n = len(one.info["leaves"])
    assert split == {"type": "adaptive-split", "grid": [1] * 6, "cells": one.info["cells"], "proved_cells": n,
                     "leaves": n, "levels": split["levels"], "work": one.info["work"]}
    assert split["cells"] == 2 * n - 1 > 1  # proved: every cell verified and not a leaf was bisected into two
    assert len(leaves) == n and all(c["verdict"] == PROVED for c in leaves)
    for c, (box, _) in zip(leaves, one.info["leaves"]):
        assert np.array_equal(c["lo"], box.lo) and np.array_equal(c["hi"], box.hi)
    # the levels: a leaf d bisections deep has 2^-d of X_0's volume (X_0 is flat in x3 and x6)
    flat = p.x0.hi > p.x0.lo
    depth = [np.log2(np.prod((p.x0.hi - p.x0.lo)[flat]) / np.prod((np.subtract(c["hi"], c["lo"]))[flat])) for c in leaves]
    assert np.allclose(depth, np.round(depth)) and split["levels"] == 1 + round(max(depth)) > 1
    assert sum(2.0 ** -d for d in depth) == pytest.approx(1.0, rel=1e-12)  # they cover X_0
    assert split["work"] >= n * p.horizon


def test_a_budget_cut_lands_on_the_same_cell_on_two_workers(acc8_split, pool):
    p, ctrl, options, full = acc8_split
    budget = full.info["work"] - 2 * p.horizon  # not enough for the last bisection: cut there
    res = _both(replace(options, max_work=budget), p, ctrl, pool)
    assert res.verdict.kind == UNKNOWN and "at the work budget" in res.verdict.reason
    assert res.info["work"] <= budget


def test_a_violation_is_the_same_on_two_workers(pool):
    p, ctrl = _rotation()
    leaf = _both(AdaptiveSplitOptions(TaylorReachOptions(order=5, substeps=2), max_depth=2), p, ctrl, pool)
    assert leaf.verdict.kind == VIOLATED and "leaves the safe set" in leaf.verdict.reason
    assert p.x0.contains_points(leaf.verdict.counterexample[None]).all()
    grid = _both(AdaptiveSplitOptions(TaylorReachOptions(order=5, substeps=2), cells=(2, 2), max_depth=6), p, ctrl, pool)
    assert grid.verdict.kind == VIOLATED and grid.info["cells"] == 4


def test_the_automatic_strategy_hands_its_split_the_workers(pool):
    """The strategy's split gets the executor; the recorded settings and equality do not see it."""
    p, ctrl = _acc8()
    counted = Counting(pool)
    # no ladder (its limits are the start's settings): the split is the last try
    auto = AutoReachOptions(start=BASE, max_order=3, max_substeps=1, max_time_pieces=1, max_degree=3, budget=40 * p.horizon)
    one = verify(p, ctrl, auto)
    two = verify(p, ctrl, on_executor(auto, counted))
    assert_same(one, two)
    assert counted.submitted >= two.info["cells"] > 1  # the cells went to the workers
    assert one.proved and one.info["settings"] == two.info["settings"], one.verdict.reason
    assert two.info["settings"]["type"] == "adaptive-split" and "executor" not in two.info["settings"]
    assert "executor" not in settings_to_json(on_executor(auto, pool)) and on_executor(auto, pool) == auto
    with pytest.raises(ValueError, match="no 'executor'"):
        settings_from_json({**settings_to_json(AdaptiveSplitOptions(BASE)), "executor": None})


class Counting(Executor):
    """``executor`` counting the jobs submitted to it."""

    def __init__(self, executor):
        self._executor, self.workers, self.submitted = executor, executor.workers, 0

    def submit(self, fn, item):
        self.submitted += 1
        return self._executor.submit(fn, item)


@pytest.mark.slow  # a Dask cluster's start (tens of seconds on a loaded machine): the second stage
def test_a_dask_cluster_gives_the_same_result(acc8_split):
    distributed = pytest.importorskip("distributed")
    p, ctrl, options, one = acc8_split
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None) as cluster:
        with make_executor(scheduler=cluster.scheduler_address) as dask:
            assert dask.workers == 2
            assert_same(one, verify(p, ctrl, on_executor(options, dask)))


def test_suite_runs_split_instances_here_with_their_cells_on_the_workers(tmp_path, pool):
    """A split instance's cells on the workers, another instance a worker's job: the same records."""
    from engine.suite import SuiteSpec, run_suite, splits

    split = {"strategy": "fixed", "settings": settings_to_json(AdaptiveSplitOptions(TaylorReachOptions(), max_depth=2))}
    specs = [SuiteSpec("arch-tora-relu-tanh", n_falsify=16, known="safe", verifier=json.dumps(split, sort_keys=True)),
             SuiteSpec("arch-acc", n_falsify=16, known="safe")]
    assert [splits(s, get_scene) for s in specs] == [True, False]
    inline = run_suite(specs, tmp_path / "inline", get_scene)
    pooled = run_suite(specs, tmp_path / "pool", get_scene, pool)
    keep = ("scene", "verdict", "reason", "counterexample", "settings", "interval_sets")
    assert [{k: r[k] for k in keep} for r in pooled] == [{k: r[k] for k in keep} for r in inline]
    assert [r["cell_workers"] for r in inline] == [1, 1] and [r["cell_workers"] for r in pooled] == [2, 1]


def test_bad_workers_and_scheduler_are_one_line_errors():
    cases = [
        (["verify", "arch-acc", "--workers", "0"], ["--workers must be >= 1, got 0"]),
        (["verify", "arch-acc", "--workers", "x"], ["--workers", "invalid int value: 'x'"]),
        (["verify", "arch-acc", "--scheduler", f"tcp://127.0.0.1:{free_port()}"], ["no Dask scheduler answered"]),
        (["suite", "arch-comp", "--only", "acc", "--workers", "0"], ["--workers must be >= 1, got 0"]),
    ]
    for argv, needles in cases:
        assert_one_line_error(vitl(*argv, timeout=60), *needles)


def test_verify_on_two_workers_prints_what_one_does(tmp_path):
    settings = tmp_path / "split.json"
    settings.write_text(json.dumps(settings_to_json(AdaptiveSplitOptions(TaylorReachOptions(), cells=(2, 1, 1, 1), max_depth=1))))
    argv = ["verify", "arch-tora-relu-tanh", "--strategy", "fixed", "--settings", str(settings), "--json"]
    one, two = vitl(*argv), vitl(*argv, "--workers", "2")
    assert one.returncode == two.returncode == 0, (one.stderr[-2000:], two.stderr[-2000:])
    drop = ("time_s", "import_s")
    assert ({k: v for k, v in json.loads(one.stdout).items() if k not in drop}
            == {k: v for k, v in json.loads(two.stdout).items() if k not in drop})
    split = json.loads(one.stdout)["split"]  # the counts only, without --leaves
    assert split["type"] == "adaptive-split" and split["grid"] == [2, 1, 1, 1] and "leaf_cells" not in split
