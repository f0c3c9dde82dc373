"""boxwood.BVH: ray queries against a brute-force oracle, threads, input handling."""
from __future__ import annotations

import threading
import time

import numpy as np
import pytest

import boxwood
from conftest import GENERATED, closed_shared_mesh_names, load_shared, oracle, random_rays, shared_mesh_names


def assert_matches_oracle(V, F, bvh, o, d, tmin=0.0, tmax=np.inf):
    hits = bvh.intersect(o, d, tmin=tmin, tmax=tmax)
    t_ref, prim_ref, margin = oracle(V, F, o, d, tmin, tmax)
    grazing = (margin < 1e-4) & (prim_ref >= 0)
    agree = (hits.prim_id >= 0) == (prim_ref >= 0)
    assert np.all(agree | grazing), f"hit/miss differs on rays {np.flatnonzero(~agree & ~grazing)[:10]}"
    both = (hits.prim_id >= 0) & (prim_ref >= 0)
    np.testing.assert_allclose(hits.t[both], t_ref[both], rtol=1e-4, atol=1e-5)
    # Where ids differ it must be a tie: the same t (a shared edge, or coincident triangles).
    differ = both & (hits.prim_id != prim_ref)
    np.testing.assert_allclose(hits.t[differ], t_ref[differ], rtol=1e-5)
    # u, v reproduce the hit point.
    V64 = V.astype(np.float64)
    tri = V64[F[hits.prim_id[both]]]
    u, v = hits.u[both, None].astype(np.float64), hits.v[both, None].astype(np.float64)
    p_bary = (1 - u - v) * tri[:, 0] + u * tri[:, 1] + v * tri[:, 2]
    p_ray = o[both].astype(np.float64) + hits.t[both, None] * d[both].astype(np.float64)
    scale = np.abs(V64).max() + 1
    np.testing.assert_allclose(p_bary, p_ray, atol=1e-4 * scale)
    occ = bvh.occluded(o, d, tmin=tmin, tmax=tmax)
    assert np.all((occ == (hits.prim_id >= 0)) | grazing)
    return hits


@pytest.mark.parametrize("name", sorted(GENERATED))
def test_generated_scene_matches_oracle(name):
    V, F = GENERATED[name]()
    bvh = boxwood.BVH(V, F)
    o, d = random_rays(V, 400)
    hits = assert_matches_oracle(V, F, bvh, o, d)
    assert hits.hit.any() and not hits.hit.all()


@pytest.mark.parametrize("name", sorted(GENERATED))
def test_rays_from_inside_boxes_match_oracle(name):
    V, F = GENERATED[name]()
    bvh = boxwood.BVH(V, F, max_leaf_size=4)
    o, d = random_rays(V, 300, seed=5, inside=True)
    assert_matches_oracle(V, F, bvh, o, d)


