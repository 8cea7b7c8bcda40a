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


def worker_env() -> dict[str, str]:
    """The environment variables of a worker that is one of many, for workers that are not children of
    this process (Ray tasks: runtime_env env_vars, set before the worker imports anything): one
    BLAS/OpenMP thread unless this process asks for another number, as single_threaded_workers gives,
    the same CPU kernels as this process (cpu_kernels.py), and no display or audio device (headless episodes)."""
    env = {var: os.environ.get(var) or "1" for var in _THREAD_VARS}
    from parkpilot.cpu_kernels import VARIABLES
    env.update({var: os.environ[var] for var in VARIABLES if os.environ.get(var)})   # before numpy loads
    for var, value in (("SDL_VIDEODRIVER", "dummy"), ("SDL_AUDIODRIVER", "dummy"),
                       ("PYGAME_HIDE_SUPPORT_PROMPT", "1")):
        env[var] = os.environ.get(var) or value
    return env
