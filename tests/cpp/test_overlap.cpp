// End-point overlap (overlap.hpp) against hand-computed values and a brute-force definition.
#include <gtest/gtest.h>

#include <cmath>
#include <vector>

#include "boxwood/mesh_bvh.hpp"
#include "boxwood/overlap.hpp"
#include "boxwood/extern_templates.hpp"
#include "scenes.hpp"

namespace {
using namespace boxwood;
using Tri = Triangle<float>;

// A two-leaf tree over tris (in leaf order): root, then leaf 0 = {tris[0]}, leaf 1 = {tris[1]}.
BinaryBvh<float> two_leaves(const std::vector<Tri>& tris) {
    BinaryBvh<float> bvh;
    bvh.prim_ids = {0, 1};
    bvh.nodes.resize(3);
    const Aabb<float> a = tris[0].bounds(), b = tris[1].bounds();
    bvh.nodes[0].set_bounds(merge(a, b));
    bvh.nodes[0].index = 1;
    bvh.nodes[1].set_bounds(a);
    bvh.nodes[1].index = 0;
    bvh.nodes[1].prim_count = 1;
    bvh.nodes[2].set_bounds(b);
    bvh.nodes[2].index = 1;
    bvh.nodes[2].prim_count = 1;
    return bvh;
}

TEST(Overlap, SeparatedTrianglesHaveNoOverlap) {
    const std::vector<Tri> tris{{{0, 0, 0}, {1, 0, 0}, {0, 1, 0}}, {{5, 0, 0}, {6, 0, 0}, {5, 1, 0}}};
    EXPECT_EQ(end_point_overlap<float>(two_leaves(tris), tris), 0.0);
}

TEST(Overlap, HandComputedCase) {
    // Triangle A: right triangle in z = 0 with legs 2 (area 2); its box is [0,2]x[0,2]x[0,0].
    // Triangle B: a big triangle in z = 0 covering [0,4]^2's lower-left half plus, its box [0,4]x[0,4].
    // Leaf A's box holds the part of B inside [0,2]^2: B = (0,0),(4,0),(0,4) covers that whole square
    // (x + y <= 4), area 4. Leaf B's box holds all of A (area 2). Root: Q(root) = S, no foreign geometry.
    const std::vector<Tri> tris{{{0, 0, 0}, {2, 0, 0}, {0, 2, 0}}, {{0, 0, 0}, {4, 0, 0}, {0, 4, 0}}};
    const double total = 2.0 + 8.0;
    SahCost costs;
    costs.traversal_cost = 1.0f;
    costs.intersection_cost = 3.0f;  // leaves weigh 3: EPO = 3 * (4 + 2) / 10
    EXPECT_NEAR(end_point_overlap<float>(two_leaves(tris), tris, costs), 3.0 * (4.0 + 2.0) / total, 1e-9);
}

TEST(Overlap, ClippedAreaIsExactForSimpleCuts) {
    const Tri tri{{0, 0, 0}, {2, 0, 0}, {0, 2, 0}};  // area 2
    EXPECT_NEAR(detail::clipped_area(tri, Aabb<float>{{-1, -1, -1}, {3, 3, 1}}), 2.0, 1e-12);
    EXPECT_NEAR(detail::clipped_area(tri, Aabb<float>{{0, 0, -1}, {1, 1, 1}}), 1.0, 1e-12);  // unit square inside
    EXPECT_NEAR(detail::clipped_area(tri, Aabb<float>{{1, 0, -1}, {3, 3, 1}}), 0.5, 1e-12);  // the corner beyond x = 1
    EXPECT_EQ(detail::clipped_area(tri, Aabb<float>{{0, 0, 1}, {2, 2, 2}}), 0.0);            // above the plane
}

// Brute force straight from the definition: every node against every triangle outside its subtree.
double brute_force_epo(const BinaryBvh<float>& bvh, const std::vector<Tri>& leaf_tris, const SahCost& c) {
    std::vector<std::vector<bool>> in_subtree(bvh.nodes.size(), std::vector<bool>(leaf_tris.size(), false));
    // Mark the leaf slots of every subtree by walking down from each node.
    for (std::size_t i = 0; i < bvh.nodes.size(); ++i) {
        std::vector<std::uint32_t> stack{std::uint32_t(i)};
        while (!stack.empty()) {
            const auto& n = bvh.nodes[stack.back()];
            stack.pop_back();
            if (n.is_leaf())
                for (std::uint32_t k = n.index; k < n.index + n.prim_count; ++k) in_subtree[i][k] = true;
            else
                stack.insert(stack.end(), {n.index, n.index + 1});
        }
    }
    double total = 0, epo = 0;
    for (const Tri& t : leaf_tris) total += 0.5 * double(length(cross(t.p1 - t.p0, t.p2 - t.p0)));
    for (std::size_t i = 0; i < bvh.nodes.size(); ++i) {
        double foreign = 0;
        for (std::size_t k = 0; k < leaf_tris.size(); ++k)
            if (!in_subtree[i][k]) foreign += detail::clipped_area(leaf_tris[k], bvh.nodes[i].bounds());
        epo += foreign * (bvh.nodes[i].is_leaf() ? c.intersection_cost : c.traversal_cost);
    }
    return epo / total;
}

TEST(Overlap, MatchesTheDefinitionOnASoupAndIsThreadIndependent) {
    const auto tris = test::make_soup(600, 5, 10.0f);
    ThreadPool pool(2);
    const MeshBvh<float> mesh = build_mesh_bvh<float>(tris, {}, &pool);
    const SahCost costs{};
    const double fast = end_point_overlap<float>(mesh.bvh, mesh.triangles, costs, &pool);
    EXPECT_GT(fast, 0.0);
    EXPECT_NEAR(fast, brute_force_epo(mesh.bvh, mesh.triangles, costs), 1e-9 * fast);
    EXPECT_EQ(fast, end_point_overlap<float>(mesh.bvh, mesh.triangles, costs, nullptr));
}

TEST(Overlap, WorseTreesOverlapMore) {
    const auto tris = test::make_soup(4000, 7, 30.0f);
    typename BinnedSahBuilder<float>::Config good, poor;
    poor.bin_count = 2;
    poor.max_leaf_size = 32;
    poor.sah.traversal_cost = 8.0f;  // big leaves from coarse splits
    const auto a = build_mesh_bvh<float>(tris, good), b = build_mesh_bvh<float>(tris, poor);
    EXPECT_LT(end_point_overlap<float>(a.bvh, a.triangles), end_point_overlap<float>(b.bvh, b.triangles));
}

}  // namespace