@pytest.mark.parametrize("name", shared_mesh_names())
def test_shared_mesh_matches_oracle(name):
    V, F = load_shared(name)
    bvh = boxwood.BVH(V, F)
    n = max(16, min(200, 4_000_000 // len(F)))  # the oracle costs rays x triangles
    o, d = random_rays(V, n, seed=3)
    assert_matches_oracle(V, F, bvh, o, d)


def test_axis_parallel_rays_and_rays_parallel_to_faces():
    V, F = GENERATED["terrain"]()
    bvh = boxwood.BVH(V, F)
    rng = np.random.default_rng(7)
    o = rng.uniform(V.min(0) - 1, V.max(0) + 1, (300, 3)).astype(np.float32)
    axes = np.eye(3, dtype=np.float32)
    d = np.concatenate([axes, -axes])[rng.integers(0, 6, 300)]
    assert_matches_oracle(V, F, bvh, o, d)
    # A flat quad in the plane y = 0 and rays within that plane: never a hit.
    Vq = np.array([[0, 0, 0], [1, 0, 0], [1, 0, 1], [0, 0, 1]], np.float32)
    Fq = np.array([[0, 1, 2], [0, 2, 3]], np.int32)
    q = boxwood.BVH(Vq, Fq)
    oq = np.array([[-1, 0, 0.5], [0.5, 0, -1], [-1, 0, -1]], np.float32)
    dq = np.array([[1, 0, 0], [0, 0, 1], [1, 0, 1]], np.float32)
    assert not q.intersect(oq, dq).hit.any()


def test_tmin_tmax_clip_hits():
    V, F = GENERATED["sphere"]()
    bvh = boxwood.BVH(V, F)
    o = np.tile(np.float32([0, 0, -5]), (64, 1))
    rng = np.random.default_rng(2)
    d = (np.float32([0, 0, 1]) + rng.uniform(-0.1, 0.1, (64, 3))).astype(np.float32)
    first = bvh.intersect(o, d)
    assert first.hit.all()
    before = bvh.intersect(o, d, tmax=first.t * 0.999)
    assert not before.hit.any() and not bvh.occluded(o, d, tmax=first.t * 0.999).any()
    second = bvh.intersect(o, d, tmin=first.t * 1.001)
    assert second.hit.all() and np.all(second.t - first.t > 1.0)  # the far side: chords here exceed 1.7
    assert_matches_oracle(V, F, bvh, o, d, tmin=first.t * 1.001)


def _crossing_rays(V, F, count, seed):
    """Rays that cross a closed surface exactly at shared vertices and at points on shared edges.

    Only vertices (edges) whose every adjacent face faces the ray are used: there, the adjacent faces'
    projections along the ray cover a neighbourhood of the target, so a ray through it cannot miss them
    unless the intersection test leaves a crack. (A ray through a silhouette vertex may graze past,
    legitimately, so those are excluded.)
    """
    rng = np.random.default_rng(seed)
    V64 = V.astype(np.float64)
    fn = np.cross(V64[F[:, 1]] - V64[F[:, 0]], V64[F[:, 2]] - V64[F[:, 0]])
    fn /= np.maximum(np.linalg.norm(fn, axis=1, keepdims=True), 1e-300)
    diag = np.linalg.norm(V64.max(0) - V64.min(0))
    # Vertices: the normal is the sum of adjacent face normals; every adjacent face must face it.
    vn = np.zeros_like(V64)
    for k in range(3):
        np.add.at(vn, F[:, k], fn)
    vn /= np.maximum(np.linalg.norm(vn, axis=1, keepdims=True), 1e-300)
    worst = np.full(len(V), np.inf)
    for k in range(3):
        np.minimum.at(worst, F[:, k], np.einsum("ij,ij->i", fn, vn[F[:, k]]))
    good_v = np.flatnonzero(worst > 0.2)
    pick_v = rng.choice(good_v, min(count, len(good_v)), replace=False)
    targets = [V[pick_v]]
    normals = [vn[pick_v]]
    # Edges: pair each directed edge with its reverse (closed, consistently wound mesh).
    e = np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]])
    face = np.tile(np.arange(len(F)), 3)
    key = e[:, 0].astype(np.int64) * len(V) + e[:, 1]
    rkey = e[:, 1].astype(np.int64) * len(V) + e[:, 0]
    order = np.argsort(key)
    pos = np.searchsorted(key[order], rkey)
    other = face[order[np.minimum(pos, len(order) - 1)]]
    en = fn[face] + fn[other]
    en /= np.maximum(np.linalg.norm(en, axis=1, keepdims=True), 1e-300)
    ok = (np.einsum("ij,ij->i", fn[face], en) > 0.2) & (np.einsum("ij,ij->i", fn[other], en) > 0.2)
    good_e = np.flatnonzero(ok)
    pick_e = rng.choice(good_e, min(count, len(good_e)), replace=False)
    w = rng.uniform(0, 1, (len(pick_e), 1))
    a, b = V64[e[pick_e, 0]], V64[e[pick_e, 1]]
    targets.append((a + w * (b - a)).astype(np.float32))
    normals.append(en[pick_e])
    targets = np.concatenate(targets)
    normals = np.concatenate(normals)
    jitter = rng.normal(0, 0.2, normals.shape)
    origins = (targets + (normals + jitter) * 1e-3 * diag).astype(np.float32)
    return origins, (targets - origins).astype(np.float32)


@pytest.mark.parametrize("name", closed_shared_mesh_names() or ["generated-sphere"])
def test_rays_through_shared_vertices_and_edges_never_slip_through(name):
    V, F = GENERATED["sphere"](5) if name == "generated-sphere" else load_shared(name)
    bvh = boxwood.BVH(V, F)
    origins, dirs = _crossing_rays(V, F, 3000, seed=11)
    assert len(origins) > 1000
    hits = bvh.intersect(origins, dirs)
    # The target is on the surface at t = 1, up to rounding it to float32 (relative to |d|, which is only
    # 1e-3 of the mesh's size, that rounding reaches ~1e-3 at grazing angles): a hit at t <= 1.01 must exist.
    missing = np.flatnonzero(~(hits.hit & (hits.t <= 1.01)))
    assert missing.size == 0, f"{missing.size} of {len(origins)} rays slipped through, e.g. rays {missing[:5]}"
    assert bvh.occluded(origins, dirs, tmax=1.01).all()
    # The same ray always gets the same answer, whichever side of the edge it is given to.
    again = bvh.intersect(origins, dirs, threads=1)
    assert np.array_equal(again.prim_id, hits.prim_id) and np.array_equal(again.t, hits.t)


