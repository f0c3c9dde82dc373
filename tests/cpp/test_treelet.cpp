// build/treelet.hpp: trees stay valid over the same primitives, the SAH never rises and drops clearly on
// LBVH trees, the restructuring is optimal on small trees (against brute force over all topologies),
// degenerate inputs, the depth limit, determinism across thread counts, traversal against the oracle.
#include <gtest/gtest.h>

#include <algorithm>
#include <bit>
#include <cmath>
#include <chrono>
#include <cstdint>
#include <cstdio>
#include <limits>
#include <stdexcept>
#include <vector>

#include "boxwood/build/binned_sah.hpp"
#include "boxwood/build/builder.hpp"
#include "boxwood/build/lbvh.hpp"
#include "boxwood/build/treelet.hpp"
#include "boxwood/metrics.hpp"
#include "builder_suite.hpp"

namespace {

using namespace boxwood;
using namespace boxwood::test;
using Treelet = TreeletOptimizer<float>;

double sah(const BinaryBvh<float>& b) { return compute_metrics(b).sah_cost; }

BinaryBvh<float> optimize_checked(const BinaryBvh<float>& in, const std::vector<Aabb<float>>& boxes,
                                  const Treelet::Config& config = {}, ThreadPool* pool = nullptr,
                                  Treelet::Stats* stats = nullptr) {
    const BinaryBvh<float> out = Treelet::optimize(in, config, pool, stats);
    const std::size_t max_leaf = in.empty() ? 1 : std::max(config.collapse.max_leaf_size, compute_metrics(in).max_leaf_size);
    EXPECT_EQ(check_tree<float>(out, boxes, {max_leaf, true}), "");
    if (!in.empty() && std::isfinite(sah(in))) {  // (float areas of 1e30-sized boxes overflow)
        EXPECT_LE(sah(out), sah(in) * (1 + 1e-6)) << "treelet restructuring raised the SAH";
    }
    EXPECT_LE(compute_metrics(out).max_depth, max_tree_depth);
    return out;
}

// The cheapest summed inner-node area of any binary tree over these boxes, by brute force over every way
// to split every subset (independent of the optimizer's subset enumeration order).
double best_inner_area(const std::vector<Aabb<float>>& leaves) {
    const std::size_t n = leaves.size();
    std::vector<double> best(std::size_t{1} << n, 0);
    for (std::uint32_t s = 1; s < (1u << n); ++s) {
        if (std::has_single_bit(s)) continue;
        Aabb<float> box;
        for (std::size_t k = 0; k < n; ++k)
            if (s >> k & 1) box.extend(leaves[k]);
        double b = std::numeric_limits<double>::infinity();
        for (std::uint32_t p = (s - 1) & s; p != 0; p = (p - 1) & s) b = std::min(b, best[p] + best[s ^ p]);
        best[s] = double(box.half_area()) + b;
    }
    return best[(1u << n) - 1];
}

double inner_area(const BinaryBvh<float>& b) {
    double sum = 0;
    for (const auto& nd : b.nodes)
        if (!nd.is_leaf()) sum += double(nd.bounds().half_area());
    return sum;
}

TEST(Treelet, EmptyAndTinyTrees) {
    EXPECT_TRUE(Treelet::optimize(BinaryBvh<float>{}, {}).empty());
    for (std::size_t n : {1u, 2u, 3u, 5u, 7u}) {
        const auto boxes = boxes_of(make_soup(n, std::uint32_t(n)));
        optimize_checked(LbvhBuilder<float>::build(boxes, {}), boxes);
    }
}

TEST(Treelet, SmallTreesBecomeOptimal) {
    // Up to 7 leaves the root's treelet is the whole tree: the result's inner areas must be the optimum.
    Treelet::Config config;
    config.min_subtree_prims = 1;
    config.collapse.max_leaf_size = 1;  // keep the leaves, so the inner areas compare
    for (std::uint32_t seed = 0; seed < 50; ++seed) {
        const std::size_t n = 3 + seed % 5;
        const auto boxes = boxes_of(make_soup(n, seed + 100, 20.0f));
        const BinaryBvh<float> out = optimize_checked(LbvhBuilder<float>::build(boxes, {}), boxes, config);
        EXPECT_NEAR(inner_area(out), best_inner_area(boxes), 1e-4 * best_inner_area(boxes)) << seed;
    }
}

TEST(Treelet, LowersTheSahOfLbvhTrees) {
    ThreadPool pool(2);
    for (const auto& tris : {make_soup(20000, 1), make_sphere(6).triangles()}) {
        const auto boxes = boxes_of(tris);
        const BinaryBvh<float> raw = LbvhBuilder<float>::build(boxes, {}, &pool);
        const double collapsed = sah(collapse_leaves(raw, {}, &pool));
        Treelet::Stats stats;
        const BinaryBvh<float> out = optimize_checked(raw, boxes, {}, &pool, &stats);
        EXPECT_LT(sah(out), 0.95 * collapsed);
        EXPECT_GT(stats.restructured, 0u);
        EXPECT_GE(stats.iterations, 1u);
        // A binned SAH tree is already good: never worse.
        const BinaryBvh<float> binned = BinnedSahBuilder<float>::build(boxes, {}, &pool);
        optimize_checked(binned, boxes, {}, &pool);
    }
}

TEST(Treelet, RespectsTheDepthLimit) {
    // A caterpillar of 63 levels (exponentially spaced boxes): restructuring may not push any leaf past
    // max_tree_depth, though deeper trees would be cheaper here.
    std::vector<Aabb<float>> boxes;
    for (int i = 0; i < 64; ++i) boxes.push_back({{std::exp2(float(i)), 0, 0}, {std::exp2(float(i)) + 0.5f, 1, 1}});
    BinaryBvh<float> chain;
    chain.prim_ids.resize(64);
    chain.nodes.resize(127);
    // Inner node k (at 2k) has children 2k+1 (leaf of box k) and 2k+2 (the rest).
    for (std::uint32_t k = 0; k < 64; ++k) chain.prim_ids[k] = k;
    for (std::uint32_t k = 0; k < 63; ++k) {
        chain.nodes[2 * k + 1] = {boxes[k].lo, k, boxes[k].hi, 1};
        chain.nodes[2 * k].index = 2 * k + 1;
    }
    chain.nodes[126] = {boxes[63].lo, 63, boxes[63].hi, 1};
    for (std::uint32_t k = 63; k-- > 0;) {
        const Aabb<float> b = merge(chain.nodes[2 * k + 1].bounds(), chain.nodes[2 * k + 2].bounds());
        chain.nodes[2 * k].set_bounds(b);
    }
    ASSERT_EQ(check_tree<float>(chain, boxes, {1, true}), "");
    Treelet::Config config;
    config.min_subtree_prims = 1;
    config.collapse.max_leaf_size = 1;
    optimize_checked(chain, boxes, config);
}

TEST(Treelet, DegenerateInputs) {
    for (const auto& [name, tris] : degenerate_sets()) {
        SCOPED_TRACE(name);
        const auto boxes = boxes_of(tris);
        optimize_checked(LbvhBuilder<float>::build(boxes, {}), boxes);
        BinnedSahBuilder<float>::Config one;
        one.max_leaf_size = 1;
        optimize_checked(BinnedSahBuilder<float>::build(boxes, one), boxes);
    }
}

TEST(Treelet, SameBytesForEveryThreadCount) {
    const auto boxes = boxes_of(make_soup(60000, 2));
    const BinaryBvh<float> in = LbvhBuilder<float>::build(boxes, {});
    const BinaryBvh<float> serial = optimize_checked(in, boxes);
    for (std::size_t threads : {2u, 3u}) {
        ThreadPool pool(threads);
        EXPECT_TRUE(same_tree(serial, Treelet::optimize(in, {}, &pool))) << threads;
    }
}

TEST(Treelet, TraversalMatchesTheOracleAndRecipeRoutes) {
    const auto tris = make_soup(3000, 3, 30.0f);
    for (BuilderKind b : {BuilderKind::lbvh, BuilderKind::binned_sah, BuilderKind::hlbvh, BuilderKind::ploc}) {
        BuildRecipe<float> recipe;
        recipe.builder = b;
        recipe.optimizer = OptimizerKind::treelet;
        const MeshBvh<float> mesh = build_mesh_bvh<float>(tris, recipe);
        EXPECT_EQ(check_tree<float>(mesh.bvh, boxes_of(tris), {8, true}), "") << name(b);
        EXPECT_EQ(compare_with_oracle(mesh, tris, 1500, 4), 0) << name(b);
    }
    EXPECT_EQ(parse_optimizer("treelet"), OptimizerKind::treelet);
    EXPECT_EQ(name(OptimizerKind::treelet), "treelet");
}

TEST(Treelet, DoubleWorks) {
    std::vector<Aabb<double>> boxes;
    for (const auto& b : boxes_of(make_soup(3000, 5))) boxes.push_back({{b.lo.x, b.lo.y, b.lo.z}, {b.hi.x, b.hi.y, b.hi.z}});
    const BinaryBvh<double> in = LbvhBuilder<double>::build(boxes, {});
    const BinaryBvh<double> out = TreeletOptimizer<double>::optimize(in, {});
    EXPECT_EQ(check_tree<double>(out, boxes, {8, true}), "");
    EXPECT_LT(compute_metrics(out).sah_cost, compute_metrics(collapse_leaves(in, {})).sah_cost);
}

TEST(Treelet, InvalidConfigThrows) {
    const auto boxes = boxes_of(make_soup(10, 6));
    const BinaryBvh<float> in = LbvhBuilder<float>::build(boxes, {});
    auto bad = [&](auto edit) {
        Treelet::Config c;
        edit(c);
        EXPECT_THROW((void)Treelet::optimize(in, c), std::invalid_argument);
    };
    bad([](Treelet::Config& c) { c.treelet_leaves = 2; });
    bad([](Treelet::Config& c) { c.treelet_leaves = 9; });
    bad([](Treelet::Config& c) { c.iterations = 0; });
    bad([](Treelet::Config& c) { c.min_subtree_prims = 0; });
    bad([](Treelet::Config& c) { c.collapse.max_leaf_size = 0; });
}

TEST(TreeletOnSharedMeshes, SahBeforeAndAfter) {
    ThreadPool pool(2);
    for (const char* name : {"bunny", "conference", "sibenik"}) {
        const auto mesh = load_shared(name);
        if (!mesh) GTEST_SKIP() << name << " not present";
        const auto boxes = boxes_of(mesh->triangles());
        const BinaryBvh<float> raw = LbvhBuilder<float>::build(boxes, {}, &pool);
        const double before = sah(collapse_leaves(raw, {}, &pool));
        const auto t0 = std::chrono::steady_clock::now();
        const BinaryBvh<float> out = optimize_checked(raw, boxes, {}, &pool);
        const double ms = std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count();
        std::printf("treelet: %-12s lbvh+collapse SAH %.2f -> %.2f (%.1f%% lower), %.0f ms (2 threads)\n", name, before,
                    sah(out), 100 * (1 - sah(out) / before), ms);
        EXPECT_LT(sah(out), before) << name;
    }
}

}  // namespace
