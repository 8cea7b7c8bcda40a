"""Process pools whose workers are the parallelism: each worker gets one BLAS/OpenMP thread."""
from __future__ import annotations

import contextlib
import os

_THREAD_VARS = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")


@contextlib.contextmanager
def single_threaded_workers():
    """One BLAS thread per worker: the workers are the parallelism (BLAS threads would fight them).
    Set in the parent, around the pool's creation, because a spawned worker's BLAS reads these before any
    initializer runs."""
    saved = {var: os.environ.get(var) for var in _THREAD_VARS}
    for var in _THREAD_VARS:
        os.environ.setdefault(var, "1")
    try:
        yield
    finally:
        for var, value in saved.items():
            if value is None:
                os.environ.pop(var, None)
            else:
                os.environ[var] = value