def test_threads_give_identical_results():
    V, F = GENERATED["soup"](20000)
    o, d = random_rays(V, 20000, seed=4)
    one = boxwood.BVH(V, F, threads=1)
    many = boxwood.BVH(V, F, threads=None)
    assert one.stats()["nodes"] == many.stats()["nodes"] and one.stats()["sah_cost"] == many.stats()["sah_cost"]
    a = one.intersect(o, d, threads=1)
    b = many.intersect(o, d, threads=None)
    for field in ("t", "prim_id", "u", "v"):
        assert np.array_equal(getattr(a, field), getattr(b, field)), field
    assert np.array_equal(one.occluded(o, d, threads=1), many.occluded(o, d))


def test_queries_from_many_python_threads_at_once():
    V, F = GENERATED["soup"](5000)
    bvh = boxwood.BVH(V, F)
    o, d = random_rays(V, 5000, seed=9)
    expect = bvh.intersect(o, d, threads=1)
    results = [None] * 4

    def work(i):
        results[i] = bvh.intersect(o, d)

    ts = [threading.Thread(target=work, args=(i,)) for i in range(4)]
    for t in ts:
        t.start()
    for t in ts:
        t.join()
    for r in results:
        assert np.array_equal(r.prim_id, expect.prim_id) and np.array_equal(r.t, expect.t)


def test_gil_is_released_during_batch_queries():
    V, F = GENERATED["soup"](50000)
    bvh = boxwood.BVH(V, F)
    o, d = random_rays(V, 400_000, seed=1)
    ticks = 0
    running = True

    def spin():
        nonlocal ticks
        while running:
            ticks += 1
            time.sleep(0)

    th = threading.Thread(target=spin)
    th.start()
    time.sleep(0.05)
    before = ticks
    t0 = time.perf_counter()
    bvh.intersect(o, d, threads=1)
    elapsed = time.perf_counter() - t0
    during = ticks - before
    running = False
    th.join()
    assert elapsed > 0.02
    assert during > 50, f"another Python thread ran only {during} times during a {elapsed:.2f}s query"


def test_float64_and_strided_inputs_are_read_in_place():
    V, F = GENERATED["terrain"]()
    o, d = random_rays(V, 500, seed=8)
    base = boxwood.BVH(V, F).intersect(o, d)
    wide = np.zeros((len(V), 6), np.float64)
    wide[:, ::2] = V  # a strided float64 view
    Ff = np.asfortranarray(F.astype(np.int64))
    # dtype=float32: the float64 vertices are rounded (exactly, here) into the same float tree.
    alt = boxwood.BVH(wide[:, ::2], Ff, dtype=np.float32).intersect(o.astype(np.float64), d[::1].astype(np.float64))
    assert np.array_equal(base.prim_id, alt.prim_id) and np.array_equal(base.t, alt.t)
    uint = boxwood.BVH(V, F.astype(np.uint32)).intersect(o, d)
    assert np.array_equal(base.prim_id, uint.prim_id)
    # By default float64 vertices build a float64 tree, whose results are float64.
    double = boxwood.BVH(wide[:, ::2], Ff)
    assert double.dtype == np.float64
    h = double.intersect(o, d)
    assert h.t.dtype == np.float64 and h.u.dtype == np.float64
    agree = (h.prim_id >= 0) & (base.prim_id >= 0)
    np.testing.assert_allclose(h.t[agree], base.t[agree], rtol=1e-5)


