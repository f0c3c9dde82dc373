"""Point, region, ray-all and two-mesh queries of boxwood.BVH against NumPy brute force (tests/python/brute.py)."""
from __future__ import annotations

import pickle

import numpy as np
import pytest
import trimesh

import boxwood
from brute import (clip_survives, colliding_pairs, mesh_distance, point_triangle_distance, ray_all_hits, rigid,
                   triangle_box_overlap, tris, winding_number)


def icosphere():
    m = trimesh.creation.icosphere(subdivisions=2)
    return np.asarray(m.vertices), np.asarray(m.faces)


def box():
    m = trimesh.creation.box(extents=(1.0, 2.0, 0.5))
    return np.asarray(m.vertices), np.asarray(m.faces)


def soup(n=300, seed=3):
    rng = np.random.default_rng(seed)
    c = rng.uniform(-1, 1, (n, 1, 3))
    return (c + rng.normal(0, 0.15, (n, 3, 3))).reshape(-1, 3), np.arange(3 * n).reshape(-1, 3)


MESHES = {"icosphere": icosphere, "box": box, "soup": soup}
DTYPES = [np.float32, np.float64]


def tol(dtype):
    return 2e-5 if dtype == np.float32 else 1e-10


@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.parametrize("mesh", MESHES)
def test_closest_point_and_nearest_match_brute_force(mesh, dtype):
    V, F = MESHES[mesh]()
    bvh = boxwood.BVH(V.astype(dtype), F)
    rng = np.random.default_rng(1)
    P = np.vstack([rng.uniform(-2, 2, (200, 3)), V[:5], [[30.0, -40, 50]]])  # vertices: on the surface
    A, B, C = tris(V.astype(dtype), F)
    D = point_triangle_distance(P, A, B, C)
    r = bvh.closest_point(P)
    assert r.distance.dtype == dtype and r.prim_id.dtype == np.int32 and r.point.shape == (len(P), 3)
    assert np.allclose(r.distance, D.min(1), atol=tol(dtype) * 10, rtol=tol(dtype))
    assert np.allclose(D[np.arange(len(P)), r.prim_id], D.min(1), atol=tol(dtype) * 10, rtol=tol(dtype))
    assert np.allclose(np.linalg.norm(r.point - P, axis=1), r.distance, atol=tol(dtype) * 10, rtol=tol(dtype))
    bary = (1 - r.u - r.v)[:, None] * A[r.prim_id] + r.u[:, None] * B[r.prim_id] + r.v[:, None] * C[r.prim_id]
    assert np.allclose(bary, r.point, atol=tol(dtype) * 10)
    assert np.all(r.distance[len(P) - 6:-1] <= tol(dtype))
    near = bvh.closest_point(P, max_distance=0.1)
    miss = D.min(1) > 0.1 + 1e-4
    assert np.all(near.prim_id[miss] == -1) and np.all(np.isinf(near.distance[miss]))
    assert np.all(np.isnan(near.point[miss])) and np.all(near.found == ~np.isinf(near.distance))
    ids, dist = bvh.nearest(P, 4)
    assert ids.shape == dist.shape == (len(P), 4) and dist.dtype == dtype
    want = np.sort(D, 1)[:, :4]
    assert np.allclose(dist, want, atol=tol(dtype) * 10, rtol=tol(dtype))
    assert np.allclose(np.take_along_axis(D, ids.astype(np.int64), 1), dist, atol=tol(dtype) * 10, rtol=tol(dtype))
    few_ids, few = bvh.nearest(P[:3], len(F) + 2)
    assert np.all(few_ids[:, -2:] == -1) and np.all(np.isinf(few[:, -2:]))


