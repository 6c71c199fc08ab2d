"""Sweeps: `vitl experiment`, the results table, executors (process pool, Dask) and resume."""

from __future__ import annotations

import csv
import json

import numpy as np
import pytest
from conftest import free_port
from PIL import Image

from engine.executors import InlineExecutor, PoolExecutor, make_executor
from engine.experiment import Budget, ExperimentError, load_records, plan, run_sweep, summarize
from scenes import get_scene
from vitl_viz.cli import main

SMALL = Budget(max_iter=60, n_simulations=100)


def _numbers(records):
    """What must not depend on where a run ran: everything but wall times (a record's and its iterations')."""

    def strip(x):
        if isinstance(x, dict):
            return {k: strip(v) for k, v in x.items() if k != "time_s"}
        if isinstance(x, list):
            return [strip(v) for v in x]
        return x

    assert all("time_s" in r for r in records)
    return [json.dumps(strip(r), sort_keys=True) for r in records]


def test_cli_experiment_end_to_end(tmp_path, capsys):
    out = tmp_path / "exp"
    code = main(["experiment", "acc", "--seeds", "2", "--methods", "ours-g,lqr", "--max-iter", "60",
                 "--simulations", "100", "--out", str(out)])
    stdout, stderr = capsys.readouterr()
    assert code == 0, stderr
    runs = sorted(p.name for p in (out / "runs").iterdir())
    assert runs == ["lqr-seed0.json", "lqr-seed1.json", "ours-g-seed0.json", "ours-g-seed1.json"]
    recs = {p.stem: json.loads(p.read_text()) for p in (out / "runs").iterdir()}
    # the table's numbers are the per-run JSONs' numbers
    with (out / "results.csv").open() as fh:
        rows = {r["method"]: r for r in csv.DictReader(fh)}
    ours = [recs["ours-g-seed0"], recs["ours-g-seed1"]]
    its = [r["iterations"] for r in ours]
    assert all(r["verdict"] == "reach-avoid" for r in ours)  # ACC proves well within 60 iterations
    assert float(rows["ours, geometric"]["iterations_mean"]) == pytest.approx(np.mean(its))
    assert float(rows["ours, geometric"]["iterations_std"]) == pytest.approx(np.std(its, ddof=1))
    assert float(rows["ours, geometric"]["safe_rate"]) == pytest.approx(np.mean([r["safe_rate"] for r in ours]))
    assert rows["ours, geometric"]["verified"] == "reach-avoid"
    lqr = recs["lqr-seed0"]
    assert rows["LQR"]["verified"] == lqr["verdict"] == "unsafe"  # the paper's LQR enters s <= 120
    assert rows["LQR"]["iterations_mean"] == ""
    assert float(rows["LQR"]["safe_rate"]) == pytest.approx((lqr["safe_rate"] + recs["lqr-seed1"]["safe_rate"]) / 2)
    assert 0.0 < lqr["safe_rate"] < 1.0
    md = (out / "results.md").read_text()
    assert f"{np.mean(its):.1f} (± {np.std(its, ddof=1):.1f})" in md
    assert "| LQR | — |" in md
    for name in ("learning_curves.png", "reachable_sets.png", "x_i.png"):
        with Image.open(out / name) as im:
            im.verify()
            assert im.format == "PNG" and im.size[0] > 200
    assert "runs [" in stderr  # the progress bar
    # a second run into the same folder refuses instead of mixing results
    assert main(["experiment", "acc", "--seeds", "2", "--methods", "ours-g,lqr", "--max-iter", "60",
                 "--simulations", "100", "--out", str(out)]) == 2
    assert "--resume" in capsys.readouterr().err


def test_bad_sweeps_are_rejected(tmp_path, capsys):
    with pytest.raises(ExperimentError, match="unknown method"):
        plan("acc", ["ours-g", "ppo"], 2)
    with pytest.raises(ExperimentError, match="seeds"):
        plan("acc", ["ours-g"], 0)
    with pytest.raises(ExperimentError):
        Budget(max_iter=-1)
    assert main(["experiment", "acc", "--methods", "nope", "--out", str(tmp_path / "x")]) == 2
    assert "unknown method" in capsys.readouterr().err
    assert main(["experiment", "acc", "--workers", "0", "--out", str(tmp_path / "x")]) == 2
    with pytest.raises(ValueError):
        make_executor(workers=0)


