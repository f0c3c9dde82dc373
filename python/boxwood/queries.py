"""Queries between two meshes: which triangles intersect (collide) and how far apart they are (distance)."""
from __future__ import annotations

import numpy as np

from . import _core
from .bvh import _FLOAT64, BVH, _threads, _transform_arg
from .results import MeshDistance

__all__ = ["collide", "distance"]


def _pair(a: BVH, b: BVH) -> None:
    if not (isinstance(a, BVH) and isinstance(b, BVH)):
        raise TypeError("a and b must be boxwood.BVH objects")
    if type(a._impl) is not type(b._impl):  # the dtypes differ (comparing np.dtype objects: 0.3 us a call)
        raise ValueError(f"a and b must have the same dtype, got {a.dtype} and {b.dtype}")


def collide(a: BVH, b: BVH, transform=None, first_only: bool = False, threads: int | None = None) -> np.ndarray:
    """The pairs of intersecting triangles of two meshes (touching counts), as a (K, 2) int32 array of
    (triangle of a, triangle of b), sorted.

    Args:
        a, b: BVHs of the same dtype.
        transform: None, or a (3, 4) [M | t] or (4, 4) affine matrix placing b in a's frame (p_a = M p_b + t;
            any invertible M). Under it b's node boxes are tested as oriented boxes (Gottschalk et al. 1996).
        first_only: stop at the first pair found (at most one row; which one may vary with the threads).
        threads: 1 for the calling thread only; otherwise boxwood's pool.

    ``collide(a, a)`` (the same object, no transform) is self-collision: pairs (i, j), i < j, of a's
    triangles that intersect, skipping triangles that share a vertex index in a's faces.

    Raises:
        ValueError: a singular or non-finite transform, or BVHs of different dtypes.
    """
    # The checks of _pair, _transform_arg and _threads written out: on meshes apart the whole call takes about
    # a microsecond, and each helper's call cost a tenth of it.
    if not (isinstance(a, BVH) and isinstance(b, BVH)):
        raise TypeError("a and b must be boxwood.BVH objects")
    ia, ib = a._impl, b._impl
    if type(ia) is not type(ib):
        raise ValueError(f"a and b must have the same dtype, got {a.dtype} and {b.dtype}")
    self_test = a is b and transform is None
    if transform is not None and not (type(transform) is np.ndarray and transform.dtype is _FLOAT64
                                      and transform.ndim == 2):
        transform = _transform_arg(transform)
    if threads is not None and type(threads) is not int:
        threads = _threads(threads)
    return _core.collide(ia, ib, transform, bool(first_only), self_test,
                         a._faces if self_test else None, threads)


def distance(a: BVH, b: BVH, transform=None, threads: int | None = None) -> MeshDistance:
    """The minimum distance between two meshes (b placed in a's frame by ``transform``, as in ``collide``),
    with the closest points (in a's frame) and the triangles they lie on: a :class:`MeshDistance`
    (distance 0 when they intersect). Branch and bound over node pairs (Larsen et al. 1999, as in PQP)."""
    _pair(a, b)
    d = _core.distance(a._impl, b._impl, _transform_arg(transform), _threads(threads))
    return MeshDistance(float(d["distance"]), d["point_a"], d["point_b"], int(d["prim_a"]), int(d["prim_b"]))
