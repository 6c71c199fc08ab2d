"""The time of a piece of work without the first imports of the libraries it calls into.

A process's first Sobol sample imports all of ``scipy.stats`` and its first dense run
``scipy.integrate`` (0.4-1 s each on a loaded machine): start-up, not verification.
:func:`work_clock` times its body and, apart, the ``import`` statements run inside it that
loaded a module; ``work_s`` is the difference.
"""

from __future__ import annotations

import builtins
import contextlib
import sys
import time
from dataclasses import dataclass
from typing import Iterator

__all__ = ["WorkClock", "work_clock"]


@dataclass
class WorkClock:
    wall_s: float = 0.0
    imports_s: float = 0.0  # the outermost import statements that loaded a module

    @property
    def work_s(self) -> float:
        return max(0.0, self.wall_s - self.imports_s)


@contextlib.contextmanager
def work_clock() -> Iterator[WorkClock]:
    """Time the body (this thread's work: the hook is process-wide, so use it where one thread works)."""
    clock = WorkClock()
    real = builtins.__import__
    depth = 0

    def timed_import(*args, **kwargs):
        nonlocal depth
        if depth:
            return real(*args, **kwargs)
        loaded, t = len(sys.modules), time.perf_counter()
        depth += 1
        try:
            return real(*args, **kwargs)
        finally:
            depth -= 1
            if len(sys.modules) != loaded:
                clock.imports_s += time.perf_counter() - t

    builtins.__import__ = timed_import
    t0 = time.perf_counter()
    try:
        yield clock
    finally:
        clock.wall_s = time.perf_counter() - t0
        builtins.__import__ = real
