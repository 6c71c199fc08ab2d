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
"""

from __future__ import annotations

import contextlib
import threading
from typing import Callable, Iterator

__all__ = ["checks", "checkpoint"]

_local = threading.local()


@contextlib.contextmanager
def checks(check: Callable[[], None]) -> Iterator[None]:
    """Run the body with ``check`` called at every :func:`checkpoint` of this thread."""
    old = getattr(_local, "check", None)
    _local.check = check
    try:
        yield
    finally:
        _local.check = old


def checkpoint() -> None:
    """Call the check installed by :func:`checks` (it raises to cancel), if any."""
    check = getattr(_local, "check", None)
    if check is not None:
        check()
