"""`vitl bench reachnn`: its cases through the job runner, and both times beside POLAR-Express's."""

from __future__ import annotations

import csv
import json

import pytest

from vitl_viz.bench import POLAR_EXPRESS
from vitl_viz.cli import main

CASES = ["b2-relu", "b4-relu"]  # two of the quickest: ~0.1 s to verify, under a second as a process


@pytest.fixture(scope="module")
def bench(tmp_path_factory):
    out = tmp_path_factory.mktemp("bench")
    code = main(["bench", "reachnn", "--only", ",".join(CASES), "--out", str(out)])
    assert code == 0
    return out


def _records(out):
    return {p.stem: json.loads(p.read_text()) for p in (out / "runs").glob("*.json")}


def test_each_case_has_its_in_process_and_process_times(bench):
    rows = list(csv.DictReader(open(bench / "reachnn.csv")))
    assert [r["case"] for r in rows] == CASES
    recs = _records(bench)
    assert sorted(recs) == sorted(CASES)
    for r in rows:
        rec = recs[r["case"]]
        inside, wall, polar = float(r["time_s"]), float(r["process_s"]), float(r["polar_time_s"])
        assert polar == POLAR_EXPRESS[r["case"]][1]
        assert inside > 0 and wall > 0
        assert wall >= inside  # the process does the same verification, and starts Python besides
        assert 0 < rec["process_verify_s"] <= wall  # what the process timed itself lies inside its wall time
        assert float(r["time_ratio"]) == pytest.approx(inside / polar, rel=1e-12)
        assert float(r["process_ratio"]) == pytest.approx(wall / polar, rel=1e-12)
        assert rec["process_verdict"] == rec["verdict"] == r["verdict"] == "reached"  # both verified the same network
        assert rec["setup_s"] >= 0 and rec["spec"] == {"suite": "reachnn", "case": r["case"]}


def test_the_markdown_table_prints_both_times_and_both_ratios(bench):
    md = (bench / "reachnn.md").read_text().splitlines()
    head = [c.strip() for c in md[0].strip("|").split("|")]
    assert head == ["case", "verdict", "time (s)", "process (s)", "final width x0", "final width x1", "POLAR-Express",
                    "its time (s)", "ratio", "process ratio", "settings that decided"]
    recs = _records(bench)
    for line, case in zip(md[2:], CASES):
        cells = [c.strip() for c in line.strip("|").split("|")]
        rec = recs[case]
        assert cells[:2] == [case, "reached"]
        assert cells[2] == f"{rec['time_s']:.2f}" and cells[3] == f"{rec['process_s']:.2f}"
        assert cells[8] == f"{rec['time_ratio']:.2f}" and cells[9] == f"{rec['process_ratio']:.2f}"
        assert cells[10] == rec["settings"] and cells[10].startswith("taylor order ")  # what the strategy chose
    total = [c.strip() for c in md[2 + len(CASES)].strip("|").split("|")]
    assert total[0] == "**sum**"
    assert total[3] == f"{sum(r['process_s'] for r in recs.values()):.2f}"


def test_a_finished_bench_resumes_without_running_again(bench, capsys):
    before = {p.name: p.read_text() for p in (bench / "runs").iterdir()}
    assert main(["bench", "reachnn", "--only", ",".join(CASES), "--out", str(bench)]) == 2
    assert "already holds results of this bench; pass --resume" in capsys.readouterr().err
    assert main(["bench", "reachnn", "--only", ",".join(CASES), "--out", str(bench), "--resume"]) == 0
    cap = capsys.readouterr()
    assert cap.err.count("already done: reachnn-") == len(CASES) and "2/2 done" in cap.err
    assert {p.name: p.read_text() for p in (bench / "runs").iterdir()} == before  # nothing was run again
    assert main(["bench", "reachnn", "--only", "b2-relu", "--resume"]) == 2
    assert "--resume needs --out" in capsys.readouterr().err


def test_local_processes_and_dask_give_the_same_verdicts_and_boxes(bench, tmp_path):
    assert main(["bench", "reachnn", "--only", ",".join(CASES), "--out", str(tmp_path / "pool"), "--workers", "2"]) == 0
    runs = {"pool": _records(tmp_path / "pool")}
    distributed = pytest.importorskip("distributed")
    with distributed.LocalCluster(n_workers=1, threads_per_worker=1, processes=True, dashboard_address=None) as cluster:
        assert main(["bench", "reachnn", "--only", ",".join(CASES), "--out", str(tmp_path / "dask"),
                     "--scheduler", cluster.scheduler_address]) == 0
    runs["dask"] = _records(tmp_path / "dask")
    inline = _records(bench)
    for where, recs in runs.items():
        for case in CASES:
            assert recs[case]["process_s"] >= recs[case]["process_verify_s"] > 0, (where, case)
            for key in ("verdict", "process_verdict", "width_x0", "width_x1"):
                assert recs[case][key] == inline[case][key], (where, case, key)