@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.parametrize("sign", ["winding", "pseudonormal", "parity"])
@pytest.mark.parametrize("mesh", ["icosphere", "box"])
def test_signed_distance_and_contains_match_the_winding_number(mesh, sign, dtype):
    V, F = MESHES[mesh]()
    bvh = boxwood.BVH(V.astype(dtype), F)
    rng = np.random.default_rng(2)
    P = rng.uniform(-1.3, 1.3, (400, 3))
    A, B, C = tris(V, F)
    d = point_triangle_distance(P, A, B, C).min(1)
    P, d = P[d > 1e-3], d[d > 1e-3]  # away from the surface, where every method agrees
    inside = winding_number(P, A, B, C) > 0.5
    sd = bvh.signed_distance(P, sign=sign)
    assert sd.dtype == dtype
    assert np.allclose(sd, np.where(inside, -d, d), atol=1e-5, rtol=1e-5)
    assert np.array_equal(bvh.contains(P, sign=sign), inside)
    surface = bvh.signed_distance(V[:4], sign=sign)
    assert np.all(np.abs(surface) <= tol(dtype))


def test_signed_distance_options_and_errors():
    V, F = icosphere()
    bvh = boxwood.BVH(V, F)
    P = np.array([[0.0, 0, 0], [2, 0, 0]])
    assert np.array_equal(np.sign(bvh.signed_distance(P, beta=np.inf)), [-1, 1])
    assert np.array_equal(bvh.contains(P, sign="parity", parity_rays=7), [True, False])
    with pytest.raises(ValueError, match="unknown sign 'magic'"):
        bvh.signed_distance(P, sign="magic")
    with pytest.raises(ValueError, match="parity_rays must be odd"):
        bvh.contains(P, sign="parity", parity_rays=2)
    with pytest.raises(ValueError, match="beta must be > 0"):
        bvh.signed_distance(P, beta=0)
    with pytest.raises(ValueError, match=r"points\[1\] is not finite"):
        bvh.signed_distance([[0.0, 0, 0], [np.nan, 0, 0]])
    with pytest.raises(ValueError, match="shape"):
        bvh.closest_point(np.zeros((4, 2)))
    with pytest.raises(ValueError, match="max_distance"):
        bvh.closest_point(P, max_distance=-1)
    with pytest.raises(ValueError, match="k must be"):
        bvh.nearest(P, 0)


def test_faces_survive_save_load_and_pickle(tmp_path):
    V, F = icosphere()
    bvh = boxwood.BVH(V, F)
    P = np.random.default_rng(5).uniform(-1.2, 1.2, (100, 3))
    want = bvh.signed_distance(P, sign="pseudonormal")
    bvh.save(tmp_path / "s.bvh")
    for other in (boxwood.load(tmp_path / "s.bvh"), pickle.loads(pickle.dumps(bvh)),
                  boxwood.BVH.from_bytes(bvh.to_bytes())):
        assert np.array_equal(other.signed_distance(P, sign="pseudonormal"), want)
        assert other.stats()["builder"] == "binned_sah"
    moved = V * 1.5
    loaded = boxwood.load(tmp_path / "s.bvh")
    loaded.refit(moved)
    assert np.allclose(loaded.closest_point([[3.0, 0, 0]]).distance, 1.5, atol=0.02)


@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.parametrize("mesh", MESHES)
def test_overlap_box_and_sphere_match_brute_force(mesh, dtype):
    V, F = MESHES[mesh]()
    bvh = boxwood.BVH(V.astype(dtype), F)
    A, B, C = tris(V.astype(dtype), F)
    rng = np.random.default_rng(4)
    c = rng.uniform(-1.2, 1.2, (40, 3))
    h = rng.uniform(0.01, 0.6, (40, 3))
    lo, hi = c - h, c + h
    offsets, ids = bvh.overlap_box(lo, hi)
    assert offsets.dtype == np.int64 and ids.dtype == np.int32 and len(offsets) == 41
    for i in range(40):
        want = np.flatnonzero(triangle_box_overlap(lo[i].astype(dtype).astype(np.float64),
                                                   hi[i].astype(dtype).astype(np.float64), A, B, C))
        assert np.array_equal(ids[offsets[i]:offsets[i + 1]], want), i
    one_off, one = bvh.overlap_box(lo[0], hi[0])
    assert np.array_equal(one, ids[:offsets[1]]) and len(one_off) == 2
    r = rng.uniform(0.0, 0.5, 40)
    offsets, ids = bvh.overlap_sphere(c, r)
    D = point_triangle_distance(c, A, B, C)
    for i in range(40):
        want = np.flatnonzero(D[i] <= r[i])
        got = ids[offsets[i]:offsets[i + 1]]
        border = np.abs(D[i] - r[i]) < 1e-5
        assert set(got) ^ set(want) <= set(np.flatnonzero(border)), i
    _, all_ids = bvh.overlap_sphere([0.0, 0, 0], 100.0)
    assert np.array_equal(all_ids, np.arange(len(F)))
    with pytest.raises(ValueError, match=r"boxes\[1\]"):
        bvh.overlap_box([[0, 0, 0], [1, 1, 1]], [[1, 1, 1], [0, 2, 2]])
    with pytest.raises(ValueError, match=r"spheres\[0\]"):
        bvh.overlap_sphere([0.0, 0, 0], -1.0)


