"""Calls of a few rays or points: results of 4 KiB or less are copied into arrays NumPy allocates
(python/src/common.hpp, small_numpy), larger ones handed over without a copy; scalar tmin, tmax and radii reach
the core as Python floats (IntervalArg). Either way each call's arrays are its own: fresh, writable,
C-contiguous, of the documented dtype and shape, and equal to the same queries made in one large batch."""
from __future__ import annotations

import numpy as np
import pytest

import boxwood
from conftest import sphere


def _fresh(a: np.ndarray, dtype, shape) -> None:
    assert isinstance(a, np.ndarray)
    assert a.dtype == np.dtype(dtype) and a.shape == shape
    assert a.flags.c_contiguous and a.flags.writeable


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_small_and_large_results_agree_and_are_the_callers_own(dtype):
    V, F = sphere(3)
    bvh = boxwood.BVH(V.astype(dtype), F)
    rng = np.random.default_rng(5)
    points = rng.uniform(-1.5, 1.5, (1000, 3)).astype(dtype)
    whole = bvh.closest_point(points)  # (1000, 3) points: past 4 KiB in either dtype
    whole_sd = bvh.signed_distance(points)
    whole_in = bvh.contains(points)
    whole_ids, whole_d = bvh.nearest(points, 3)
    # Sizes on both sides of the 4 KiB boundary of each field: 1 and 300 points (a float32 (300, 3) point
    # array is 3,600 bytes), 400 (4,800 bytes) and 1000.
    for n in (0, 1, 300, 400, 1000):
        part = bvh.closest_point(points[:n])
        for name, want, shape, kind in (("distance", whole.distance, (n,), dtype), ("prim_id", whole.prim_id, (n,), np.int32),
                                        ("point", whole.point, (n, 3), dtype), ("u", whole.u, (n,), dtype),
                                        ("v", whole.v, (n,), dtype)):
            got = getattr(part, name)
            _fresh(got, kind, shape)
            np.testing.assert_array_equal(got, want[:n], err_msg=f"{name}, n={n}")
        sd = bvh.signed_distance(points[:n])
        _fresh(sd, dtype, (n,))
        np.testing.assert_array_equal(sd, whole_sd[:n])
        inside = bvh.contains(points[:n])
        _fresh(inside, np.bool_, (n,))
        np.testing.assert_array_equal(inside, whole_in[:n])
        ids, d = bvh.nearest(points[:n], 3)
        _fresh(ids, np.int32, (n, 3))
        np.testing.assert_array_equal(ids, whole_ids[:n])
        np.testing.assert_array_equal(d, whole_d[:n])
    # Rays: the core makes the result arrays when the caller gives none (every size, both dtypes, 0 rays too).
    o = (points * 2.0).astype(dtype)
    directions = (-o).astype(dtype)
    whole_hits, whole_occ = bvh.intersect(o, directions), bvh.occluded(o, directions)
    assert (whole_hits.prim_id >= 0).sum() > 900
    for n in (0, 1, 300, 1000):
        hits = bvh.intersect(o[:n], directions[:n])
        for name, kind in (("t", dtype), ("prim_id", np.int32), ("u", dtype), ("v", dtype)):
            _fresh(getattr(hits, name), kind, (n,))
            np.testing.assert_array_equal(getattr(hits, name), getattr(whole_hits, name)[:n], err_msg=f"{name}, n={n}")
        occ = bvh.occluded(o[:n], directions[:n])
        _fresh(occ, np.bool_, (n,))
        np.testing.assert_array_equal(occ, whole_occ[:n])
    h1, h2 = bvh.intersect(o[:2], directions[:2]), bvh.intersect(o[:2], directions[:2])
    assert not any(np.shares_memory(getattr(h1, k), getattr(h2, k)) for k in ("t", "prim_id", "u", "v"))
    assert not np.shares_memory(h1.t, h1.u) and not np.shares_memory(bvh.occluded(o[:2], directions[:2]), whole_occ)
    # Two calls never share memory: writing one result leaves the other as it was.
    a, b = bvh.closest_point(points[:2]), bvh.closest_point(points[:2])
    a.distance[:] = -7
    a.point[:] = -7
    np.testing.assert_array_equal(b.distance, whole.distance[:2])
    np.testing.assert_array_equal(b.point, whole.point[:2])
    assert not np.shares_memory(a.prim_id, b.prim_id)


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_default_intervals_equal_explicit_ones(dtype):
    V, F = sphere(3)
    bvh = boxwood.BVH(V.astype(dtype), F)
    rng = np.random.default_rng(6)
    for n in (1, 2, 1, 700, 2):
        o = rng.uniform(-2, 2, (n, 3)).astype(dtype)
        d = (-o + rng.normal(0, 0.3, (n, 3))).astype(dtype)
        lo, hi = np.zeros(n, dtype), np.full(n, np.inf, dtype)
        want = bvh.intersect(o, d, lo, hi)
        for got in (bvh.intersect(o, d), bvh.intersect(o, d, 0.0, np.inf), bvh.intersect(o, d, 0, float("inf"))):
            np.testing.assert_array_equal(got.t, want.t)
            np.testing.assert_array_equal(got.prim_id, want.prim_id)
        np.testing.assert_array_equal(bvh.occluded(o, d), bvh.occluded(o, d, lo, hi))
        # Python floats go to the core as they are; NumPy scalars, ints and 0-d arrays as broadcast arrays.
        np.testing.assert_array_equal(bvh.intersect(o, d, -0.0).t, want.t)
        for scalar in (np.float32(1.5), np.float64(1.5), np.array(1.5)):
            np.testing.assert_array_equal(bvh.intersect(o, d, 0, scalar).t, bvh.intersect(o, d, 0.0, 1.5).t)
        near = bvh.intersect(o, d, 0.0, 1.5)
        np.testing.assert_array_equal(near.t, bvh.intersect(o, d, lo, np.full(n, 1.5, dtype)).t)
        assert np.all(near.t[np.isfinite(near.t)] < 1.5)
    with pytest.raises(ValueError, match="tmax"):
        bvh.intersect(np.zeros((2, 3), dtype), np.ones((2, 3), dtype), 0.0, np.ones(3))
    with pytest.raises(ValueError, match="ray 0"):
        bvh.intersect(np.zeros((2, 3), dtype), np.ones((2, 3), dtype), float("nan"))
    # Radii likewise: a float, a NumPy scalar and an array give the same rows.
    centers = rng.uniform(-1.2, 1.2, (40, 3)).astype(dtype)
    want_offsets, want_ids = bvh.overlap_sphere(centers, np.full(40, 0.3))
    assert len(want_ids) > 0
    for radii in (0.3, np.float64(0.3), np.array(0.3)):
        offsets, ids = bvh.overlap_sphere(centers, radii)
        np.testing.assert_array_equal(offsets, want_offsets)
        np.testing.assert_array_equal(ids, want_ids)


