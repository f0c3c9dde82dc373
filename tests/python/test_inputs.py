"""Inputs people already have: trimesh and Open3D meshes, DLPack / buffer-protocol arrays, (n, 6) rays,
read-only and strided arrays, float64 precision."""
from __future__ import annotations

import numpy as np
import pytest

import boxwood
from boxwood.bvh import _as_n3
from conftest import GENERATED, oracle, random_rays, required_modules


def _same_hits(a, b):
    assert np.array_equal(a.prim_id, b.prim_id) and np.array_equal(a.t, b.t)


def test_from_trimesh_matches_the_arrays():
    import trimesh

    mesh = trimesh.creation.icosphere(subdivisions=3)
    V, F = np.asarray(mesh.vertices), np.asarray(mesh.faces)
    o, d = random_rays(V.astype(np.float32), 300, seed=2)
    bvh = boxwood.BVH.from_trimesh(mesh)
    assert bvh.dtype == np.float64 and len(bvh) == len(F)
    _same_hits(bvh.intersect(o, d), boxwood.BVH(V, F).intersect(o, d))
    fast = boxwood.BVH.from_trimesh(mesh, dtype=np.float32, builder="lbvh")
    assert fast.dtype == np.float32 and fast.stats()["builder"] == "lbvh"
    with pytest.raises(TypeError, match="Scene"):
        boxwood.BVH.from_trimesh(trimesh.Scene([mesh]))


def test_from_open3d_legacy_and_tensor_meshes():
    o3d = required_modules("open3d")
    legacy = o3d.geometry.TriangleMesh.create_sphere(radius=1.0, resolution=12)
    V, F = np.asarray(legacy.vertices), np.asarray(legacy.triangles)
    o, d = random_rays(V.astype(np.float32), 300, seed=3)
    a = boxwood.BVH.from_open3d(legacy)
    assert a.dtype == np.float64
    _same_hits(a.intersect(o, d), boxwood.BVH(V, F).intersect(o, d))
    tensor = o3d.t.geometry.TriangleMesh.from_legacy(legacy)  # float32 positions, int64 indices
    b = boxwood.BVH.from_open3d(tensor)
    assert b.dtype == np.float32
    _same_hits(b.intersect(o, d), boxwood.BVH(V.astype(np.float32), F).intersect(o, d))
    with pytest.raises(TypeError, match="open3d TriangleMesh"):
        boxwood.BVH.from_open3d(o3d.geometry.PointCloud())


def test_open3d_raycasting_scene_agrees():
    """The same (n, 6) rays through Open3D's RaycastingScene and boxwood: same hits, same distances."""
    o3d = required_modules("open3d")
    legacy = o3d.geometry.TriangleMesh.create_torus()
    tensor = o3d.t.geometry.TriangleMesh.from_legacy(legacy)
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(tensor)
    V = np.asarray(legacy.vertices, np.float32)
    o, d = random_rays(V, 2000, seed=4)
    rays = np.concatenate([o, d], axis=1)
    ref = scene.cast_rays(o3d.core.Tensor(rays))
    hits = boxwood.BVH.from_open3d(tensor).intersect(rays)
    ref_t = ref["t_hit"].numpy()
    ref_prim = ref["primitive_ids"].numpy().astype(np.int64)
    ref_prim[~np.isfinite(ref_t)] = -1
    both = (hits.prim_id >= 0) & (ref_prim >= 0)
    assert np.mean((hits.prim_id >= 0) == (ref_prim >= 0)) > 0.999
    np.testing.assert_allclose(hits.t[both], ref_t[both], rtol=1e-4)


class DLPackOnly:
    """An array that offers nothing but DLPack (as a framework tensor would)."""

    def __init__(self, a):
        self._a = a

    def __dlpack__(self, **kwargs):
        return self._a.__dlpack__(**kwargs)

    def __dlpack_device__(self):
        return self._a.__dlpack_device__()


def test_dlpack_buffer_protocol_read_only_and_strided_arrays_give_the_same_tree():
    V, F = GENERATED["soup"](2000)
    o, d = random_rays(V, 500, seed=5)
    expect = boxwood.BVH(V, F).intersect(o, d)
    ro_v, ro_f = V.copy(), F.copy()
    ro_v.flags.writeable = False
    ro_f.flags.writeable = False
    wide = np.zeros((len(V), 7), np.float32)
    wide[:, 1:4] = V
    inputs = [
        (DLPackOnly(V), DLPackOnly(F)),
        (memoryview(V), memoryview(F)),
        (ro_v, ro_f),
        (wide[:, 1:4], np.asfortranarray(F)),  # non-contiguous rows, column-major faces
        (V.tolist(), F.tolist()),  # nested lists: converted (to float64, rounded back exactly below)
    ]
    for v, f in inputs:
        got = boxwood.BVH(v, f, dtype=np.float32).intersect(DLPackOnly(o), memoryview(d))
        _same_hits(got, expect)


def test_arrays_are_read_in_place_and_converted_only_when_needed():
    V, _ = GENERATED["soup"](100)
    for a in (V, V[::2], np.asfortranarray(V), V.astype(np.float64)[:, :], DLPackOnly(V)):
        view = _as_n3(a, "vertices", "f")
        base = a._a if isinstance(a, DLPackOnly) else a
        assert np.shares_memory(view, base)
    half = V.astype(np.float16)
    assert _as_n3(half, "vertices", "f").dtype == np.float64  # no float16 kernel: converted (a copy)
    swapped = V.astype(">f4")
    assert _as_n3(swapped, "vertices", "f").dtype == np.float64


