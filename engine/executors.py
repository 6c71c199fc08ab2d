"""Where independent jobs run: in this process, a local process pool, or a Dask cluster.

The runs of a sweep and the cells of an X_I search do not depend on each other, so
they go through one small interface, :class:`Executor`: ``imap_unordered(fn, items)``
yields ``(item, fn(item))`` pairs as they finish.  ``fn`` must be a module-level
function and ``items`` picklable.  Every job seeds itself from its item, so the
numbers are the same whichever executor ran it; only the order of completion differs.
A caller that decides what to run next from what finished (the cells of an adaptive
split, :mod:`engine.reach.split`) uses ``submit(fn, item)`` and ``wait_any(futures,
timeout)`` instead, on the same workers (a pool is started once and kept).

* :class:`InlineExecutor` runs jobs one after another here (``workers=1``).
* :class:`PoolExecutor` runs them in ``workers`` local processes (spawned, so that
  nothing the parent holds, such as torch's or a viewer's threads, is forked).
* :class:`DaskExecutor` submits them to a ``distributed`` scheduler (``--scheduler
  tcp://host:8786``), the way past one machine; install the ``dask`` extra.
"""

from __future__ import annotations

from concurrent.futures import FIRST_COMPLETED, Future, wait  # (asyncio, multiprocessing: where a pool or Dask needs them)
from typing import Callable, Iterable, Iterator, TypeVar

__all__ = ["Executor", "InlineExecutor", "PoolExecutor", "DaskExecutor", "make_executor"]

T = TypeVar("T")
R = TypeVar("R")


class Executor:
    """Runs independent jobs; use as a context manager so workers are released."""

    workers: int = 1

    def imap_unordered(self, fn: Callable[[T], R], items: Iterable[T]) -> Iterator[tuple[T, R]]:
        raise NotImplementedError

    def submit(self, fn: Callable[[T], R], item: T):
        """A future of ``fn(item)`` (``result()``, ``done()``, ``cancel()``)."""
        raise NotImplementedError

    def wait_any(self, futures, timeout: float | None = None) -> set:
        """The futures of ``futures`` that are done, waiting up to ``timeout`` seconds for one."""
        done, _ = wait(list(futures), timeout=timeout, return_when=FIRST_COMPLETED)
        return set(done)

    def close(self) -> None:
        pass

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def describe(self) -> str:
        return type(self).__name__


class InlineExecutor(Executor):
    """One job after another, in this process."""

    def imap_unordered(self, fn, items):
        for item in items:
            yield item, fn(item)

    def submit(self, fn, item):
        fut: Future = Future()
        try:
            fut.set_result(fn(item))
        except Exception as exc:  # noqa: BLE001 - handed to the caller by result(), as a pool's future does
            fut.set_exception(exc)
        return fut

    def describe(self) -> str:
        return "this process"


class PoolExecutor(Executor):
    """A local pool of ``workers`` spawned processes."""

    def __init__(self, workers: int):
        if workers < 1:
            raise ValueError(f"workers must be >= 1, got {workers}")
        import multiprocessing
        from concurrent.futures import ProcessPoolExecutor

        self.workers = workers
        self._pool = ProcessPoolExecutor(max_workers=workers, mp_context=multiprocessing.get_context("spawn"))

    def imap_unordered(self, fn, items):
        pending = {self._pool.submit(fn, item): item for item in items}
        try:
            while pending:
                done, _ = wait(pending, return_when=FIRST_COMPLETED)
                for fut in done:
                    item = pending.pop(fut)
                    yield item, fut.result()
        finally:
            for fut in pending:
                fut.cancel()

    def submit(self, fn, item):
        return self._pool.submit(fn, item)

    def close(self) -> None:
        self._pool.shutdown(wait=True, cancel_futures=True)

    def describe(self) -> str:
        return f"{self.workers} local processes"


class DaskExecutor(Executor):
    """Jobs on the Dask cluster whose scheduler listens at ``address``."""

    def __init__(self, address: str, timeout: float = 5.0):
        try:
            from distributed import Client
        except ImportError as exc:  # pragma: no cover - the dask extra is part of the test set-up
            raise RuntimeError("the Dask executor needs the 'dask' extra: pip install 'vitl-viz[dask]'") from exc
        try:
            self._client = Client(address, timeout=timeout)
        except (OSError, TimeoutError) as exc:
            raise ConnectionError(f"no Dask scheduler answered at {address}: {exc}") from exc
        except (ValueError, TypeError) as exc:  # not an address at all, e.g. no port
            raise ConnectionError(f"--scheduler {address!r} is not a scheduler address such as tcp://host:8786: {exc}") from exc
        self.address = address
        self.workers = max(1, sum(w.get("nthreads", 1) for w in self._client.scheduler_info()["workers"].values()))

    def imap_unordered(self, fn, items):
        from distributed import as_completed

        items = list(items)
        futures = self._client.map(fn, items, pure=False)
        index = {f.key: i for i, f in enumerate(futures)}
        try:
            for fut, result in as_completed(futures, with_results=True):
                yield items[index[fut.key]], result
        finally:
            self._client.cancel([f for f in futures if not f.done()])

    def submit(self, fn, item):
        return self._client.submit(fn, item, pure=False)

    def wait_any(self, futures, timeout=None):
        import asyncio

        from distributed import wait as dask_wait

        futures = list(futures)
        try:
            dask_wait(futures, timeout=timeout, return_when="FIRST_COMPLETED")
        except (TimeoutError, asyncio.TimeoutError):
            pass
        return {f for f in futures if f.done()}

    def close(self) -> None:
        self._client.close()

    def describe(self) -> str:
        return f"Dask cluster at {self.address} ({self.workers} threads)"


def make_executor(workers: int = 1, scheduler: str | None = None) -> Executor:
    """A Dask executor when ``scheduler`` is given, else a pool (``workers > 1``) or inline."""
    if scheduler:
        return DaskExecutor(scheduler)
    if workers < 1:
        raise ValueError(f"workers must be >= 1, got {workers}")
    return PoolExecutor(workers) if workers > 1 else InlineExecutor()