class _DLPackOnly:
    """An array that offers DLPack and no buffer (as some tensor types do)."""

    def __init__(self, a: np.ndarray):
        self._a = a

    def __dlpack__(self, **kwargs):
        return self._a.__dlpack__(**kwargs)

    def __dlpack_device__(self):
        return self._a.__dlpack_device__()


def test_the_core_reads_buffers_and_dlpack_alike_and_refuses_what_it_cannot_read():
    V, F = sphere(2)
    bvh = boxwood.BVH(V.astype(np.float32), F)
    rng = np.random.default_rng(7)
    o = rng.uniform(-2, 2, (50, 3)).astype(np.float32)
    d = (-o).astype(np.float32)
    lo, hi = np.zeros(50, np.float32), np.full(50, np.inf, np.float32)

    def trace(*rays):
        t, u, v, prim = np.empty(50, np.float32), np.empty(50, np.float32), np.empty(50, np.float32), np.empty(50, np.int32)
        bvh._impl.intersect(*rays, t, prim, u, v, 1, None, None, None, "input")
        return t, prim

    want = trace(o, d, lo, hi)
    assert np.all(want[1] >= 0)  # every ray aims at the sphere's centre
    # Strided and Fortran-ordered views through the buffer protocol, DLPack-only objects through nb::ndarray.
    wide = np.zeros((50, 7), np.float32)
    wide[:, 2:5] = o
    # NumPy arrays are read from their own fields: reversed rows and columns (negative strides), a subclass, a
    # read-only view, the same bytes as a memoryview (the buffer protocol's reader) all give the same hits.
    class Sub(np.ndarray):
        pass

    reversed_rows = o[::-1].copy()[::-1]
    reversed_cols = d[:, ::-1].copy()[:, ::-1]
    read_only = o.copy()
    read_only.flags.writeable = False
    assert reversed_rows.strides[0] < 0 and reversed_cols.strides[1] < 0
    for rays in ((wide[:, 2:5], d, lo, hi), (np.asfortranarray(o), d, lo, hi), (_DLPackOnly(o), _DLPackOnly(d), lo, hi),
                 (o.astype(np.float64), d, lo.astype(np.float64), hi), (reversed_rows, reversed_cols, lo[::-1].copy()[::-1], hi),
                 (o.view(Sub), d.view(Sub), lo, hi), (read_only, d, lo, hi), (memoryview(o), memoryview(d), lo, hi)):
        got = trace(*rays)
        np.testing.assert_array_equal(got[0], want[0])
        np.testing.assert_array_equal(got[1], want[1])
    # Rows of 3 in a wider float array, taken every other row and backwards.
    back = np.zeros((100, 3), np.float32)
    back[::2] = o[::-1]
    got = trace(back[-2::-2], d, lo, hi)
    np.testing.assert_array_equal(got[1], want[1])
    # A byte-swapped view is refused (neither reader takes it), never misread.
    with pytest.raises(TypeError):
        trace(o.astype(">f4"), d, lo, hi)
    # Outputs must be writable arrays of the tree's dtype, 1-D and contiguous.
    t, u, v, prim = np.empty(50, np.float32), np.empty(50, np.float32), np.empty(50, np.float32), np.empty(50, np.int32)
    for bad_t in (np.empty(50, np.float64), np.empty(100, np.float32)[::2], np.empty((50, 1), np.float32)):
        with pytest.raises(TypeError):
            bvh._impl.intersect(o, d, lo, hi, bad_t, prim, u, v, 1, None, None, None, "input")
    t.flags.writeable = False
    with pytest.raises(TypeError):
        bvh._impl.intersect(o, d, lo, hi, t, prim, u, v, 1, None, None, None, "input")