@pytest.mark.parametrize("n", [64, 67, 8, 9])
def test_packed_strided_and_float64_rays_give_the_same_hits(n):
    # Coherent rays (packets), through each of the binding's ray readers: contiguous float32 rows with scalar
    # tmin and tmax (read at a fixed stride), a strided float32 view and float32 interval arrays (byte strides),
    # float64 copies (the general reader); counts that end on a whole group of eight and past one.
    V, F = GENERATED["terrain"]()
    bvh = boxwood.BVH(V, F)
    lo, hi = V.min(0), V.max(0)
    grid = np.stack(np.meshgrid(np.linspace(0.1, 0.9, 16), np.linspace(0.1, 0.9, 16)), -1).reshape(-1, 2)
    grid = grid[np.linspace(0, len(grid) - 1, n).round().astype(int)]
    o = np.zeros((len(grid), 3), np.float32)
    o[:, :2] = lo[:2] + grid * (hi[:2] - lo[:2])
    o[:, 2] = hi[2] + 1.0
    d = np.tile(np.array([0.01, -0.02, -1.0], np.float32), (len(grid), 1))
    packed = bvh.intersect(o, d, tmin=0.25, tmax=50.0)
    twice = np.repeat(o, 2, axis=0)[::2], np.repeat(d, 2, axis=0)[::2]  # float32, row stride 24 bytes
    strided = bvh.intersect(*twice, tmin=0.25, tmax=50.0)
    f64 = bvh.intersect(o.astype(np.float64), d.astype(np.float64), tmin=0.25, tmax=50.0)
    arrays = bvh.intersect(o, d, tmin=np.full(len(o), 0.25, np.float32), tmax=np.full(len(o), 50.0, np.float32))
    six = bvh.intersect(np.hstack([o, d]), tmin=0.25, tmax=50.0)  # one (n, 6) array: halves 24 bytes a row
    assert (packed.prim_id >= 0).any()
    for other in (strided, f64, arrays, six):
        assert np.array_equal(packed.prim_id, other.prim_id) and np.array_equal(packed.t, other.t)
        assert np.array_equal(packed.u, other.u) and np.array_equal(packed.v, other.v)
    near = bvh.intersect(o, d, tmin=0.25, tmax=0.5)  # tmax is read: nothing within half a unit
    assert (near.prim_id == -1).all()
    assert np.array_equal(bvh.occluded(o, d, tmin=0.25, tmax=50.0), packed.prim_id >= 0)
    if n >= 16:
        # A bad ray inside a group of eight: the strided packet reader refuses it, and it is named.
        bad = np.hstack([o, d])
        bad[11, 4] = np.nan
        with pytest.raises(ValueError, match="11"):
            bvh.intersect(bad, tmin=0.25, tmax=50.0)


def test_zero_area_triangles_are_accepted_and_never_hit():
    V = np.array([[0, 0, 0], [1, 0, 0], [2, 0, 0], [0, 1, 0], [5, 5, 5]], np.float32)
    F = np.array([[0, 1, 2], [0, 0, 3], [4, 4, 4], [0, 1, 3]], np.int32)  # collinear, repeated, point, real
    bvh = boxwood.BVH(V, F)
    rng = np.random.default_rng(0)
    targets = np.concatenate([V[[0, 1, 2]] + rng.normal(0, 1e-3, (3, 3)), V[[4]], rng.uniform(0, 1, (50, 3)) * [1, 1, 0]])
    o = (targets + [0.01, 0.02, 3]).astype(np.float32)
    d = (targets - o).astype(np.float32)
    h = bvh.intersect(o, d)
    assert set(np.unique(h.prim_id)) <= {-1, 3}
    assert (h.prim_id == 3).any()


