// build/binned_sah.hpp: tree validity on ordinary and degenerate inputs, determinism across thread
// counts, Config validation, and the SAH's leaf decisions.
#include <gtest/gtest.h>

#include <cmath>
#include <cstdint>
#include <cstring>
#include <limits>
#include <random>
#include <stdexcept>
#include <string>
#include <thread>
#include <algorithm>
#include <vector>

#include "boxwood/build/binned_sah.hpp"
#include "boxwood/mesh_bvh.hpp"
#include "boxwood/metrics.hpp"
#include "boxwood/extern_templates.hpp"
#include "scenes.hpp"
#include "tree_check.hpp"

namespace {

using namespace boxwood;
using namespace boxwood::test;
using Builder = BinnedSahBuilder<float>;
using Config = Builder::Config;

// Builds and checks; returns the tree for further checks.
template <class T>
BinaryBvh<T> build_checked(const std::vector<Triangle<T>>& tris, const typename BinnedSahBuilder<T>::Config& config,
                           ThreadPool* pool = nullptr) {
    const std::vector<Aabb<T>> boxes = boxes_of(tris);
    BinaryBvh<T> bvh = BinnedSahBuilder<T>::build(boxes, config, pool);
    const std::string problem = check_tree<T>(bvh, boxes, {config.max_leaf_size, true});
    EXPECT_EQ(problem, "") << tris.size() << " triangles";
    return bvh;
}

// Config that sends even small inputs through the task and parallel-binning paths.
Config eager_parallel() {
    Config c;
    c.task_threshold = 16;
    c.parallel_binning_threshold = 64;
    return c;
}

Triangle<float> tri_at(Vec3<float> c, float size) {
    return {c, c + Vec3<float>{size, 0, 0}, c + Vec3<float>{0, size, size * 0.5f}};
}

// ------------------------------------------------------------------------------------ validity

TEST(BinnedSah, EmptyInputGivesAnEmptyTree) {
    const BinaryBvh<float> bvh = Builder::build({}, Config{});
    EXPECT_TRUE(bvh.empty());
    EXPECT_TRUE(bvh.prim_ids.empty());
    EXPECT_EQ(bvh.bytes(), 0u);
}

TEST(BinnedSah, OneTriangleIsASingleLeaf) {
    const BinaryBvh<float> bvh = build_checked<float>({tri_at({1, 2, 3}, 1)}, Config{});
    ASSERT_EQ(bvh.nodes.size(), 1u);
    EXPECT_TRUE(bvh.nodes[0].is_leaf());
    EXPECT_EQ(bvh.prim_ids, std::vector<std::uint32_t>{0});
}

TEST(BinnedSah, TwoTrianglesBuildAValidTree) {
    build_checked<float>({tri_at({0, 0, 0}, 1), tri_at({10, 0, 0}, 1)}, Config{});
    Config leaf1;
    leaf1.max_leaf_size = 1;
    const BinaryBvh<float> bvh = build_checked<float>({tri_at({0, 0, 0}, 1), tri_at({10, 0, 0}, 1)}, leaf1);
    EXPECT_EQ(bvh.nodes.size(), 3u);
}

TEST(BinnedSah, RandomSoupsOfManySizesBuildValidTrees) {
    for (std::size_t n : {1u, 2u, 3u, 5u, 8u, 9u, 17u, 100u, 1000u, 4097u, 20000u})
        for (std::uint32_t seed : {1u, 2u}) build_checked(make_soup(n, seed), Config{});
}

TEST(BinnedSah, ClosedSphereAndSharedVerticesBuildValidTrees) {
    build_checked(make_sphere(5).triangles(), Config{});
}

TEST(BinnedSah, AllCentroidsEqualBuildsAValidTree) {
    // Many copies of one triangle: no SAH split separates them, so the builder must fall back to
    // median splits and still respect max_leaf_size.
    const std::vector<Triangle<float>> copies(5000, tri_at({1, 2, 3}, 0.5f));
    for (std::size_t leaf : {1u, 4u, 8u}) {
        Config c;
        c.max_leaf_size = leaf;
        build_checked(copies, c);
        build_checked(copies, eager_parallel());
    }
}

TEST(BinnedSah, CopiesOfAPointTriangleBuildAValidTree) {
    const Vec3<float> p{0.5f, -2, 7};
    build_checked(std::vector<Triangle<float>>(3000, Triangle<float>{p, p, p}), Config{});
}

TEST(BinnedSah, CoplanarSheetBuildsAValidTree) {
    std::vector<Triangle<float>> sheet;
    std::mt19937 rng(3);
    std::uniform_real_distribution<float> u(0, 100);
    for (int i = 0; i < 10000; ++i) {
        const Vec3<float> a{u(rng), u(rng), 0};
        sheet.push_back({a, a + Vec3<float>{1, 0, 0}, a + Vec3<float>{0, 1, 0}});
    }
    const BinaryBvh<float> bvh = build_checked(sheet, Config{});
    for (const auto& n : bvh.nodes) EXPECT_EQ(n.lo.z, 0.0f);
}

TEST(BinnedSah, HugeAndTinyTrianglesMixedBuildAValidTree) {
    std::vector<Triangle<float>> tris;
    std::mt19937 rng(5);
    std::uniform_real_distribution<float> u(-1, 1);
    for (int i = 0; i < 5000; ++i) {
        const float size = i % 3 == 0 ? 1e30f : (i % 3 == 1 ? 1e-30f : 1.0f);
        tris.push_back(tri_at({u(rng) * size, u(rng) * size, u(rng) * size}, size * (0.5f + u(rng) * 0.25f)));
    }
    build_checked(tris, Config{});
    build_checked(tris, eager_parallel());
}

TEST(BinnedSah, ZeroAreaTrianglesBuildAValidTree) {
    std::vector<Triangle<float>> tris = make_soup(3000, 9);
    for (std::size_t i = 0; i < tris.size(); i += 2) tris[i].p2 = tris[i].p1;  // repeated vertex
    for (std::size_t i = 1; i < tris.size(); i += 4) tris[i].p2 = tris[i].p0 + (tris[i].p1 - tris[i].p0) * 2.0f;
    build_checked(tris, Config{});
}

TEST(BinnedSah, CentroidsThatDifferByTinyAmountsBuildAValidTree) {
    // Box centres that differ only by a few units in the last place near zero: the centroid extent is so
    // small that bin_count / extent overflows to infinity. Binning must still be consistent with the
    // partition (no empty child) and stay inside the bins.
    for (float step : {1e-45f, 1e-43f, 1e-39f, 1e-38f}) {
        std::vector<Triangle<float>> tris;
        for (int k = 0; k < 100; ++k) {
            const float x = float(k % 10) * step;
            tris.push_back({{x, 0, 0}, {x, 1, 0}, {x, 0, 1}});  // flat in x; y and z centres all equal
        }
        build_checked(tris, Config{});
        build_checked(tris, eager_parallel());
    }
}

TEST(BinnedSah, DoubleCentroidsThatDifferByTinyAmountsBuildAValidTree) {
    std::vector<Triangle<double>> tris;
    for (int k = 0; k < 100; ++k) {
        const double x = double(k % 10) * 5e-324;
        tris.push_back({{x, 0, 0}, {x, 1, 0}, {x, 0, 1}});
    }
    build_checked(tris, BinnedSahBuilder<double>::Config{});
}

TEST(BinnedSah, ExponentiallySpacedTrianglesRespectTheDepthLimit) {
    // Centroids at 2^(i/4): equal-width bins peel off one triangle per level, which would make a tree
    // hundreds of levels deep without the depth guard.
    std::vector<Triangle<float>> tris;
    for (int i = 0; i < 480; ++i) tris.push_back(tri_at({std::exp2(float(i) / 4.0f), 0, 0}, 0.25f));
    Config c;
    c.max_leaf_size = 1;
    const BinaryBvh<float> bvh = build_checked(tris, c);
    EXPECT_LE(compute_metrics(bvh).max_depth, max_tree_depth);
    build_checked(tris, Config{});
}

TEST(BinnedSah, TwoHundredThousandTriangleSoupBuildsAValidTree) {
    const std::vector<Triangle<float>> tris = make_soup(200000, 11);
    ThreadPool pool(2);
    build_checked(tris, Config{}, &pool);
}

TEST(BinnedSah, DoubleInstantiationBuildsAValidTree) {
    std::vector<Triangle<double>> tris;
    for (const auto& t : make_soup(5000, 4))
        tris.push_back({{t.p0.x, t.p0.y, t.p0.z}, {t.p1.x, t.p1.y, t.p1.z}, {t.p2.x, t.p2.y, t.p2.z}});
    ThreadPool pool(2);
    const BinaryBvh<double> a = build_checked(tris, BinnedSahBuilder<double>::Config{});
    BinnedSahBuilder<double>::Config eager;
    eager.task_threshold = 16;
    eager.parallel_binning_threshold = 64;
    const BinaryBvh<double> b = build_checked(tris, eager, &pool);
    const BinaryBvh<double> c = build_checked(tris, eager, nullptr);
    EXPECT_TRUE(same_tree(b, c));
}

// ---------------------------------------------------------------------------------- determinism

TEST(BinnedSahParallel, SameBytesForNullPoolOneThreadAndTwoThreads) {
    ThreadPool one(1), two(2);
    for (const Config& config : {Config{}, eager_parallel()})
        for (std::size_t n : {1000u, 70000u, 200000u}) {
            if (n == 200000 && config.task_threshold == 16) continue;  // enough covered; keep the run short
            const std::vector<Triangle<float>> tris = make_soup(n, std::uint32_t(n));
            const std::vector<Aabb<float>> boxes = boxes_of(tris);
            const BinaryBvh<float> a = Builder::build(boxes, config, nullptr);
            const BinaryBvh<float> b = Builder::build(boxes, config, &one);
            const BinaryBvh<float> c = Builder::build(boxes, config, &two);
            ASSERT_EQ(check_tree<float>(a, boxes, {config.max_leaf_size, true}), "");
            for (const BinaryBvh<float>* other : {&b, &c}) {
                ASSERT_EQ(other->nodes.size(), a.nodes.size()) << n;
                EXPECT_EQ(std::memcmp(other->nodes.data(), a.nodes.data(), a.nodes.size() * sizeof(a.nodes[0])), 0) << n;
                EXPECT_EQ(other->prim_ids, a.prim_ids) << n;
            }
        }
}

TEST(BinnedSahParallel, RepeatedParallelBuildsAreIdentical) {
    ThreadPool pool(3);
    const std::vector<Triangle<float>> tris = make_soup(30000, 21);
    const BinaryBvh<float> first = build_checked(tris, eager_parallel(), &pool);
    for (int i = 0; i < 5; ++i) EXPECT_TRUE(same_tree(first, build_checked(tris, eager_parallel(), &pool)));
}

TEST(BinnedSahParallel, ConcurrentBuildsOnOnePoolAreValidAndIdentical) {
    ThreadPool pool(2);
    const std::vector<Triangle<float>> tris = make_soup(20000, 8);
    const std::vector<Aabb<float>> boxes = boxes_of(tris);
    const BinaryBvh<float> reference = Builder::build(boxes, eager_parallel(), nullptr);
    std::vector<BinaryBvh<float>> results(3);
    std::vector<std::thread> threads;
    for (std::size_t i = 0; i < results.size(); ++i)
        threads.emplace_back([&, i] { results[i] = Builder::build(boxes, eager_parallel(), &pool); });
    for (auto& t : threads) t.join();
    for (const auto& r : results) EXPECT_TRUE(same_tree(reference, r));
}

// -------------------------------------------------------------------------------------- config

TEST(BinnedSah, InvalidConfigThrows) {
    const std::vector<Aabb<float>> boxes = boxes_of(make_soup(10, 1));
    auto with = [&](auto edit) {
        Config c;
        edit(c);
        return [&boxes, c] { (void)Builder::build(boxes, c); };
    };
    EXPECT_THROW(with([](Config& c) { c.bin_count = 1; })(), std::invalid_argument);
    EXPECT_THROW(with([](Config& c) { c.bin_count = 0; })(), std::invalid_argument);
    EXPECT_THROW(with([](Config& c) { c.bin_count = 65; })(), std::invalid_argument);
    EXPECT_THROW(with([](Config& c) { c.min_leaf_size = 0; })(), std::invalid_argument);
    EXPECT_THROW(with([](Config& c) { c.min_leaf_size = 5; c.max_leaf_size = 4; })(), std::invalid_argument);
    EXPECT_NO_THROW(with([](Config& c) { c.bin_count = 2; })());
    EXPECT_NO_THROW(with([](Config& c) { c.bin_count = 64; })());
    EXPECT_NO_THROW(with([](Config& c) { c.min_leaf_size = 4; c.max_leaf_size = 4; })());
}

TEST(BinnedSah, EveryConfigCombinationBuildsValidTrees) {
    const std::vector<Triangle<float>> soup = make_soup(3000, 17);
    const std::vector<Triangle<float>> sphere = make_sphere(4).triangles();
    ThreadPool pool(2);
    for (std::size_t bins : {2u, 8u, 32u, 64u})
        for (std::size_t leaf : {1u, 4u, 16u})
            for (float ct : {0.5f, 1.0f, 4.0f})
                for (const auto* tris : {&soup, &sphere}) {
                    Config c;
                    c.bin_count = bins;
                    c.max_leaf_size = leaf;
                    c.sah.traversal_cost = ct;
                    c.task_threshold = 256;
                    build_checked(*tris, c, &pool);
                }
}

TEST(BinnedSah, MaxLeafSizeOneGivesOnePrimitivePerLeaf) {
    Config c;
    c.max_leaf_size = 1;
    const std::vector<Triangle<float>> tris = make_soup(1234, 5);
    const BinaryBvh<float> bvh = build_checked(tris, c);
    EXPECT_EQ(bvh.nodes.size(), 2 * tris.size() - 1);
    for (const auto& n : bvh.nodes)
        if (n.is_leaf()) {
            EXPECT_EQ(n.prim_count, 1u);
        }
}

TEST(BinnedSah, NodesWithAtMostMinLeafSizePrimitivesAreLeaves) {
    Config c;
    c.min_leaf_size = 6;
    c.max_leaf_size = 12;
    const BinaryBvh<float> bvh = build_checked(make_soup(5000, 6), c);
    // Primitive count under each node, bottom-up (children always follow their parent here).
    std::vector<std::size_t> count(bvh.nodes.size(), 0);
    for (std::size_t i = bvh.nodes.size(); i-- > 0;) {
        const auto& n = bvh.nodes[i];
        count[i] = n.is_leaf() ? n.prim_count : count[n.index] + count[n.index + 1];
    }
    for (std::size_t i = 0; i < bvh.nodes.size(); ++i)
        if (!bvh.nodes[i].is_leaf()) {
            EXPECT_GT(count[i], c.min_leaf_size) << "inner node " << i;
        }
}

// ------------------------------------------------------------------------------------------ SAH

TEST(BinnedSah, HigherTraversalCostGivesBiggerLeaves) {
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
    EXPECT_GT(previous, 4.0) << "with a traversal cost of 16, leaves should be near max_leaf_size";
}

TEST(BinnedSah, ScalingBothCostsLeavesTheTreeUnchanged) {
    const std::vector<Triangle<float>> tris = make_soup(5000, 14);
    Config a, b;
    a.sah = {1.5f, 1.0f};
    b.sah = {3.0f, 2.0f};  // exact doubling: every comparison is the same
    EXPECT_TRUE(same_tree(build_checked(tris, a), build_checked(tris, b)));
}

TEST(BinnedSah, RootSplitSeparatesTwoDistantClusters) {
    std::vector<Triangle<float>> tris;
    std::mt19937 rng(15);
    std::uniform_real_distribution<float> u(0, 1);
    for (int i = 0; i < 200; ++i) tris.push_back(tri_at({u(rng) + (i % 2 ? 100.0f : 0.0f), u(rng), u(rng)}, 0.1f));
    const BinaryBvh<float> bvh = build_checked(tris, Config{});
    const auto& root = bvh.nodes[0];
    ASSERT_FALSE(root.is_leaf());
    const Aabb<float> l = bvh.nodes[root.index].bounds(), r = bvh.nodes[root.index + 1].bounds();
    EXPECT_TRUE((l.hi.x < 2 && r.lo.x > 99) || (r.hi.x < 2 && l.lo.x > 99));
}

// A reference tree built by object-median splits along the widest centroid axis (leaves of up to
// `leaf` primitives), written here independently of the builder.
BinaryBvh<float> median_tree(const std::vector<Aabb<float>>& boxes, std::size_t leaf) {
    BinaryBvh<float> bvh;
    bvh.prim_ids.resize(boxes.size());
    for (std::size_t i = 0; i < boxes.size(); ++i) bvh.prim_ids[i] = std::uint32_t(i);
    struct Item { std::uint32_t node; std::size_t b, e; };
    bvh.nodes.resize(1);
    std::vector<Item> stack{{0, 0, boxes.size()}};
    while (!stack.empty()) {
        const Item it = stack.back();
        stack.pop_back();
        Aabb<float> box, centers;
        for (std::size_t k = it.b; k < it.e; ++k) {
            box.extend(boxes[bvh.prim_ids[k]]);
            centers.extend(boxes[bvh.prim_ids[k]].center());
        }
        bvh.nodes[it.node].set_bounds(box);
        if (it.e - it.b <= leaf) {
            bvh.nodes[it.node].index = std::uint32_t(it.b);
            bvh.nodes[it.node].prim_count = std::uint32_t(it.e - it.b);
            continue;
        }
        const std::size_t axis = largest_axis(centers.extent()), mid = (it.b + it.e) / 2;
        std::nth_element(bvh.prim_ids.begin() + std::ptrdiff_t(it.b), bvh.prim_ids.begin() + std::ptrdiff_t(mid),
                         bvh.prim_ids.begin() + std::ptrdiff_t(it.e), [&](std::uint32_t x, std::uint32_t y) {
                             return boxes[x].center()[axis] < boxes[y].center()[axis];
                         });
        const auto first = std::uint32_t(bvh.nodes.size());
        bvh.nodes.resize(bvh.nodes.size() + 2);
        bvh.nodes[it.node].index = first;
        stack.push_back({first, it.b, mid});
        stack.push_back({first + 1, mid, it.e});
    }
    return bvh;
}

TEST(BinnedSah, SahTreeIsCheaperThanAMedianSplitTree) {
    // Soups with triangle sizes spread over two orders of magnitude: the SAH must beat object median splits.
    for (std::uint32_t seed : {16u, 17u}) {
        const std::vector<Triangle<float>> tris = make_soup(20000, seed);
        const std::vector<Aabb<float>> boxes = boxes_of(tris);
        const BinaryBvh<float> median = median_tree(boxes, 8);
        ASSERT_EQ(check_tree<float>(median, boxes, {8, true}), "");  // the reference itself is a valid tree
        const double sah = compute_metrics(build_checked(tris, Config{})).sah_cost;
        const double med = compute_metrics(median).sah_cost;
        EXPECT_LT(sah, med) << "SAH " << sah << " vs median " << med;
    }
}

// Mesh-level build: triangles come back in leaf order.
TEST(BinnedSah, BuildMeshBvhStoresTrianglesInLeafOrder) {
    const std::vector<Triangle<float>> tris = make_soup(3000, 19);
    ThreadPool pool(2);
    const MeshBvh<float> mesh = build_mesh_bvh<float>(tris, Config{}, &pool);
    ASSERT_EQ(mesh.triangles.size(), tris.size());
    for (std::size_t i = 0; i < tris.size(); ++i) {
        const Triangle<float>& want = tris[mesh.bvh.prim_ids[i]];
        EXPECT_EQ(std::memcmp(&mesh.triangles[i], &want, sizeof want), 0) << i;
    }
    EXPECT_EQ(mesh.bytes(), mesh.bvh.bytes() + tris.size() * sizeof(Triangle<float>) + mesh.wide.bytes());
    EXPECT_EQ(check_tree<float>(mesh.bvh, boxes_of(tris), {8, true}), "");
}

}  // namespace
