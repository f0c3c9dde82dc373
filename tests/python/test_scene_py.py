"""boxwood.Scene against one BVH of every instance's triangles carried into the world with NumPy."""
from __future__ import annotations

import numpy as np
import pytest
import trimesh

import boxwood
from brute import rigid


def meshes():
    s = trimesh.creation.icosphere(subdivisions=2)
    b = trimesh.creation.box(extents=(1.0, 0.6, 0.3))
    return (np.asarray(s.vertices), np.asarray(s.faces)), (np.asarray(b.vertices), np.asarray(b.faces))


def placements(n, seed=0, scale=True):
    rng = np.random.default_rng(seed)
    out = []
    for i in range(n):
        R, M = rigid(seed * 100 + i, rng.uniform(-4, 4, 3))
        if scale:
            M[:, :3] *= rng.uniform(0.5, 1.5)
        out.append(M)
    return out


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_scene_matches_a_flattened_world_mesh(dtype):
    (Vs, Fs), (Vb, Fb) = meshes()
    blas = [boxwood.BVH(Vs.astype(dtype), Fs), boxwood.BVH(Vb.astype(dtype), Fb)]
    scene = boxwood.Scene()
    world_v, world_f, owner = [], [], []
    count = 0
    for i, M in enumerate(placements(12)):
        k = i % 2
        V, F = (Vs, Fs) if k == 0 else (Vb, Fb)
        iid = scene.add(blas[k], transform=M)
        assert iid == i
        world_v.append(V.astype(dtype).astype(np.float64) @ M[:, :3].T + M[:, 3])
        world_f.append(F + count)
        owner += [(iid, j) for j in range(len(F))]
        count += len(V)
    scene.commit()
    assert scene.dtype == dtype and len(scene) == 12
    world = boxwood.BVH(np.vstack(world_v), np.vstack(world_f))
    owner = np.array(owner)
    rng = np.random.default_rng(1)
    o = rng.uniform(-6, 6, (500, 3))
    d = rng.normal(size=(500, 3))
    h, w = scene.intersect(o, d), world.intersect(o, d)
    assert h.t.dtype == dtype and h.instance_id.dtype == np.int32
    assert np.array_equal(h.hit, w.hit)
    assert np.allclose(h.t[h.hit], w.t[w.hit], rtol=1e-4)
    same = (owner[w.prim_id[w.hit]] == np.stack([h.instance_id[h.hit], h.prim_id[h.hit]], 1)).all(1)
    assert same.mean() > 0.98  # the rest: ties where rays cross an edge shared by two triangles
    assert np.array_equal(scene.occluded(o, d), w.hit)
    P = rng.uniform(-6, 6, (300, 3))
    c, wc = scene.closest_point(P), world.closest_point(P)
    assert np.allclose(c.distance, wc.distance, rtol=1e-4, atol=1e-5)
    assert np.allclose(np.linalg.norm(c.point - P, axis=1), c.distance, rtol=1e-4, atol=1e-5)
    lo, hi = P[:30] - 0.7, P[:30] + 0.7
    offs, inst, prim = scene.overlap_box(lo, hi)
    woffs, wids = world.overlap_box(lo, hi)
    for i in range(30):
        got = set(zip(inst[offs[i]:offs[i + 1]], prim[offs[i]:offs[i + 1]]))
        assert got == set(map(tuple, owner[wids[woffs[i]:woffs[i + 1]]])), i
    offs, inst, prim = scene.overlap_sphere(P[:30], 0.8)
    woffs, wids = world.overlap_sphere(P[:30], 0.8)
    for i in range(30):
        got = set(zip(inst[offs[i]:offs[i + 1]], prim[offs[i]:offs[i + 1]]))
        assert got == set(map(tuple, owner[wids[woffs[i]:woffs[i + 1]]])), i