@pytest.mark.parametrize("dtype", DTYPES)
def test_frustum_matches_clipping(dtype):
    V, F = soup(200)
    bvh = boxwood.BVH(V.astype(dtype), F)
    T = V.astype(dtype).astype(np.float64)[F]
    # A perspective camera at (0, 0, 3) looking down -z (OpenGL conventions), 60 degrees, near 1, far 4.
    f, n_, fa = 1 / np.tan(np.radians(30)), 1.0, 4.0
    proj = np.array([[f, 0, 0, 0], [0, f, 0, 0], [0, 0, (fa + n_) / (n_ - fa), 2 * fa * n_ / (n_ - fa)], [0, 0, -1, 0]])
    view = np.eye(4)
    view[2, 3] = -3
    M = proj @ view
    got = bvh.frustum(view_projection=M)
    planes = np.array([M[3] + M[0], M[3] - M[0], M[3] + M[1], M[3] - M[1], M[3] + M[2], M[3] - M[2]])
    want = [i for i in range(len(F)) if clip_survives(T[i], planes)]
    assert got.dtype == np.int32 and 0 < len(want) < len(F)
    assert np.array_equal(got, want)
    assert np.array_equal(bvh.frustum(planes=planes), want)
    with pytest.raises(ValueError, match="exactly one"):
        bvh.frustum()
    with pytest.raises(ValueError, match="unknown depth"):
        bvh.frustum(view_projection=M, depth="reverse")
    with pytest.raises(ValueError, match=r"shape \(6, 4\)"):
        bvh.frustum(planes=planes[:5])


@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.parametrize("mesh", MESHES)
def test_intersect_all_matches_brute_force(mesh, dtype):
    V, F = MESHES[mesh]()
    bvh = boxwood.BVH(V.astype(dtype), F)
    A, B, C = tris(V.astype(dtype), F)
    rng = np.random.default_rng(6)
    o = rng.uniform(-2, 2, (100, 3))
    d = rng.normal(size=(100, 3))
    offsets, t, prim = bvh.intersect_all(o, d)
    assert t.dtype == dtype and prim.dtype == np.int32 and len(offsets) == 101
    for i in range(100):
        tt, hit = ray_all_hits(o[i], d[i], A, B, C)
        row = slice(offsets[i], offsets[i + 1])
        assert np.array_equal(np.sort(prim[row]), np.flatnonzero(hit)), i
        assert np.all(np.diff(t[row]) >= 0)
        assert np.allclose(t[row], tt[prim[row]], rtol=1e-4)
    o2, _, p2 = bvh.intersect_all(o, d, max_hits=1)
    assert np.all(np.diff(o2) <= 1)
    closest = bvh.intersect(o, d).prim_id
    assert np.array_equal(p2, closest[closest >= 0])


def _placed(V, F, M):
    return (V @ M[:, :3].T + M[:, 3])[F]


def _sphere_and_box(dtype):
    """The two meshes of the pair tests in `dtype`: (V, F, its BVH) for an icosphere and for a box."""
    V, F = icosphere()
    Vb, Fb = box()
    V, Vb = V.astype(dtype), Vb.astype(dtype)
    return (V, F, boxwood.BVH(V, F)), (Vb, Fb, boxwood.BVH(Vb, Fb))


