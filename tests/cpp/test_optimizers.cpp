// build/collapse.hpp and build/reinsertion.hpp: the optimizers take any valid tree and return a valid one
// over the same primitives. Checked: validity (tree_check.hpp) on builder output, on deliberately bad trees
// and on trees in a scrambled layout; the SAH never rises (and falls a lot where the input is bad);
// traversal equal to the brute-force oracle; the same bytes for every thread count; termination and the
// depth limit on degenerate inputs; Config validation; and the quality numbers on the shared meshes.
#include <gtest/gtest.h>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdint>
#include <cstdio>
#include <cstring>
#include <limits>
#include <numeric>
#include <random>
#include <stdexcept>
#include <string>
#include <vector>

#include "boxwood/build/binned_sah.hpp"
#include "boxwood/build/collapse.hpp"
#include "boxwood/build/reinsertion.hpp"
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
using Binned = BinnedSahBuilder<float>;
using Reinsertion = ReinsertionOptimizer<float>;

double sah(const BinaryBvh<float>& bvh, SahCost c = {}) { return compute_metrics(bvh, c).sah_cost; }

BinaryBvh<float> binned(const std::vector<Aabb<float>>& boxes, std::size_t max_leaf = 8, std::size_t bins = 16) {
    Binned::Config c;
    c.max_leaf_size = max_leaf;
    c.bin_count = bins;
    return Binned::build(boxes, c);
}

// A deliberately bad tree: each node's primitives (in a random order) are cut at a random point, so
// siblings overlap everywhere. Leaves hold up to `leaf` primitives; depth is kept <= max_tree_depth by
// cutting near the middle when the remaining depth gets short.
BinaryBvh<float> random_tree(const std::vector<Aabb<float>>& boxes, std::size_t leaf, std::uint32_t seed) {
    std::mt19937 rng(seed);
    BinaryBvh<float> bvh;
    bvh.prim_ids.resize(boxes.size());
    std::iota(bvh.prim_ids.begin(), bvh.prim_ids.end(), 0u);
    std::shuffle(bvh.prim_ids.begin(), bvh.prim_ids.end(), rng);
    struct Item { std::uint32_t node; std::size_t b, e, depth; };
    bvh.nodes.resize(1);
    std::vector<Item> stack{{0, 0, boxes.size(), 0}};
    while (!stack.empty()) {
        const Item it = stack.back();
        stack.pop_back();
        Aabb<float> box;
        for (std::size_t k = it.b; k < it.e; ++k) box.extend(boxes[bvh.prim_ids[k]]);
        bvh.nodes[it.node].set_bounds(box);
        const std::size_t n = it.e - it.b;
        if (n <= leaf) {
            bvh.nodes[it.node].index = std::uint32_t(it.b);
            bvh.nodes[it.node].prim_count = std::uint32_t(n);
            continue;
        }
        std::size_t cut = std::uniform_int_distribution<std::size_t>(1, n - 1)(rng);
        if (it.depth + 2 * std::bit_width(n) + 4 >= max_tree_depth) cut = n / 2;
        const auto first = std::uint32_t(bvh.nodes.size());
        bvh.nodes.resize(bvh.nodes.size() + 2);
        bvh.nodes[it.node].index = first;
        stack.push_back({first, it.b, it.b + cut, it.depth + 1});
        stack.push_back({first + 1, it.b + cut, it.e, it.depth + 1});
    }
    return bvh;
}

