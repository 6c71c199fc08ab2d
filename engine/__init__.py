"""vitl's engine: sets, plants, controllers, reachability, metrics and learning.

The engine never imports the viewer; everything it returns is plain data.

BLAS threads: the engine's linear algebra is on small matrices (a few states, layers
of at most a few hundred neurons), where a multi-threaded BLAS only adds its worker
threads' busy-waiting.  On a machine of a few cores that waiting takes the cores the
viewer's server and the browser need (the viewer learned ACC 2-3x slower with
OpenBLAS's default threads than with one, and ``vitl learn`` was no faster with them;
docs/benchmarks.md, "Viewer").  So the engine limits BLAS to
``VITL_BLAS_THREADS`` threads (default 1) when it is imported, unless the user has
chosen a number with ``OPENBLAS_NUM_THREADS``, ``MKL_NUM_THREADS`` or
``OMP_NUM_THREADS``.
"""

import os as _os

_CHOSEN = ("OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "OMP_NUM_THREADS")


def _limit_blas_threads() -> None:
    if any(v in _os.environ for v in _CHOSEN):
        return
    raw = _os.environ.get("VITL_BLAS_THREADS", "1")
    try:
        n = int(raw)
    except ValueError:
        raise ValueError(f"VITL_BLAS_THREADS must be a whole number of threads, got {raw!r}") from None
    if n < 1:
        raise ValueError(f"VITL_BLAS_THREADS must be >= 1, got {n}")
    # before numpy loads its BLAS, the variables suffice (worker processes inherit them) ...
    for v in ("OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        _os.environ[v] = str(n)
    # ... and a BLAS already loaded (numpy imported first) is limited at run time
    import sys

    if "numpy" not in sys.modules:
        return
    from threadpoolctl import threadpool_limits

    threadpool_limits(limits=n, user_api="blas")


_limit_blas_threads()