@pytest.mark.parametrize("dtype", DTYPES)
def test_collide_and_distance_match_brute_force(dtype):
    (V, F, a), (Vb, Fb, b) = _sphere_and_box(dtype)
    Ta = V.astype(np.float64)[F]
    for seed, shift in enumerate([(0.9, 0.2, 0.1), (0.3, -0.2, 0.4), (3.0, 0.0, 0.0)]):
        _, M = rigid(seed, shift)
        Tb = _placed(Vb.astype(dtype).astype(np.float64), Fb, M)
        want = colliding_pairs(Ta, Tb)
        got = boxwood.collide(a, b, transform=M)
        assert got.dtype == np.int32 and got.shape[1] == 2
        assert np.array_equal(got, want), seed
        M4 = np.vstack([M, [0, 0, 0, 1]])
        assert np.array_equal(boxwood.collide(a, b, transform=M4), want)
        first = boxwood.collide(a, b, transform=M, first_only=True)
        assert len(first) == min(1, len(want)) and (len(first) == 0 or tuple(first[0]) in set(map(tuple, want)))
        r = boxwood.distance(a, b, transform=M)
        if len(want):
            assert r.distance == 0
        else:
            assert r.distance == pytest.approx(mesh_distance(Ta, Tb), rel=1e-4)
            assert np.linalg.norm(r.point_a - r.point_b) == pytest.approx(r.distance, rel=1e-4)
            assert point_triangle_distance(r.point_a[None], *(Ta[[r.prim_a]][:, k] for k in range(3)))[0, 0] < 1e-4
            assert point_triangle_distance(r.point_b[None], *(Tb[[r.prim_b]][:, k] for k in range(3)))[0, 0] < 1e-4
    with pytest.raises(ValueError, match="invertible"):
        boxwood.collide(a, b, transform=np.zeros((3, 4)))
    with pytest.raises(ValueError, match="affine"):
        boxwood.collide(a, b, transform=np.ones((4, 4)))
    with pytest.raises(ValueError, match="same dtype"):
        boxwood.collide(a, boxwood.BVH(Vb.astype(np.float64 if dtype == np.float32 else np.float32), Fb))


@pytest.mark.parametrize("dtype", DTYPES)
def test_collide_of_meshes_apart_keeps_every_check(dtype):
    # Meshes whose root boxes are apart are answered before the pool and the GIL's release (queries.hpp,
    # may_collide): the answer must be the same fresh empty array, and every argument still checked.
    (V, F, a), (Vb, Fb, b) = _sphere_and_box(dtype)
    _, M = rigid(2, (3.0, 0.0, 0.0))
    Ta, Tb = V.astype(np.float64)[F], _placed(Vb.astype(np.float64), Fb, M)
    assert len(colliding_pairs(Ta, Tb)) == 0
    lo_a, hi_a = Ta.reshape(-1, 3).min(0), Ta.reshape(-1, 3).max(0)
    lo_b, hi_b = Tb.reshape(-1, 3).min(0), Tb.reshape(-1, 3).max(0)
    assert np.any(hi_a < lo_b) or np.any(hi_b < lo_a)  # the roots' boxes do not overlap
    results = [boxwood.collide(a, b, transform=M, first_only=f, threads=t) for f in (False, True) for t in (None, 1, 2)]
    for r in results:
        assert r.shape == (0, 2) and r.dtype == np.int32 and r.flags.writeable and r.flags.c_contiguous
    assert len({id(r) for r in results}) == len(results)
    with pytest.raises(ValueError, match="threads"):
        boxwood.collide(a, b, transform=M, threads=0)
    bad = M.copy()
    bad[0, 3] = np.nan
    with pytest.raises(ValueError, match="finite"):
        boxwood.collide(a, b, transform=bad)
    with pytest.raises(ValueError, match="shape"):
        boxwood.collide(a, b, transform=M[:2])
    with pytest.raises(TypeError):
        boxwood.collide(a, object(), transform=M)
    # Moved back into contact, the same trees find their pairs (nothing was left behind by the early answers).
    _, near = rigid(2, (0.9, 0.2, 0.1))
    want = colliding_pairs(Ta, _placed(Vb.astype(np.float64), Fb, near))
    assert len(want) > 0 and np.array_equal(boxwood.collide(a, b, transform=near), want)