def test_torch_cpu_tensors_when_installed():
    torch = pytest.importorskip("torch")  # optional: no CPU-only torch wheel on PyPI for Linux
    V, F = GENERATED["soup"](1000)
    o, d = random_rays(V, 200, seed=6)
    expect = boxwood.BVH(V, F).intersect(o, d)
    got = boxwood.BVH(torch.from_numpy(V), torch.from_numpy(F)).intersect(torch.from_numpy(o), torch.from_numpy(d))
    _same_hits(got, expect)


def test_rays_as_one_n6_array():
    V, F = GENERATED["terrain"]()
    bvh = boxwood.BVH(V, F)
    o, d = random_rays(V, 400, seed=7)
    _same_hits(bvh.intersect(np.concatenate([o, d], 1)), bvh.intersect(o, d))
    assert np.array_equal(bvh.occluded(np.concatenate([o, d], 1)), bvh.occluded(o, d))
    with pytest.raises(ValueError, match=r"rays must have shape \(n, 6\)"):
        bvh.intersect(o)


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_every_ray_layout_and_interval_form_gives_the_same_hits(dtype):
    # float32 rows with scalar or array intervals take a direct read; every other form (float64 rays, rows
    # whose floats are not adjacent, float64 interval arrays) the general one: the hits must not differ.
    V, F = GENERATED["soup"](2000)
    bvh = boxwood.BVH(V.astype(dtype), F)
    o, d = random_rays(V, 700, seed=11)
    o, d = o.astype(np.float32), d.astype(np.float32)
    unbounded = bvh.intersect(o, d)
    # Every other ray that hits stops halfway to its hit; the rest start a little ahead.
    half = (np.arange(len(o)) % 2 == 0) & (unbounded.prim_id >= 0)
    hi = np.where(half, unbounded.t * 0.5, np.inf).astype(np.float32)
    lo = np.where(half, 0.0, 0.01).astype(np.float32)
    ref = bvh.intersect(o.astype(np.float64), d.astype(np.float64), lo.astype(np.float64), hi.astype(np.float64))
    assert (ref.prim_id >= 0).sum() > 50 and (unbounded.prim_id >= 0).sum() > (ref.prim_id >= 0).sum() + 50
    fortran_o, fortran_d = np.asfortranarray(o), np.asfortranarray(d)  # rows' floats not adjacent
    forms = {
        "float32 arrays": (o, d, lo, hi),
        "float32, float64 interval arrays": (o, d, lo.astype(np.float64), hi.astype(np.float64)),
        "Fortran order": (fortran_o, fortran_d, lo, hi),
        "(n, 6) rows": (np.concatenate([o, d], 1), None, lo, hi),
    }
    for name, (a, b, t0, t1) in forms.items():
        _same_hits(bvh.intersect(a, b, t0, t1), ref)
        assert np.array_equal(bvh.occluded(a, b, t0, t1), ref.prim_id >= 0), name
    # Scalar intervals, as Python floats (float64) and as float32 scalars, in either layout.
    # Values a float32 holds exactly, so that the float32 scalars are the same interval.
    far = float(np.float32(np.median(unbounded.t[unbounded.prim_id >= 0])))
    full = bvh.intersect(o.astype(np.float64), d.astype(np.float64), 0.125, far)
    assert 50 < (full.prim_id >= 0).sum() < (unbounded.prim_id >= 0).sum()
    for t0, t1 in ((0.125, far), (np.float32(0.125), np.float32(far))):
        for a, b in ((o, d), (fortran_o, fortran_d)):
            _same_hits(bvh.intersect(a, b, t0, t1), full)
            assert np.array_equal(bvh.occluded(a, b, t0, t1), full.prim_id >= 0)


def test_float64_tree_keeps_precision_far_from_the_origin():
    """Unit triangles 1e7 away from the origin: float32 spacing there is 1, so a float32 tree cannot even
    place them; the float64 tree agrees with a float64 brute force to ~1e-9 relative."""
    V, F = GENERATED["sphere"](3)
    V64 = V.astype(np.float64) * 0.5 + np.array([1e7, -3e7, 2e7])
    rng = np.random.default_rng(8)
    c = V64.mean(0)
    o = c + rng.normal(0, 1, (300, 3)) * 3
    target = V64[rng.integers(0, len(V64), 300)] + rng.normal(0, 1e-3, (300, 3))
    d = target - o
    bvh = boxwood.BVH(V64, F)
    assert bvh.dtype == np.float64
    hits = bvh.intersect(o, d)
    t_ref, prim_ref, margin = oracle(V64, F, o, d)
    ok = (prim_ref >= 0) & (margin > 1e-6)
    assert ok.sum() > 200
    assert np.all(hits.prim_id[ok] >= 0)
    np.testing.assert_allclose(hits.t[ok], t_ref[ok], rtol=1e-9)
    # The same mesh rounded to float32 lands on a 2-unit grid: its distances are off by far more.
    f32 = boxwood.BVH(V64, F, dtype=np.float32).intersect(o, d)
    both = ok & (f32.prim_id >= 0)
    if both.any():
        assert np.max(np.abs(f32.t[both] - t_ref[both]) / t_ref[both]) > 1e-6


def test_bad_dtype_argument():
    V, F = GENERATED["sphere"](1)
    with pytest.raises(ValueError, match="dtype"):
        boxwood.BVH(V, F, dtype=np.int32)
    with pytest.raises(TypeError, match="threads"):
        boxwood.BVH(V, F).intersect(V[:2], V[:2] + 1, threads=1.5)
