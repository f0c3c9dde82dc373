// build/sweep_sah.hpp: tree validity on ordinary and degenerate inputs, determinism across thread counts,
// Config validation, every node's split against a brute-force sweep, the SAH's leaf decisions, quality
// against binned SAH, and traversal over its trees against the brute-force ray oracle.
#include <gtest/gtest.h>

#include <algorithm>
#include <bit>
#include <cmath>
#include <cstdint>
#include <cstring>
#include <limits>
#include <numeric>
#include <random>
#include <stdexcept>
#include <string>
#include <thread>
#include <vector>

#include "boxwood/build/binned_sah.hpp"
#include "boxwood/build/sweep_sah.hpp"
#include "boxwood/mesh_bvh.hpp"
#include "boxwood/metrics.hpp"
#include "boxwood/traverse/ray_single.hpp"
#include "boxwood/extern_templates.hpp"
#include "oracle.hpp"
#include "scenes.hpp"
#include "tree_check.hpp"

namespace {

using namespace boxwood;
using namespace boxwood::test;
using Builder = SweepSahBuilder<float>;
using Config = Builder::Config;
using V = Vec3<float>;
constexpr float inf = std::numeric_limits<float>::infinity();

template <class T>
BinaryBvh<T> build_checked(const std::vector<Aabb<T>>& boxes, const typename SweepSahBuilder<T>::Config& config,
                           ThreadPool* pool = nullptr) {
    BinaryBvh<T> bvh = SweepSahBuilder<T>::build(boxes, config, pool);
    EXPECT_EQ(check_tree<T>(bvh, boxes, {config.max_leaf_size, true}), "") << boxes.size() << " boxes";
    return bvh;
}

template <class T>
BinaryBvh<T> build_checked(const std::vector<Triangle<T>>& tris, const typename SweepSahBuilder<T>::Config& config,
                           ThreadPool* pool = nullptr) {
    return build_checked(boxes_of(tris), config, pool);
}

// Sends even small inputs through the task and parallel-sweep paths.
Config eager_parallel() {
    Config c;
    c.task_threshold = 16;
    c.parallel_sweep_threshold = 64;
    return c;
}

Triangle<float> tri_at(V c, float size) { return {c, c + V{size, 0, 0}, c + V{0, size, size * 0.5f}}; }

Aabb<float> cube(V c, V half) { return {c - half, c + half}; }

double half_area(const Aabb<float>& b) {
    if (b.is_empty()) return 0;
    const double ex = double(b.hi.x) - b.lo.x, ey = double(b.hi.y) - b.lo.y, ez = double(b.hi.z) - b.lo.z;
    return ex * ey + ey * ez + ez * ex;
}

// ------------------------------------------------------------------------------------ validity

TEST(SweepSah, EmptyInputGivesAnEmptyTree) {
    const BinaryBvh<float> bvh = Builder::build({}, Config{});
    EXPECT_TRUE(bvh.empty());
    EXPECT_TRUE(bvh.prim_ids.empty());
    ThreadPool pool(2);
    EXPECT_TRUE(Builder::build({}, Config{}, &pool).empty());
}

TEST(SweepSah, OneTriangleIsASingleLeaf) {
    const BinaryBvh<float> bvh = build_checked<float>(std::vector{tri_at({1, 2, 3}, 1)}, Config{});
    ASSERT_EQ(bvh.nodes.size(), 1u);
    EXPECT_TRUE(bvh.nodes[0].is_leaf());
    EXPECT_EQ(bvh.prim_ids, std::vector<std::uint32_t>{0});
}

TEST(SweepSah, TwoTrianglesBuildAValidTree) {
    const std::vector<Triangle<float>> two{tri_at({0, 0, 0}, 1), tri_at({10, 0, 0}, 1)};
    EXPECT_EQ(build_checked(two, Config{}).nodes.size(), 3u);  // far apart: splitting is cheaper than a leaf
    const std::vector<Triangle<float>> close{tri_at({0, 0, 0}, 1), tri_at({0.1f, 0, 0}, 1)};
    EXPECT_EQ(build_checked(close, Config{}).nodes.size(), 1u);  // overlapping: one leaf is cheaper
    Config leaf1;
    leaf1.max_leaf_size = 1;
    const BinaryBvh<float> bvh = build_checked(two, leaf1);
    ASSERT_EQ(bvh.nodes.size(), 3u);
    EXPECT_EQ(bvh.nodes[1].bounds().lo.x, 0.0f);  // left child: the lower centre
}

TEST(SweepSah, RandomSoupsOfManySizesBuildValidTrees) {
    ThreadPool pool(2);
    for (std::size_t n : {1u, 2u, 3u, 5u, 8u, 9u, 17u, 100u, 1000u, 4097u, 20000u})
        for (std::uint32_t seed : {1u, 2u}) {
            build_checked(make_soup(n, seed), Config{});
            build_checked(make_soup(n, seed), eager_parallel(), &pool);
        }
}

TEST(SweepSah, ClosedSphereBuildsAValidTree) { build_checked(make_sphere(5).triangles(), Config{}); }

TEST(SweepSah, AllCentroidsEqualBuildsABalancedTree) {
    // Copies of one triangle: no axis has a centre extent, so every split is the median one.
    const std::vector<Triangle<float>> copies(5000, tri_at({1, 2, 3}, 0.5f));
    ThreadPool pool(2);
    for (std::size_t leaf : {1u, 4u, 8u}) {
        Config c;
        c.max_leaf_size = leaf;
        const TreeMetrics m = compute_metrics(build_checked(copies, c));
        EXPECT_LE(m.max_depth, std::size_t(std::bit_width(5000u / leaf)) + 1u) << leaf;
        build_checked(copies, eager_parallel(), &pool);
    }
}

TEST(SweepSah, CopiesOfAPointTriangleBuildAValidTree) {
    const V p{0.5f, -2, 7};
    build_checked(std::vector<Triangle<float>>(3000, Triangle<float>{p, p, p}), Config{});
}

TEST(SweepSah, CopiesAtTwoPointsAreSeparatedFirst) {
    std::vector<Aabb<float>> boxes;
    for (int i = 0; i < 1000; ++i) boxes.push_back(cube({i % 2 ? 10.0f : 0.0f, 0, 0}, V{0.1f}));
    const BinaryBvh<float> bvh = build_checked(boxes, Config{});
    const auto& root = bvh.nodes[0];
    ASSERT_FALSE(root.is_leaf());
    EXPECT_LT(bvh.nodes[root.index].bounds().extent().x, 0.3f);
    EXPECT_LT(bvh.nodes[root.index + 1].bounds().extent().x, 0.3f);
}

TEST(SweepSah, CoplanarSheetBuildsAValidTree) {
    std::vector<Triangle<float>> sheet;
    std::mt19937 rng(3);
    std::uniform_real_distribution<float> u(0, 100);
    for (int i = 0; i < 10000; ++i) {
        const V a{u(rng), u(rng), 0};
        sheet.push_back({a, a + V{1, 0, 0}, a + V{0, 1, 0}});
    }
    const BinaryBvh<float> bvh = build_checked(sheet, Config{});
    for (const auto& n : bvh.nodes) EXPECT_EQ(n.lo.z, 0.0f);
}

TEST(SweepSah, HugeAndTinyTrianglesMixedBuildAValidTree) {
    // Areas of the huge ones overflow float to infinity: such splits must not be taken as cheap.
    std::vector<Triangle<float>> tris;
    std::mt19937 rng(5);
    std::uniform_real_distribution<float> u(-1, 1);
    for (int i = 0; i < 5000; ++i) {
        const float size = i % 3 == 0 ? 1e30f : (i % 3 == 1 ? 1e-30f : 1.0f);
        tris.push_back(tri_at({u(rng) * size, u(rng) * size, u(rng) * size}, size * (0.5f + u(rng) * 0.25f)));
    }
    ThreadPool pool(2);
    build_checked(tris, Config{});
    build_checked(tris, eager_parallel(), &pool);
}

TEST(SweepSah, ZeroAreaTrianglesBuildAValidTree) {
    std::vector<Triangle<float>> tris = make_soup(3000, 9);
    for (std::size_t i = 0; i < tris.size(); i += 2) tris[i].p2 = tris[i].p1;  // repeated vertex
    for (std::size_t i = 1; i < tris.size(); i += 4) tris[i].p2 = tris[i].p0 + (tris[i].p1 - tris[i].p0) * 2.0f;
    build_checked(tris, Config{});
}

TEST(SweepSah, PointBoxesBuildAValidTree) {
    // Points on a line: every box has zero area, so every split costs 0 and ties decide (toward balance).
    std::vector<Aabb<float>> boxes;
    std::mt19937 rng(31);
    std::uniform_real_distribution<float> u(0, 1);
    for (int i = 0; i < 4000; ++i) {
        const V p{u(rng), 0, 0};
        boxes.push_back({p, p});
    }
    Config c;
    c.max_leaf_size = 2;
    const TreeMetrics m = compute_metrics(build_checked(boxes, c));
    EXPECT_LE(m.max_depth, 13u);  // balanced: ceil(log2(4000 / 2)) = 11
}

TEST(SweepSah, CentroidsThatDifferByTinyAmountsBuildAValidTree) {
    for (float step : {1e-45f, 1e-43f, 1e-39f, 1e-38f}) {
        std::vector<Triangle<float>> tris;
        for (int k = 0; k < 100; ++k) {
            const float x = float(k % 10) * step;
            tris.push_back({{x, 0, 0}, {x, 1, 0}, {x, 0, 1}});
        }
        build_checked(tris, Config{});
    }
    std::vector<Triangle<double>> tris;
    for (int k = 0; k < 100; ++k) {
        const double x = double(k % 10) * 5e-324;
        tris.push_back({{x, 0, 0}, {x, 1, 0}, {x, 0, 1}});
    }
    build_checked(tris, SweepSahBuilder<double>::Config{});
}

TEST(SweepSah, ExponentiallySpacedTrianglesBuildValidTrees) {
    std::vector<Triangle<float>> tris;
    for (int i = 0; i < 1000; ++i) tris.push_back(tri_at({std::exp2(float(i) / 8.0f), 0, 0}, 0.25f));
    for (std::size_t leaf : {1u, 8u}) {
        Config c;
        c.max_leaf_size = leaf;
        build_checked(tris, c);
    }
}

TEST(SweepSah, DoublingBoxesRespectTheDepthLimit) {
    // Box i spans [2^i, 2^(i+1)] in x: the cheapest split of n such boxes puts only the last log2(n) or so on
    // the right, so without the depth guard the tree would be about n / log2(n) (here ~100) levels deep.
    // Double, for the range.
    std::vector<Aabb<double>> boxes;
    for (int i = 0; i < 1000; ++i) boxes.push_back({{std::exp2(double(i)), 0, 0}, {std::exp2(double(i + 1)), 1, 1}});
    ThreadPool pool(2);
    for (std::size_t leaf : {1u, 8u}) {
        SweepSahBuilder<double>::Config c;
        c.max_leaf_size = leaf;
        const BinaryBvh<double> bvh = build_checked(boxes, c);
        const TreeMetrics m = compute_metrics(bvh);
        EXPECT_LE(m.max_depth, max_tree_depth);
        EXPECT_GT(m.max_depth, 50u) << "the input no longer provokes depth; the guard goes untested";
        c.task_threshold = 16;
        c.parallel_sweep_threshold = 64;
        EXPECT_TRUE(same_tree(bvh, build_checked(boxes, c, &pool)));
    }
}

TEST(SweepSah, DoubleInstantiationBuildsAValidTree) {
    std::vector<Triangle<double>> tris;
    for (const auto& t : make_soup(5000, 4))
        tris.push_back({{t.p0.x, t.p0.y, t.p0.z}, {t.p1.x, t.p1.y, t.p1.z}, {t.p2.x, t.p2.y, t.p2.z}});
    ThreadPool pool(2);
    SweepSahBuilder<double>::Config eager;
    eager.task_threshold = 16;
    eager.parallel_sweep_threshold = 64;
    const BinaryBvh<double> a = build_checked(tris, SweepSahBuilder<double>::Config{});
    const BinaryBvh<double> b = build_checked(tris, eager, &pool);
    EXPECT_TRUE(same_tree(a, b));
}

// ---------------------------------------------------------------------------------- determinism

TEST(SweepSahParallel, SameBytesForNullPoolOneThreadAndTwoThreads) {
    ThreadPool one(1), two(2);
    for (const Config& config : {Config{}, eager_parallel()})
        for (std::size_t n : {1000u, 70000u, 200000u}) {
            if (n == 200000 && config.task_threshold == 16) continue;  // enough covered; keep the run short
            const std::vector<Aabb<float>> boxes = boxes_of(make_soup(n, std::uint32_t(n)));
            const BinaryBvh<float> a = Builder::build(boxes, config, nullptr);
            ASSERT_EQ(check_tree<float>(a, boxes, {config.max_leaf_size, true}), "");
            EXPECT_TRUE(same_tree(a, Builder::build(boxes, config, &one))) << n;
            EXPECT_TRUE(same_tree(a, Builder::build(boxes, config, &two))) << n;
        }
}

TEST(SweepSahParallel, RepeatedAndConcurrentBuildsOnOnePoolAreIdentical) {
    ThreadPool pool(3);
    const std::vector<Aabb<float>> boxes = boxes_of(make_soup(20000, 8));
    const BinaryBvh<float> reference = Builder::build(boxes, eager_parallel(), nullptr);
    for (int i = 0; i < 3; ++i) EXPECT_TRUE(same_tree(reference, Builder::build(boxes, eager_parallel(), &pool)));
    std::vector<BinaryBvh<float>> results(3);
    std::vector<std::thread> threads;
    for (std::size_t i = 0; i < results.size(); ++i)
        threads.emplace_back([&, i] { results[i] = Builder::build(boxes, eager_parallel(), &pool); });
    for (auto& t : threads) t.join();
    for (const auto& r : results) EXPECT_TRUE(same_tree(reference, r));
}

// -------------------------------------------------------------------------------------- config

TEST(SweepSah, InvalidConfigThrows) {
    const std::vector<Aabb<float>> boxes = boxes_of(make_soup(10, 1));
    auto with = [&](auto edit) {
        Config c;
        edit(c);
        return [&boxes, c] { (void)Builder::build(boxes, c); };
    };
    EXPECT_THROW(with([](Config& c) { c.min_leaf_size = 0; })(), std::invalid_argument);
    EXPECT_THROW(with([](Config& c) { c.min_leaf_size = 5; c.max_leaf_size = 4; })(), std::invalid_argument);
    EXPECT_THROW(with([](Config& c) { c.sah.traversal_cost = -1; })(), std::invalid_argument);
    EXPECT_THROW(with([](Config& c) { c.sah.intersection_cost = std::nanf(""); })(), std::invalid_argument);
    EXPECT_NO_THROW(with([](Config& c) { c.min_leaf_size = 4; c.max_leaf_size = 4; })());
    EXPECT_NO_THROW(with([](Config& c) { c.sah.traversal_cost = 0; })());
    EXPECT_NO_THROW(with([](Config& c) { c.task_threshold = 0; c.parallel_sweep_threshold = 0; })());
}

TEST(SweepSah, EveryConfigCombinationBuildsValidTrees) {
    const std::vector<Triangle<float>> soup = make_soup(3000, 17);
    const std::vector<Triangle<float>> sphere = make_sphere(4).triangles();
    ThreadPool pool(2);
    for (std::size_t min_leaf : {1u, 3u})
        for (std::size_t leaf : {3u, 4u, 16u})
            for (float ct : {0.0f, 0.5f, 4.0f})
                for (const auto* tris : {&soup, &sphere}) {
                    Config c;
                    c.min_leaf_size = min_leaf;
                    c.max_leaf_size = leaf;
                    c.sah.traversal_cost = ct;
                    c.task_threshold = 256;
                    c.parallel_sweep_threshold = 512;
                    build_checked(*tris, c, &pool);
                }
}

TEST(SweepSah, MaxLeafSizeOneGivesOnePrimitivePerLeaf) {
    Config c;
    c.max_leaf_size = 1;
    const std::vector<Triangle<float>> tris = make_soup(1234, 5);
    const BinaryBvh<float> bvh = build_checked(tris, c);
    EXPECT_EQ(bvh.nodes.size(), 2 * tris.size() - 1);
}

// Primitive count under each node. Children follow their parent in a depth-first layout.
std::vector<std::size_t> subtree_counts(const BinaryBvh<float>& bvh) {
    std::vector<std::size_t> count(bvh.nodes.size(), 0);
    for (std::size_t i = bvh.nodes.size(); i-- > 0;) {
        const auto& n = bvh.nodes[i];
        count[i] = n.is_leaf() ? n.prim_count : count[n.index] + count[n.index + 1];
    }
    return count;
}

TEST(SweepSah, NodesWithAtMostMinLeafSizePrimitivesAreLeaves) {
    Config c;
    c.min_leaf_size = 6;
    c.max_leaf_size = 12;
    const BinaryBvh<float> bvh = build_checked(make_soup(5000, 6), c);
    const std::vector<std::size_t> count = subtree_counts(bvh);
    for (std::size_t i = 0; i < bvh.nodes.size(); ++i)
        if (!bvh.nodes[i].is_leaf()) {
            EXPECT_GT(count[i], c.min_leaf_size) << "inner node " << i;
        }
}

// ------------------------------------------------------------------------------------------ SAH

// The cheapest prefix/suffix split of `ids` over every axis with a centre extent, by sorting each axis
// afresh and measuring every prefix and suffix box directly (in double): the brute-force sweep.
double brute_force_split_cost(const std::vector<Aabb<float>>& boxes, std::vector<std::uint32_t> ids) {
    const std::size_t n = ids.size();
    double best = std::numeric_limits<double>::infinity();
    for (std::size_t axis = 0; axis < 3; ++axis) {
        auto c = [&](std::uint32_t id) { return boxes[id].center()[axis]; };
        std::sort(ids.begin(), ids.end(), [&](std::uint32_t a, std::uint32_t b) { return c(a) < c(b) || (c(a) == c(b) && a < b); });
        if (!(c(ids.back()) > c(ids.front()))) continue;
        std::vector<double> right(n + 1, 0);
        Aabb<float> acc;
        for (std::size_t k = n; k-- > 1;) {
            acc.extend(boxes[ids[k]]);
            right[k] = half_area(acc);
        }
        acc = {};
        for (std::size_t k = 1; k < n; ++k) {
            acc.extend(boxes[ids[k - 1]]);
            best = std::min(best, half_area(acc) * double(k) + right[k] * double(n - k));
        }
    }
    return best;
}

TEST(SweepSah, EveryNodeTakesTheCheapestSplitAndTheSahDecidesLeaves) {
    // Against brute force, node by node: an inner node's children cost no more than the best prefix split
    // of any axis, inner nodes split only when that is cheaper than a leaf (or forced), and leaves are
    // no dearer than the best split. Near-ties (within float rounding) are not judged.
    ThreadPool pool(2);
    for (float ct : {0.3f, 1.0f, 3.0f})
        for (std::uint32_t seed : {41u, 42u}) {
            const std::vector<Aabb<float>> boxes = boxes_of(make_soup(1500, seed, 20.0f));
            Config c;
            c.max_leaf_size = 6;
            c.min_leaf_size = 2;
            c.sah.traversal_cost = ct;
            c.sah.intersection_cost = 1.5f;
            const BinaryBvh<float> bvh = build_checked(boxes, c, seed == 42 ? &pool : nullptr);
            // Each node's primitives: a contiguous range of prim_ids, found bottom-up.
            std::vector<std::size_t> first(bvh.nodes.size()), count = subtree_counts(bvh);
            for (std::size_t i = bvh.nodes.size(); i-- > 0;)
                first[i] = bvh.nodes[i].is_leaf() ? bvh.nodes[i].index : first[bvh.nodes[i].index];
            std::size_t judged = 0;
            for (std::size_t i = 0; i < bvh.nodes.size(); ++i) {
                const BinaryNode<float>& node = bvh.nodes[i];
                const std::size_t n = count[i];
                if (n <= c.min_leaf_size) {
                    EXPECT_TRUE(node.is_leaf());
                    continue;
                }
                const std::vector<std::uint32_t> ids(bvh.prim_ids.begin() + std::ptrdiff_t(first[i]),
                                                     bvh.prim_ids.begin() + std::ptrdiff_t(first[i] + n));
                const double best = brute_force_split_cost(boxes, ids);
                const double area = half_area(node.bounds());
                const double split_cost = ct + c.sah.intersection_cost * best / area;
                const double leaf_cost = c.sah.intersection_cost * double(n);
                const bool near_tie = std::abs(split_cost - leaf_cost) < 1e-4 * leaf_cost;
                if (node.is_leaf()) {
                    EXPECT_LE(n, c.max_leaf_size);
                    if (!near_tie) {
                        EXPECT_LE(leaf_cost, split_cost) << "leaf " << i << " should have been split";
                    }
                } else {
                    const double got = half_area(bvh.nodes[node.index].bounds()) * double(count[node.index]) +
                                       half_area(bvh.nodes[node.index + 1].bounds()) * double(count[node.index + 1]);
                    EXPECT_LE(got, best * (1 + 1e-5)) << "node " << i << " of " << n << " primitives";
                    if (n <= c.max_leaf_size && !near_tie) {
                        EXPECT_LT(split_cost, leaf_cost) << "inner node " << i << " should have been a leaf";
                    }
                }
                ++judged;
            }
            EXPECT_GT(judged, 300u);
        }
}

TEST(SweepSah, HigherTraversalCostGivesBiggerLeaves) {
    const std::vector<Triangle<float>> tris = make_soup(20000, 13);
    double previous = 0;
    for (float ct : {0.25f, 1.0f, 4.0f, 16.0f}) {
        Config c;
        c.max_leaf_size = 16;
        c.sah.traversal_cost = ct;
        const TreeMetrics m = compute_metrics(build_checked(tris, c), c.sah);
        EXPECT_GT(m.mean_leaf_size, previous) << "traversal cost " << ct;
        previous = m.mean_leaf_size;
    }
    EXPECT_GT(previous, 4.0);
}

TEST(SweepSah, ScalingBothCostsLeavesTheTreeUnchanged) {
    const std::vector<Triangle<float>> tris = make_soup(5000, 14);
    Config a, b;
    a.sah = {1.5f, 1.0f};
    b.sah = {3.0f, 2.0f};  // exact doubling: every comparison is the same
    EXPECT_TRUE(same_tree(build_checked(tris, a), build_checked(tris, b)));
}

// Sweep's SAH cost against binned SAH's, both under the same SahCost. The full sweep picks a split at least as
// cheap as binning at every node, but a greedy top-down choice is not optimal for the whole tree: binned SAH
// wins on rare inputs, by little (the balloon mesh: 0.02%). Hence the slack.
constexpr double quality_slack = 1.005;

void expect_no_worse_than_binned(const std::vector<Aabb<float>>& boxes, const std::string& what, ThreadPool* pool) {
    for (float ct : {1.0f, 2.0f}) {
        Config sweep;
        sweep.sah.traversal_cost = ct;
        BinnedSahBuilder<float>::Config binned;
        binned.sah = sweep.sah;
        const BinaryBvh<float> s = build_checked(boxes, sweep, pool);
        const double cs = compute_metrics(s, sweep.sah).sah_cost;
        const double cb = compute_metrics(BinnedSahBuilder<float>::build(boxes, binned, pool), binned.sah).sah_cost;
        EXPECT_LE(cs, cb * quality_slack) << what << " Ct " << ct << ": sweep " << cs << " binned " << cb;
    }
}

TEST(SweepSahQuality, NoWorseThanBinnedOnRandomSoups) {
    ThreadPool pool(2);
    for (std::size_t n : {500u, 5000u, 50000u})
        for (std::uint32_t seed : {51u, 52u, 53u})
            expect_no_worse_than_binned(boxes_of(make_soup(n, seed)), "soup " + std::to_string(n), &pool);
    expect_no_worse_than_binned(boxes_of(make_sphere(6).triangles()), "sphere", &pool);
}

class SweepSahSharedMesh : public ::testing::TestWithParam<const char*> {};

TEST_P(SweepSahSharedMesh, IsValidAndNoWorseThanBinned) {
    const std::optional<IndexedMesh> mesh = load_shared(GetParam());
    if (!mesh) GTEST_SKIP() << "shared mesh not found: " << GetParam();
    static ThreadPool pool(2);
    expect_no_worse_than_binned(boxes_of(mesh->triangles()), GetParam(), &pool);
}

// The dragon (871k triangles) only without sanitizers, to keep their runs short.
#if defined(__SANITIZE_ADDRESS__)
#define BOXWOOD_SWEEP_LARGEST_MESH
#else
#define BOXWOOD_SWEEP_LARGEST_MESH , "dragon"
#endif
INSTANTIATE_TEST_SUITE_P(Meshes, SweepSahSharedMesh,
                         ::testing::Values("smallpine", "spot", "teapot", "balloon", "sponza_dabrovic", "conference",
                                           "bunny", "sibenik", "armadillo", "lucy", "turbineblade",
                                           "sponza_crytek" BOXWOOD_SWEEP_LARGEST_MESH));

// Two tight clusters of plates, A (in the xz plane) and B (in the xy plane), side by side in x, with one
// small box far out on each side setting the centroid range to [0, 16]. Binned SAH's 16 root bins (the test
// sets bin_count = 16) are each
// 1 wide, and both clusters' centres lie in bin 7 ([7, 8)): no bin boundary separates A from B, so binning can
// only put A and B on the same side. The sweep can cut between them.
std::vector<Aabb<float>> clusters_in_one_bin(std::size_t per_cluster) {
    std::vector<Aabb<float>> boxes;
    boxes.push_back(cube({0, 0, 0}, V{0.05f}));
    for (std::size_t i = 0; i < per_cluster; ++i) {
        const float t = float(i) / float(per_cluster);
        boxes.push_back(cube({7.1f + 0.35f * t, 0, 0}, {0.01f, 0.01f, 5}));  // A: x in [7.1, 7.45)
        boxes.push_back(cube({7.55f + 0.35f * t, 0, 0}, {0.01f, 5, 0.01f}));  // B: x in [7.55, 7.9)
    }
    boxes.push_back(cube({16, 0, 0}, V{0.05f}));
    return boxes;
}

TEST(SweepSahQuality, FindsTheSplitBetweenClustersThatShareABin) {
    const std::vector<Aabb<float>> boxes = clusters_in_one_bin(8);  // 18 boxes: 16 root bins
    const std::size_t n = boxes.size();
    // With min_leaf_size = max_leaf_size = n - 1 the root must split and both children are leaves, so the
    // tree's SAH cost is exactly its root split's: the sweep's is provably no dearer (binning's candidates are
    // a subset of the sweep's), and strictly cheaper here.
    Config sweep;
    sweep.min_leaf_size = sweep.max_leaf_size = n - 1;
    BinnedSahBuilder<float>::Config binned;
    binned.bin_count = 16;  // the construction above places both clusters in one of 16 bins
    binned.min_leaf_size = binned.max_leaf_size = n - 1;
    const BinaryBvh<float> s = build_checked(boxes, sweep);
    const BinaryBvh<float> b = BinnedSahBuilder<float>::build(boxes, binned);
    ASSERT_EQ(s.nodes.size(), 3u);
    ASSERT_EQ(b.nodes.size(), 3u);
    // Sweep: {far left, A} | {B, far right}; the left child is thin in y, the right one thin in z.
    const Aabb<float> l = s.nodes[1].bounds(), r = s.nodes[2].bounds();
    EXPECT_EQ(s.nodes[1].prim_count, n / 2);
    EXPECT_LT(l.hi.x, 7.5f);
    EXPECT_GT(r.lo.x, 7.5f);
    EXPECT_LT(l.hi.y - l.lo.y, 0.2f);
    EXPECT_LT(r.hi.z - r.lo.z, 0.2f);
    // Binned: one side holds both clusters, so its box is 10 x 10 in y and z.
    const Aabb<float> bl = b.nodes[1].bounds(), br = b.nodes[2].bounds();
    EXPECT_TRUE((bl.extent().y >= 10 && bl.extent().z >= 10) || (br.extent().y >= 10 && br.extent().z >= 10));
    const double cs = compute_metrics(s).sah_cost, cb = compute_metrics(b).sah_cost;
    EXPECT_LT(cs, cb - 5.0) << "sweep " << cs << " binned " << cb;

    // With the default Config (both free to recurse), the sweep's tree is still clearly cheaper: binning's
    // next level still finds A and B in one bin.
    const std::vector<Aabb<float>> many = clusters_in_one_bin(200);
    const double free_sweep = compute_metrics(build_checked(many, Config{})).sah_cost;
    BinnedSahBuilder<float>::Config sixteen;
    sixteen.bin_count = 16;
    const double free_binned = compute_metrics(BinnedSahBuilder<float>::build(many, sixteen)).sah_cost;
    EXPECT_LT(free_sweep, free_binned * 0.9) << "sweep " << free_sweep << " binned " << free_binned;
}

// ------------------------------------------------------------------------------------ traversal

// What build_mesh_bvh does, with this builder: triangles permuted into leaf order.
MeshBvh<float> sweep_mesh_bvh(const std::vector<Triangle<float>>& tris, const Config& config, ThreadPool* pool) {
    const std::vector<Aabb<float>> boxes = boxes_of(tris);
    MeshBvh<float> out;
    out.bvh = Builder::build(boxes, config, pool);
    out.triangles.resize(tris.size());
    for (std::size_t i = 0; i < tris.size(); ++i) out.triangles[i] = tris[out.bvh.prim_ids[i]];
    EXPECT_EQ(check_tree<float>(out.bvh, boxes, {config.max_leaf_size, true}), "");
    return out;
}

std::vector<Ray<float>> rays_around(const std::vector<Triangle<float>>& tris, std::uint32_t seed, int count) {
    std::mt19937 rng(seed);
    std::uniform_real_distribution<float> u(0, 1);
    std::normal_distribution<float> g;
    Aabb<float> box;
    for (const auto& t : tris) box.extend(t.bounds());
    // Flat scenes get rays from off their plane too.
    const float widest = std::max({box.extent().x, box.extent().y, box.extent().z});
    const V e = max(box.extent(), V{widest * 0.25f});
    auto point = [&](float grow) {
        return V{box.lo.x - grow * e.x + u(rng) * (1 + 2 * grow) * e.x, box.lo.y - grow * e.y + u(rng) * (1 + 2 * grow) * e.y,
                 box.lo.z - grow * e.z + u(rng) * (1 + 2 * grow) * e.z};
    };
    std::uniform_int_distribution<std::size_t> pick(0, tris.size() - 1);
    std::vector<Ray<float>> rays;
    for (int i = 0; i < count; ++i) {
        const V from = point(0.5f);
        switch (i % 4) {
            case 0: rays.push_back({from, 0, V{g(rng), g(rng), g(rng)}, inf}); break;  // random direction
            case 1: {  // aimed at a point inside a random triangle
                const Triangle<float>& t = tris[pick(rng)];
                const float a = u(rng), b = u(rng) * (1 - a);
                rays.push_back({from, 0, t.p0 + (t.p1 - t.p0) * a + (t.p2 - t.p0) * b - from, inf});
                break;
            }
            case 2: {  // axis-parallel
                V dir{0, 0, 0};
                dir[std::size_t(i / 4 % 3)] = i / 12 % 2 ? 1.0f : -1.0f;
                rays.push_back({from, 0, dir, inf});
                break;
            }
            default: {  // a clipped interval from inside the box
                rays.push_back({point(0), u(rng) * 0.1f, V{g(rng), g(rng), g(rng)}, u(rng) * 0.5f});
                break;
            }
        }
    }
    return rays;
}

void expect_traversal_matches_oracle(const std::vector<Triangle<float>>& tris, const std::string& what, int rays) {
    ThreadPool pool(2);
    for (const Config& config : {Config{}, eager_parallel()}) {
        const MeshBvh<float> mesh = sweep_mesh_bvh(tris, config, config.task_threshold == 16 ? &pool : nullptr);
        std::size_t hits = 0;
        for (const Ray<float>& ray : rays_around(tris, 77, rays)) {
            const Hit<float> want = oracle_intersect<float>(tris, ray);
            const Hit<float> got = intersect<float>(mesh.bvh, mesh.triangles, ray);
            ASSERT_EQ(compare_hits<float>(tris, ray, got, want), "") << what;
            ASSERT_EQ(occluded<float>(mesh.bvh, mesh.triangles, ray), oracle_occluded<float>(tris, ray)) << what;
            hits += want.found();
        }
        EXPECT_GT(hits, std::size_t(rays / 10)) << what << ": too few hits to test anything";
    }
}

TEST(SweepSahTraversal, IntersectAndOccludedAgreeWithTheOracle) {
    expect_traversal_matches_oracle(make_soup(3000, 61), "soup", 800);
    expect_traversal_matches_oracle(make_sphere(4).triangles(), "sphere", 800);
    std::vector<Triangle<float>> sheet;
    std::mt19937 rng(62);
    std::uniform_real_distribution<float> u(0, 10);
    for (int i = 0; i < 2000; ++i) {
        const V a{u(rng), u(rng), 1};
        sheet.push_back({a, a + V{0.5f, 0, 0}, a + V{0, 0.5f, 0}});
    }
    expect_traversal_matches_oracle(sheet, "coplanar sheet", 800);
    for (const char* name : {"teapot", "spot"})
        if (const auto mesh = load_shared(name)) expect_traversal_matches_oracle(mesh->triangles(), name, 600);
}

}  // namespace
