"""Hits: named fields, misses, indexing and slicing, to_dict, hit points and normals on request."""
from __future__ import annotations

import numpy as np
import pytest

import boxwood
from conftest import GENERATED, oracle, random_rays


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_points_and_normals_match_a_float64_oracle(dtype):
    V, F = GENERATED["soup"](1500)
    bvh = boxwood.BVH(V.astype(dtype), F)
    o, d = random_rays(V, 400, seed=3)
    h = bvh.intersect(o, d, want_point=True, want_normal=True)
    assert h.point.shape == (400, 3) and h.normal.shape == (400, 3) and h.point.dtype == dtype
    t_ref, prim_ref, margin = oracle(V, F, o, d)
    ok = (h.prim_id >= 0) & (prim_ref == h.prim_id)
    assert ok.sum() > 50
    p_ref = o[ok].astype(np.float64) + t_ref[ok, None] * d[ok].astype(np.float64)
    np.testing.assert_allclose(h.point[ok], p_ref, atol=1e-3 if dtype == np.float32 else 1e-9)
    V64 = V.astype(np.float64)
    tri = V64[F[h.prim_id[ok]]]
    n_ref = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    n_ref /= np.linalg.norm(n_ref, axis=1, keepdims=True)
    np.testing.assert_allclose(h.normal[ok], n_ref, atol=1e-4 if dtype == np.float32 else 1e-12)
    miss = h.prim_id < 0
    assert miss.any() and np.isnan(h.point[miss]).all() and np.isnan(h.normal[miss]).all()
    # Asking for more changes nothing else.
    plain = bvh.intersect(o, d)
    assert np.array_equal(plain.t, h.t) and np.array_equal(plain.prim_id, h.prim_id)
    assert plain.point is None and plain.normal is None


def test_fields_misses_indexing_and_to_dict():
    V, F = GENERATED["sphere"]()
    bvh = boxwood.BVH(V, F)
    o = np.float32([[0, 0, -5], [0, 5, -5], [0, 0, 5]])
    d = np.float32([[0, 0, 1], [0, 0, 1], [0, 0, -1]])
    h = bvh.intersect(o, d, want_point=True)
    assert len(h) == 3 and list(h.hit) == [True, False, True]
    assert h.t[1] == np.inf and h.prim_id[1] == -1 and h.u[1] == 0 and h.v[1] == 0
    one = h[0]
    assert isinstance(one, boxwood.Hit) and one.prim_id == h.prim_id[0] and one.t == pytest.approx(4, abs=0.01)
    assert one.point.shape == (3,) and one.normal is None
    assert h[-1].prim_id == h.prim_id[2] and h[np.int64(1)].prim_id == -1
    sub = h[1:]
    assert isinstance(sub, boxwood.Hits) and len(sub) == 2 and np.shares_memory(sub.t, h.t)
    assert np.array_equal(h[h.hit].prim_id, h.prim_id[[0, 2]])
    assert np.array_equal(h[[2, 0]].t, h.t[[2, 0]])
    assert set(h.to_dict()) == {"t", "prim_id", "u", "v", "point"}
    with_stats = bvh.intersect(o, d, stats=True)
    assert set(with_stats[:2].to_dict()) == {"t", "prim_id", "u", "v", "nodes_visited", "prims_tested"}
    with pytest.raises(IndexError):
        h[3]
    assert "hits=2" in repr(h)


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_out_reuses_the_callers_arrays(dtype):
    V, F = GENERATED["soup"](1500)
    bvh = boxwood.BVH(V.astype(dtype), F)
    o, d = random_rays(V, 500, seed=5)
    fresh = bvh.intersect(o, d, want_point=True)
    out = bvh.intersect(o[::-1].copy(), d[::-1].copy())  # other rays' results, to be overwritten
    arrays = (out.t, out.prim_id, out.u, out.v)
    got = bvh.intersect(o, d, want_point=True, out=out)
    assert got is out
    assert all(a is b for a, b in zip((got.t, got.prim_id, got.u, got.v), arrays))
    for k in ("t", "prim_id", "u", "v", "point"):
        np.testing.assert_array_equal(getattr(got, k), getattr(fresh, k), err_msg=k)
    assert (fresh.prim_id >= 0).sum() > 50
    # Asked for again, point is written in place too; stats come back as new arrays.
    point = got.point
    again = bvh.intersect(o, d, want_point=True, stats=True, out=out)
    assert again.point is point and again.nodes_visited is not None and again.nodes_visited.sum() > 0
    occ = np.zeros(len(o), np.bool_)
    assert bvh.occluded(o, d, out=occ) is occ
    np.testing.assert_array_equal(occ, fresh.prim_id >= 0)


