"""boxwood's process-wide resources: the thread pool (its size, and a context manager that sets it for a
block) and the cache of build scratch memory.

Every build and batch query runs on one pool of threads created once (not per call). Its size is the most
threads any call uses; ``threads=k`` on a call caps that call at k of them.

Builds take their scratch arrays (Morton codes, sort buffers, the builder's node scratch: about 70 MB for a
million triangles) from a cache of blocks freed by earlier builds, so a mesh rebuilt every frame does not
pay the kernel for zeroing fresh pages each time. The cache holds at most ``scratch_cache_limit()`` bytes
(256 MB by default); ``set_scratch_cache_limit(0)`` frees it and keeps nothing.
"""
from __future__ import annotations

import contextlib
import threading
from collections.abc import Iterator

from . import _core

__all__ = ["get_num_threads", "set_num_threads", "threads", "scratch_cache_limit", "scratch_cache_bytes",
           "set_scratch_cache_limit"]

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


def scratch_cache_limit() -> int:
    """The most bytes of freed build scratch the process keeps for later builds (default 256 MB)."""
    return int(_core.scratch_cache_limit())


def scratch_cache_bytes() -> int:
    """Bytes of freed build scratch the cache holds now."""
    return int(_core.scratch_cache_bytes())


def set_scratch_cache_limit(nbytes: int) -> None:
    """Keeps at most ``nbytes`` of freed build scratch for later builds, freeing the oldest blocks past it;
    0 frees the cache and turns it off. Process-wide and thread-safe."""
    if isinstance(nbytes, bool) or not isinstance(nbytes, int) or nbytes < 0:
        raise ValueError(f"set_scratch_cache_limit: nbytes must be an int >= 0, got {nbytes!r}")
    _core.set_scratch_cache_limit(nbytes)
