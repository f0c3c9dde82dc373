"""Moving geometry: BVH.refit / BVH.update against fresh builds, and boxwood.DynamicTree against brute force."""
from __future__ import annotations

import numpy as np
import pytest
import trimesh

import boxwood
from brute import point_triangle_distance, tris


def sphere():
    m = trimesh.creation.icosphere(subdivisions=3)
    return np.asarray(m.vertices), np.asarray(m.faces)


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_refit_answers_like_a_fresh_build(dtype):
    V, F = sphere()
    bvh = boxwood.BVH(V.astype(dtype), F)
    rng = np.random.default_rng(0)
    moved = V * [1.5, 0.7, 1.0] + rng.normal(0, 0.02, V.shape)
    before = bvh.stats()["sah_cost"]
    bvh.refit(moved)
    fresh = boxwood.BVH(moved.astype(dtype), F)
    o, d = rng.uniform(-2, 2, (1000, 3)), rng.normal(size=(1000, 3))
    a, b = bvh.intersect(o, d), fresh.intersect(o, d)
    assert np.array_equal(a.prim_id, b.prim_id) and np.allclose(a.t, b.t, rtol=1e-5)
    P = rng.uniform(-2, 2, (200, 3))
    D = point_triangle_distance(P, *tris(moved.astype(dtype), F)).min(1)
    assert np.allclose(bvh.closest_point(P).distance, D, rtol=1e-4, atol=1e-5)
    assert bvh.stats()["sah_cost"] != before
    lo, hi = bvh.bounds
    assert np.allclose(lo, moved.astype(dtype).min(0)) and np.allclose(hi, moved.astype(dtype).max(0))
    with pytest.raises(ValueError, match=r"vertices\[3\]"):
        bad = moved.copy()
        bad[3, 1] = np.inf
        bvh.refit(bad)
    with pytest.raises(ValueError):
        bvh.refit(moved[:10])  # faces refer to vertices past the end


def _binary_queries(bvh, other, rng_seed=3):
    """Every query that reads the binary form of the tree (and so must see a refit), as comparable values."""
    rng = np.random.default_rng(rng_seed)
    P = rng.uniform(-2, 2, (120, 3))
    o, d = rng.uniform(-2, 2, (200, 3)), rng.normal(size=(200, 3))
    lo = P[:20] - 0.3
    offsets, ids = bvh.overlap_box(lo, lo + 0.6)
    s_off, s_ids = bvh.overlap_sphere(P[:20], np.full(20, 0.4))
    a_off, a_t, a_prim = bvh.intersect_all(o, d)
    _, k_dist = bvh.nearest(P, 3)
    vp = np.array([[1.2, 0, 0, 0], [0, 1.2, 0, 0], [0, 0, -1.0, -0.2], [0, 0, -1, 0]]) @ np.array(
        [[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, -3.0], [0, 0, 0, 1]])
    out = {
        "overlap_box": [sorted(ids[offsets[i]:offsets[i + 1]]) for i in range(20)],
        "overlap_sphere": [sorted(s_ids[s_off[i]:s_off[i + 1]]) for i in range(20)],
        "intersect_all": (a_off, np.round(a_t, 4), a_prim),
        "nearest": np.round(k_dist, 5),  # the ids may differ between equally near triangles (a shared vertex)
        "frustum": np.sort(bvh.frustum(view_projection=vp)),
        "winding": np.round(bvh.signed_distance(P, sign="winding"), 5),
        "pseudonormal": np.round(bvh.signed_distance(P, sign="pseudonormal"), 5),
        "contains": bvh.contains(P),
        "normals": np.round(bvh.intersect(o, d, want_normal=True).normal, 5),
        "collide": np.unique(boxwood.collide(bvh, other), axis=0),
        "distance": round(boxwood.distance(bvh, other, transform=np.diag([1.0, 1, 1, 1])[:3] + [[0], [0], [3]]).distance, 5),
        "bytes": boxwood.BVH.from_bytes(bvh.to_bytes()).intersect(o, d).prim_id,
    }
    return out


def _assert_same(a, b):
    for key in a:
        x, y = a[key], b[key]
        if isinstance(x, tuple):
            for u, v in zip(x, y):
                assert np.array_equal(np.asarray(u), np.asarray(v)), key
        elif isinstance(x, list):
            assert len(x) == len(y) and all(np.array_equal(u, v) for u, v in zip(x, y)), key
        else:
            assert np.array_equal(np.asarray(x), np.asarray(y), equal_nan=True), key


