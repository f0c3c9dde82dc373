"""Result types of the point and scene queries: one NumPy array per field, one entry per query."""
from __future__ import annotations

from typing import NamedTuple

import numpy as np

__all__ = ["ClosestPoints", "SceneHits", "SceneClosestPoints", "MeshDistance"]


class _Batch:
    """Fields of a batch of n queries as (n,) or (n, 3) arrays. ``len(r)`` is n; ``r[i]``, ``r[a:b]``,
    ``r[mask]`` select queries (NumPy indexing: an int gives the fields of one query, a slice is a view);
    ``r.to_dict()`` maps each field's name to its array."""

    _fields: tuple[str, ...] = ()
    __slots__ = ()

    # Each subclass assigns its fields by name in its own __init__: a loop of setattr over _fields took 0.85 us,
    # a third of a one-point query's call.

    def __len__(self) -> int:
        return len(getattr(self, self._fields[0]))

    def __getitem__(self, key):
        return type(self)(*(getattr(self, k)[key] for k in self._fields))

    def to_dict(self) -> dict[str, np.ndarray]:
        """{field name: array} for every field."""
        return {k: getattr(self, k) for k in self._fields}

    def __repr__(self) -> str:
        return f"{type(self).__name__}(n={len(self)}, found={int(np.sum(self.prim_id >= 0))})"  # type: ignore[attr-defined]


class ClosestPoints(_Batch):
    """Closest points of a mesh to n query points (``BVH.closest_point``).

    Attributes:
        distance: (n,) distance to the mesh in the BVH's dtype; ``inf`` when nothing lies within max_distance.
        prim_id: (n,) int32 index into ``faces`` of the closest triangle; ``-1`` when none.
        point: (n, 3) the closest points P = (1-u-v) V[f0] + u V[f1] + v V[f2]; NaN when none.
        u, v: (n,) barycentrics of ``point`` on triangle ``prim_id``; 0 when none.
    """

    _fields = ("distance", "prim_id", "point", "u", "v")
    __slots__ = _fields

    def __init__(self, distance, prim_id, point, u, v):
        self.distance, self.prim_id, self.point, self.u, self.v = distance, prim_id, point, u, v

    @property
    def found(self) -> np.ndarray:
        """(n,) bool mask of the queries that found a point."""
        return self.prim_id >= 0


class SceneHits(_Batch):
    """Closest hits of n rays in a :class:`boxwood.Scene`: ``t`` (inf on a miss), ``instance_id`` and
    ``prim_id`` (int32, -1 on a miss; prim_id indexes that instance's mesh's faces), ``u``, ``v``
    (barycentrics on that triangle)."""

    _fields = ("t", "instance_id", "prim_id", "u", "v")
    __slots__ = _fields

    def __init__(self, t, instance_id, prim_id, u, v):
        self.t, self.instance_id, self.prim_id, self.u, self.v = t, instance_id, prim_id, u, v

    @property
    def hit(self) -> np.ndarray:
        """(n,) bool mask of the rays that hit something."""
        return self.prim_id >= 0


class SceneClosestPoints(_Batch):
    """Closest points of a :class:`boxwood.Scene` to n points: world-space ``distance`` (inf when none)
    and ``point`` (NaN when none), ``instance_id`` and ``prim_id`` (-1 when none), and ``u``, ``v`` on
    the instance's triangle."""

    _fields = ("distance", "instance_id", "prim_id", "point", "u", "v")
    __slots__ = _fields

    def __init__(self, distance, instance_id, prim_id, point, u, v):
        self.distance, self.instance_id, self.prim_id, self.point = distance, instance_id, prim_id, point
        self.u, self.v = u, v

    @property
    def found(self) -> np.ndarray:
        """(n,) bool mask of the queries that found a point."""
        return self.prim_id >= 0


class MeshDistance(NamedTuple):
    """The minimum distance between two meshes (``boxwood.distance``): ``point_a`` on a's triangle
    ``prim_a`` and ``point_b`` on b's triangle ``prim_b``, both (3,) arrays in a's frame, ``distance`` =
    |point_a - point_b| (0 when the meshes intersect; inf, NaN points and -1 ids for an empty mesh)."""

    distance: float
    point_a: np.ndarray
    point_b: np.ndarray
    prim_a: int
    prim_b: int
