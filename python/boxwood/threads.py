"""boxwood's thread pool: its size, and a context manager that sets it for a block.

Every build and batch query runs on one pool of threads created once (not per call). Its size is the most
threads any call uses; ``threads=k`` on a call caps that call at k of them.
"""
from __future__ import annotations

import contextlib
import threading
from collections.abc import Iterator

from . import _core

__all__ = ["get_num_threads", "set_num_threads", "threads"]

_lock = threading.Lock()


def get_num_threads() -> int:
    """Threads in boxwood's pool (by default one per hardware thread): the most that any call uses."""
    return int(_core.get_num_threads())


def set_num_threads(n: int | None) -> None:
    """Resizes boxwood's pool to ``n`` threads (``None`` or 0: one per hardware thread), for the whole process.

    Safe while queries run on other Python threads: they finish on the pool they started on, which is
    released when the last of them returns; calls made after this one use the new pool.
    """
    if n is not None and (isinstance(n, bool) or not isinstance(n, int) or n < 0):
        raise ValueError(f"set_num_threads: n must be None, 0 or a positive int, got {n!r}")
    with _lock:
        _core.set_num_threads(n)


@contextlib.contextmanager
def threads(n: int | None) -> Iterator[None]:
    """``with boxwood.threads(n):`` runs the block with a pool of n threads and then restores the previous size.

    Like threadpoolctl's limits, this is process-wide: calls from other Python threads during the block use
    the same pool. To cap one call, pass ``threads=k`` to it instead.
    """
    before = get_num_threads()
    set_num_threads(n)
    try:
        yield
    finally:
        set_num_threads(before)
