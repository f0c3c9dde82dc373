"""Ray queries over Dask arrays, the BVH shipped once per worker.

    import boxwood.dask
    hits = boxwood.dask.intersect(bvh, origins, directions)   # dask arrays in, a dict of dask arrays out
    hits["t"].compute()

With a ``dask.distributed`` client (passed, or the default one), the BVH's bytes are scattered to every worker
once (``client.scatter(..., broadcast=True)``) and each worker process turns them into a BVH on first use and
keeps it (keyed by the bytes' hash), so a thousand blocks cost one transfer and one load per worker. Without
one (the threaded or synchronous scheduler) the BVH object itself is shared by the tasks.

Rays may be chunked along the ray axis as you like; the coordinate axis is made one chunk. Results are lazy
dask arrays with the rays' chunks: ``t``, ``u``, ``v`` in the BVH's dtype, ``prim_id`` int32 (-1 on a miss).
"""
from __future__ import annotations

import hashlib
import threading

import numpy as np

from .bvh import BVH

__all__ = ["intersect", "occluded"]

_cache: dict[str, BVH] = {}  # per worker process: token -> BVH
_cache_lock = threading.Lock()
loads = 0  # how many BVHs this process has deserialized (tests read it through client.run)


def _resolve(shipped) -> BVH:
    if isinstance(shipped, BVH):
        return shipped
    token, data = shipped
    global loads
    with _cache_lock:
        bvh = _cache.get(token)
        if bvh is None:
            if len(_cache) >= 8:  # a few trees at most; the oldest goes
                _cache.pop(next(iter(_cache)))
            bvh = _cache[token] = BVH.from_bytes(data)
            loads += 1
    return bvh


def _ship(bvh: BVH, client):
    """What the tasks receive: a future of (token, bytes) on every worker, or the BVH itself."""
    if client is None:
        try:
            from distributed import default_client

            client = default_client()
        except (ImportError, ValueError):
            return bvh
    data = bvh.to_bytes()
    token = hashlib.blake2b(data, digest_size=16).hexdigest()
    return client.scatter((token, data), broadcast=True, hash=False)


def _rays(origins, directions):
    import dask.array as da

    if directions is None:
        rays = da.asarray(origins)
        if rays.ndim != 2 or rays.shape[1] != 6:
            raise ValueError(f"rays must have shape (n, 6), got {rays.shape}")
        return rays.rechunk({1: 6})
    o, d = da.asarray(origins), da.asarray(directions)
    if o.ndim != 2 or o.shape[1] != 3 or d.shape != o.shape:
        raise ValueError(f"origins and directions must both have shape (n, 3), got {o.shape} and {d.shape}")
    o = o.rechunk({1: 3})
    return da.concatenate([o, d.rechunk({0: o.chunks[0], 1: 3})], axis=1).rechunk({1: 6})


def _intersect_block(rays, shipped, tmin, tmax, threads):
    bvh = _resolve(shipped)
    h = bvh.intersect(rays[:, :3], rays[:, 3:], tmin=tmin, tmax=tmax, threads=threads)
    return np.stack([h.t.astype(np.float64), h.prim_id, h.u, h.v], axis=1)


def _occluded_block(rays, shipped, tmin, tmax, threads):
    return _resolve(shipped).occluded(rays[:, :3], rays[:, 3:], tmin=tmin, tmax=tmax, threads=threads)


def intersect(bvh: BVH, origins, directions=None, *, tmin: float = 0.0, tmax: float = np.inf,
              threads: int | None = None, client=None) -> dict:
    """Closest hits of dask (or NumPy) arrays of rays: (n, 3) origins and directions, or one (n, 6) array.

    Returns ``{"t", "prim_id", "u", "v"}`` as lazy (n,) dask arrays. ``tmin``/``tmax`` are scalars;
    ``threads`` caps each block's query (per worker); ``client`` defaults to the current distributed client.
    """
    rays = _rays(origins, directions)
    shipped = _ship(bvh, client)
    packed = rays.map_blocks(_intersect_block, shipped, tmin, tmax, threads, dtype=np.float64, chunks=(rays.chunks[0], (4,)))
    ft = bvh.dtype
    return {"t": packed[:, 0].astype(ft), "prim_id": packed[:, 1].astype(np.int32), "u": packed[:, 2].astype(ft),
            "v": packed[:, 3].astype(ft)}


def occluded(bvh: BVH, origins, directions=None, *, tmin: float = 0.0, tmax: float = np.inf,
             threads: int | None = None, client=None):
    """Whether anything lies on each ray within (tmin, tmax): a lazy (n,) bool dask array."""
    rays = _rays(origins, directions)
    shipped = _ship(bvh, client)
    return rays.map_blocks(_occluded_block, shipped, tmin, tmax, threads, dtype=bool, drop_axis=1)
