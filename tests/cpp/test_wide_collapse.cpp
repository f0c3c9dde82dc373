// build/wide_collapse.hpp, node/wide.hpp, wide_mesh_bvh.hpp's packing: the wide tree covers every primitive
// slot exactly once, boxes nest, leaves stay within their limits, depth is bounded, the collapse is
// deterministic, and compressed boxes contain the exact ones on every node.
#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <cstring>
#include <limits>
#include <sstream>
#include <string>
#include <vector>

#include "boxwood/build/wide_collapse.hpp"
#include "boxwood/mesh_bvh.hpp"
#include "boxwood/wide_mesh_bvh.hpp"
#include "boxwood/extern_templates.hpp"
#include "scenes.hpp"
#include "tree_check.hpp"

namespace {

using namespace boxwood;
using namespace boxwood::test;
using V = Vec3<float>;

// Empty string when `w` is a valid wide tree over the binary tree `b`'s slots, else the first problem:
// prim_ids a permutation, every node reached once from the root, every slot in exactly one leaf, leaf sizes in [1, max_leaf],
// each lane's box inside the box of the lane that leads to its node (and a leaf's box containing its
// primitives' boxes), depth <= max_tree_depth, empty lanes cleared.
template <std::size_t N>
std::string check_wide(const WideBvh<N>& w, const BinaryBvh<float>& b, std::span<const Aabb<float>> boxes,
                       std::size_t max_leaf) {
    std::ostringstream err;
    if (b.empty()) return w.empty() && w.prim_ids.empty() ? "" : "empty input gave a non-empty wide tree";
    if (w.empty()) return "no wide nodes";
    if (w.prim_ids.size() != b.prim_ids.size()) return "prim_ids has the wrong size";
    std::vector<std::uint8_t> node_seen(w.nodes.size(), 0), slot_seen(b.prim_ids.size(), 0), id_seen(b.prim_ids.size(), 0);
    for (std::uint32_t id : w.prim_ids)
        if (id >= id_seen.size() || id_seen[id]++) return "prim_ids is not a permutation";
    struct Entry {
        std::uint32_t node;
        Aabb<float> box;
        std::size_t depth;
    };
    const Aabb<float> everything{V{-std::numeric_limits<float>::infinity()}, V{std::numeric_limits<float>::infinity()}};
    std::vector<Entry> stack{{0, everything, 0}};
    node_seen[0] = 1;
    while (!stack.empty()) {
        const Entry e = stack.back();
        stack.pop_back();
        if (e.depth > max_tree_depth) return "depth exceeds max_tree_depth";
        const WideNode<N>& n = w.nodes[e.node];
        std::size_t used = 0;
        for (std::size_t l = 0; l < N; ++l) {
            const std::uint32_t c = n.child[l];
            if (c == wide::empty_child) {
                const Aabb<float> cleared;
                if (!(n.box(l).lo == cleared.lo && n.box(l).hi == cleared.hi)) return "an empty lane has a box";
                continue;
            }
            ++used;
            const Aabb<float> box = n.box(l);
            if (!e.box.contains(box)) {
                err << "node " << e.node << " lane " << l << ": box outside its parent's";
                return err.str();
            }
            if (wide::is_leaf(c)) {
                const std::uint32_t first = wide::leaf_first(c), count = wide::leaf_count(c);
                if (count > max_leaf || first + count > slot_seen.size()) {
                    err << "node " << e.node << " lane " << l << ": leaf [" << first << ", +" << count << ") out of limits";
                    return err.str();
                }
                for (std::uint32_t k = first; k < first + count; ++k) {
                    if (slot_seen[k]++) return "slot " + std::to_string(k) + " is in two leaves";
                    if (!box.contains(boxes[w.prim_ids[k]])) return "a leaf box does not contain its primitive";
                }
            } else {
                if (c == 0 || c >= w.nodes.size() || node_seen[c]++) {
                    err << "node " << e.node << " lane " << l << ": child " << c << " out of range or reached twice";
                    return err.str();
                }
                stack.push_back({c, box, e.depth + 1});
            }
        }
        if (used == 0) return "node " + std::to_string(e.node) + " has no children";
        if (used < 2 && e.node != 0) return "inner node " + std::to_string(e.node) + " has one child";
    }
    for (std::size_t i = 0; i < node_seen.size(); ++i)
        if (!node_seen[i]) return "node " + std::to_string(i) + " is unreachable";
    for (std::size_t k = 0; k < slot_seen.size(); ++k)
        if (!slot_seen[k]) return "slot " + std::to_string(k) + " is in no leaf";
    return "";
}

template <std::size_t N>
bool same_wide(const WideBvh<N>& a, const WideBvh<N>& b) {
    return a.prim_ids == b.prim_ids && a.nodes.size() == b.nodes.size() &&
           std::memcmp(a.nodes.data(), b.nodes.data(), a.nodes.size() * sizeof(WideNode<N>)) == 0;
}

struct Case {
    std::string name;
    std::vector<Triangle<float>> tris;
    std::size_t binary_leaf;  // max_leaf_size of the binary build
};

std::vector<Case> cases() {
    std::vector<Case> out;
    out.push_back({"soup", make_soup(5000, 7, 40.0f), 8});
    out.push_back({"soup_leaf1", make_soup(700, 8, 10.0f), 1});
    out.push_back({"soup_leaf60", make_soup(900, 9, 10.0f), 60});  // binary leaves above the wide limit
    out.push_back({"sphere", make_sphere(4).triangles(), 4});
    out.push_back({"one", {Triangle<float>{{0, 0, 0}, {1, 0, 0}, {0, 1, 0}}}, 8});
    out.push_back({"identical", std::vector<Triangle<float>>(100, Triangle<float>{{1, 2, 3}, {2, 2, 3}, {1, 3, 3}}), 8});
    // Every point the same: boxes of zero size everywhere.
    out.push_back({"coincident", std::vector<Triangle<float>>(50, Triangle<float>{{5, 5, 5}, {5, 5, 5}, {5, 5, 5}}), 4});
    {
        // Huge and tiny together, and a flat (coplanar) sheet.
        std::vector<Triangle<float>> t = make_soup(300, 10, 1e-3f);
        for (int i = 0; i < 50; ++i) {
            const float x = float(i) * 1e5f;
            t.push_back({{x, 0, 0}, {x + 9e4f, 0, 0}, {x, 9e4f, 0}});
        }
        out.push_back({"huge_tiny_flat", t, 8});
    }
    {
        // Coordinates near the float limit: half areas overflow to infinity, and the optimal cut's costs with them.
        std::vector<Triangle<float>> t;
        for (int i = 0; i < 200; ++i) {
            const float x = -3e38f + 3e36f * float(i), y = (i % 2 ? 1.0f : -1.0f) * 3e38f;
            t.push_back({{x, y, 0}, {x + 1e36f, -y, 1e38f}, {x, 0, -3e38f}});
        }
        out.push_back({"near_float_max", t, 8});
    }
    return out;
}

TEST(WideCollapse, ValidTreesForEveryWidthAndLeafSize) {
    for (const Case& c : cases()) {
        BinnedSahBuilder<float>::Config bc;
        bc.max_leaf_size = c.binary_leaf;
        const MeshBvh<float> mesh = build_mesh_bvh<float>(c.tris, bc);
        const std::vector<Aabb<float>> boxes = boxes_of(c.tris);
        for (std::size_t leaf : {std::size_t{1}, std::size_t{4}, std::size_t{8}, std::size_t{16}}) {
            const auto w8 = WideCollapse<8>::collapse(mesh.bvh, {leaf});
            const auto w4 = WideCollapse<4>::collapse(mesh.bvh, {leaf});
            EXPECT_EQ(check_wide<8>(w8, mesh.bvh, boxes, leaf), "") << c.name << " leaf " << leaf;
            EXPECT_EQ(check_wide<4>(w4, mesh.bvh, boxes, leaf), "") << c.name << " leaf " << leaf;
            EXPECT_TRUE(same_wide<8>(w8, WideCollapse<8>::collapse(mesh.bvh, {leaf}))) << "not deterministic";
            // A wide tree is much smaller than the binary one it comes from (the point of collapsing).
            if (mesh.bvh.nodes.size() > 100) {
                EXPECT_LT(w8.nodes.size() * 3, mesh.bvh.nodes.size()) << c.name;
            }
        }
    }
}

// The same tree with its sibling pairs stored in reverse order, so that children come before their parents:
// the collapse must not rely on the builders' layout.
BinaryBvh<float> pairs_reversed(const BinaryBvh<float>& bvh) {
    const std::size_t m = bvh.nodes.size(), pairs = (m - 1) / 2;
    auto moved = [&](std::uint32_t i) { return i == 0 ? 0u : std::uint32_t(1 + 2 * (pairs - 1 - (i - 1) / 2) + (i - 1) % 2); };
    BinaryBvh<float> out = bvh;
    for (std::uint32_t i = 0; i < m; ++i) {
        BinaryNode<float> n = bvh.nodes[i];
        if (!n.is_leaf()) n.index = moved(n.index);
        out.nodes[moved(i)] = n;
    }
    return out;
}

TEST(WideCollapse, SameBytesForAnyPoolAndAnyBinaryLayout) {
    ThreadPool one(1), two(2), three(3);
    std::vector<Case> all = cases();
    all.push_back({"soup 60000", make_soup(60000, 12, 100.0f), 4});
    for (const Case& c : all) {
        SCOPED_TRACE(c.name);
        BinnedSahBuilder<float>::Config bc;
        bc.max_leaf_size = c.binary_leaf;
        const MeshBvh<float> mesh = build_mesh_bvh<float>(c.tris, bc);
        const std::vector<Aabb<float>> boxes = boxes_of(c.tris);
        const BinaryBvh<float> reversed = pairs_reversed(mesh.bvh);
        ASSERT_EQ(check_tree<float>(reversed, boxes, {c.binary_leaf, false}), "");
        for (std::size_t leaf : {std::size_t{1}, std::size_t{4}, std::size_t{16}}) {
            std::vector<std::uint32_t> slots;
            const auto want = WideCollapse<8>::collapse(mesh.bvh, {leaf}, nullptr, &slots);
            ASSERT_EQ(check_wide<8>(want, mesh.bvh, boxes, leaf), "");
            // slots name where each of the wide tree's primitives sits in the binary tree.
            ASSERT_EQ(slots.size(), want.prim_ids.size());
            std::vector<int> seen(slots.size(), 0);
            for (std::size_t k = 0; k < slots.size(); ++k) {
                ASSERT_LT(slots[k], mesh.bvh.prim_ids.size());
                EXPECT_EQ(seen[slots[k]]++, 0) << "slot " << slots[k] << " twice";
                EXPECT_EQ(want.prim_ids[k], mesh.bvh.prim_ids[slots[k]]);
            }
            for (ThreadPool* pool : {&one, &two, &three}) {
                std::vector<std::uint32_t> pooled_slots;
                EXPECT_TRUE(same_wide<8>(want, WideCollapse<8>::collapse(mesh.bvh, {leaf}, pool, &pooled_slots)))
                    << pool->size() << " threads, leaf " << leaf;
                EXPECT_EQ(pooled_slots, slots);
                EXPECT_TRUE(same_wide<4>(WideCollapse<4>::collapse(mesh.bvh, {leaf}),
                                         WideCollapse<4>::collapse(mesh.bvh, {leaf}, pool)));
            }
            EXPECT_TRUE(same_wide<8>(want, WideCollapse<8>::collapse(reversed, {leaf}, &two))) << "leaf " << leaf;
        }
    }
}

// The wide SAH of a wide tree, as the optimal cut weighs it: cn A for the root (its binary box) and for each
// inner child lane, cl A for each leaf lane.
template <std::size_t N>
double wide_cost(const WideBvh<N>& w, const BinaryBvh<float>& b, double cn, double cl) {
    double cost = cn * double(b.nodes[0].bounds().half_area());
    for (const WideNode<N>& n : w.nodes)
        for (std::size_t l = 0; l < N; ++l)
            if (n.child[l] != wide::empty_child) cost += (wide::is_leaf(n.child[l]) ? cl : cn) * double(n.box(l).half_area());
    return cost;
}

// The least wide SAH over all cuts, by the recurrence of Ylitie et al. written out here on its own, in
// double, by recursion: the oracle the collapse's pass and its reconstruction are checked against.
template <std::size_t N>
double least_cost(const BinaryBvh<float>& b, std::size_t max_leaf, double cn, double cl) {
    const double inf = std::numeric_limits<double>::infinity();
    std::vector<std::size_t> prims(b.nodes.size(), 0);
    auto count = [&](auto&& self, std::uint32_t i) -> std::size_t {
        const auto& n = b.nodes[i];
        return prims[i] = n.is_leaf() ? n.prim_count : self(self, n.index) + self(self, n.index + 1);
    };
    count(count, 0);
    // best(i, k): subtree i in at most k lanes; wide(i): i as a wide node.
    std::vector<std::vector<double>> memo(b.nodes.size());
    auto best = [&](auto&& self, std::uint32_t i, std::size_t k) -> double {
        auto& m = memo[i];
        if (m.empty()) m.assign(N + 2, -1.0);
        if (m[k] >= 0) return m[k];
        const auto& n = b.nodes[i];
        const double area = n.bounds().half_area();
        const double leaf = prims[i] <= max_leaf ? cl * area : inf;
        double r = leaf;
        if (!n.is_leaf()) {
            double split = inf;
            for (std::size_t j = 1; j < N; ++j) split = std::min(split, self(self, n.index, j) + self(self, n.index + 1, N - j));
            r = std::min(leaf, cn * area + split);
            for (std::size_t j = 1; j < k; ++j) r = std::min(r, self(self, n.index, j) + self(self, n.index + 1, k - j));
        }
        return m[k] = r;
    };
    const auto& root = b.nodes[0];
    if (root.is_leaf() || prims[0] <= max_leaf) return cn * root.bounds().half_area() + cl * root.bounds().half_area();
    double split = inf;
    for (std::size_t j = 1; j < N; ++j) split = std::min(split, best(best, root.index, j) + best(best, root.index + 1, N - j));
    return cn * root.bounds().half_area() + split;
}

template <std::size_t N>
void check_optimal(const Case& c, const MeshBvh<float>& mesh, std::span<const Aabb<float>> boxes, std::size_t leaf,
                   ThreadPool& pool) {
    typename WideCollapse<N>::Config greedy{leaf}, optimal{leaf};
    optimal.optimal = true;
    for (const float cl : {1.0f, 2.5f}) {
        SCOPED_TRACE(c.name + ", N " + std::to_string(N) + ", leaf " + std::to_string(leaf) + ", cl " + std::to_string(cl));
        greedy.leaf_cost = optimal.leaf_cost = cl;
        const auto g = WideCollapse<N>::collapse(mesh.bvh, greedy);
        std::vector<std::uint32_t> slots, pooled_slots;
        const auto o = WideCollapse<N>::collapse(mesh.bvh, optimal, nullptr, &slots);
        ASSERT_EQ(check_wide<N>(o, mesh.bvh, boxes, leaf), "");
        EXPECT_TRUE(same_wide<N>(o, WideCollapse<N>::collapse(mesh.bvh, optimal, &pool, &pooled_slots)));
        EXPECT_EQ(slots, pooled_slots);
        std::size_t largest = 0;
        for (const auto& n : mesh.bvh.nodes)
            if (n.is_leaf()) largest = std::max<std::size_t>(largest, n.prim_count);
        const bool planned = largest <= leaf;  // else a binary leaf is too large for one wide leaf: the greedy cut
        if (!planned) {
            EXPECT_TRUE(same_wide<N>(o, g));
            continue;
        }
        const double got = wide_cost<N>(o, mesh.bvh, 1.0, cl), greedy_cost = wide_cost<N>(g, mesh.bvh, 1.0, cl);
        if (!std::isfinite(got)) continue;  // areas beyond the float range: only the structure is checked
        EXPECT_NEAR(got, least_cost<N>(mesh.bvh, leaf, 1.0, cl), 1e-4 * got);
        EXPECT_LE(got, greedy_cost * (1 + 1e-5));
    }
}

TEST(WideCollapse, OptimalCutIsValidAndOfLeastCost) {
    ThreadPool pool(3);
    std::vector<Case> all = cases();
    all.push_back({"soup 20000", make_soup(20000, 13, 100.0f), 8});
    double gain = 0;
    for (const Case& c : all) {
        BinnedSahBuilder<float>::Config bc;
        bc.max_leaf_size = c.binary_leaf;
        const MeshBvh<float> mesh = build_mesh_bvh<float>(c.tris, bc);
        const std::vector<Aabb<float>> boxes = boxes_of(c.tris);
        for (std::size_t leaf : {std::size_t{1}, std::size_t{4}, std::size_t{8}, std::size_t{16}}) {
            check_optimal<8>(c, mesh, boxes, leaf, pool);
            check_optimal<4>(c, mesh, boxes, leaf, pool);
        }
        if (c.name == "soup 20000") {
            typename WideCollapse<8>::Config o{8};
            o.optimal = true;
            gain = wide_cost<8>(WideCollapse<8>::collapse(mesh.bvh, o), mesh.bvh, 1, 1) /
                   wide_cost<8>(WideCollapse<8>::collapse(mesh.bvh, {8}), mesh.bvh, 1, 1);
        }
    }
    EXPECT_LT(gain, 0.99);  // the optimal cut is measurably cheaper on a real tree, not merely equal
    // A tree whose children precede their parents: the greedy cut.
    const MeshBvh<float> mesh = build_mesh_bvh<float>(make_soup(3000, 14, 30.0f));
    const BinaryBvh<float> reversed = pairs_reversed(mesh.bvh);
    typename WideCollapse<8>::Config o{8};
    o.optimal = true;
    EXPECT_TRUE(same_wide<8>(WideCollapse<8>::collapse(reversed, o), WideCollapse<8>::collapse(reversed, {8})));
}

TEST(WideCollapse, EmptyInputAndBadConfig) {
    EXPECT_TRUE(WideCollapse<8>::collapse(BinaryBvh<float>{}).empty());
    EXPECT_TRUE(build_wide_mesh_bvh<WideNode<8>>(MeshBvh<float>{}).empty());
    const MeshBvh<float> mesh = build_mesh_bvh<float>(make_soup(50, 1));
    EXPECT_THROW((void)WideCollapse<8>::collapse(mesh.bvh, {0}), std::invalid_argument);
    EXPECT_THROW((void)WideCollapse<8>::collapse(mesh.bvh, {17}), std::invalid_argument);
    for (const float bad : {-1.0f, std::numeric_limits<float>::quiet_NaN(), std::numeric_limits<float>::infinity()}) {
        WideCollapse<8>::Config c{8};
        c.optimal = true;
        c.node_cost = bad;
        EXPECT_THROW((void)WideCollapse<8>::collapse(mesh.bvh, c), std::invalid_argument);
        c.node_cost = 1;
        c.leaf_cost = bad;
        EXPECT_THROW((void)WideCollapse<8>::collapse(mesh.bvh, c), std::invalid_argument);
    }
}

// The blocks of a WideMeshBvh hold each caller triangle exactly once, at its leaf, with the caller's index;
// padding lanes are invalid_id points.
template <class Node>
std::string check_blocks(const WideMeshBvh<Node>& w, const std::vector<Triangle<float>>& tris) {
    std::vector<std::uint8_t> seen(tris.size(), 0), block_seen(w.blocks.size(), 0);
    for (const Node& n : w.nodes)
        for (std::size_t l = 0; l < Node::width; ++l) {
            const std::uint32_t c = n.child[l];
            if (c == wide::empty_child || !wide::is_leaf(c)) continue;
            if (wide::leaf_count(c) > 4) return "a leaf has more than four blocks";
            for (std::uint32_t b = wide::leaf_first(c); b < wide::leaf_first(c) + wide::leaf_count(c); ++b) {
                if (b >= w.blocks.size() || block_seen[b]++) return "block out of range or in two leaves";
                const TriangleBlock& blk = w.blocks[b];
                if (blk.prim[0] == invalid_id) return "a block with an empty first lane";
                for (std::size_t k = 0; k < TriangleBlock::lanes; ++k) {
                    const Triangle<float> t = blk.triangle(k);
                    if (blk.prim[k] == invalid_id) {
                        if (!(t.p0 == t.p1 && t.p1 == t.p2)) return "a padding lane is not a point";
                        continue;
                    }
                    if (blk.prim[k] >= tris.size() || seen[blk.prim[k]]++) return "a triangle is stored twice";
                    const Triangle<float>& want = tris[blk.prim[k]];
                    if (!(t.p0 == want.p0 && t.p1 == want.p1 && t.p2 == want.p2)) return "a block lane has the wrong triangle";
                    if (!n.box(l).contains(t.bounds())) return "a leaf box does not contain its block's triangle";
                }
            }
        }
    for (std::size_t i = 0; i < seen.size(); ++i)
        if (!seen[i]) return "triangle " + std::to_string(i) + " is in no block";
    for (std::size_t b = 0; b < block_seen.size(); ++b)
        if (!block_seen[b]) return "block " + std::to_string(b) + " is in no leaf";
    return "";
}

TEST(WideMeshBvh, BlocksHoldEveryTriangleOnce) {
    ThreadPool pool(2);
    for (const Case& c : cases()) {
        BinnedSahBuilder<float>::Config bc;
        bc.max_leaf_size = c.binary_leaf;
        const MeshBvh<float> mesh = build_mesh_bvh<float>(c.tris, bc);
        // make_triangles-style canonical degenerates are what MeshBvh stores; compare against its order.
        std::vector<Triangle<float>> by_id(c.tris.size());
        for (std::size_t i = 0; i < mesh.triangles.size(); ++i) by_id[mesh.bvh.prim_ids[i]] = mesh.triangles[i];
        EXPECT_EQ(check_blocks(build_wide_mesh_bvh<WideNode<8>>(mesh, {}, &pool), by_id), "") << c.name;
        EXPECT_EQ(check_blocks(build_wide_mesh_bvh<WideNode<4>>(mesh, {16}), by_id), "") << c.name;
        EXPECT_EQ(check_blocks(build_wide_mesh_bvh<CompressedWideNode>(mesh, {3}, &pool), by_id), "") << c.name;
    }
}

// Every compressed node's decoded child boxes contain the exact ones, lane by lane, and keep the children.
// `area_bound`: how much larger the decoded boxes' total area may be (0: not checked).
void expect_compressed_contains(const WideMeshBvh<WideNode<8>>& exact, const WideMeshBvh<CompressedWideNode>& comp,
                                const std::string& what, double area_bound = 1.5) {
    ASSERT_EQ(exact.nodes.size(), comp.nodes.size()) << what;
    double exact_area = 0, comp_area = 0;
    for (std::size_t i = 0; i < exact.nodes.size(); ++i)
        for (std::size_t l = 0; l < 8; ++l) {
            ASSERT_EQ(exact.nodes[i].child[l], comp.nodes[i].child[l]) << what;
            const bool used = exact.nodes[i].child[l] != wide::empty_child;
            ASSERT_EQ(used, bool(comp.nodes[i].valid >> l & 1u)) << what;
            if (!used) continue;
            const Aabb<float> e = exact.nodes[i].box(l), c = comp.nodes[i].box(l);
            ASSERT_TRUE(c.contains(e)) << what << ": node " << i << " lane " << l << " decoded box misses the exact one";
            auto area = [](const Aabb<float>& b) {
                const double x = double(b.hi.x) - b.lo.x, y = double(b.hi.y) - b.lo.y, z = double(b.hi.z) - b.lo.z;
                return x * y + y * z + z * x;
            };
            exact_area += area(e);
            comp_area += area(c);
        }
    // Outward rounding costs area, but on an 8-bit grid only a little (a loose bound: it must not blow up).
    // Boxes reaching past the float range (near_float_max: infinite planes) have no finite area to bound.
    if (area_bound > 0 && std::isfinite(exact_area)) {
        EXPECT_LE(comp_area, exact_area * area_bound) << what;
    }
}

TEST(CompressedWideNode, DecodedBoxesContainTheExactOnes) {
    for (const Case& c : cases()) {
        const MeshBvh<float> mesh = build_mesh_bvh<float>(c.tris);
        expect_compressed_contains(build_wide_mesh_bvh<WideNode<8>>(mesh), build_wide_mesh_bvh<CompressedWideNode>(mesh), c.name);
    }
    // Far from the origin and at extreme magnitudes (exponents near both ends of float's range).
    for (float scale : {1e-30f, 1e-6f, 1e6f, 1e30f}) {
        std::vector<Triangle<float>> t = make_soup(400, 11, 1.0f);
        for (auto& tri : t)
            for (V* p : {&tri.p0, &tri.p1, &tri.p2}) *p = *p * scale + V{scale * 7, -scale * 3, scale};
        const MeshBvh<float> mesh = build_mesh_bvh<float>(t);
        expect_compressed_contains(build_wide_mesh_bvh<WideNode<8>>(mesh), build_wide_mesh_bvh<CompressedWideNode>(mesh),
                                   "scale " + std::to_string(scale));
    }
    // Coordinates near float's limit, where the parent extent overflows.
    std::vector<Triangle<float>> t{{{-3e38f, 0, 0}, {-3e38f, 1, 0}, {-3e38f, 0, 1}}, {{3e38f, 0, 0}, {3e38f, 1, 0}, {3e38f, 0, 1}},
                                   {{0, 0, 0}, {1, 0, 0}, {0, 1, 0}}};
    const MeshBvh<float> mesh = build_mesh_bvh<float>(t, BinnedSahBuilder<float>::Config{24, 1, 1});
    expect_compressed_contains(build_wide_mesh_bvh<WideNode<8>>(mesh, {1}), build_wide_mesh_bvh<CompressedWideNode>(mesh, {1}), "huge",
                               0);  // a grid step of 2^120: no area bound
}

TEST(WideLayouts, BytesPerNode) {
    EXPECT_EQ(sizeof(WideNode<8>), 224u);
    EXPECT_EQ(sizeof(WideNode<4>), 112u);
    EXPECT_EQ(sizeof(CompressedWideNode), 96u);
    EXPECT_EQ(sizeof(TriangleBlock), 160u);
}

}  // namespace
