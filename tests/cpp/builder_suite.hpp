#pragma once
// Checks shared by the tests of builders that take (boxes, Config, pool): the degenerate inputs every
// builder must survive, byte-for-byte determinism across thread counts, and traversal of a mesh built
// with the builder against the brute-force oracle.
#include <gtest/gtest.h>

#include <cmath>
#include <cstdint>
#include <cstring>
#include <random>
#include <span>
#include <string>
#include <utility>
#include <vector>

#include "boxwood/mesh_bvh.hpp"
#include "boxwood/metrics.hpp"
#include "boxwood/traverse/ray_single.hpp"
#include "boxwood/extern_templates.hpp"
#include "oracle.hpp"
#include "scenes.hpp"
#include "tree_check.hpp"

namespace boxwood::test {

inline Triangle<float> tri_at(Vec3<float> c, float size) {
    return {c, c + Vec3<float>{size, 0, 0}, c + Vec3<float>{0, size, size * 0.5f}};
}

// Named degenerate and ordinary triangle sets.
inline std::vector<std::pair<std::string, std::vector<Triangle<float>>>> degenerate_sets() {
    std::vector<std::pair<std::string, std::vector<Triangle<float>>>> sets;
    sets.push_back({"two", {tri_at({0, 0, 0}, 1), tri_at({10, 0, 0}, 1)}});
    sets.push_back({"three", {tri_at({0, 0, 0}, 1), tri_at({10, 0, 0}, 1), tri_at({5, 5, 5}, 2)}});
    sets.push_back({"all centroids equal", std::vector<Triangle<float>>(3000, tri_at({1, 2, 3}, 0.5f))});
    const Vec3<float> p{0.5f, -2, 7};
    sets.push_back({"copies of a point", std::vector<Triangle<float>>(2000, Triangle<float>{p, p, p})});
    {
        std::vector<Triangle<float>> sheet;
        std::mt19937 rng(3);
        std::uniform_real_distribution<float> u(0, 100);
        for (int i = 0; i < 5000; ++i) {
            const Vec3<float> a{u(rng), u(rng), 0};
            sheet.push_back({a, a + Vec3<float>{1, 0, 0}, a + Vec3<float>{0, 1, 0}});
        }
        sets.push_back({"coplanar sheet", sheet});
    }
    {
        std::vector<Triangle<float>> tris;
        std::mt19937 rng(5);
        std::uniform_real_distribution<float> u(-1, 1);
        for (int i = 0; i < 3000; ++i) {
            const float size = i % 3 == 0 ? 1e30f : (i % 3 == 1 ? 1e-30f : 1.0f);
            tris.push_back(tri_at({u(rng) * size, u(rng) * size, u(rng) * size}, size * (0.5f + u(rng) * 0.25f)));
        }
        sets.push_back({"huge and tiny mixed", tris});
    }
    {
        std::vector<Triangle<float>> tris = make_soup(3000, 9);
        for (std::size_t i = 0; i < tris.size(); i += 2) tris[i].p2 = tris[i].p1;
        for (std::size_t i = 1; i < tris.size(); i += 4) tris[i].p2 = tris[i].p0 + (tris[i].p1 - tris[i].p0) * 2.0f;
        sets.push_back({"zero-area triangles", tris});
    }
    {
        std::vector<Triangle<float>> tris;
        for (int i = 0; i < 480; ++i) tris.push_back(tri_at({std::exp2(float(i) / 4.0f), 0, 0}, 0.25f));
        sets.push_back({"exponentially spaced", tris});
    }
    for (float step : {1e-45f, 1e-39f}) {
        std::vector<Triangle<float>> tris;
        for (int k = 0; k < 100; ++k) {
            const float x = float(k % 10) * step;
            tris.push_back({{x, 0, 0}, {x, 1, 0}, {x, 0, 1}});
        }
        sets.push_back({"centroids a few ulps apart", tris});
    }
    sets.push_back({"sphere", make_sphere(5).triangles()});
    for (std::size_t n : {5u, 17u, 100u, 1000u, 20000u}) sets.push_back({"soup", make_soup(n, std::uint32_t(n))});
    return sets;
}

// Box sets for expect_collapse_while_building: the degenerate sets, one box, and two sets big enough for
// parallel subtrees.
inline std::vector<std::pair<std::string, std::vector<Aabb<float>>>> collapse_inputs() {
    std::vector<std::pair<std::string, std::vector<Aabb<float>>>> inputs;
    for (const auto& [name, tris] : degenerate_sets()) inputs.push_back({name, boxes_of(tris)});
    inputs.push_back({"one", boxes_of<float>({tri_at({1, 2, 3}, 1)})});
    // A quarter of it under a sanitizer (PLOC's collapse test took 4 minutes there), still past the builders'
    // parallel grains (4096 primitives), so their parallel paths still run.
    inputs.push_back({"soup 70000", boxes_of(make_soup(sanitized_scale(70000), 17))});
    inputs.push_back({"sphere", boxes_of(make_sphere(6).triangles())});
    return inputs;
}

// Builders that collapse as they build (LBVH, PLOC): Builder::build_collapsed(boxes, config, c, pool) must give
// the bytes of collapse_leaves over Builder::build(boxes, config), with and without a pool, for every leaf
// limit, for limits that collapse the tree's top (above the parallel subtrees), and for costs that collapse
// everything or nothing; and the result must be a valid tree of leaves within the limit.
template <class Builder>
void expect_collapse_while_building(const std::vector<Aabb<float>>& boxes, const typename Builder::Config& config) {
    std::vector<CollapseConfig> configs;
    for (std::size_t leaf : {std::size_t{1}, std::size_t{2}, std::size_t{4}, std::size_t{8}, std::size_t{100000}})
        configs.push_back({leaf, {}});
    configs.push_back({8, {0.0f, 1.0f}});        // free traversal: nothing collapses
    configs.push_back({16, {1.0f, 0.0f}});       // free intersection: everything up to the limit does
    configs.push_back({1 << 20, {1.0f, 0.0f}});  // ... the whole tree, into one leaf
    configs.push_back({6, {1.2f, 0.3f}});
    ThreadPool two(2), three(3);
    const BinaryBvh<float> tree = Builder::build(boxes, config);
    for (const CollapseConfig& c : configs) {
        SCOPED_TRACE(testing::Message() << "max_leaf_size " << c.max_leaf_size << ", ct " << c.sah.traversal_cost
                                        << ", ci " << c.sah.intersection_cost);
        const BinaryBvh<float> want = collapse_leaves(tree, c);
        for (ThreadPool* pool : {static_cast<ThreadPool*>(nullptr), &two, &three}) {
            const BinaryBvh<float> got = Builder::build_collapsed(boxes, config, c, pool);
            ASSERT_TRUE(same_tree(got, want)) << (pool ? pool->size() : 0) << " threads";
        }
        EXPECT_EQ(check_tree<float>(want, boxes, {c.max_leaf_size, true}), "");
    }
    EXPECT_THROW((void)Builder::build_collapsed(boxes, config, {0, {}}), std::invalid_argument);
    EXPECT_THROW((void)Builder::build_collapsed(boxes, config, {4, {-1.0f, 1.0f}}), std::invalid_argument);
    EXPECT_THROW((void)Builder::build_collapsed(boxes, config, {4, {1.0f, -1.0f}}), std::invalid_argument);
    EXPECT_TRUE(Builder::build_collapsed({}, config, {}).empty());
}

// A mesh built with Builder, triangles in leaf order exactly as build_mesh_bvh stores them.
template <class Builder, class T>
MeshBvh<T> build_mesh_with(const std::vector<Triangle<T>>& tris, const typename Builder::Config& config,
                           ThreadPool* pool = nullptr) {
    const std::vector<Aabb<T>> boxes = boxes_of(tris);
    MeshBvh<T> mesh;
    mesh.bvh = Builder::build(boxes, config, pool);
    mesh.triangles.resize(tris.size());
    for (std::size_t i = 0; i < tris.size(); ++i) mesh.triangles[i] = tris[mesh.bvh.prim_ids[i]];
    return mesh;
}

// Rays at random points of random triangles and in random directions from inside the bounds; every
// result must agree with the oracle. Returns the number of disagreements (reported as failures).
template <class T>
int compare_with_oracle(const MeshBvh<T>& mesh, const std::vector<Triangle<T>>& tris, std::size_t rays, std::uint32_t seed) {
    Aabb<T> bounds;
    for (const auto& t : tris) bounds.extend(t.bounds());
    std::mt19937 rng(seed);
    std::uniform_real_distribution<T> u(T(0), T(1));
    const Vec3<T> e = bounds.extent();
    int failures = 0;
    for (std::size_t i = 0; i < rays && failures < 5; ++i) {
        const Vec3<T> org{bounds.lo.x + u(rng) * e.x, bounds.lo.y + u(rng) * e.y, bounds.lo.z + u(rng) * e.z};
        Vec3<T> dir;
        if (i % 2 == 0) {
            const Triangle<T>& t = tris[std::size_t(u(rng) * T(tris.size())) % tris.size()];
            const T a = u(rng), b = u(rng) * (T(1) - a);
            dir = t.p0 + (t.p1 - t.p0) * a + (t.p2 - t.p0) * b - org;
        } else {
            dir = {u(rng) - T(0.5), u(rng) - T(0.5), u(rng) - T(0.5)};
        }
        Ray<T> ray{org, T(0), dir, std::numeric_limits<T>::infinity()};
        if (i % 5 == 4) ray.tmax = T(0.5);
        const Hit<T> want = oracle_intersect<T>(tris, ray);
        const std::string problem = compare_hits<T>(tris, ray, intersect<T>(mesh.bvh, mesh.triangles, ray), want);
        if (!problem.empty()) {
            ++failures;
            ADD_FAILURE() << "ray " << i << ": " << problem;
        }
        if (occluded<T>(mesh.bvh, mesh.triangles, ray) != oracle_occluded<T>(tris, ray)) {
            ++failures;
            ADD_FAILURE() << "ray " << i << ": occluded disagrees with the oracle";
        }
    }
    return failures;
}

}  // namespace boxwood::test
