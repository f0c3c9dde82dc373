"""Every builder and optimizer by name: valid trees (checked through the oracle), presets, settings, quality."""
from __future__ import annotations

import numpy as np
import pytest

import boxwood
from conftest import GENERATED, load_shared, random_rays
from test_bvh import assert_matches_oracle

ROWS = ([(b, None) for b in boxwood.BUILDERS] + [(b, "reinsertion") for b in ("binned_sah", "lbvh")]
        + [(b, "treelet") for b in ("lbvh", "binned_sah")])


def test_names_the_issue_asks_for():
    assert set(boxwood.BUILDERS) == {"binned_sah", "sweep_sah", "lbvh", "ploc", "spatial_split", "hlbvh"}
    assert set(boxwood.OPTIMIZERS) == {"reinsertion", "treelet"}
    assert set(boxwood.QUALITIES) == {"fast", "balanced", "high"}


@pytest.mark.parametrize("builder,optimizer", ROWS)
@pytest.mark.parametrize("scene", ["soup", "terrain", "sphere"])
def test_every_builder_matches_the_oracle(builder, optimizer, scene):
    V, F = GENERATED[scene]()
    bvh = boxwood.BVH(V, F, builder=builder, optimize=optimizer)
    s = bvh.stats()
    assert s["builder"] == builder and s["optimizer"] == (optimizer or "none")
    assert s["nodes"] == 2 * s["leaves"] - 1 and s["max_depth"] <= 64
    assert 1 <= s["min_leaf_prims"] and s["max_leaf_prims"] <= 8
    o, d = random_rays(V, 300, seed=21)
    assert_matches_oracle(V, F, bvh, o, d)


@pytest.mark.parametrize("builder,optimizer", ROWS)
def test_every_builder_is_independent_of_the_thread_count(builder, optimizer):
    V, F = GENERATED["soup"](30000)
    a = boxwood.BVH(V, F, builder=builder, optimize=optimizer, threads=1)
    b = boxwood.BVH(V, F, builder=builder, optimize=optimizer)
    o, d = random_rays(V, 5000, seed=2)
    ha, hb = a.intersect(o, d), b.intersect(o, d)
    assert a.stats()["sah_cost"] == b.stats()["sah_cost"] and a.stats()["nodes"] == b.stats()["nodes"]
    assert np.array_equal(ha.prim_id, hb.prim_id) and np.array_equal(ha.t, hb.t)


def test_quality_presets_pick_their_builders_and_explicit_names_override():
    V, F = GENERATED["soup"](2000)
    assert boxwood.BVH(V, F, quality="fast").stats()["builder"] == "lbvh"
    assert boxwood.BVH(V, F, quality="balanced").stats()["builder"] == "binned_sah"
    high = boxwood.BVH(V, F, quality="high").stats()
    assert high["builder"] == "sweep_sah" and high["optimizer"] == "reinsertion"
    assert boxwood.BVH(V, F, quality="high", builder="ploc").stats()["builder"] == "ploc"
    assert boxwood.BVH(V, F).stats()["builder"] == "binned_sah"


def test_quality_ordering_on_a_real_mesh():
    V, F = load_shared("bunny")
    cost = {row: boxwood.BVH(V, F, builder=row[0], optimize=row[1]).stats()["sah_cost"] for row in ROWS}
    binned, sweep = cost[("binned_sah", None)], cost[("sweep_sah", None)]
    assert sweep <= binned * 1.005            # the full sweep is the reference
    assert binned <= sweep * 1.03             # the issue's target: binned within 3% of sweep
    assert cost[("ploc", None)] < cost[("lbvh", None)]
    assert cost[("binned_sah", "reinsertion")] < binned
    assert cost[("lbvh", "reinsertion")] < cost[("lbvh", None)]


def test_overlap_is_reported_on_request_and_orders_builders():
    V, F = GENERATED["soup"](3000)
    sweep = boxwood.BVH(V, F, builder="sweep_sah")
    assert "epo" not in sweep.stats()
    s = sweep.stats(overlap=True)
    assert s["epo"] > 0 and sweep.stats()["epo"] == s["epo"]  # kept once computed
    lbvh = boxwood.BVH(V, F, builder="lbvh").stats(overlap=True)
    assert lbvh["epo"] > s["epo"]