def test_refit_brings_every_binary_form_query_up_to_date():
    # A float32 refit rewrites the wide form (rays, closest points) at once and the binary form the first time
    # a query reads it; refits in a row with no such query between them, vertices of either dtype and any
    # layout, and each query being the first after a refit must all answer as a fresh build does.
    V, F = sphere()
    V = V.astype(np.float32)
    bvh = boxwood.BVH(V, F)
    other = boxwood.BVH(V * np.float32(0.6) + np.float32(0.5), F)
    twin = boxwood.BVH(V, F)  # refitted by update() with thresholds that never rebuild: the full refit
    rng = np.random.default_rng(11)
    names = list(_binary_queries(bvh, other))
    for k in range(6):
        moved = (V * (1 + 0.08 * k) + rng.normal(0, 0.01, V.shape)).astype(np.float32)
        given = moved
        if k == 2:
            given = moved.astype(np.float64)  # converted to float32 first
        if k == 3:
            given = np.asfortranarray(moved)  # not C-contiguous
        bvh.refit(given)
        if k == 4:
            bvh.refit(moved * np.float32(2))  # two refits in a row, nothing read between them
            bvh.refit(given)
        assert twin.update(moved, refit_threshold=1e9, rebuild_threshold=1e9)["action"] == "refit"
        fresh = boxwood.BVH(moved, F)
        # One binary query first (a different one each frame), then all of them.
        first = names[k % len(names)]
        assert first in _binary_queries(bvh, other)
        _assert_same(_binary_queries(bvh, other), _binary_queries(fresh, other))
        assert bvh.stats()["sah_cost"] == twin.stats()["sah_cost"]
        o, d = rng.uniform(-2, 2, (300, 3)), rng.normal(size=(300, 3))
        assert np.array_equal(bvh.intersect(o, d).prim_id, fresh.intersect(o, d).prim_id)
        lo, hi = bvh.bounds
        assert np.array_equal(lo, moved.min(0)) and np.array_equal(hi, moved.max(0))


def test_refit_then_binary_queries_from_many_threads():
    # The first binary-form query after a refit brings that form up to date once, whoever asks first; queries
    # of both forms from several threads at once all see the refitted mesh.
    import threading
    V, F = sphere()
    V = V.astype(np.float32)
    bvh = boxwood.BVH(V, F)
    rng = np.random.default_rng(5)
    P = rng.uniform(-2, 2, (500, 3))
    for k in range(4):
        moved = V * np.float32(1 + 0.2 * k)
        bvh.refit(moved)
        fresh = boxwood.BVH(moved, F)
        want_sd, want_cp = fresh.signed_distance(P), fresh.closest_point(P).distance
        results, errors = [], []

        def work(i):
            try:
                results.append(np.array_equal(bvh.signed_distance(P), want_sd) if i % 2 else
                               np.array_equal(bvh.closest_point(P).distance, want_cp))
            except Exception as e:  # noqa: BLE001 - reported below
                errors.append(e)

        threads = [threading.Thread(target=work, args=(i,)) for i in range(6)]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
        assert not errors and len(results) == 6 and all(results)


def test_update_picks_refit_partial_or_rebuild():
    V, F = sphere()
    bvh = boxwood.BVH(V, F)
    r = bvh.update(V * 1.001)
    assert r["action"] == "refit" and r["cost_after"] == r["cost_after_refit"]
    assert bvh.stats()["builder"] == "binned_sah"
    rng = np.random.default_rng(1)
    scrambled = rng.permutation(V)  # every triangle stretched across the sphere: the tree is useless
    r = bvh.update(scrambled)
    assert r["action"] == "rebuild" and r["cost_after"] < r["cost_after_refit"]
    # stats() names the builder of the tree as it is now: the policy's fast rebuild, through later refits too.
    assert bvh.stats()["builder"] == "lbvh"
    bvh.refit(scrambled)
    assert bvh.stats()["builder"] == "lbvh"
    assert set(r) >= {"cost_before", "refit_ms", "measure_ms", "rebuild_ms", "rebuilt_subtrees", "rebuilt_primitives"}
    fresh = boxwood.BVH(scrambled, F)
    o, d = rng.uniform(-2, 2, (500, 3)), rng.normal(size=(500, 3))
    assert np.allclose(bvh.intersect(o, d).t, fresh.intersect(o, d).t, rtol=1e-5)
    local = V.copy()
    cap = V[:, 2] > 0.9  # a small cap explodes: repair that subtree only
    local[cap] = rng.uniform(-1, 1, (cap.sum(), 3))
    b2 = boxwood.BVH(V, F)
    r = b2.update(local, refit_threshold=1.01, rebuild_threshold=100.0, partial_max_fraction=0.5, partial_min_share=0.1)
    assert r["action"] in ("partial", "rebuild")
    assert np.allclose(b2.intersect(o, d).t, boxwood.BVH(local, F).intersect(o, d).t, rtol=1e-5)
    with pytest.raises(ValueError, match="refit_threshold"):
        b2.update(V, refit_threshold=0.5)