def test_transform_forms_agree():
    # A float64 2-D array is read by the core itself; every other form goes through the Python conversion.
    # Each form must place b the same way, and each bad form must be refused with the same message.
    V, F = icosphere()
    a = boxwood.BVH(V, F)
    Vb, Fb = box()
    b = boxwood.BVH(Vb, Fb)
    _, M = rigid(1, (0.9, 0.2, 0.1))
    want = boxwood.collide(a, b, transform=M.tolist())
    want_d = boxwood.distance(a, b, transform=M.tolist()).distance
    assert len(want) > 0
    M4 = np.vstack([M, [0, 0, 0, 1]])
    forms = {
        "(3, 4) float64": M,
        "(4, 4) float64": M4,
        "(4, 4) float64, Fortran order": np.asfortranarray(M4),
        "(3, 4) float64, every other column of a (3, 8)": np.repeat(M, 2, axis=1)[:, ::2],
        "(3, 4) float64, the top of a (4, 4)": M4[:3],
        "(4, 4) transposed view": np.ascontiguousarray(M4.T).T,
        "(3, 4) float32": M.astype(np.float32),
        "nested tuples": tuple(map(tuple, M)),
    }
    for name, T in forms.items():
        got = boxwood.collide(a, b, transform=T)
        if isinstance(T, np.ndarray) and T.dtype == np.float32:
            # float32 rounding moves b a little: the same contact, not necessarily the same pair list.
            assert len(got) > 0, name
            continue
        assert np.array_equal(got, want), name
        assert boxwood.distance(a, b, transform=T).distance == want_d, name
    bad = {
        "shape": (np.zeros((3, 3)), "shape \\(3, 4\\) or \\(4, 4\\), got \\(3, 3\\)"),
        "1-D": (np.zeros(12), "shape"),
        "not affine": (np.vstack([M, [0, 0, 1, 1]]), "affine"),
        "NaN in the last row": (np.vstack([M, [0, 0, np.nan, 1]]), "affine"),
        "NaN in M": (np.where(np.arange(12).reshape(3, 4) == 5, np.nan, M), "finite"),
        "singular": (np.zeros((3, 4)), "invertible"),
    }
    for name, (T, message) in bad.items():
        for call in (boxwood.collide, boxwood.distance):
            with pytest.raises(ValueError, match=message):
                call(a, b, transform=T)
    # a refused call leaves both trees as they were
    assert np.array_equal(boxwood.collide(a, b, transform=M), want)


def test_self_collision_skips_adjacent_triangles():
    V, F = icosphere()
    closed = boxwood.BVH(V, F)
    assert boxwood.collide(closed, closed).shape == (0, 2)  # a closed sphere touches itself only at shared edges
    Vs, Fs = soup(150)
    s = boxwood.BVH(Vs, Fs)
    T = Vs[Fs]
    want = colliding_pairs(T, T)
    want = want[want[:, 0] < want[:, 1]]
    assert np.array_equal(boxwood.collide(s, s), want)


def test_queries_run_from_several_threads():
    from concurrent.futures import ThreadPoolExecutor

    V, F = icosphere()
    bvh = boxwood.BVH(V, F)
    P = np.random.default_rng(8).uniform(-1.5, 1.5, (2000, 3))
    want = bvh.signed_distance(P), bvh.closest_point(P).prim_id

    def run(_):
        return bvh.signed_distance(P, threads=2), bvh.closest_point(P).prim_id

    with ThreadPoolExecutor(4) as ex:
        for sd, prim in ex.map(run, range(8)):
            assert np.array_equal(sd, want[0]) and np.array_equal(prim, want[1])
