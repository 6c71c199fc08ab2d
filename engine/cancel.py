"""Cooperative cancellation of long engine work.

A caller that may need to stop a verification part-way (the viewer's X_I search,
whose single cell can take seconds on a large network) runs it under
:func:`checks` with a function that raises when the work is no longer wanted.  The
verifiers call :func:`checkpoint` once per control period (and per cell of a split
of ``X_0``), so the exception leaves them within one period.  Nothing is returned
from cancelled work: the exception passes through the verifier unchanged, so no
partial flowpipe or verdict can be mistaken for a finished one.

The check is per thread: work in other threads, and in worker processes, is not
affected.  Without :func:`checks`, :func:`checkpoint` does nothing.

The same points report progress: a caller that shows it runs the work under
:func:`reporting`; each checkpoint names where the work is (``period 3 of 20``), inside
the stages its callers entered with :func:`stage` (``cell 5 of 16``), and the reporter gets
the whole path (``cell 5 of 16 · period 3 of 20``).

A caller that shows the work as it grows (the viewer's time plot) runs it under
:func:`observing`: the verifiers hand each finished piece to :func:`finished` (the Taylor
verifier, each period's :class:`~engine.reach.result.ReachSet`), and the observer gets it with
the path it was made at.  A piece is partial work, never a result: it encloses what it says
(period 3's states, for the part of ``X_0`` its cell covers) and proves nothing about the rest.
"""

from __future__ import annotations

import contextlib
import threading
from typing import Callable, Iterator

__all__ = ["checks", "checkpoint", "reporting", "stage", "observing", "finished"]

_local = threading.local()


@contextlib.contextmanager
def _installed(name: str, value) -> Iterator[None]:
    """This thread's ``name`` hook set to ``value`` for the body (the one before restored after)."""
    old = getattr(_local, name, None)
    setattr(_local, name, value)
    try:
        yield
    finally:
        setattr(_local, name, old)


def checks(check: Callable[[], None]):
    """Run the body with ``check`` called at every :func:`checkpoint` of this thread."""
    return _installed("check", check)


def reporting(report: Callable[[str], None]):
    """Run the body with ``report(where)`` called at every :func:`checkpoint` of this thread."""
    return _installed("report", report)


def _label(what: str, i: int, n: int) -> str:
    return f"{what} {i} of {n}" if n else (f"{what} {i}" if i else what)


@contextlib.contextmanager
def stage(what: str, i: int = 0, n: int = 0) -> Iterator[None]:
    """Name a stage of the work (``stage("cell", 5, 16)``) for the checkpoints inside it."""
    stack = _local.__dict__.setdefault("stages", [])
    stack.append(_label(what, i, n))
    try:
        checkpoint()
        yield
    finally:
        stack.pop()


def checkpoint(what: str | None = None, i: int = 0, n: int = 0) -> None:
    """Call the check installed by :func:`checks` (it raises to cancel), if any; report
    where the work is (``what i of n`` inside the current stages) to :func:`reporting`'s reporter."""
    check = getattr(_local, "check", None)
    if check is not None:
        check()
    report = getattr(_local, "report", None)
    if report is not None:
        path = list(getattr(_local, "stages", ()))
        if what is not None:
            path.append(_label(what, i, n))
        if path:
            report(" · ".join(path))


def observing(observe: Callable[[str, object], None]):
    """Run the body with ``observe(where, piece)`` called for every piece of work :func:`finished` hands out."""
    return _installed("observe", observe)


def finished(piece: object) -> None:
    """Hand a finished piece of work (a period's record) to :func:`observing`'s observer, if any, with the
    path of stages it was made in (``cell 2 of 4 · period 3 of 20``)."""
    observe = getattr(_local, "observe", None)
    if observe is not None:
        observe(" · ".join(getattr(_local, "stages", ())), piece)