def test_settings_reach_their_builders_and_others_are_refused():
    V, F = GENERATED["soup"](3000)
    assert boxwood.BVH(V, F, builder="ploc", search_radius=2).stats()["builder"] == "ploc"
    # Radius 1 is clearly worse than the default on a real mesh (the SAH is not monotone in the radius beyond
    # a few: on the bunny 4 beats 16 slightly).
    Vb, Fb = load_shared("bunny")
    wide = boxwood.BVH(Vb, Fb, builder="ploc", search_radius=16).stats()["sah_cost"]
    narrow = boxwood.BVH(Vb, Fb, builder="ploc", search_radius=1).stats()["sah_cost"]
    assert wide < 0.99 * narrow
    assert boxwood.BVH(V, F, builder="lbvh", morton_bits=63).stats()["nodes"] > 0
    assert boxwood.BVH(V, F, builder="lbvh", max_leaf_size=2).stats()["max_leaf_prims"] <= 2
    with pytest.raises(ValueError, match="bin_count applies to builder 'binned_sah', 'spatial_split' or 'hlbvh', not 'lbvh'"):
        boxwood.BVH(V, F, builder="lbvh", bin_count=8)
    with pytest.raises(ValueError, match="search_radius applies to builder 'ploc'"):
        boxwood.BVH(V, F, search_radius=4)
    with pytest.raises(ValueError, match="morton_bits must be 30 or 63"):
        boxwood.BVH(V, F, builder="lbvh", morton_bits=32)
    with pytest.raises(ValueError, match="unknown quality"):
        boxwood.BVH(V, F, quality="ultra")
    with pytest.raises(ValueError, match="unknown optimizer"):
        boxwood.BVH(V, F, optimize="anneal")
    assert boxwood.BVH(V, F, optimize="treelet").stats()["optimizer"] == "treelet"


def test_spatial_split_settings_stats_and_refusals():
    V, F = GENERATED["terrain"]()
    s = boxwood.BVH(V, F, builder="spatial_split", max_growth=0.5, alpha=0.0, spatial_bin_count=16, bin_count=12,
                    min_leaf_size=1, max_leaf_size=4, unsplit=False).stats()
    assert s["triangles"] == len(F) and s["references"] >= len(F) and s["references"] <= 1.5 * len(F) + 1
    assert (s["spatial_bin_count"], s["bin_count"], s["max_leaf_size"], s["unsplit"]) == (16, 12, 4, False)
    assert s["max_leaf_prims"] <= 4 and s["alpha"] == 0.0 and s["max_growth"] == 0.5
    none = boxwood.BVH(V, F, builder="spatial_split", max_growth=0.0).stats()
    assert none["references"] == none["triangles"] == len(F)
    for key, value in dict(spatial_bin_count=8, alpha=0.1, max_growth=0.1, unsplit=True).items():
        with pytest.raises(ValueError, match=f"{key} applies to builder 'spatial_split', not 'binned_sah'"):
            boxwood.BVH(V, F, **{key: value})
    with pytest.raises(ValueError, match="spatial_bin_count must be in"):
        boxwood.BVH(V, F, builder="spatial_split", spatial_bin_count=1)
    with pytest.raises(ValueError, match="alpha must be in"):
        boxwood.BVH(V, F, builder="spatial_split", alpha=2.0)
    # Costs reach the spatial split builder: free traversal splits leaves further.
    cheap = boxwood.BVH(V, F, builder="spatial_split", traversal_cost=0.0).stats()
    default = boxwood.BVH(V, F, builder="spatial_split").stats()
    assert cheap["mean_leaf_prims"] < default["mean_leaf_prims"] and cheap["traversal_cost"] == 0.0


def test_spatial_split_duplicates_are_hidden_from_region_queries():
    V, F = GENERATED["terrain"]()
    split = boxwood.BVH(V, F, builder="spatial_split", max_growth=1.0, alpha=0.0)
    plain = boxwood.BVH(V, F)
    assert split.stats()["references"] > len(F) and len(split) == len(F)
    lo, hi = np.float32([[-0.3, -0.3, -1], [0, 0, -1]]), np.float32([[0.2, 0.1, 1], [0.5, 0.5, 1]])
    for got, want in zip(split.overlap_box(lo, hi), plain.overlap_box(lo, hi)):
        assert np.array_equal(got, want)
    with pytest.raises(ValueError, match="spatial_split"):
        split.nearest(V[:2], 3)
    with pytest.raises(ValueError, match="spatial_split"):
        split.refit(V)


def test_hlbvh_and_treelet_settings():
    V, F = GENERATED["soup"](3000)
    h = boxwood.BVH(V, F, builder="hlbvh", top_bits=9, morton_bits=63, bin_count=8).stats()
    assert (h["builder"], h["top_bits"], h["bin_count"]) == ("hlbvh", 9, 8)
    with pytest.raises(ValueError, match="top_bits applies to builder 'hlbvh'"):
        boxwood.BVH(V, F, top_bits=9)
    with pytest.raises(ValueError, match="top_bits must be in"):
        boxwood.BVH(V, F, builder="hlbvh", top_bits=2)
    t = boxwood.BVH(V, F, builder="lbvh", optimize="treelet", treelet_leaves=5, treelet_iterations=1,
                    min_subtree_prims=3).stats()
    assert (t["treelet_leaves"], t["treelet_iterations"], t["min_subtree_prims"]) == (5, 1, 3)
    assert t["sah_cost"] < boxwood.BVH(V, F, builder="lbvh").stats()["sah_cost"]
    with pytest.raises(ValueError, match="treelet_leaves applies to optimize='treelet'"):
        boxwood.BVH(V, F, treelet_leaves=5)
    with pytest.raises(ValueError, match="treelet_leaves must be in"):
        boxwood.BVH(V, F, optimize="treelet", treelet_leaves=9)