def test_stats_report_the_tree():
    V, F = GENERATED["soup"](4000)
    s = boxwood.BVH(V, F).stats()
    for key in ("sah_cost", "nodes", "leaves", "max_depth", "mean_depth", "bytes", "builder", "triangles"):
        assert key in s
    assert s["builder"] == "binned_sah" and s["triangles"] == 4000
    assert s["nodes"] == 2 * s["leaves"] - 1
    assert 1 <= s["min_leaf_prims"] <= s["mean_leaf_prims"] <= s["max_leaf_prims"] <= 8
    assert s["tree_bytes"] == 32 * s["nodes"] + 4 * 4000
    assert s["bytes"] == s["tree_bytes"] + 36 * 4000 + s["wide_bytes"]
    # float trees trace rays through the 8-wide layout: 224-byte nodes over 160-byte blocks of 4 triangles
    assert s["ray_layout"] == "wide8" and 0 < s["wide_nodes"] < s["nodes"]
    assert s["wide_bytes"] >= 224 * s["wide_nodes"] + 160 * (4000 // 4)
    assert s["sah_cost"] > 1 and 0 < s["mean_depth"] <= s["max_depth"] <= 64
    # A higher traversal cost makes the SAH prefer bigger leaves.
    s2 = boxwood.BVH(V, F, traversal_cost=4.0).stats()
    assert s2["mean_leaf_prims"] > s["mean_leaf_prims"]


def test_per_ray_counters():
    V, F = GENERATED["sphere"]()
    bvh = boxwood.BVH(V, F)
    o = np.float32([[0, 0, -5], [0, 0, -5]])
    d = np.float32([[0, 0, 1], [0, 1, 0]])  # through the sphere; away from it
    h = bvh.intersect(o, d, stats=True)
    assert h.hit[0] and not h.hit[1]
    assert h.nodes_visited[0] >= 2 and h.prims_tested[0] >= 1
    assert h.nodes_visited[1] <= 1 and h.prims_tested[1] == 0  # the wide kernel counts the root it tests


def test_hits_result_type():
    V, F = GENERATED["sphere"]()
    h = boxwood.BVH(V, F).intersect(np.float32([[0, 0, -5], [0, 5, -5]]), np.float32([[0, 0, 1], [0, 0, 1]]))
    assert h.t.dtype == np.float32 and h.prim_id.dtype == np.int32
    assert h.t[1] == np.inf and h.prim_id[1] == -1
    assert set(h.to_dict()) == {"t", "prim_id", "u", "v"} and len(h) == 2


# ---- bad input: clear errors naming the first offending element, never a crash ----

def _good():
    return GENERATED["sphere"](2)


@pytest.mark.parametrize("bad_value", [np.nan, np.inf, -np.inf])
def test_non_finite_vertex_is_named(bad_value):
    V, F = _good()
    V = V.copy()
    V[[17, 30]] = bad_value
    with pytest.raises(ValueError, match=r"vertices\[17\]"):
        boxwood.BVH(V, F)


def test_float64_vertex_beyond_float_range_is_named():
    V, F = _good()
    V = V.astype(np.float64)
    V[9, 1] = 1e300
    with pytest.raises(ValueError, match=r"vertices\[9\] is not finite in float32"):
        boxwood.BVH(V, F, dtype=np.float32)
    assert boxwood.BVH(V, F).dtype == np.float64  # representable in the default float64 tree


@pytest.mark.parametrize("bad_index", [-1, 10**6])
def test_out_of_range_index_is_named(bad_index):
    V, F = _good()
    F = F.copy()
    F[12, 2] = bad_index
    F[40, 0] = bad_index
    with pytest.raises(ValueError, match=r"faces\[12\]"):
        boxwood.BVH(V, F)


@pytest.mark.parametrize("shape", [(10, 2), (10,), (2, 10, 3)])
def test_wrong_vertex_shape(shape):
    _, F = _good()
    with pytest.raises(ValueError, match="vertices must have shape"):
        boxwood.BVH(np.zeros(shape, np.float32), F)


def test_wrong_dtypes():
    V, F = _good()
    with pytest.raises(TypeError, match="vertices"):
        boxwood.BVH(V.astype(np.complex64), F)
    with pytest.raises(TypeError, match="faces"):
        boxwood.BVH(V, F.astype(np.float32))
    with pytest.raises(TypeError, match="origins"):
        boxwood.BVH(V, F).intersect(np.array([["a", "b", "c"]]), np.zeros((1, 3)))


def test_empty_mesh():
    with pytest.raises(ValueError, match="no faces"):
        boxwood.BVH(np.zeros((0, 3), np.float32), np.zeros((0, 3), np.int32))
    with pytest.raises(ValueError, match="no faces"):
        boxwood.BVH(np.zeros((5, 3), np.float32), np.zeros((0, 3), np.int32))


def test_bad_rays_are_named_and_the_bvh_survives():
    V, F = _good()
    bvh = boxwood.BVH(V, F)
    o = np.zeros((10, 3), np.float32) + [0, 0, -5]
    d = np.tile(np.float32([0, 0, 1]), (10, 1))
    expect = bvh.intersect(o, d)
    bad = d.copy()
    bad[7] = 0
    with pytest.raises(ValueError, match="ray 7: direction has zero length"):
        bvh.intersect(o, bad)
    bad_o = o.copy()
    bad_o[3, 1] = np.nan
    with pytest.raises(ValueError, match="ray 3: origin is not finite"):
        bvh.occluded(bad_o, d)
    with pytest.raises(ValueError, match="differ in length"):
        bvh.intersect(o, d[:5])
    with pytest.raises(ValueError, match="tmax"):
        bvh.intersect(o, d, tmax=np.ones(3))
    with pytest.raises(ValueError, match="threads"):
        bvh.intersect(o, d, threads=0)
    after = bvh.intersect(o, d)
    assert np.array_equal(after.t, expect.t)


def test_bad_builder_and_config():
    V, F = _good()
    with pytest.raises(ValueError, match="unknown builder"):
        boxwood.BVH(V, F, builder="magic")
    with pytest.raises(ValueError, match="bin_count"):
        boxwood.BVH(V, F, bin_count=1)
    with pytest.raises(ValueError, match="leaf"):
        boxwood.BVH(V, F, min_leaf_size=4, max_leaf_size=2)


def test_empty_ray_batch():
    V, F = _good()
    h = boxwood.BVH(V, F).intersect(np.zeros((0, 3), np.float32), np.zeros((0, 3), np.float32))
    assert len(h) == 0
