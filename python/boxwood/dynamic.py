"""A dynamic AABB tree for broad phase: boxes inserted, moved and removed, overlapping pairs on demand."""
from __future__ import annotations

import numpy as np

from . import _core
from .bvh import _as_array, _rows3, _threads

__all__ = ["DynamicTree"]


def _handles(h, name: str = "handles") -> tuple[np.ndarray, bool]:
    arr = _as_array(h, name)
    single = arr.ndim == 0
    if arr.dtype.kind not in "iu":
        raise TypeError(f"{name} must be integers, got {arr.dtype}")
    arr = np.ascontiguousarray(np.atleast_1d(arr), dtype=np.int64)
    if arr.ndim != 1:
        raise ValueError(f"{name} must be an int or a 1-D array of ints")
    return arr, single


class DynamicTree:
    """A dynamic bounding volume tree over axis-aligned boxes (Bullet's btDbvt, Box2D's b2DynamicTree;
    insertion by the branch and bound of Bittner et al. 2015), in float64 (include/boxwood/dynamic_tree.hpp).

    Args:
        margin: added to every side of a box when it is (re)inserted (finite, >= 0, default 0.1, scene units),
            so a move that stays inside the fattened box only updates the leaf.

    Handles are ints, stable for a box's lifetime and reused after ``remove``. Every method takes one box
    (lo, hi as (3,)) or many ((m, 3) arrays) and then returns arrays. Queries may run from several threads.
    """

    def __init__(self, margin: float = 0.1):
        self._impl = _core.DynamicTree(float(margin))

    def insert(self, lo, hi):
        """Adds boxes [lo, hi]; returns the handle (one box) or an (m,) int64 array of handles.
        Raises ValueError naming the first box that is not finite or has lo > hi (nothing is added then)."""
        single = np.ndim(lo) == 1
        h = self._impl.insert(_rows3(lo, "lo"), _rows3(hi, "hi"))
        return int(h[0]) if single else h

    def remove(self, handles) -> None:
        """Removes boxes by handle (an int or an array). Raises ValueError naming the first unknown handle."""
        self._impl.remove(_handles(handles)[0])

    def move(self, handles, lo, hi):
        """Moves boxes to [lo, hi]. Returns, per box, whether it left its fattened box (and was reinserted):
        a bool for one handle, else an (m,) bool array."""
        h, single = _handles(handles)
        moved = self._impl.move(h, _rows3(lo, "lo"), _rows3(hi, "hi"))
        return bool(moved[0]) if single else moved

    def query(self, lo, hi) -> tuple[np.ndarray, np.ndarray]:
        """The boxes overlapping each closed box [lo, hi] (touching counts; the boxes as given, not the
        fattened ones): (offsets, handles), box i's at ``handles[offsets[i]:offsets[i+1]]``, ascending."""
        return self._impl.query(_rows3(lo, "lo"), _rows3(hi, "hi"))

    def pairs(self) -> np.ndarray:
        """Every pair of overlapping boxes, once each: a (K, 2) int64 array of handles (smaller first), sorted."""
        return self._impl.pairs()

    def box(self, handle: int) -> tuple[np.ndarray, np.ndarray]:
        """(lo, hi) of a box as given (not fattened)."""
        lo, hi = self._impl.box(int(handle))
        return np.array(lo), np.array(hi)

    def rebuild(self, threads: int | None = None) -> None:
        """Rebuilds every inner node with the binned SAH over the fattened boxes (handles are kept): after
        many changes, for faster queries."""
        self._impl.rebuild(_threads(threads))

    @property
    def height(self) -> int:
        """Height of the tree: 0 for one box, -1 when empty."""
        return self._impl.height()

    def __len__(self) -> int:
        return len(self._impl)