def test_masks_moves_removal_and_errors():
    (Vs, Fs), _ = meshes()
    bvh = boxwood.BVH(Vs, Fs)
    scene = boxwood.Scene()
    a = scene.add(bvh, mask=0b01)
    b = scene.add(bvh, transform=np.hstack([np.eye(3), [[5.0], [0], [0]]]), mask=0b10)
    with pytest.raises(RuntimeError, match="commit"):
        scene.intersect([[0.0, 0, 5]], [[0.0, 0, -1]])
    scene.commit()
    o, d = np.array([[0.0, 0, 5], [5.0, 0, 5]]), np.array([[0.0, 0, -1], [0.0, 0, -1]])
    assert np.array_equal(scene.intersect(o, d).instance_id, [a, b])
    assert np.array_equal(scene.intersect(o, d, mask=0b10).instance_id, [-1, b])
    scene.set_mask(a, 0b10)  # no commit needed
    assert np.array_equal(scene.intersect(o, d, mask=0b10).instance_id, [a, b])
    scene.set_transform(b, np.hstack([np.eye(3), [[0.0], [0], [-10]]]))
    scene.remove(a)
    scene.commit()
    h = scene.intersect(o, d)
    assert np.array_equal(h.instance_id, [b, -1]) and h.t[0] == pytest.approx(14.0, rel=1e-3)
    with pytest.raises(ValueError, match="no live instance 0"):
        scene.set_mask(a, 1)
    with pytest.raises(ValueError, match="singular"):
        scene.set_transform(b, np.zeros((3, 4)))
    with pytest.raises(ValueError, match="holds float64 BVHs; got a float32"):
        scene.add(boxwood.BVH(Vs, Fs, dtype=np.float32))
    sheared = np.hstack([[[1.0, 0.5, 0], [0, 1, 0], [0, 0, 1]], np.zeros((3, 1))])
    scene.add(bvh, transform=sheared)
    scene.commit()
    with pytest.raises(ValueError, match="similarity"):
        scene.closest_point([[0.0, 0, 0]])


def test_the_blas_is_shared_and_queries_run_in_threads():
    from concurrent.futures import ThreadPoolExecutor

    (Vs, Fs), _ = meshes()
    bvh = boxwood.BVH(Vs, Fs)
    scene = boxwood.Scene()
    for M in placements(200, seed=3, scale=False):
        scene.add(bvh, M)
    scene.commit()
    rng = np.random.default_rng(2)
    o, d = rng.uniform(-6, 6, (2000, 3)), rng.normal(size=(2000, 3))
    want = scene.intersect(o, d)
    with ThreadPoolExecutor(4) as ex:
        for h in ex.map(lambda _: scene.intersect(o, d, threads=2), range(6)):
            assert np.array_equal(h.t, want.t) and np.array_equal(h.instance_id, want.instance_id)


def test_scene_ray_orders_give_the_same_answers():
    # ray_order as on BVH.intersect: a sorted batch traces the rays in another order and writes each answer
    # to its own ray's index.
    (Vs, Fs), (Vb, Fb) = meshes()
    blas = [boxwood.BVH(Vs, Fs), boxwood.BVH(Vb, Fb)]
    scene = boxwood.Scene()
    for i, M in enumerate(placements(30, seed=3)):
        scene.add(blas[i % 2], transform=M)
    scene.commit()
    rng = np.random.default_rng(4)
    o = rng.uniform(-6, 6, (40000, 3))
    d = rng.normal(size=(40000, 3))
    ref = scene.intersect(o, d, ray_order="input")
    assert ref.hit.sum() > 1000
    for order in ("sorted", "auto"):
        h = scene.intersect(o, d, ray_order=order)
        for field in ("t", "instance_id", "prim_id", "u", "v"):
            assert np.array_equal(getattr(h, field), getattr(ref, field)), (order, field)
        assert np.array_equal(scene.occluded(o, d, ray_order=order), ref.hit), order
    for call in (scene.intersect, scene.occluded):
        with pytest.raises(ValueError, match="ray_order"):
            call(o[:4], d[:4], ray_order="morton")