def test_resume_after_an_interruption_gives_the_same_table(tmp_path):
    specs = plan("acc", ["ours-g", "lqr"], 2, SMALL)
    whole = run_sweep(specs, tmp_path / "whole", get_scene)

    class Killed(Exception):
        pass

    def kill_after_two(kind, spec, rec):
        if kind == "done" and len(list((tmp_path / "cut" / "runs").glob("*.json"))) == 2:
            raise Killed

    with pytest.raises(Killed):
        run_sweep(specs, tmp_path / "cut", get_scene, on_event=kill_after_two)
    assert len(load_records(tmp_path / "cut", specs)) == 2
    (tmp_path / "cut" / "runs" / "lqr-seed1.json").write_text('{"spec": ')  # half-written by the kill: redone
    with pytest.raises(ExperimentError, match="--resume"):
        run_sweep(specs, tmp_path / "cut", get_scene)
    events = []
    resumed = run_sweep(specs, tmp_path / "cut", get_scene, resume=True, on_event=lambda k, s, r: events.append((k, s.key)))
    assert [k for k, _ in events].count("skipped") == 2 and [k for k, _ in events].count("done") == 2
    assert ("invalid", "lqr-seed1") in events  # the half-written file is reported, then run again
    assert _numbers(resumed) == _numbers(whole)
    assert (tmp_path / "cut" / "results.md").read_text() == (tmp_path / "whole" / "results.md").read_text()
    assert (tmp_path / "cut" / "results.csv").read_text() == (tmp_path / "whole" / "results.csv").read_text()
    # resuming with another budget is refused rather than mixing settings
    with pytest.raises(ExperimentError, match="other settings"):
        run_sweep(plan("acc", ["ours-g", "lqr"], 2, Budget(max_iter=5, n_simulations=100)), tmp_path / "cut", get_scene, resume=True)


@pytest.mark.slow  # minutes: the second stage (make test-slow)
def test_pool_and_dask_give_the_same_results_as_inline(tmp_path):
    distributed = pytest.importorskip("distributed")
    specs = plan("acc", ["ours-g", "lqr"], 2, SMALL)
    inline = run_sweep(specs, tmp_path / "inline", get_scene, InlineExecutor())
    with PoolExecutor(2) as pool:
        pooled = run_sweep(specs, tmp_path / "pool", get_scene, pool)
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None) as cluster:
        with make_executor(scheduler=cluster.scheduler_address) as dask:
            assert dask.workers == 2
            dasked = run_sweep(specs, tmp_path / "dask", get_scene, dask)
    assert _numbers(pooled) == _numbers(inline)
    assert _numbers(dasked) == _numbers(inline)
    assert summarize(dasked) == summarize(inline)


def test_no_scheduler_is_a_clear_error(tmp_path, capsys):
    code = main(["experiment", "acc", "--scheduler", f"tcp://127.0.0.1:{free_port()}", "--out", str(tmp_path / "x")])
    assert code == 2
    assert "no Dask scheduler answered" in capsys.readouterr().err


def test_ddpg_rows_come_from_the_real_verifier(tmp_path):
    from engine.controllers import controller_from_json
    from engine.reach import verify
    from scenes import get_scene

    budget = Budget(ddpg_episodes=3, n_simulations=50, baseline_depth=1)
    (rec,) = run_sweep(plan("acc", ["ddpg"], 1, budget), tmp_path, get_scene)
    assert rec["iterations"] == 3 and rec["curve"]["x"] == "episode" and len(rec["curve"]["series"]["reward"]) == 3
    scene = get_scene("acc")
    ctrl = controller_from_json(rec["controller"])
    fp = verify(scene.problem, ctrl, scene.verify_options)
    assert rec["verdict"] == fp.verdict.kind and rec["reason"] == fp.verdict.reason
    (row,) = summarize([rec])
    assert row["method"] == "DDPG" and row["verified"] == fp.verdict.kind and row["converged"] == 0
    assert len(rec["partition"]) in (1, 2, 3)  # X_I search to depth 1
