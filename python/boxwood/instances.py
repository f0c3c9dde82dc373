"""Two-level scenes: instances of BVHs placed by affine transforms under a top-level BVH."""
from __future__ import annotations

import numpy as np

from . import _core
from .bvh import BVH, _interval, _placement, _rows3, _threads
from .results import SceneClosestPoints, SceneHits

__all__ = ["Scene"]

_IMPLS = {"float32": _core.SceneF32, "float64": _core.SceneF64}
ALL = 0xFFFFFFFF


def _mask(mask) -> int:
    m = int(mask)
    if not 0 <= m <= ALL:
        raise ValueError(f"mask must be a 32-bit unsigned integer, got {mask!r}")
    return m


class Scene:
    """Instances of :class:`BVH` meshes (the bottom level), each placed by an affine transform, under a
    top-level BVH over their world boxes (include/boxwood/scene.hpp).

    An instance shares its BVH's tree, it does not copy it: a thousand instances of one mesh cost one tree.
    Moving an instance changes only its transform and, at ``commit()``, the top level. The scene's dtype
    is that of the first BVH added (or ``dtype``); all BVHs must share it.

    Changes (``add``, ``set_transform``, ``remove``) take effect at ``commit()``; querying before it
    raises RuntimeError. ``set_mask`` needs no commit. Queries may run from several threads at once.
    An instance keeps the geometry its BVH had when it was added: after ``bvh.refit``, add it again.
    """

    def __init__(self, dtype=None):
        self._impl = None if dtype is None else _IMPLS[np.dtype(dtype).name]()
        self._dtype = None if dtype is None else np.dtype(dtype)

    def add(self, bvh: BVH, transform=None, mask: int = ALL) -> int:
        """Adds an instance of ``bvh`` placed by ``transform`` (None: identity; or a (3, 4) [M | t] or
        (4, 4) affine matrix mapping the mesh's coordinates to the world's; M invertible) and returns its id
        (stable; a removed id is not reused). ``mask``: 32 bits; a query sees instances whose mask shares a
        bit with the query's."""
        if not isinstance(bvh, BVH):
            raise TypeError(f"Scene.add takes a boxwood.BVH, got {type(bvh).__name__}")
        if self._impl is None:
            self._dtype = bvh.dtype
            self._impl = _IMPLS[bvh.dtype.name]()
        if bvh.dtype != self._dtype:
            raise ValueError(f"this scene holds {self._dtype} BVHs; got a {bvh.dtype} one")
        return self._impl.add(bvh._impl, _placement(transform), _mask(mask))

    def set_transform(self, instance_id: int, transform) -> None:
        """Moves an instance (takes effect at the next ``commit()``)."""
        self._live().set_transform(int(instance_id), _placement(transform))

    def set_mask(self, instance_id: int, mask: int) -> None:
        """Changes an instance's mask (at once: no commit needed)."""
        self._live().set_mask(int(instance_id), _mask(mask))

    def remove(self, instance_id: int) -> None:
        """Removes an instance (takes effect at the next ``commit()``)."""
        self._live().remove(int(instance_id))

    def commit(self, threads: int | None = None) -> None:
        """Rebuilds the top level over the live instances' world boxes."""
        if self._impl is None:
            self._impl = _IMPLS["float32"]()
            self._dtype = np.dtype(np.float32)
        self._impl.commit(_threads(threads))

    @property
    def dtype(self) -> np.dtype | None:
        """The scene's scalar type (that of its BVHs), or None before the first add."""
        return self._dtype

    def __len__(self) -> int:
        """Instances ever added (removed ones included: ids are not reused)."""
        return 0 if self._impl is None else len(self._impl)

    def _live(self):
        if self._impl is None:
            raise RuntimeError("the scene is empty: add instances and commit() first")
        return self._impl

    def _rays(self, origins, directions, tmin, tmax):
        o = _rows3(origins, "origins")
        d = _rows3(directions, "directions")
        if len(o) != len(d):
            raise ValueError(f"origins ({len(o)}) and directions ({len(d)}) differ in length")
        return o, d, _interval(tmin, len(o), "tmin"), _interval(tmax, len(o), "tmax")

    def intersect(self, origins, directions, tmin=0.0, tmax=np.inf, mask: int = ALL,
                  threads: int | None = None, ray_order: str = "auto") -> SceneHits:
        """Closest hit of each world-space ray (arguments, ``ray_order`` too, as for ``BVH.intersect``; the
        automatic choice weighs the top-level tree and each distinct mesh) over the instances whose mask
        shares a bit with ``mask``: a :class:`SceneHits` (t, instance_id, prim_id, u, v)."""
        o, d, lo, hi = self._rays(origins, directions, tmin, tmax)
        return SceneHits(*self._live().intersect(o, d, lo, hi, _mask(mask), _threads(threads), ray_order))

    def occluded(self, origins, directions, tmin=0.0, tmax=np.inf, mask: int = ALL,
                 threads: int | None = None, ray_order: str = "auto") -> np.ndarray:
        """Whether anything lies on each ray within (tmin, tmax): an (n,) bool array (``ray_order`` as for
        ``intersect``)."""
        o, d, lo, hi = self._rays(origins, directions, tmin, tmax)
        return self._live().occluded(o, d, lo, hi, _mask(mask), _threads(threads), ray_order)

    def closest_point(self, points, max_distance: float = np.inf, mask: int = ALL,
                      threads: int | None = None) -> SceneClosestPoints:
        """The world-space closest point of the scene to each point within ``max_distance``: a
        :class:`SceneClosestPoints`. Instances within reach must be placed by similarities (rotation,
        reflection, uniform scale, translation); a sheared or non-uniformly scaled one raises ValueError."""
        return SceneClosestPoints(*self._live().closest_point(_rows3(points, "points"), float(max_distance),
                                                              _mask(mask), _threads(threads)))

    def overlap_box(self, lo, hi, mask: int = ALL, threads: int | None = None):
        """The (instance, triangle) pairs whose world-space triangle meets each closed box: (offsets,
        instance_ids, prim_ids), box i's pairs at ``offsets[i]:offsets[i+1]``, sorted by instance then
        triangle. lo, hi: (m, 3) or (3,)."""
        return self._live().overlap_box(_rows3(lo, "lo"), _rows3(hi, "hi"), _mask(mask), _threads(threads))

    def overlap_sphere(self, centers, radii, mask: int = ALL, threads: int | None = None):
        """As ``overlap_box`` for closed balls (centers (m, 3) or (3,), radii scalar or (m,))."""
        c = _rows3(centers, "centers")
        return self._live().overlap_sphere(c, _interval(radii, len(c), "radii"), _mask(mask), _threads(threads))
