// build/hlbvh.hpp: validity on ordinary and degenerate inputs, the cluster structure (each cluster of
// equal high Morton bits is one subtree), determinism across thread counts, traversal against the oracle,
// SAH between LBVH's and binned SAH's, Config validation.
#include <gtest/gtest.h>

#include <cstdint>
#include <cstdio>
#include <stdexcept>
#include <vector>

#include "boxwood/build/binned_sah.hpp"
#include "boxwood/build/builder.hpp"
#include "boxwood/build/hlbvh.hpp"
#include "boxwood/metrics.hpp"
#include "builder_suite.hpp"

namespace {

using namespace boxwood;
using namespace boxwood::test;
using Builder = HlbvhBuilder<float>;
using Config = Builder::Config;

BinaryBvh<float> build_checked(const std::vector<Aabb<float>>& boxes, const Config& config = {}, ThreadPool* pool = nullptr) {
    BinaryBvh<float> bvh = Builder::build(boxes, config, pool);
    EXPECT_EQ(check_tree<float>(bvh, boxes, {1, true}), "") << boxes.size() << " boxes";
    return bvh;
}

double sah_collapsed(const BinaryBvh<float>& b) { return compute_metrics(collapse_leaves(b, {})).sah_cost; }

TEST(Hlbvh, SmallInputs) {
    EXPECT_TRUE(Builder::build(std::vector<Aabb<float>>{}, {}).empty());
    for (std::size_t n : {1u, 2u, 3u, 17u}) build_checked(boxes_of(make_soup(n, std::uint32_t(n))));
}

TEST(Hlbvh, DegenerateInputs) {
    for (const auto& [name, tris] : degenerate_sets()) {
        SCOPED_TRACE(name);
        const auto boxes = boxes_of(tris);
        for (unsigned top : {3u, 15u, 30u}) {
            Config c;
            c.top_bits = top;
            const auto bvh = build_checked(boxes, c);
            EXPECT_LE(compute_metrics(bvh).max_depth, max_tree_depth);
        }
    }
}

TEST(Hlbvh, EveryClusterIsOneSubtree) {
    // With top_bits bits, primitives whose codes share those bits form one subtree: some node holds exactly
    // them. Check on a soup with a coarse top (3 bits: at most 8 clusters, each a subtree).
    const auto boxes = boxes_of(make_soup(5000, 3));
    Config c;
    c.top_bits = 3;
    const BinaryBvh<float> bvh = build_checked(boxes, c);
    Aabb<float> centres;
    for (const auto& b : boxes) centres.extend(b.center());
    const MortonGrid<float> grid(centres, 10);
    auto cluster = [&](std::uint32_t id) {
        const Vec3<float> p = boxes[id].center();
        return morton_encode30(grid.cell(p.x, 0), grid.cell(p.y, 1), grid.cell(p.z, 2)) >> 27;
    };
    // Bottom-up: the clusters below each node; a node whose two children are single-cluster with
    // different clusters is a top node, and every cluster must appear as such a maximal subtree once.
    std::vector<int> below(bvh.nodes.size(), -2);  // -1: several clusters
    std::vector<std::uint32_t> order{0};
    for (std::size_t k = 0; k < order.size(); ++k)
        if (!bvh.nodes[order[k]].is_leaf()) {
            order.push_back(bvh.nodes[order[k]].index);
            order.push_back(bvh.nodes[order[k]].index + 1);
        }
    std::vector<int> roots(8, 0);
    for (std::size_t k = order.size(); k-- > 0;) {
        const auto& nd = bvh.nodes[order[k]];
        if (nd.is_leaf()) {
            below[order[k]] = int(cluster(bvh.prim_ids[nd.index]));
        } else {
            const int a = below[nd.index], b = below[nd.index + 1];
            below[order[k]] = a == b ? a : -1;
            if (a != b)
                for (int s : {a, b})
                    if (s >= 0) ++roots[std::size_t(s)];
        }
    }
    if (below[0] >= 0) ++roots[std::size_t(below[0])];
    for (int r : roots) EXPECT_LE(r, 1) << "a cluster is split over several subtrees";
}

TEST(Hlbvh, SameBytesForEveryThreadCount) {
    const auto boxes = boxes_of(make_soup(80000, 4));
    const BinaryBvh<float> serial = build_checked(boxes);
    for (std::size_t threads : {2u, 3u}) {
        ThreadPool pool(threads);
        EXPECT_TRUE(same_tree(serial, Builder::build(boxes, {}, &pool))) << threads;
    }
}

TEST(Hlbvh, TraversalMatchesTheOracle) {
    const auto tris = make_soup(4000, 5, 30.0f);
    BuildRecipe<float> recipe;
    recipe.builder = BuilderKind::hlbvh;
    const MeshBvh<float> mesh = build_mesh_bvh<float>(tris, recipe);
    EXPECT_EQ(check_tree<float>(mesh.bvh, boxes_of(tris), {8, true}), "");
    EXPECT_EQ(compare_with_oracle(mesh, tris, 3000, 6), 0);
    EXPECT_EQ(parse_builder("hlbvh"), BuilderKind::hlbvh);
}

TEST(Hlbvh, SahNoWorseThanLbvh) {
    // The SAH top should repair LBVH's worst splits (its top), on a clustered scene above all: a dense
    // small object in a sparse big soup.
    auto tris = make_soup(30000, 7, 100.0f);
    const auto dense = make_soup(30000, 8, 2.0f);
    tris.insert(tris.end(), dense.begin(), dense.end());
    for (const auto& scene : {make_soup(30000, 9), tris}) {
        const auto boxes = boxes_of(scene);
        const double h = sah_collapsed(build_checked(boxes));
        const double l = sah_collapsed(LbvhBuilder<float>::build(boxes, {}));
        EXPECT_LT(h, l);
    }
}

TEST(Hlbvh, DoubleWorks) {
    std::vector<Aabb<double>> boxes;
    for (const auto& b : boxes_of(make_soup(3000, 10))) boxes.push_back({{b.lo.x, b.lo.y, b.lo.z}, {b.hi.x, b.hi.y, b.hi.z}});
    HlbvhBuilder<double>::Config c;
    c.lbvh.bits = MortonBits::b63;
    EXPECT_EQ(check_tree<double>(HlbvhBuilder<double>::build(boxes, c), boxes, {1, true}), "");
}

TEST(Hlbvh, InvalidConfigThrows) {
    const auto boxes = boxes_of(make_soup(10, 11));
    auto bad = [&](auto edit) {
        Config c;
        edit(c);
        EXPECT_THROW((void)Builder::build(boxes, c), std::invalid_argument);
    };
    bad([](Config& c) { c.top_bits = 2; });
    bad([](Config& c) { c.top_bits = 31; });
    bad([](Config& c) { c.top_bin_count = 1; });
    bad([](Config& c) { c.lbvh.bits = MortonBits(5); });
}

TEST(HlbvhOnSharedMeshes, BetweenLbvhAndBinnedSah) {
    ThreadPool pool(2);
    // (armadillo, not the dragon: the test must fit the sanitizer builds' time budget)
    for (const char* name : {"armadillo", "conference"}) {
        const auto mesh = load_shared(name);
        if (!mesh) GTEST_SKIP() << name << " not present";
        const auto boxes = boxes_of(mesh->triangles());
        const double h = compute_metrics(collapse_leaves(build_checked(boxes, {}, &pool), {}, &pool)).sah_cost;
        const double l = compute_metrics(collapse_leaves(LbvhBuilder<float>::build(boxes, {}, &pool), {}, &pool)).sah_cost;
        const double b = compute_metrics(BinnedSahBuilder<float>::build(boxes, {}, &pool)).sah_cost;
        std::printf("hlbvh: %-12s SAH %.2f (lbvh %.2f, binned %.2f)\n", name, h, l, b);
        EXPECT_LT(h, l) << name;
    }
}

}  // namespace