def test_update_with_ray_time_weighs_loss_against_rebuild():
    V, F = sphere()
    rng = np.random.default_rng(3)
    scrambled = rng.permutation(V)
    bvh = boxwood.BVH(V, F)
    # Fast rebuilds only. No rebuild timed yet: the thresholds decide, and the rebuild they ask for is timed.
    r = bvh.update(scrambled, ray_ms=1e-6, rebuild="fast")
    assert r["action"] == "rebuild" and r["expected_rebuild_ms"] == 0.0
    # Now cheap rays never pay for a rebuild, even for a tree past the refit threshold (another scramble).
    r2 = bvh.update(rng.permutation(V), ray_ms=1e-6, rebuild="fast")
    assert r2["action"] == "refit" and r2["cost_after_refit"] > 1.2 * r2["cost_before"]
    assert r2["expected_rebuild_ms"] == r["rebuild_ms"]
    assert r2["lost_ray_ms"] == pytest.approx(1e-6 * (r2["cost_after_refit"] / r2["cost_before"] - 1))
    # Expensive rays: the loss passes the rebuild time at once, so the same tree is rebuilt, and the loss
    # starts again from zero.
    C = rng.permutation(V)
    r3 = bvh.update(C, ray_ms=1e9, rebuild="fast")
    assert r3["action"] in ("partial", "rebuild") and r3["lost_ray_ms"] >= r3["expected_rebuild_ms"] > 0
    assert bvh.update(C, ray_ms=1e9, rebuild="fast")["lost_ray_ms"] < 1e-3  # growth 1 to rounding
    fresh = boxwood.BVH(C, F)
    o, d = rng.uniform(-2, 2, (300, 3)), rng.normal(size=(300, 3))
    assert np.allclose(bvh.intersect(o, d).t, fresh.intersect(o, d).t, rtol=1e-5)
    for bad in (-1.0, float("nan"), float("inf")):
        with pytest.raises(ValueError, match="ray_ms"):
            bvh.update(V, ray_ms=bad)


def test_update_auto_uses_the_trees_own_builder_once_a_fast_rebuild_is_no_better():
    V, F = sphere()
    bent = V * np.array([1.05, 1.0, 1.0]) + np.stack([0 * V[:, 0], 0.05 * np.sin(V[:, 0]), 0 * V[:, 0]], axis=1)
    bvh = boxwood.BVH(V, F)  # binned SAH
    # Expensive rays: a rebuild is due at once. The fast builder is tried first; its tree is worse than the
    # refitted binned SAH tree, so it is discarded and the refitted tree stays.
    r = bvh.update(bent, ray_ms=1e9)
    assert r["rebuilt_with"] == "fast" and r["rebuild_discarded"] and r["action"] == "refit"
    assert r["rebuilt_cost"] > r["cost_after_refit"] == r["cost_after"]
    assert bvh.stats()["builder"] == "binned_sah"
    # Then the tree's own builder: a better tree than the refitted one.
    r2 = bvh.update(bent, ray_ms=1e9)
    assert r2["rebuilt_with"] == "own" and r2["action"] == "rebuild" and not r2["rebuild_discarded"]
    assert r2["cost_after"] == r2["rebuilt_cost"] < r2["cost_after_refit"]
    assert bvh.stats()["builder"] == "binned_sah"
    fresh = boxwood.BVH(bent, F)
    assert r2["cost_after"] == pytest.approx(fresh.stats()["sah_cost"], rel=1e-6)
    rng = np.random.default_rng(5)
    o, d = rng.uniform(-2, 2, (300, 3)), rng.normal(size=(300, 3))
    assert np.array_equal(bvh.intersect(o, d).prim_id, fresh.intersect(o, d).prim_id)
    # rebuild="fast" never uses it; an unknown name is refused.
    b2 = boxwood.BVH(V, F)
    for _ in range(2):
        assert b2.update(bent, ray_ms=1e9, rebuild="fast")["rebuilt_with"] in ("fast", None)
    with pytest.raises(ValueError, match="rebuild"):
        b2.update(bent, rebuild="sah")


def test_refits_reuse_buffers_only_when_nobody_holds_the_old_tree():
    V, F = sphere()
    bvh = boxwood.BVH(V, F)
    scene = boxwood.Scene()
    scene.add(bvh, np.eye(4)[:3])
    scene.commit()  # the Scene keeps the tree it was given, whatever the BVH does next
    rng = np.random.default_rng(4)
    o, d = rng.uniform(-2, 2, (400, 3)), rng.normal(size=(400, 3))
    original = boxwood.BVH(V, F).intersect(o, d)
    for k in range(1, 6):  # several refits: from the third on, each writes into the buffers of the one before last
        moved = V * (1 + 0.1 * k)
        bvh.refit(moved)
        expected = boxwood.BVH(moved, F).intersect(o, d)
        got = bvh.intersect(o, d)
        assert np.array_equal(got.prim_id, expected.prim_id) and np.allclose(got.t, expected.t, rtol=1e-5)
        held = scene.intersect(o, d)
        assert np.array_equal(held.prim_id, original.prim_id) and np.allclose(held.t, original.t, rtol=1e-5)


