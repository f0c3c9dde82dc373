"""Queries between two meshes: which triangles intersect (collide) and how far apart they are (distance)."""
from __future__ import annotations


from . import _core
from .bvh import BVH, _threads, _transform_arg
from .results import MeshDistance

__all__ = ["collide", "distance"]


def _pair(a: BVH, b: BVH) -> None:
    if not (isinstance(a, BVH) and isinstance(b, BVH)):
        raise TypeError("a and b must be boxwood.BVH objects")
    if type(a._impl) is not type(b._impl):  # the dtypes differ (comparing np.dtype objects: 0.3 us a call)
        raise ValueError(f"a and b must have the same dtype, got {a.dtype} and {b.dtype}")


# boxwood.collide is the core's own function (python/src/core.cpp, with the checks a wrapper here made): between
# meshes apart the whole call is a microsecond or less, and a Python wrapper was a third of it.
collide = _core.collide


def distance(a: BVH, b: BVH, transform=None, threads: int | None = None) -> MeshDistance:
    """The minimum distance between two meshes (b placed in a's frame by ``transform``, as in ``collide``),
    with the closest points (in a's frame) and the triangles they lie on: a :class:`MeshDistance`
    (distance 0 when they intersect). Branch and bound over node pairs (Larsen et al. 1999, as in PQP)."""
    _pair(a, b)
    d = _core.distance(a._impl, b._impl, _transform_arg(transform), _threads(threads))
    return MeshDistance(float(d["distance"]), d["point_a"], d["point_b"], int(d["prim_a"]), int(d["prim_b"]))
