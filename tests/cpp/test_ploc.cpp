// build/ploc.hpp: validity on ordinary and degenerate inputs, the depth guard, determinism across thread
// counts, traversal against the oracle, quality against LBVH and binned SAH, the search radius, Config
// validation.
#include <gtest/gtest.h>

#include <cmath>
#include <bit>
#include <cstdint>
#include <stdexcept>
#include <thread>
#include <vector>

#include "boxwood/build/binned_sah.hpp"
#include "boxwood/build/lbvh.hpp"
#include "boxwood/build/ploc.hpp"
#include "boxwood/metrics.hpp"
#include "builder_suite.hpp"

namespace {

using namespace boxwood;
using namespace boxwood::test;
using Builder = PlocBuilder<float>;
using Config = Builder::Config;

Config with_radius(std::size_t r, MortonBits bits = MortonBits::b30) {
    Config c;
    c.search_radius = r;
    c.bits = bits;
    return c;
}

template <class T>
BinaryBvh<T> build_checked(const std::vector<Aabb<T>>& boxes, const typename PlocBuilder<T>::Config& config,
                           ThreadPool* pool = nullptr) {
    BinaryBvh<T> bvh = PlocBuilder<T>::build(boxes, config, pool);
    EXPECT_EQ(check_tree<T>(bvh, boxes, {1, true}), "") << boxes.size() << " boxes";
    return bvh;
}

// Greedy agglomerative clustering (Walter et al. 2008) by brute force: always merge the pair of clusters
// whose merged box is smallest, ties to the lowest pair of positions in Morton order. With a window as
// wide as the input, PLOC merges every mutual pair at once, which for this distance gives the same tree;
// this checks the SAH cost (the layout differs only in child order).
double greedy_sah(const std::vector<Aabb<float>>& boxes, const std::vector<std::uint32_t>& morton_order) {
    std::vector<Aabb<float>> c;
    for (std::uint32_t id : morton_order) c.push_back(boxes[id]);
    double inner = 0, leaves = 0;
    for (const auto& b : c) leaves += double(b.half_area());
    while (c.size() > 1) {
        std::size_t bi = 0, bj = 1;
        float best = std::numeric_limits<float>::infinity();
        for (std::size_t i = 0; i < c.size(); ++i)
            for (std::size_t j = i + 1; j < c.size(); ++j)
                if (const float d = merge(c[i], c[j]).half_area(); d < best) {
                    best = d;
                    bi = i;
                    bj = j;
                }
        c[bi] = merge(c[bi], c[bj]);
        inner += double(c[bi].half_area());
        c.erase(c.begin() + std::ptrdiff_t(bj));
    }
    return (inner + leaves) / double(c[0].half_area());
}

// ------------------------------------------------------------------------------------ validity

TEST(Ploc, EmptyInputGivesAnEmptyTree) {
    const BinaryBvh<float> bvh = Builder::build({}, Config{});
    EXPECT_TRUE(bvh.empty());
    EXPECT_TRUE(bvh.prim_ids.empty());
}

TEST(Ploc, OnePrimitiveIsASingleLeaf) {
    const BinaryBvh<float> bvh = build_checked(boxes_of<float>({tri_at({1, 2, 3}, 1)}), Config{});
    ASSERT_EQ(bvh.nodes.size(), 1u);
    EXPECT_TRUE(bvh.nodes[0].is_leaf());
    EXPECT_EQ(bvh.prim_ids, std::vector<std::uint32_t>{0});
}

TEST(Ploc, OrdinaryAndDegenerateInputsBuildValidTrees) {
    ThreadPool pool(2);
    for (const auto& [name, tris] : degenerate_sets()) {
        SCOPED_TRACE(name);
        const std::vector<Aabb<float>> boxes = boxes_of(tris);
        for (std::size_t r : {1u, 16u}) {
            const BinaryBvh<float> bvh = build_checked(boxes, with_radius(r), &pool);
            EXPECT_EQ(bvh.nodes.size(), 2 * boxes.size() - 1);
            EXPECT_LE(compute_metrics(bvh).max_depth, max_tree_depth);
        }
        build_checked(boxes, with_radius(3, MortonBits::b63));
    }
}

TEST(Ploc, SharedMeshesBuildValidTrees) {
    ThreadPool pool(2);
    for (const char* name : {"bunny", "sponza_crytek"}) {
        const auto mesh = load_shared(name);
        if (!mesh) continue;
        build_checked(boxes_of(mesh->triangles()), Config{}, &pool);
    }
}

TEST(Ploc, DoubleInstantiationBuildsValidTrees) {
    // 70,000: past the size from which the first rounds run in blocks.
    for (const std::size_t n : {5000u, 70000u}) {
        std::vector<Triangle<double>> tris;
        for (const auto& t : make_soup(n, 4))
            tris.push_back({{t.p0.x, t.p0.y, t.p0.z}, {t.p1.x, t.p1.y, t.p1.z}, {t.p2.x, t.p2.y, t.p2.z}});
        const std::vector<Aabb<double>> boxes = boxes_of(tris);
        ThreadPool pool(2);
        EXPECT_TRUE(same_tree(build_checked(boxes, PlocBuilder<double>::Config{}, &pool),
                               build_checked(boxes, PlocBuilder<double>::Config{}))) << n;
    }
}

// ---------------------------------------------------------------------------------- depth guard

// Boxes on a line whose spacing grows by 2.5 each time: every cluster's nearest neighbour is the cluster of
// everything before it (reaching back costs less than reaching forward), so clustering alone makes a
// caterpillar as deep as there are points, one merge per iteration.
template <class T>
std::vector<Aabb<T>> points_on_a_line(std::size_t n) {
    std::vector<Aabb<T>> boxes;
    T x = 1;
    for (std::size_t i = 0; i < n; ++i, x *= T(2.5)) boxes.push_back({{x, 0, 0}, {x + T(0.25), T(0.25), T(0.25)}});
    return boxes;
}

TEST(Ploc, ClusteringAloneMakesACaterpillarOnExponentialSpacing) {
    // Below the limit the guard must not act: the tree is the caterpillar, depth n - 1.
    EXPECT_EQ(compute_metrics(build_checked(points_on_a_line<float>(60), with_radius(4))).max_depth, 59u);
    EXPECT_EQ(compute_metrics(build_checked(points_on_a_line<double>(65), PlocBuilder<double>::Config{})).max_depth, 64u);
}

TEST(Ploc, EqualBoxesPairOffIntoABalancedTree) {
    // Every area ties: the tie rule pairs neighbours off, (0, 1), (2, 3)..., each round, so 2^k equal boxes
    // give the complete tree of depth k; chaining each cluster to one neighbour would not.
    for (const std::size_t n : {2u, 64u, 1024u}) {
        const std::vector<Aabb<float>> boxes(n, Aabb<float>{{0, 0, 0}, {1, 1, 1}});
        const BinaryBvh<float> bvh = build_checked(boxes, Config{});
        const TreeMetrics m = compute_metrics(bvh);
        EXPECT_EQ(m.max_depth, std::size_t(std::bit_width(n) - 1)) << n << " boxes";
        EXPECT_EQ(bvh.nodes.size(), 2 * n - 1);
    }
}

TEST(Ploc, DepthGuardKeepsDeepClusteringsWithinTheLimit) {
    ThreadPool pool(2);
    for (std::size_t n : {66u, 90u}) {
        const std::vector<Aabb<float>> boxes = points_on_a_line<float>(n);
        const BinaryBvh<float> bvh = build_checked(boxes, with_radius(4), &pool);
        const TreeMetrics m = compute_metrics(bvh);
        EXPECT_LE(m.max_depth, max_tree_depth) << n;
        EXPECT_GE(m.max_depth, 60u) << n << ": only the part beyond the limit should be rebuilt";
        EXPECT_TRUE(same_tree(bvh, build_checked(boxes, with_radius(4)))) << n;
    }
    for (std::size_t n : {66u, 700u}) {
        const std::vector<Aabb<double>> boxes = points_on_a_line<double>(n);
        const TreeMetrics m = compute_metrics(build_checked(boxes, PlocBuilder<double>::Config{}, &pool));
        EXPECT_LE(m.max_depth, max_tree_depth) << n;
        EXPECT_GE(m.max_depth, 60u) << n;
    }
}

// ------------------------------------------------------------------------ collapse while building

// build_collapsed decides the SAH leaf collapse as it merges: the bytes must be collapse_leaves over the
// uncollapsed tree (expect_collapse_while_building), including trees that meet the depth guard (collapsed
// by the separate pass then) and a caterpillar exactly at the limit (which must not).
TEST(Ploc, CollapsingWhileBuildingGivesTheCollapsePassBytes) {
    auto inputs = collapse_inputs();
    inputs.push_back({"line 65 (at the depth limit)", points_on_a_line<float>(65)});
    inputs.push_back({"line 90 (guarded)", points_on_a_line<float>(90)});
    for (const auto& [name, boxes] : inputs) {
        SCOPED_TRACE(name);
        for (const Config& config : {with_radius(16), with_radius(3, MortonBits::b63)})
            expect_collapse_while_building<Builder>(boxes, config);
    }
}

// ---------------------------------------------------------------------------------- determinism

TEST(PlocParallel, SameBytesForNullPoolOneTwoAndThreeThreads) {
    ThreadPool one(1), two(2), three(3);
    for (std::size_t n : {1000u, 70000u, 200000u}) {
        const std::vector<Aabb<float>> boxes = boxes_of(make_soup(n, std::uint32_t(n) + 6));
        for (std::size_t r : {1u, 16u}) {
            if (n == 200000 && r == 1) continue;  // keep the run short
            const BinaryBvh<float> a = build_checked(boxes, with_radius(r));
            for (ThreadPool* pool : {&one, &two, &three}) EXPECT_TRUE(same_tree(a, Builder::build(boxes, with_radius(r), pool))) << n;
        }
    }
}

TEST(PlocParallel, ConcurrentBuildsOnOnePoolAreIdentical) {
    ThreadPool pool(2);
    const std::vector<Aabb<float>> boxes = boxes_of(make_soup(50000, 8));
    const BinaryBvh<float> reference = Builder::build(boxes, Config{});
    std::vector<BinaryBvh<float>> results(3);
    std::vector<std::thread> threads;
    for (std::size_t i = 0; i < results.size(); ++i)
        threads.emplace_back([&, i] { results[i] = Builder::build(boxes, Config{}, &pool); });
    for (auto& t : threads) t.join();
    for (const auto& r : results) EXPECT_TRUE(same_tree(reference, r));
}

// ------------------------------------------------------------------------------------ traversal

TEST(Ploc, TraversalAgreesWithTheOracle) {
    ThreadPool pool(2);
    const std::vector<std::vector<Triangle<float>>> scenes = {make_soup(3000, 31), make_sphere(4).triangles(),
                                                              std::vector<Triangle<float>>(300, tri_at({1, 2, 3}, 0.5f))};
    for (const auto& tris : scenes)
        for (std::size_t r : {1u, 16u}) {
            const MeshBvh<float> mesh = build_mesh_with<Builder>(tris, with_radius(r), &pool);
            ASSERT_EQ(check_tree<float>(mesh.bvh, boxes_of(tris), {1, true}), "");
            EXPECT_EQ(compare_with_oracle<float>(mesh, tris, 1500, 9), 0);
        }
    std::vector<Triangle<double>> dtris;
    for (const auto& t : make_soup(2000, 32))
        dtris.push_back({{t.p0.x, t.p0.y, t.p0.z}, {t.p1.x, t.p1.y, t.p1.z}, {t.p2.x, t.p2.y, t.p2.z}});
    EXPECT_EQ(compare_with_oracle<double>(build_mesh_with<PlocBuilder<double>>(dtris, {}, &pool), dtris, 1000, 8), 0);
}

// -------------------------------------------------------------------------------------- quality

TEST(Ploc, FullWindowMatchesGreedyAgglomerativeClustering) {
    for (std::uint32_t seed : {1u, 2u}) {
        const std::vector<Aabb<float>> boxes = boxes_of(make_soup(400, seed));
        const BinaryBvh<float> lbvh = LbvhBuilder<float>::build(boxes, {});  // its prim_ids are the Morton order
        const double want = greedy_sah(boxes, lbvh.prim_ids);
        const double got = compute_metrics(build_checked(boxes, with_radius(Builder::max_search_radius))).sah_cost;
        EXPECT_NEAR(got, want, 1e-3 * want) << "seed " << seed;
    }
}

TEST(Ploc, BeatsLbvhAndApproachesBinnedSahOnMeshes) {
    // Measured (Ct = Ci = 1, one primitive per leaf, binned SAH with max_leaf_size 1): PLOC r=16 is 9% above
    // binned SAH on scanned meshes (bunny, armadillo, dragon) and 7-17% below it on architecture
    // (conference, sibenik, sponza). A wider search is better on every shared mesh, though not on the
    // perfectly regular sphere (r=1 is 1% cheaper there).
    BinnedSahBuilder<float>::Config sah;
    sah.max_leaf_size = 1;
    ThreadPool pool(2);
    std::vector<std::pair<std::string, std::vector<Triangle<float>>>> meshes = {{"sphere", make_sphere(6).triangles()}};
    for (const char* name : {"bunny", "armadillo", "conference", "sibenik"})
        if (const auto mesh = load_shared(name)) meshes.push_back({name, mesh->triangles()});
    for (const auto& [name, tris] : meshes) {
        const std::vector<Aabb<float>> boxes = boxes_of(tris);
        const double ploc16 = compute_metrics(build_checked(boxes, with_radius(16), &pool)).sah_cost;
        const double ploc1 = compute_metrics(build_checked(boxes, with_radius(1), &pool)).sah_cost;
        const double lbvh = compute_metrics(LbvhBuilder<float>::build(boxes, {}, &pool)).sah_cost;
        const double binned = compute_metrics(BinnedSahBuilder<float>::build(boxes, sah, &pool)).sah_cost;
        EXPECT_LT(ploc16, lbvh) << name;
        if (name != "sphere") {
            EXPECT_LT(ploc16, ploc1) << name << ": a wider search should find better pairs";
        }
        EXPECT_LT(ploc16, 1.12 * binned) << name << ": PLOC " << ploc16 << ", binned SAH " << binned;
    }
}

// -------------------------------------------------------------------------------------- config

TEST(Ploc, InvalidConfigThrows) {
    const std::vector<Aabb<float>> boxes = boxes_of(make_soup(10, 1));
    EXPECT_THROW((void)Builder::build(boxes, with_radius(0)), std::invalid_argument);
    EXPECT_THROW((void)Builder::build(boxes, with_radius(Builder::max_search_radius + 1)), std::invalid_argument);
    Config bad;
    bad.bits = static_cast<MortonBits>(7);
    EXPECT_THROW((void)Builder::build(boxes, bad), std::invalid_argument);
    EXPECT_NO_THROW((void)Builder::build(boxes, with_radius(1)));
    EXPECT_NO_THROW((void)Builder::build(boxes, with_radius(Builder::max_search_radius)));
    // A window wider than the input is fine.
    build_checked(boxes, with_radius(200));
}

}  // namespace