def test_refits_after_a_rebuild_do_not_reuse_the_old_topology():
    # Refits write straight into the buffers of the tree before last when it has the same topology; a rebuild in
    # between gives the tree a new one, and the next refits must not take the old buffers for it.
    V, F = sphere()
    bvh = boxwood.BVH(V, F)
    rng = np.random.default_rng(7)
    o, d = rng.uniform(-2, 2, (400, 3)), rng.normal(size=(400, 3))

    def check(moved):
        expected = boxwood.BVH(moved, F).intersect(o, d)
        got = bvh.intersect(o, d)
        assert np.array_equal(got.prim_id, expected.prim_id) and np.allclose(got.t, expected.t, rtol=1e-5)

    actions = []
    twin = boxwood.BVH(V, F)  # the same tree, moved by refits only: refits after a rebuild follow the rebuilt one
    for k in range(8):
        if k in (2, 5):  # every vertex somewhere else: the refitted tree is hopeless, the policy rebuilds
            moved = V[rng.permutation(len(V))] * (1 + 0.05 * k)
            report = bvh.update(moved, refit_threshold=1.01, rebuild_threshold=1.02, rebuild="fast")
            actions.append(report["action"])
            twin = boxwood.BVH(moved, F, quality="fast")  # what the policy's full rebuild builds
        else:
            moved = V * (1 + 0.05 * k) + rng.normal(0, 0.01, V.shape)
            bvh.refit(moved)
            twin.refit(moved)
        check(moved)
        assert bvh.stats()["sah_cost"] == pytest.approx(twin.stats()["sah_cost"], rel=1e-9)
    assert actions == ["rebuild", "rebuild"]


def _overlap(alo, ahi, blo, bhi):
    return np.all((alo <= bhi) & (blo <= ahi), axis=-1)


def test_dynamic_tree_matches_brute_force():
    rng = np.random.default_rng(2)
    tree = boxwood.DynamicTree(margin=0.05)
    c = rng.uniform(0, 10, (300, 3))
    h = rng.uniform(0.05, 0.5, (300, 3))
    handles = tree.insert(c - h, c + h)
    assert handles.dtype == np.int64 and len(tree) == 300 and tree.height >= 8
    lo, hi = c - h, c + h
    for step in range(5):
        idx = rng.choice(300, 40, replace=False)
        c[idx] += rng.normal(0, 0.3, (40, 3))
        lo[idx], hi[idx] = c[idx] - h[idx], c[idx] + h[idx]
        moved = tree.move(handles[idx], lo[idx], hi[idx])
        assert moved.dtype == np.bool_
    gone = handles[:50]
    tree.remove(gone)
    keep = np.arange(50, 300)
    pairs = tree.pairs()
    L, H = lo[keep], hi[keep]
    ov = _overlap(L[:, None], H[:, None], L[None], H[None])
    i, j = np.nonzero(np.triu(ov, 1))
    want = np.sort(np.stack([handles[keep][i], handles[keep][j]], 1), 1)
    want = want[np.lexsort((want[:, 1], want[:, 0]))]
    assert pairs.shape[1] == 2 and np.array_equal(pairs, want)
    qlo, qhi = rng.uniform(0, 10, (20, 3)), None
    qhi = qlo + 1.0
    offs, got = tree.query(qlo, qhi)
    for q in range(20):
        want_q = np.sort(handles[keep][_overlap(L, H, qlo[q], qhi[q])])
        assert np.array_equal(got[offs[q]:offs[q + 1]], want_q)
    one = tree.insert([0.0, 0, 0], [1.0, 1, 1])
    assert isinstance(one, int) and np.allclose(tree.box(one)[1], 1.0)
    assert tree.move(one, [20.0, 20, 20], [21.0, 21, 21]) is True
    tree.rebuild()
    offs2, got2 = tree.query(qlo, qhi)
    assert np.array_equal(offs2, offs) and np.array_equal(got2, got)
    with pytest.raises(ValueError, match=r"handles\[1\]"):
        tree.remove([int(handles[60]), 10**6])
    with pytest.raises(ValueError, match=r"boxes\[0\]"):
        tree.insert([1.0, 1, 1], [0.0, 0, 0])
    with pytest.raises(ValueError, match="margin"):
        boxwood.DynamicTree(margin=-1)
