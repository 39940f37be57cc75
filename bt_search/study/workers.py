"""The environment of worker processes (bench episodes, parallel heap generation).

Each worker is one process on one core: numpy's BLAS must not start a thread pool of its
own in every worker, or two workers on two cores run four threads and slow each other.
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Iterator

ONE_THREAD = {v: "1" for v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")}
"""Environment variables that hold a BLAS library to one thread."""


@contextlib.contextmanager
def one_thread_env() -> Iterator[None]:
    """Set :data:`ONE_THREAD` (where not set already) for processes started inside."""
    saved = {k: os.environ.get(k) for k in ONE_THREAD}
    os.environ.update({k: os.environ.get(k) or v for k, v in ONE_THREAD.items()})
    try:
        yield
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v