def test_out_that_does_not_fit_names_the_field():
    V, F = GENERATED["soup"](300)
    bvh = boxwood.BVH(V, F)
    o, d = random_rays(V, 64, seed=1)
    good = bvh.intersect(o, d)
    before = good.t.copy()

    def broken(field, value):
        h = boxwood.Hits(good.t, good.prim_id, good.u, good.v)
        setattr(h, field, value)
        return h

    cases = {
        "out.t": broken("t", np.empty(64, np.float64)),  # wrong dtype
        "out.prim_id": broken("prim_id", np.empty(63, np.int32)),  # wrong length
        "out.u": broken("u", np.empty(128, np.float32)[::2]),  # not contiguous
        "out.v": broken("v", np.frombuffer(bytes(256), np.float32)),  # read-only
    }
    for field, out in cases.items():
        with pytest.raises(ValueError, match=field.replace(".", r"\.")):
            bvh.intersect(o, d, out=out)
    with pytest.raises(ValueError, match="out.point"):
        bvh.intersect(o, d, want_point=True, out=broken("point", np.empty((64, 2), np.float32)))
    with pytest.raises(TypeError, match="boxwood.Hits"):
        bvh.intersect(o, d, out={"t": good.t})
    with pytest.raises(ValueError, match="out"):
        bvh.occluded(o, d, out=np.empty(64, np.uint8))
    np.testing.assert_array_equal(good.t, before)  # nothing was written by the calls that failed


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_every_ray_order_gives_the_same_answers(dtype):
    # Sorted batches (ray_order="sorted"; "auto" on scattered rays over large trees) trace the rays in another
    # order and write each answer back to its ray's index: every field, counter and occlusion the same.
    V, F = GENERATED["soup"](3000)
    bvh = boxwood.BVH(V.astype(dtype), F)
    o, d = random_rays(V, 40000, seed=5, inside=True)
    ref = bvh.intersect(o, d, stats=True, want_point=True, want_normal=True, ray_order="input")
    assert (ref.prim_id >= 0).sum() > 1000
    for order in ("sorted", "auto"):
        h = bvh.intersect(o, d, stats=True, want_point=True, want_normal=True, ray_order=order)
        for field in ("t", "prim_id", "u", "v", "point", "normal", "nodes_visited", "prims_tested"):
            assert np.array_equal(getattr(h, field), getattr(ref, field), equal_nan=field in ("point", "normal")), (order, field)
        assert np.array_equal(bvh.occluded(o, d, ray_order=order), ref.prim_id >= 0), order
    t_ref, prim_ref, margin = oracle(V, F, o[:300], d[:300])
    sorted_hits = bvh.intersect(o[:300], d[:300], ray_order="sorted")
    clear = margin > 1e-4
    assert np.array_equal(sorted_hits.prim_id[clear], prim_ref[clear])


def test_ray_order_is_checked_and_a_sorted_batch_names_the_first_bad_ray():
    V, F = GENERATED["soup"](500)
    bvh = boxwood.BVH(V, F)
    o, d = random_rays(V, 5000, seed=6, inside=True)
    with pytest.raises(ValueError, match="ray_order must be 'auto', 'input' or 'sorted', got 'random'"):
        bvh.intersect(o, d, ray_order="random")
    with pytest.raises(ValueError, match="ray_order must be"):
        bvh.occluded(o, d, ray_order="")
    o = o.copy()
    o[3001, 1] = np.nan  # a NaN origin sorts to the first cell, ahead of lower indices
    o[2500, 0] = np.inf
    for order in ("sorted", "input"):
        with pytest.raises(ValueError, match="ray 2500: origin is not finite"):
            bvh.intersect(o, d, ray_order=order)
        with pytest.raises(ValueError, match="ray 2500: origin is not finite"):
            bvh.occluded(o, d, ray_order=order)