@pytest.mark.parametrize("builder", ["lbvh", "ploc", "sweep_sah", "spatial_split", "hlbvh"])
def test_degenerate_inputs_build_with_every_builder(builder):
    rng = np.random.default_rng(0)
    same = np.tile(np.float32([[0, 0, 0], [1, 0, 0], [0, 1, 0]]), (500, 1))  # 500 copies of one triangle
    F = np.arange(1500, dtype=np.int32).reshape(-1, 3)
    h = boxwood.BVH(same, F, builder=builder).intersect(np.float32([[0.2, 0.2, 1]]), np.float32([[0, 0, -1]]))
    assert h.prim_id[0] >= 0 and h.t[0] == pytest.approx(1.0)
    one = boxwood.BVH(same[:3], F[:1], builder=builder)
    assert one.stats()["nodes"] == 1
    flat = rng.uniform(0, 1, (3000, 3)).astype(np.float32)
    flat[:, 2] = 0  # a coplanar sheet
    bvh = boxwood.BVH(flat, F[:1000], builder=builder)
    assert bvh.stats()["max_depth"] <= 64


def test_bench_builders_prints_a_checked_row_for_every_builder_and_optimizer(tmp_path, capsys):
    from boxwood import cli

    import json

    import trimesh

    mesh = tmp_path / "sphere.ply"
    trimesh.Trimesh(*GENERATED["sphere"](), process=False).export(mesh)
    path = tmp_path / "builders.json"
    assert cli.main(["bench", str(mesh), "--builders", "--repeats", "1", "--width", "48", "--height", "48",
                     "--json", str(path)]) == 0

    report = json.loads(path.read_text())
    labels = [r["builder"] for r in report["rows"]]
    assert set(boxwood.BUILDERS) <= set(labels)
    assert {"binned_sah + reinsertion", "lbvh + treelet"} <= set(labels)
    sweep = next(r["sah_cost"] for r in report["rows"] if r["builder"] == "sweep_sah")
    for r in report["rows"]:
        assert r["sah_cost"] > 0 and r["build_ms"]["1"] > 0 and r["build_ms"]["all"] > 0, r["builder"]
        assert r["mrays_per_s"]["camera"]["1"] > 0, r["builder"]
        if r["builder"] == "binned_sah":  # within a few percent of the reference sweep
            assert r["sah_cost"] <= 1.05 * sweep
    out = capsys.readouterr().out
    for label in labels:
        assert f"| {label} " in out


@pytest.mark.parametrize("builder", ["binned_sah", "lbvh", "ploc"])
def test_wide_cut_is_chosen_by_name_and_every_cut_traces_like_the_oracle(builder, tmp_path):
    V, F = GENERATED["soup"]()
    cuts = {cut: boxwood.BVH(V, F, builder=builder, wide_cut=cut) for cut in ("greedy", "optimal", "auto")}
    o, d = random_rays(V, 300, seed=22)
    for cut, bvh in cuts.items():
        assert_matches_oracle(V, F, bvh, o, d)
        assert bvh.stats()["sah_cost"] == cuts["greedy"].stats()["sah_cost"], cut  # the same binary tree
        P = np.random.default_rng(3).uniform(V.min(0), V.max(0), (200, 3))
        ref = cuts["greedy"].closest_point(P)
        np.testing.assert_allclose(bvh.closest_point(P).distance, ref.distance, rtol=1e-6, atol=1e-7)
    nodes = {cut: bvh.stats()["wide_nodes"] for cut, bvh in cuts.items()}
    assert nodes["optimal"] < nodes["greedy"]  # fuller nodes: the optimal cut is a different, smaller tree
    assert nodes["auto"] == (nodes["greedy"] if builder in ("lbvh", "ploc") else nodes["optimal"])
    # The cut is saved with the tree and comes back as it was.
    path = tmp_path / "greedy.bvh"
    cuts["greedy"].save(path)
    assert boxwood.load(path).stats()["wide_nodes"] == nodes["greedy"]
    with pytest.raises(ValueError, match="wide_cut"):
        boxwood.BVH(V, F, builder=builder, wide_cut="best")