// A poor but sane tree: object-median splits along a random axis per node (not the widest, not the SAH's
// choice), leaves of up to `leaf` primitives; depth about log2(n / leaf).
BinaryBvh<float> random_axis_median_tree(const std::vector<Aabb<float>>& boxes, std::size_t leaf, std::uint32_t seed) {
    std::mt19937 rng(seed);
    BinaryBvh<float> bvh;
    bvh.prim_ids.resize(boxes.size());
    std::iota(bvh.prim_ids.begin(), bvh.prim_ids.end(), 0u);
    struct Item { std::uint32_t node; std::size_t b, e; };
    bvh.nodes.resize(1);
    std::vector<Item> stack{{0, 0, boxes.size()}};
    while (!stack.empty()) {
        const Item it = stack.back();
        stack.pop_back();
        Aabb<float> box;
        for (std::size_t k = it.b; k < it.e; ++k) box.extend(boxes[bvh.prim_ids[k]]);
        bvh.nodes[it.node].set_bounds(box);
        if (it.e - it.b <= leaf) {
            bvh.nodes[it.node].index = std::uint32_t(it.b);
            bvh.nodes[it.node].prim_count = std::uint32_t(it.e - it.b);
            continue;
        }
        const std::size_t axis = rng() % 3, mid = (it.b + it.e) / 2;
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

// A caterpillar: a chain of max_tree_depth inner nodes with one primitive (in a random order) hanging off
// each, the deepest legal tree; the remaining primitives share the leaf at the chain's end.
BinaryBvh<float> caterpillar(const std::vector<Aabb<float>>& boxes, std::uint32_t seed) {
    std::mt19937 rng(seed);
    BinaryBvh<float> bvh;
    bvh.prim_ids.resize(boxes.size());
    std::iota(bvh.prim_ids.begin(), bvh.prim_ids.end(), 0u);
    std::shuffle(bvh.prim_ids.begin(), bvh.prim_ids.end(), rng);
    const std::size_t chain = max_tree_depth;  // inner nodes at depths 0..63, so the deepest leaves are at 64
    bvh.nodes.resize(1);
    std::uint32_t current = 0;
    std::vector<std::uint32_t> chain_nodes;
    for (std::size_t k = 0; k < chain; ++k) {
        const auto first = std::uint32_t(bvh.nodes.size());
        bvh.nodes.resize(bvh.nodes.size() + 2);
        bvh.nodes[current].index = first;
        bvh.nodes[first].index = std::uint32_t(k);  // the leaf with one primitive
        bvh.nodes[first].prim_count = 1;
        bvh.nodes[first].set_bounds(boxes[bvh.prim_ids[k]]);
        chain_nodes.push_back(current);
        current = first + 1;
    }
    // The last chain node is a leaf with the remaining primitives (keep it small: the chain's end).
    bvh.nodes[current].index = std::uint32_t(chain);
    bvh.nodes[current].prim_count = std::uint32_t(boxes.size() - chain);
    Aabb<float> rest;
    for (std::size_t k = chain; k < boxes.size(); ++k) rest.extend(boxes[bvh.prim_ids[k]]);
    bvh.nodes[current].set_bounds(rest);
    for (std::size_t k = chain_nodes.size(); k-- > 0;) {
        BinaryNode<float>& n = bvh.nodes[chain_nodes[k]];
        n.set_bounds(merge(bvh.nodes[n.index].bounds(), bvh.nodes[n.index + 1].bounds()));
    }
    return bvh;
}

// The same tree (same topology, same child order) in a scrambled layout: sibling pairs at random places
// and leaf ranges in a random order in prim_ids, so nothing is depth first and nothing contiguous by
// subtree. An optimizer must not care.
BinaryBvh<float> scramble(const BinaryBvh<float>& in, std::uint32_t seed) {
    std::mt19937 rng(seed);
    BinaryBvh<float> out;
    const std::size_t pairs = (in.nodes.size() - 1) / 2;
    std::vector<std::uint32_t> where(pairs);  // input pair k (children of ...) goes to output pair where[k]
    std::iota(where.begin(), where.end(), 0u);
    std::shuffle(where.begin(), where.end(), rng);
    out.nodes.resize(in.nodes.size());
    auto slot = [&](std::uint32_t i) { return i == 0 ? 0u : 1 + 2 * where[(i - 1) / 2] + (i - 1) % 2; };
    std::vector<std::uint32_t> leaves;
    for (std::uint32_t i = 0; i < in.nodes.size(); ++i)
        if (in.nodes[i].is_leaf()) leaves.push_back(i);
    std::shuffle(leaves.begin(), leaves.end(), rng);
    for (std::uint32_t i = 0; i < in.nodes.size(); ++i) {
        BinaryNode<float> n = in.nodes[i];
        if (!n.is_leaf()) n.index = slot(n.index);
        out.nodes[slot(i)] = n;
    }
    for (std::uint32_t leaf : leaves) {
        const BinaryNode<float>& n = in.nodes[leaf];
        out.nodes[slot(leaf)].index = std::uint32_t(out.prim_ids.size());
        out.prim_ids.insert(out.prim_ids.end(), in.prim_ids.begin() + n.index, in.prim_ids.begin() + n.index + n.prim_count);
    }
    return out;
}

// Every leaf of `out` holds exactly the primitives of one leaf of `in` (reinsertion moves leaves whole).
std::string same_leaves(const BinaryBvh<float>& in, const BinaryBvh<float>& out) {
    std::vector<std::uint32_t> leaf_of(in.prim_ids.size());
    std::size_t in_leaves = 0, out_leaves = 0;
    for (std::uint32_t i = 0; i < in.nodes.size(); ++i)
        if (in.nodes[i].is_leaf()) {
            ++in_leaves;
            for (std::uint32_t k = 0; k < in.nodes[i].prim_count; ++k) leaf_of[in.prim_ids[in.nodes[i].index + k]] = i;
        }
    for (std::uint32_t i = 0; i < out.nodes.size(); ++i) {
        const BinaryNode<float>& n = out.nodes[i];
        if (!n.is_leaf()) continue;
        ++out_leaves;
        const std::uint32_t src = leaf_of[out.prim_ids[n.index]];
        if (in.nodes[src].prim_count != n.prim_count) return "leaf " + std::to_string(i) + " changed size";
        for (std::uint32_t k = 0; k < n.prim_count; ++k)
            if (leaf_of[out.prim_ids[n.index + k]] != src) return "leaf " + std::to_string(i) + " mixes input leaves";
    }
    if (in_leaves != out_leaves) return "leaf count changed";
    return "";
}

// Random rays aimed at random triangles and in random directions from inside the scene's box.
std::vector<Ray<float>> rays_for(const std::vector<Triangle<float>>& tris, std::size_t count, std::uint32_t seed) {
    Aabb<float> box;
    for (const auto& t : tris) box.extend(t.bounds());
    std::mt19937 rng(seed);
    std::uniform_real_distribution<float> u(0, 1);
    std::vector<Ray<float>> rays;
    auto point = [&] {
        const Vec3<float> e = box.extent();
        return box.lo + Vec3<float>{u(rng) * e.x, u(rng) * e.y, u(rng) * e.z};
    };
    for (std::size_t i = 0; i < count; ++i) {
        const Vec3<float> from = point();
        const Triangle<float>& t = tris[std::uniform_int_distribution<std::size_t>(0, tris.size() - 1)(rng)];
        const Vec3<float> to = i % 2 ? (t.p0 + t.p1 + t.p2) * (1.0f / 3.0f) : point();
        rays.push_back({from, 0, to - from, i % 3 == 0 ? 0.7f : std::numeric_limits<float>::infinity()});
    }
    return rays;
}

// Closest hit and any hit through `bvh` (triangles permuted into leaf order as build_mesh_bvh does) equal
// the brute-force oracle's.
void expect_oracle_traversal(const std::vector<Triangle<float>>& tris, const BinaryBvh<float>& bvh,
                             const std::string& what) {
    std::vector<Triangle<float>> ordered(tris.size());
    for (std::size_t i = 0; i < tris.size(); ++i) ordered[i] = tris[bvh.prim_ids[i]];
    int failures = 0;
    for (const Ray<float>& ray : rays_for(tris, 400, 7)) {
        const Hit<float> got = intersect<float>(bvh, ordered, ray);
        const std::string why = compare_hits<float>(tris, ray, got, oracle_intersect<float>(tris, ray));
        EXPECT_EQ(why, "") << what;
        EXPECT_EQ(occluded<float>(bvh, ordered, ray), oracle_occluded<float>(tris, ray)) << what;
        if (!why.empty() && ++failures > 3) return;
    }
}

// ============================================================================== leaf collapse

TEST(Collapse, EmptyAndSinglePrimitiveTrees) {
    EXPECT_TRUE(collapse_leaves(BinaryBvh<float>{}, {}).empty());
    const std::vector<Aabb<float>> one{{{0, 0, 0}, {1, 1, 1}}};
    const BinaryBvh<float> leaf = binned(one);
    const BinaryBvh<float> out = collapse_leaves(leaf, {});
    EXPECT_TRUE(same_tree(out, leaf));
    EXPECT_EQ(check_tree<float>(out, one, {1, true}), "");
}

TEST(Collapse, OnePrimitiveLeavesBecomeValidSahLeaves) {
    // Binned SAH with leaves of one primitive stands in for LBVH / PLOC output.
    for (std::size_t n : {2u, 3u, 9u, 100u, 1000u, 20000u}) {
        const std::vector<Aabb<float>> boxes = boxes_of(make_soup(n, std::uint32_t(n)));
        const BinaryBvh<float> in = binned(boxes, 1);
        for (std::size_t max_leaf : {1u, 2u, 4u, 8u, 16u}) {
            CollapseConfig c;
            c.max_leaf_size = max_leaf;
            const BinaryBvh<float> out = collapse_leaves(in, c);
            ASSERT_EQ(check_tree<float>(out, boxes, {max_leaf, true}), "") << n << " prims, max leaf " << max_leaf;
            EXPECT_LE(sah(out), sah(in) * (1 + 1e-12)) << n;
            EXPECT_LE(compute_metrics(out).max_depth, compute_metrics(in).max_depth);
            if (max_leaf == 1) {
                EXPECT_TRUE(same_tree(out, in));
            }
        }
    }
}

TEST(Collapse, LowersTheSahOfOnePrimitiveLeavesAndMatchesBinnedLeaves) {
    // A closed mesh: neighbouring triangles overlap, so leaves of several pay off.
    const std::vector<Aabb<float>> boxes = boxes_of(make_sphere(6).triangles());
    const BinaryBvh<float> single = binned(boxes, 1);
    const BinaryBvh<float> out = collapse_leaves(single, {});
    const double before = sah(single), after = sah(out), reference = sah(binned(boxes, 8));
    std::printf("collapse: sphere of %zu triangles, leaves of 1: SAH %.3f -> %.3f (binned SAH with leaves <= 8: %.3f), "
                "mean leaf %.2f\n", boxes.size(), before, after, reference, compute_metrics(out).mean_leaf_size);
    EXPECT_LT(after, before);
    EXPECT_LT(after, reference * 1.02);
    EXPECT_GT(compute_metrics(out).mean_leaf_size, 1.5);
}

TEST(Collapse, NeverRaisesTheSahForAnyCosts) {
    const std::vector<Aabb<float>> boxes = boxes_of(make_soup(5000, 32));
    for (const BinaryBvh<float>& in : {binned(boxes, 1), binned(boxes, 8), random_tree(boxes, 1, 3), binned(boxes, 4, 2)})
        for (float ct : {0.0f, 0.5f, 1.0f, 3.0f})
            for (float ci : {0.0f, 1.0f, 2.0f}) {
                CollapseConfig c;
                c.sah = {ct, ci};
                const BinaryBvh<float> out = collapse_leaves(in, c);
                ASSERT_EQ(check_tree<float>(out, boxes, {8, false}), "");
                EXPECT_LE(sah(out, c.sah), sah(in, c.sah) * (1 + 1e-12) + 1e-12) << ct << " " << ci;
            }
}

TEST(Collapse, HighTraversalCostCollapsesWholeSmallTrees) {
    const std::vector<Aabb<float>> boxes = boxes_of(make_soup(16, 33));
    CollapseConfig c;
    c.max_leaf_size = 16;
    c.sah.traversal_cost = 1e6f;
    const BinaryBvh<float> out = collapse_leaves(binned(boxes, 1), c);
    ASSERT_EQ(out.nodes.size(), 1u);
    EXPECT_EQ(out.nodes[0].prim_count, 16u);
    EXPECT_EQ(check_tree<float>(out, boxes, {16, true}), "");
}

TEST(Collapse, GathersPrimitivesOfScrambledLayouts) {
    // Same topology in a scrambled layout: subtree primitives are not contiguous, nodes not depth first.
    // The output depends on the tree alone, so it must be byte-identical to the unscrambled one's.
    const std::vector<Aabb<float>> boxes = boxes_of(make_soup(5000, 34));
    for (const BinaryBvh<float>& in : {binned(boxes, 1), random_tree(boxes, 2, 5)}) {
        const BinaryBvh<float> mixed = scramble(in, 9);
        ASSERT_EQ(check_tree<float>(mixed, boxes, {2, true}), "");
        const BinaryBvh<float> a = collapse_leaves(in, {}), b = collapse_leaves(mixed, {});
        EXPECT_EQ(check_tree<float>(b, boxes, {8, true}), "");
        EXPECT_TRUE(same_tree(a, b));
    }
}

TEST(Collapse, KeepsInputLeavesLargerThanMaxLeafSize) {
    const std::vector<Aabb<float>> boxes = boxes_of(make_soup(3000, 35));
    const BinaryBvh<float> in = binned(boxes, 16);
    CollapseConfig c;
    c.max_leaf_size = 2;
    const BinaryBvh<float> out = collapse_leaves(in, c);
    EXPECT_EQ(check_tree<float>(out, boxes, {16, true}), "");
    EXPECT_EQ(compute_metrics(out).max_leaf_size, compute_metrics(in).max_leaf_size);
}

TEST(Collapse, DegenerateInputs) {
    const Vec3<float> p{1, 2, 3};
    const std::vector<Aabb<float>> same(3000, Aabb<float>{p, p + Vec3<float>{1, 1, 1}});
    const std::vector<Aabb<float>> points(3000, Aabb<float>{p, p});
    for (const auto* boxes : {&same, &points}) {
        const BinaryBvh<float> in = binned(*boxes, 1);
        const BinaryBvh<float> out = collapse_leaves(in, {});
        EXPECT_EQ(check_tree<float>(out, *boxes, {8, true}), "");
        EXPECT_LE(sah(out), sah(in) * (1 + 1e-12));
    }
    // Exponentially spaced centres: a deep input.
    std::vector<Aabb<float>> deep;
    for (int i = 0; i < 480; ++i) {
        const float x = std::exp2(float(i) / 4.0f);
        deep.push_back({{x, 0, 0}, {x + 0.25f, 0.25f, 0.25f}});
    }
    const BinaryBvh<float> in = binned(deep, 1);
    EXPECT_EQ(check_tree<float>(collapse_leaves(in, {}), deep, {8, true}), "");
}

TEST(Collapse, SameBytesForEveryThreadCount) {
    ThreadPool one(1), two(2), three(3);
    for (std::size_t n : {1000u, 200000u}) {
        const std::vector<Aabb<float>> boxes = boxes_of(make_soup(n, 36));
        const BinaryBvh<float> in = scramble(binned(boxes, 1), 4);
        const BinaryBvh<float> a = collapse_leaves(in, {}, nullptr);
        ASSERT_EQ(check_tree<float>(a, boxes, {8, true}), "");
        for (ThreadPool* pool : {&one, &two, &three}) EXPECT_TRUE(same_tree(a, collapse_leaves(in, {}, pool))) << n;
    }
}

TEST(Collapse, TraversalMatchesTheOracle) {
    const std::vector<Triangle<float>> tris = make_soup(3000, 37, 30.0f);
    const std::vector<Aabb<float>> boxes = boxes_of(tris);
    expect_oracle_traversal(tris, collapse_leaves(scramble(binned(boxes, 1), 2), {}), "collapse of leaves of 1");
    expect_oracle_traversal(tris, collapse_leaves(random_tree(boxes, 1, 8), {}), "collapse of a random tree");
}

TEST(Collapse, DoubleWorks) {
    std::vector<Aabb<double>> boxes;
    for (const auto& b : boxes_of(make_soup(3000, 38)))
        boxes.push_back({{b.lo.x, b.lo.y, b.lo.z}, {b.hi.x, b.hi.y, b.hi.z}});
    BinnedSahBuilder<double>::Config c;
    c.max_leaf_size = 1;
    const BinaryBvh<double> in = BinnedSahBuilder<double>::build(boxes, c);
    ThreadPool pool(2);
    const BinaryBvh<double> out = collapse_leaves(in, {}, &pool);
    EXPECT_EQ(check_tree<double>(out, boxes, {8, true}), "");
    EXPECT_LT(compute_metrics(out).sah_cost, compute_metrics(in).sah_cost);
    EXPECT_TRUE(same_tree(out, collapse_leaves(in, {})));
}

TEST(Collapse, InvalidConfigThrows) {
    const BinaryBvh<float> in = binned(boxes_of(make_soup(10, 1)));
    auto with = [&](auto edit) {
        CollapseConfig c;
        edit(c);
        return [&in, c] { (void)collapse_leaves(in, c); };
    };
    EXPECT_THROW(with([](CollapseConfig& c) { c.max_leaf_size = 0; })(), std::invalid_argument);
    EXPECT_THROW(with([](CollapseConfig& c) { c.sah.traversal_cost = -1; })(), std::invalid_argument);
    EXPECT_THROW(with([](CollapseConfig& c) { c.sah.intersection_cost = std::nanf(""); })(), std::invalid_argument);
    EXPECT_THROW(with([](CollapseConfig& c) { c.sah.traversal_cost = std::numeric_limits<float>::infinity(); })(),
                 std::invalid_argument);
    EXPECT_NO_THROW(with([](CollapseConfig& c) { c.max_leaf_size = 1; })());
}

// ================================================================================= reinsertion

// Optimises, checks validity, leaves and the SAH bookkeeping; returns the result.
BinaryBvh<float> reinsert_checked(const BinaryBvh<float>& in, const std::vector<Aabb<float>>& boxes,
                                  const Reinsertion::Config& config = {}, ThreadPool* pool = nullptr,
                                  Reinsertion::Stats* stats_out = nullptr) {
    Reinsertion::Stats stats;
    const BinaryBvh<float> out = Reinsertion::optimize(in, config, pool, &stats);
    const std::size_t max_leaf = in.empty() ? 1 : compute_metrics(in).max_leaf_size;
    EXPECT_EQ(check_tree<float>(out, boxes, {max_leaf, false}), "");
    EXPECT_EQ(same_leaves(in, out), "");
    if (!in.empty()) {
        const double before = compute_metrics(in, config.sah).sah_cost, after = compute_metrics(out, config.sah).sah_cost;
        EXPECT_LE(after, before) << "reinsertion raised the SAH";
        // The optimiser's own running cost (from the predicted gains) is the real one.
        EXPECT_NEAR(stats.sah_after, after, 1e-9 * std::max(1.0, after));
        EXPECT_LE(stats.iterations, config.max_iterations);
        // The root keeps the input's box, so the SAH normalisation is unchanged.
        EXPECT_EQ(std::memcmp(&out.nodes[0].lo, &in.nodes[0].lo, sizeof in.nodes[0].lo), 0);
        EXPECT_EQ(std::memcmp(&out.nodes[0].hi, &in.nodes[0].hi, sizeof in.nodes[0].hi), 0);
    }
    if (stats_out) *stats_out = stats;
    return out;
}

TEST(Reinsertion, TinyTrees) {
    EXPECT_TRUE(Reinsertion::optimize(BinaryBvh<float>{}, {}).empty());
    for (std::size_t n : {1u, 2u, 3u, 4u, 5u, 9u}) {
        const std::vector<Aabb<float>> boxes = boxes_of(make_soup(n, std::uint32_t(40 + n)));
        reinsert_checked(binned(boxes, 1), boxes);
        reinsert_checked(random_tree(boxes, 1, 1), boxes);
    }
}

TEST(Reinsertion, BinnedSahTreesStayValidAndNeverGetWorse) {
    ThreadPool pool(2);
    for (std::size_t n : {100u, 1000u, 20000u})
        for (std::size_t leaf : {1u, 4u, 8u}) {
            const std::vector<Aabb<float>> boxes = boxes_of(make_soup(n, std::uint32_t(n + leaf)));
            const BinaryBvh<float> in = binned(boxes, leaf);
            const BinaryBvh<float> out = reinsert_checked(in, boxes, {}, &pool);
            EXPECT_EQ(check_tree<float>(out, boxes, {leaf, true}), "");  // inner boxes refitted tight
        }
    const std::vector<Aabb<float>> sphere = boxes_of(make_sphere(5).triangles());
    reinsert_checked(binned(sphere), sphere);
}

TEST(Reinsertion, BadTreesGetMuchCheaper) {
    ThreadPool pool(2);
    const std::vector<Aabb<float>> boxes = boxes_of(make_soup(20000, 50));
    // Random splits make every node span the scene, so no bound prunes the search: keep that one small.
    const std::vector<Aabb<float>> small(boxes.begin(), boxes.begin() + 2000);
    const double reference = sah(binned(boxes, 4));
    struct Case { const char* name; BinaryBvh<float> tree; double at_most; };
    const std::vector<Aabb<float>> sphere = boxes_of(make_sphere(6).triangles());
    // Leaves move whole, so leaves of one primitive let reinsertion repair everything; with bigger leaves
    // their composition limits it. Thresholds sit below what the default Config reaches (in brackets).
    const Case cases[] = {
        {"median split, random axis", random_axis_median_tree(boxes, 1, 11), 0.85},           // (24% lower)
        {"sphere: median, random axis", random_axis_median_tree(sphere, 1, 12), 0.9},         // (16%)
        {"binned SAH with 2 bins", binned(boxes, 4, 2), 0.98},                                 // (3.6%)
        {"random split (2000 prims)", random_tree(small, 4, 11), 0.85},                        // (25%)
    };
    for (const Case& c : cases) {
        Reinsertion::Config config;
        config.min_improvement = 0.0005;
        Reinsertion::Stats stats;
        const auto t0 = std::chrono::steady_clock::now();
        const std::size_t n = c.tree.prim_ids.size();
        const std::vector<Aabb<float>>& prims = n == boxes.size() ? boxes : n == sphere.size() ? sphere : small;
        const BinaryBvh<float> out = reinsert_checked(c.tree, prims, config, &pool, &stats);
        const double ms = std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count();
        const double before = sah(c.tree), after = sah(out);
        std::printf("reinsertion: %-30s SAH %9.3f -> %8.3f (%.1f%% lower; binned SAH 16 bins: %.3f), "
                    "%zu iterations, %zu moves, %.0f ms\n",
                    c.name, before, after, 100 * (1 - after / before), reference, stats.iterations, stats.moves, ms);
        EXPECT_LT(after, before * c.at_most) << c.name;
        if (n == boxes.size() && c.tree.nodes.size() < 2 * n - 1) {
            EXPECT_LT(after, reference) << "the 2-bin tree, optimised, beats the 16-bin one";
        }
    }
}

TEST(Reinsertion, TraversalMatchesTheOracle) {
    const std::vector<Triangle<float>> tris = make_soup(3000, 51, 30.0f);
    const std::vector<Aabb<float>> boxes = boxes_of(tris);
    expect_oracle_traversal(tris, reinsert_checked(random_tree(boxes, 2, 3), boxes), "reinsertion of a random tree");
    expect_oracle_traversal(tris, reinsert_checked(binned(boxes), boxes), "reinsertion of binned SAH");
    const BinaryBvh<float> both = collapse_leaves(reinsert_checked(random_tree(boxes, 1, 4), boxes), {});
    EXPECT_EQ(check_tree<float>(both, boxes, {8, false}), "");
    expect_oracle_traversal(tris, both, "reinsertion then collapse");
}

TEST(Reinsertion, SameBytesForEveryThreadCount) {
    ThreadPool one(1), two(2), three(3);
    for (std::size_t n : {2000u, 100000u}) {
        const std::vector<Aabb<float>> boxes = boxes_of(make_soup(n, 52));
        for (const BinaryBvh<float>& in : {binned(boxes), random_axis_median_tree(boxes, 2, 6)}) {
            Reinsertion::Config config;
            config.batch_fraction = 0.05;
            const BinaryBvh<float> a = Reinsertion::optimize(in, config, nullptr);
            ASSERT_EQ(check_tree<float>(a, boxes, {8, false}), "");
            for (ThreadPool* pool : {&one, &two, &three})
                EXPECT_TRUE(same_tree(a, Reinsertion::optimize(in, config, pool))) << n;
        }
    }
}

TEST(Reinsertion, ScrambledLayoutsAreOptimisedAlike) {
    // Any valid layout is accepted, and the decisions depend on the tree, not on where its nodes are stored.
    const std::vector<Aabb<float>> boxes = boxes_of(make_soup(5000, 53));
    const BinaryBvh<float> in = random_axis_median_tree(boxes, 2, 7);
    const BinaryBvh<float> a = reinsert_checked(in, boxes), b = reinsert_checked(scramble(in, 3), boxes);
    // Not byte-identical in general: equal gains (a move and its mirror) are broken by node id.
    EXPECT_NEAR(sah(a), sah(b), 0.01 * sah(a));
}

TEST(Reinsertion, TerminatesOnDegenerateInputs) {
    const Vec3<float> p{1, 2, 3};
    std::vector<std::vector<Aabb<float>>> inputs;
    inputs.emplace_back(5000, Aabb<float>{p, p + Vec3<float>{1, 1, 1}});  // all boxes equal
    inputs.emplace_back(3000, Aabb<float>{p, p});                         // all one point: zero area
    {
        std::vector<Aabb<float>> line, sheet, mixed;
        std::mt19937 rng(54);
        std::uniform_real_distribution<float> u(-1, 1);
        for (int i = 0; i < 3000; ++i) {
            const float x = u(rng) * 100;
            line.push_back({{x, 0, 0}, {x + 1, 0, 0}});  // collinear segments: every area is 0
            const Vec3<float> a{u(rng) * 100, u(rng) * 100, 0};
            sheet.push_back({a, a + Vec3<float>{1, 1, 0}});
            const float s = i % 3 == 0 ? 1e15f : (i % 3 == 1 ? 1e-15f : 1.0f);  // areas still fit a float
            const Vec3<float> c{u(rng) * s, u(rng) * s, u(rng) * s};
            mixed.push_back({c, c + Vec3<float>{s, s, s} * 0.5f});
        }
        inputs.push_back(line);
        inputs.push_back(sheet);
        inputs.push_back(mixed);
    }
    for (const auto& boxes : inputs)
        for (const BinaryBvh<float>& in : {binned(boxes, 1), binned(boxes, 8), random_axis_median_tree(boxes, 1, 2)}) {
            Reinsertion::Config config;
            config.min_improvement = 0;  // only strict progress and max_iterations stop it
            config.max_iterations = 1000;
            Reinsertion::Stats stats;
            reinsert_checked(in, boxes, config, nullptr, &stats);
            EXPECT_LT(stats.iterations, config.max_iterations) << "ran into the iteration bound";
        }
}

TEST(Reinsertion, RespectsTheDepthLimit) {
    // Caterpillars of the maximal legal depth, and random trees close to it: every move that would push a
    // leaf below max_tree_depth must be refused.
    for (std::uint32_t seed : {1u, 2u, 3u}) {
        const std::vector<Aabb<float>> boxes = boxes_of(make_soup(200, 55 + seed));
        const BinaryBvh<float> in = caterpillar(boxes, seed);
        ASSERT_EQ(compute_metrics(in).max_depth, max_tree_depth);
        Reinsertion::Config config;
        config.batch_fraction = 0.2;
        config.min_improvement = 0;
        const BinaryBvh<float> out = reinsert_checked(in, boxes, config);
        EXPECT_LE(compute_metrics(out).max_depth, max_tree_depth);
    }
    // A chain over boxes whose best places are all at the bottom: equal boxes nested ever smaller, so
    // the optimiser would like to stack them deeper.
    std::vector<Aabb<float>> nested;
    for (int i = 0; i < 200; ++i) {
        const float s = std::exp2(-float(i % 100) * 0.2f);
        nested.push_back({{-s, -s, -s}, {s, s, s}});
    }
    const BinaryBvh<float> deep = caterpillar(nested, 4);
    Reinsertion::Config config;
    config.batch_fraction = 1;
    config.min_improvement = 0;
    EXPECT_LE(compute_metrics(reinsert_checked(deep, nested, config)).max_depth, max_tree_depth);
}

TEST(Reinsertion, IterationBoundsAndStopRule) {
    const std::vector<Aabb<float>> boxes = boxes_of(make_soup(5000, 56));
    const BinaryBvh<float> in = random_axis_median_tree(boxes, 2, 8);
    Reinsertion::Config config;
    config.max_iterations = 1;
    Reinsertion::Stats stats;
    reinsert_checked(in, boxes, config, nullptr, &stats);
    EXPECT_EQ(stats.iterations, 1u);
    // No iteration halves the cost, so every one is weak: the batch doubles from 1% until it holds every
    // node not yet searched in vain (at most 1 + 7 iterations), then the optimiser stops.
    config.max_iterations = 100;
    config.min_improvement = 1.0;
    reinsert_checked(in, boxes, config, nullptr, &stats);
    EXPECT_GE(stats.iterations, 2u);
    EXPECT_LE(stats.iterations, 8u);
    config.min_improvement = 0.001;
    Reinsertion::Stats more;
    reinsert_checked(in, boxes, config, nullptr, &more);
    EXPECT_GT(more.iterations, stats.iterations);
    EXPECT_LT(more.sah_after, 0.95 * more.sah_before);
    // A zero traversal cost: every tree is as good as any other, so nothing moves.
    config.sah.traversal_cost = 0;
    reinsert_checked(in, boxes, config, nullptr, &stats);
    EXPECT_EQ(stats.moves, 0u);
}

TEST(Reinsertion, BothPrioritiesImproveAPoorTree) {
    const std::vector<Aabb<float>> boxes = boxes_of(make_soup(5000, 57));
    const BinaryBvh<float> in = random_axis_median_tree(boxes, 1, 9);
    for (auto priority : {Reinsertion::Priority::area, Reinsertion::Priority::inefficiency}) {
        Reinsertion::Config config;
        config.priority = priority;
        const double after = sah(reinsert_checked(in, boxes, config));
        std::printf("reinsertion: soup 5k, median split on random axes, priority %s: SAH %.3f -> %.3f\n",
                    priority == Reinsertion::Priority::area ? "area" : "inefficiency", sah(in), after);
        EXPECT_LT(after, 0.9 * sah(in));
    }
}

TEST(Reinsertion, DoubleWorks) {
    std::vector<Aabb<double>> boxes;
    for (const auto& b : boxes_of(make_soup(3000, 58)))
        boxes.push_back({{b.lo.x, b.lo.y, b.lo.z}, {b.hi.x, b.hi.y, b.hi.z}});
    BinnedSahBuilder<double>::Config c;
    c.bin_count = 2;
    const BinaryBvh<double> in = BinnedSahBuilder<double>::build(boxes, c);
    ThreadPool pool(2);
    const BinaryBvh<double> out = ReinsertionOptimizer<double>::optimize(in, {}, &pool);
    EXPECT_EQ(check_tree<double>(out, boxes, {8, true}), "");
    EXPECT_LT(compute_metrics(out).sah_cost, compute_metrics(in).sah_cost);
    EXPECT_TRUE(same_tree(out, ReinsertionOptimizer<double>::optimize(in, {})));
}

TEST(Reinsertion, InvalidConfigThrows) {
    const BinaryBvh<float> in = binned(boxes_of(make_soup(10, 1)));
    auto with = [&](auto edit) {
        Reinsertion::Config c;
        edit(c);
        return [&in, c] { (void)Reinsertion::optimize(in, c); };
    };
    using C = Reinsertion::Config;
    EXPECT_THROW(with([](C& c) { c.batch_fraction = 0; })(), std::invalid_argument);
    EXPECT_THROW(with([](C& c) { c.batch_fraction = 1.5; })(), std::invalid_argument);
    EXPECT_THROW(with([](C& c) { c.batch_fraction = std::nan(""); })(), std::invalid_argument);
    EXPECT_THROW(with([](C& c) { c.max_iterations = 0; })(), std::invalid_argument);
    EXPECT_THROW(with([](C& c) { c.min_improvement = -0.1; })(), std::invalid_argument);
    EXPECT_THROW(with([](C& c) { c.sah.traversal_cost = -1; })(), std::invalid_argument);
    EXPECT_THROW(with([](C& c) { c.priority = Reinsertion::Priority(7); })(), std::invalid_argument);
    EXPECT_NO_THROW(with([](C& c) { c.batch_fraction = 1; })());
}

// ============================================================================ shared meshes

TEST(OptimizersOnSharedMeshes, ReinsertionBeatsBinnedSahOnArchitecture) {
    // The target: reinsertion-optimised trees at least 8% below binned SAH on the architectural
    // scenes. Scanned objects (bunny) are reported, not held to it: binned SAH is near its best there.
    ThreadPool pool(2);
    struct Scene { const char* name; bool architectural; };
    for (const Scene& s : {Scene{"sponza_dabrovic", true}, Scene{"sponza_crytek", true}, Scene{"sibenik", true},
                           Scene{"conference", true}, Scene{"bunny", false}}) {
        const auto mesh = load_shared(s.name);
        if (!mesh) continue;
        const std::vector<Triangle<float>> tris = mesh->triangles();
        std::vector<Aabb<float>> boxes(tris.size());
        triangle_bounds<float>(tris, boxes, &pool);
        const BinaryBvh<float> in = Binned::build(boxes, {}, &pool);
        Reinsertion::Stats stats;
        const auto t0 = std::chrono::steady_clock::now();
        const BinaryBvh<float> out = reinsert_checked(in, boxes, {}, &pool, &stats);
        const double ms = std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count();
        const double before = sah(in), after = sah(out);
        std::printf("reinsertion: %-16s %7zu tris  binned SAH %.3f -> %.3f (%.1f%% lower), %zu iterations, %zu moves, "
                    "%.0f ms (2 threads)\n",
                    s.name, tris.size(), before, after, 100 * (1 - after / before), stats.iterations, stats.moves, ms);
        if (s.architectural) {
            EXPECT_LT(after, 0.92 * before) << s.name;
        }
        // Collapse of a one-primitive-per-leaf tree, for comparison with the binned SAH leaves.
        Binned::Config one;
        one.max_leaf_size = 1;
        const BinaryBvh<float> single = Binned::build(boxes, one, &pool);
        const BinaryBvh<float> collapsed = collapse_leaves(single, {}, &pool);
        EXPECT_EQ(check_tree<float>(collapsed, boxes, {8, true}), "");
        std::printf("collapse:    %-16s leaves of 1: SAH %.3f -> %.3f (binned SAH, leaves <= 8: %.3f)\n", s.name,
                    sah(single), sah(collapsed), before);
    }
}

}  // namespace
