// build/lbvh.hpp: the tree equals an independently built binary radix tree, validity on ordinary and
// degenerate inputs, the depth guard, determinism across thread counts, traversal against the oracle,
// 30- against 63-bit codes, Config validation.
#include <gtest/gtest.h>

#include <algorithm>
#include <bit>
#include <cstdint>
#include <numeric>
#include <stdexcept>
#include <thread>
#include <vector>

#include "boxwood/build/binned_sah.hpp"
#include "boxwood/build/lbvh.hpp"
#include "boxwood/metrics.hpp"
#include "builder_suite.hpp"

namespace {

using namespace boxwood;
using namespace boxwood::test;
using Builder = LbvhBuilder<float>;
using Config = Builder::Config;

Config with_bits(MortonBits bits) {
    Config c;
    c.bits = bits;
    return c;
}

template <class T>
BinaryBvh<T> build_checked(const std::vector<Aabb<T>>& boxes, const typename LbvhBuilder<T>::Config& config,
                           ThreadPool* pool = nullptr) {
    BinaryBvh<T> bvh = LbvhBuilder<T>::build(boxes, config, pool);
    EXPECT_EQ(check_tree<T>(bvh, boxes, {1, true}), "") << boxes.size() << " boxes";
    return bvh;
}

// The binary radix tree over the boxes' Morton codes, written here from its definition rather than from
// Karras's search: sort (code, index) pairs, then split every range where the highest bit in which its
// first and last augmented keys differ turns from 0 to 1. Laid out depth first with siblings adjacent.
template <class Key>
BinaryBvh<float> reference_radix_tree(const std::vector<Aabb<float>>& boxes, std::size_t* depth = nullptr) {
    const std::size_t n = boxes.size();
    Aabb<float> centres;
    for (const auto& b : boxes) centres.extend(b.center());
    const MortonGrid<float> grid(centres, morton_axis_bits<Key>);
    std::vector<Key> code(n);
    for (std::size_t i = 0; i < n; ++i) {
        const Vec3<float> c = boxes[i].center();
        code[i] = Key(morton_encode63_portable(grid.cell(c.x, 0), grid.cell(c.y, 1), grid.cell(c.z, 2)));
    }
    BinaryBvh<float> bvh;
    bvh.prim_ids.resize(n);
    std::iota(bvh.prim_ids.begin(), bvh.prim_ids.end(), 0u);
    std::stable_sort(bvh.prim_ids.begin(), bvh.prim_ids.end(), [&](std::uint32_t a, std::uint32_t b) { return code[a] < code[b]; });
    std::vector<Key> sorted(n);
    for (std::size_t k = 0; k < n; ++k) sorted[k] = code[bvh.prim_ids[k]];
    // The first index of [a, b] whose augmented key (sorted code, then index k) has the highest differing bit set.
    auto split = [&](std::size_t a, std::size_t b) {
        if (sorted[a] != sorted[b]) {
            const Key bit = Key(1) << (std::bit_width(Key(sorted[a] ^ sorted[b])) - 1);
            std::size_t k = a;
            while (!(sorted[k] & bit)) ++k;
            return k;
        }
        const std::size_t bit = std::size_t(1) << (std::bit_width(a ^ b) - 1);
        std::size_t k = a;
        while (!(k & bit)) ++k;
        return k;
    };
    struct Item { std::uint32_t node; std::size_t a, b, depth; };
    bvh.nodes.resize(1);
    std::vector<Item> stack{{0, 0, n - 1, 0}};
    std::size_t max_depth = 0;
    while (!stack.empty()) {
        const Item it = stack.back();
        stack.pop_back();
        max_depth = std::max(max_depth, it.depth);
        if (it.a == it.b) {
            bvh.nodes[it.node].index = std::uint32_t(it.a);
            bvh.nodes[it.node].prim_count = 1;
            bvh.nodes[it.node].set_bounds(boxes[bvh.prim_ids[it.a]]);
            continue;
        }
        const std::size_t m = split(it.a, it.b);
        const auto first = std::uint32_t(bvh.nodes.size());
        bvh.nodes.resize(bvh.nodes.size() + 2);
        bvh.nodes[it.node].index = first;
        stack.push_back({first + 1, m, it.b, it.depth + 1});
        stack.push_back({first, it.a, m - 1, it.depth + 1});
    }
    for (std::size_t i = bvh.nodes.size(); i-- > 0;) {  // children follow their parents
        BinaryNode<float>& node = bvh.nodes[i];
        if (!node.is_leaf()) node.set_bounds(merge(bvh.nodes[node.index].bounds(), bvh.nodes[node.index + 1].bounds()));
    }
    if (depth) *depth = max_depth;
    return bvh;
}

// ------------------------------------------------------------------------------------ structure

TEST(Lbvh, TreeIsTheBinaryRadixTreeOfTheSortedCodes) {
    ThreadPool pool(2);
    std::vector<std::vector<Aabb<float>>> inputs;
    for (std::size_t n : {2u, 3u, 7u, 64u, 1000u, 30000u}) inputs.push_back(boxes_of(make_soup(n, std::uint32_t(n) * 3)));
    inputs.push_back(boxes_of(make_sphere(5).triangles()));
    inputs.push_back(boxes_of(std::vector<Triangle<float>>(777, tri_at({1, 2, 3}, 0.5f))));  // duplicates only
    for (const auto& boxes : inputs) {
        const BinaryBvh<float> want30 = reference_radix_tree<std::uint32_t>(boxes);
        const BinaryBvh<float> want63 = reference_radix_tree<std::uint64_t>(boxes);
        EXPECT_TRUE(same_tree(build_checked(boxes, with_bits(MortonBits::b30), &pool), want30)) << boxes.size();
        EXPECT_TRUE(same_tree(build_checked(boxes, with_bits(MortonBits::b63), &pool), want63)) << boxes.size();
        EXPECT_TRUE(same_tree(build_checked(boxes, with_bits(MortonBits::b30)), want30)) << boxes.size();
    }
}

TEST(Lbvh, EmptyInputGivesAnEmptyTree) {
    const BinaryBvh<float> bvh = Builder::build({}, Config{});
    EXPECT_TRUE(bvh.empty());
    EXPECT_TRUE(bvh.prim_ids.empty());
}

TEST(Lbvh, OnePrimitiveIsASingleLeaf) {
    const std::vector<Aabb<float>> boxes = boxes_of<float>({tri_at({1, 2, 3}, 1)});
    for (MortonBits bits : {MortonBits::b30, MortonBits::b63}) {
        const BinaryBvh<float> bvh = build_checked(boxes, with_bits(bits));
        ASSERT_EQ(bvh.nodes.size(), 1u);
        EXPECT_TRUE(bvh.nodes[0].is_leaf());
        EXPECT_EQ(bvh.prim_ids, std::vector<std::uint32_t>{0});
    }
}

TEST(Lbvh, OrdinaryAndDegenerateInputsBuildValidTrees) {
    ThreadPool pool(2);
    for (const auto& [name, tris] : degenerate_sets()) {
        SCOPED_TRACE(name);
        const std::vector<Aabb<float>> boxes = boxes_of(tris);
        for (MortonBits bits : {MortonBits::b30, MortonBits::b63}) {
            const BinaryBvh<float> bvh = build_checked(boxes, with_bits(bits), &pool);
            EXPECT_EQ(bvh.nodes.size(), 2 * boxes.size() - 1);
        }
    }
}

TEST(Lbvh, SharedMeshesBuildValidTrees) {
    ThreadPool pool(2);
    for (const char* name : {"bunny", "sponza_crytek", "dragon"}) {
        const auto mesh = load_shared(name);
        if (!mesh) continue;
        const std::vector<Aabb<float>> boxes = boxes_of(mesh->triangles());
        for (MortonBits bits : {MortonBits::b30, MortonBits::b63}) build_checked(boxes, with_bits(bits), &pool);
    }
}

TEST(Lbvh, DoubleInstantiationBuildsValidTrees) {
    std::vector<Triangle<double>> tris;
    for (const auto& t : make_soup(5000, 4))
        tris.push_back({{t.p0.x, t.p0.y, t.p0.z}, {t.p1.x, t.p1.y, t.p1.z}, {t.p2.x, t.p2.y, t.p2.z}});
    const std::vector<Aabb<double>> boxes = boxes_of(tris);
    ThreadPool pool(2);
    for (MortonBits bits : {MortonBits::b30, MortonBits::b63}) {
        LbvhBuilder<double>::Config c;
        c.bits = bits;
        EXPECT_TRUE(same_tree(build_checked(boxes, c, &pool), build_checked(boxes, c)));
    }
    std::vector<Aabb<double>> tiny;  // centre extent so small that cells / extent overflows
    for (int k = 0; k < 100; ++k) tiny.push_back({{double(k % 10) * 5e-324, 0, 0}, {double(k % 10) * 5e-324, 1, 1}});
    build_checked(tiny, LbvhBuilder<double>::Config{});
}

// ---------------------------------------------------------------------------------- depth guard

// Points whose 63-bit codes form a chain: on each axis, cells 2^(k+1) - 1 for k = 0..20 (each code has
// one more high bit than the one before), so the radix tree peels off one point per level for 63 levels;
// then a run of duplicates at the origin adds the depth of its index subtree.
std::vector<Aabb<float>> chain_of_codes(std::size_t duplicates) {
    std::vector<Aabb<float>> boxes;
    for (int axis = 0; axis < 3; ++axis)
        for (int k = 0; k <= 20; ++k) {
            Vec3<float> p{0, 0, 0};
            p[std::size_t(axis)] = std::exp2(float(k));
            boxes.push_back({p, p});
        }
    for (std::size_t i = 0; i < duplicates; ++i) boxes.push_back({{0, 0, 0}, {0, 0, 0}});
    return boxes;
}

TEST(Lbvh, DepthGuardKeepsRadixTreesOver63BitCodesWithinTheLimit) {
    const std::vector<Aabb<float>> boxes = chain_of_codes(2000);
    std::size_t radix_depth = 0;
    (void)reference_radix_tree<std::uint64_t>(boxes, &radix_depth);
    ASSERT_GT(radix_depth, max_tree_depth) << "the input must provoke the guard";
    ThreadPool pool(2);
    const BinaryBvh<float> bvh = build_checked(boxes, with_bits(MortonBits::b63), &pool);
    EXPECT_LE(compute_metrics(bvh).max_depth, max_tree_depth);
    EXPECT_TRUE(same_tree(bvh, build_checked(boxes, with_bits(MortonBits::b63))));
    build_checked(boxes, with_bits(MortonBits::b30), &pool);
    // Just below the limit the guard leaves the radix tree alone.
    const std::vector<Aabb<float>> shallow = chain_of_codes(0);
    std::size_t shallow_depth = 0;
    const BinaryBvh<float> want = reference_radix_tree<std::uint64_t>(shallow, &shallow_depth);
    ASSERT_LE(shallow_depth, max_tree_depth);
    EXPECT_TRUE(same_tree(build_checked(shallow, with_bits(MortonBits::b63)), want));
}

TEST(Lbvh, ExponentiallySpacedCentroidsRespectTheDepthLimit) {
    for (int per_octave : {1, 4}) {
        std::vector<Aabb<float>> boxes;
        for (int i = 0; i < 120 * per_octave; ++i) {
            const float x = std::exp2(float(i) / float(per_octave) - 60.0f);
            boxes.push_back({{x, x, x}, {x * 1.5f, x * 1.5f, x * 1.5f}});
        }
        for (MortonBits bits : {MortonBits::b30, MortonBits::b63})
            EXPECT_LE(compute_metrics(build_checked(boxes, with_bits(bits))).max_depth, max_tree_depth);
    }
}

// ---------------------------------------------------------------------------------- determinism

TEST(LbvhParallel, SameBytesForNullPoolOneTwoAndThreeThreads) {
    ThreadPool one(1), two(2), three(3);
    for (std::size_t n : {1000u, 70000u, 250000u}) {
        const std::vector<Aabb<float>> boxes = boxes_of(make_soup(n, std::uint32_t(n) + 5));
        for (MortonBits bits : {MortonBits::b30, MortonBits::b63}) {
            const BinaryBvh<float> a = build_checked(boxes, with_bits(bits));
            for (ThreadPool* pool : {&one, &two, &three}) EXPECT_TRUE(same_tree(a, Builder::build(boxes, with_bits(bits), pool))) << n;
        }
    }
}

TEST(LbvhParallel, ConcurrentBuildsOnOnePoolAreIdentical) {
    ThreadPool pool(2);
    const std::vector<Aabb<float>> boxes = boxes_of(make_soup(100000, 8));
    const BinaryBvh<float> reference = Builder::build(boxes, Config{});
    std::vector<BinaryBvh<float>> results(3);
    std::vector<std::thread> threads;
    for (std::size_t i = 0; i < results.size(); ++i)
        threads.emplace_back([&, i] { results[i] = Builder::build(boxes, Config{}, &pool); });
    for (auto& t : threads) t.join();
    for (const auto& r : results) EXPECT_TRUE(same_tree(reference, r));
}

// ------------------------------------------------------------------------------------ traversal

TEST(Lbvh, TraversalAgreesWithTheOracle) {
    ThreadPool pool(2);
    const std::vector<std::vector<Triangle<float>>> scenes = {make_soup(3000, 31), make_sphere(4).triangles(),
                                                              std::vector<Triangle<float>>(300, tri_at({1, 2, 3}, 0.5f))};
    for (const auto& tris : scenes)
        for (MortonBits bits : {MortonBits::b30, MortonBits::b63}) {
            const MeshBvh<float> mesh = build_mesh_with<Builder>(tris, with_bits(bits), &pool);
            ASSERT_EQ(check_tree<float>(mesh.bvh, boxes_of(tris), {1, true}), "");
            EXPECT_EQ(compare_with_oracle<float>(mesh, tris, 1500, 7), 0);
        }
    std::vector<Triangle<double>> dtris;
    for (const auto& t : make_soup(2000, 32))
        dtris.push_back({{t.p0.x, t.p0.y, t.p0.z}, {t.p1.x, t.p1.y, t.p1.z}, {t.p2.x, t.p2.y, t.p2.z}});
    EXPECT_EQ(compare_with_oracle<double>(build_mesh_with<LbvhBuilder<double>>(dtris, {}, &pool), dtris, 1000, 8), 0);
}

// ------------------------------------------------------------------------ collapse while building

// build_collapsed makes collapse_leaves' decisions as it builds: the bytes must be that pass's over the
// uncollapsed tree (expect_collapse_while_building, builder_suite.hpp).
TEST(Lbvh, CollapsingWhileBuildingGivesTheCollapsePassBytes) {
    auto inputs = collapse_inputs();
    inputs.push_back({"chain of codes", chain_of_codes(300)});
    for (const auto& [name, boxes] : inputs) {
        SCOPED_TRACE(name);
        for (MortonBits bits : {MortonBits::b30, MortonBits::b63}) expect_collapse_while_building<Builder>(boxes, with_bits(bits));
    }
}

// -------------------------------------------------------------------------------------- quality

// The SAH cost of the part of the tree inside `region`, relative to the region's area: the whole tree's
// cost would be dominated by the nodes above it.
double cost_within(const BinaryBvh<float>& bvh, const Aabb<float>& region) {
    double sum = 0;
    for (const auto& n : bvh.nodes)
        if (region.contains(n.bounds())) sum += double(n.bounds().half_area()) * (n.is_leaf() ? n.prim_count : 1);
    return sum / double(region.half_area());
}

TEST(Lbvh, SixtyThreeBitCodesSeparateAClusterThatThirtyBitCodesCannot) {
    // A dense cluster in a big, mostly empty scene: 1024 cells per axis put the whole cluster into one
    // cell (ordered by input index there), 2M cells do not.
    std::vector<Triangle<float>> tris = make_soup(20000, 40, 100.0f);
    Aabb<float> cluster;
    for (const auto& t : tris) cluster.extend(t.bounds());
    for (const auto& t : make_soup(50, 41, 1e7f)) tris.push_back(t);
    const std::vector<Aabb<float>> boxes = boxes_of(tris);
    const double c30 = cost_within(build_checked(boxes, with_bits(MortonBits::b30)), cluster);
    const double c63 = cost_within(build_checked(boxes, with_bits(MortonBits::b63)), cluster);
    EXPECT_LT(c63, 0.5 * c30) << "30-bit " << c30 << ", 63-bit " << c63;
}

TEST(Lbvh, CostIsWithinReachOfBinnedSahOnMeshes) {
    // LBVH trades quality for speed; on ordinary meshes it stays within 40% of the SAH builder.
    BinnedSahBuilder<float>::Config sah;
    sah.max_leaf_size = 1;
    std::vector<std::vector<Triangle<float>>> meshes = {make_sphere(6).triangles()};
    for (const char* name : {"bunny", "armadillo", "conference"})
        if (const auto mesh = load_shared(name)) meshes.push_back(mesh->triangles());
    for (const auto& tris : meshes) {
        const std::vector<Aabb<float>> boxes = boxes_of(tris);
        const double lbvh = compute_metrics(build_checked(boxes, Config{})).sah_cost;
        const double binned = compute_metrics(BinnedSahBuilder<float>::build(boxes, sah)).sah_cost;
        EXPECT_LT(lbvh, 1.4 * binned) << tris.size() << " triangles";
        EXPECT_GT(lbvh, 0.9 * binned) << tris.size() << " triangles: suspiciously good";
    }
}

// -------------------------------------------------------------------------------------- config

TEST(Lbvh, InvalidConfigThrows) {
    const std::vector<Aabb<float>> boxes = boxes_of(make_soup(10, 1));
    Config bad;
    bad.bits = static_cast<MortonBits>(7);
    EXPECT_THROW((void)Builder::build(boxes, bad), std::invalid_argument);
    EXPECT_NO_THROW((void)Builder::build(boxes, with_bits(MortonBits::b63)));
}

}  // namespace
