"""Keep pybullet's C-level chatter ("pybullet build time: ...") off the terminal.

pybullet prints its build time with C stdio when it is imported; on stdout that would
corrupt ``bt-search run --json``, on stderr it would clutter every one-line error.
``quiet()`` points the given file descriptors at /dev/null for the duration and drops
what C buffered meanwhile.
"""

from __future__ import annotations

import ctypes
import os
import sys
from collections.abc import Iterator
from contextlib import contextmanager


@contextmanager
def quiet(fds: tuple[int, ...] = (1, 2)) -> Iterator[None]:
    sys.stdout.flush()
    sys.stderr.flush()
    saved = [os.dup(fd) for fd in fds]
    devnull = os.open(os.devnull, os.O_WRONLY)
    try:
        for fd in fds:
            os.dup2(devnull, fd)
        yield
        ctypes.CDLL(None).fflush(None)
    finally:
        for fd, s in zip(fds, saved, strict=True):
            os.dup2(s, fd)
            os.close(s)
        os.close(devnull)
