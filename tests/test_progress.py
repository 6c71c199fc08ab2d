"""The CLI's one progress display: the engine's checkpoints and a command's job bar on one stream."""

from __future__ import annotations

import io
import re

from vitl_viz.cli import Progress


class Terminal(io.StringIO):
    def isatty(self) -> bool:
        return True


def test_off_a_terminal_every_report_and_job_is_a_line(monkeypatch):
    monkeypatch.setenv("VITL_PROGRESS_S", "0")
    out = io.StringIO()
    p = Progress(out, width=4)
    p.report("period 1 of 3")
    bar = p.jobs(2, "cases")
    assert bar is p
    p.advance("b2-relu ... reached")
    p.note("runs/x.json is not a finished case: running it again")
    p.advance("already done: b4-relu ... reached")
    p.finish()
    lines = out.getvalue().splitlines()
    assert lines[0].startswith("vitl: period 1 of 3  (")
    assert lines[1].startswith("cases [##--] 1/2 ") and lines[1].endswith("  b2-relu ... reached")
    assert lines[2] == "cases: runs/x.json is not a finished case: running it again"
    assert lines[3].startswith("cases [####] 2/2 ") and lines[3].endswith("already done: b4-relu ... reached")
    assert lines[4].startswith("cases [####] 2/2 done in ") and lines[4].endswith(" s")
    assert len(lines) == 5


def test_on_a_terminal_one_line_is_rewritten_and_cleared(monkeypatch):
    monkeypatch.setenv("VITL_PROGRESS_S", "0")
    out = Terminal()
    p = Progress(out, width=2).jobs(2, "runs")
    p.advance("first")  # rewritten in place: no newline until the last job
    assert out.getvalue().startswith("\r\x1b[2Kruns [#-] 1/2 ") and "\n" not in out.getvalue()
    p.report("cell 1 of 2")  # a checkpoint takes the same line
    assert re.search(r"\r\x1b\[2Kvitl: cell 1 of 2  \(\d+ s\)$", out.getvalue()) and "\n" not in out.getvalue()
    p.advance("second")
    assert out.getvalue().endswith("second\n")
    p.clear()  # nothing left half-written: clearing writes nothing
    assert out.getvalue().endswith("second\n")
    shown = out.getvalue()
    fresh = Progress(out)
    fresh.report("period 2 of 3")
    fresh.clear()  # a checkpoint's line is wiped when the command ends
    assert re.fullmatch(r"\r\x1b\[2Kvitl: period 2 of 3  \(\d+ s\)\r\x1b\[2K", out.getvalue()[len(shown):])


def test_checkpoints_wait_for_the_set_delay(monkeypatch):
    monkeypatch.setenv("VITL_PROGRESS_S", "3600")
    out = io.StringIO()
    p = Progress(out)
    p.report("period 1 of 3")  # within the first hour: nothing
    assert out.getvalue() == ""
    p.jobs(1, "instances").advance("acc: proved")  # the job bar is not delayed
    assert out.getvalue().startswith("instances [")
