// Batches traced in sorted order (traverse/ray_order.hpp): the sort is a stable permutation by the documented
// key, the automatic choice sorts only scattered rays over large trees, and a sorted batch answers every ray
// exactly as the input order does (hits, counters, the bad ray it names), on every batch entry point.
#include <gtest/gtest.h>

#include <cmath>
#include <limits>
#include <random>
#include <span>
#include <vector>

#include "boxwood/mesh_bvh.hpp"
#include "boxwood/scene.hpp"
#include "boxwood/traverse/ray_order.hpp"
#include "boxwood/extern_templates.hpp"
#include "oracle.hpp"
#include "scenes.hpp"

namespace boxwood::test {
namespace {

constexpr float inf = std::numeric_limits<float>::infinity();
constexpr float nan = std::numeric_limits<float>::quiet_NaN();

// Origins uniform in [0, extent]^3, directions uniform: the protocol's random workload's shape.
std::vector<Ray<float>> scattered_rays(std::size_t n, std::uint32_t seed, float extent) {
    std::mt19937 rng(seed);
    std::uniform_real_distribution<float> u(0, 1), s(-1, 1);
    std::vector<Ray<float>> rays(n);
    for (auto& r : rays) {
        r.org = Vec3<float>{u(rng), u(rng), u(rng)} * extent;
        r.dir = Vec3<float>{s(rng), s(rng), s(rng)};
        if (u(rng) < 0.1f) r.tmax = extent * 0.1f;
    }
    return rays;
}

TEST(RayOrder, KeyIsTheOriginCellThenTheOctantAndNonFiniteOriginsGoToTheEdges) {
    const Vec3<float> lo{0, 0, 0}, scale{8.0f / 16, 8.0f / 16, 8.0f / 16};  // a 16-wide box, 8 cells per axis
    auto key = [&](Vec3<float> o, Vec3<float> d) { return detail::ray_order_key(Ray<float>{o, 0, d, inf}, lo, scale); };
    EXPECT_EQ(key({0.5f, 0.5f, 0.5f}, {1, 1, 1}), 0u);
    EXPECT_EQ(key({0.5f, 0.5f, 0.5f}, {-1, 1, 1}), 4u);
    EXPECT_EQ(key({0.5f, 0.5f, 0.5f}, {1, -1, -1}), 3u);
    EXPECT_EQ(key({2.5f, 0.5f, 0.5f}, {1, 1, 1}), (1u * 64) << 3);        // x cell 1
    EXPECT_EQ(key({0.5f, 0.5f, 15.9f}, {1, 1, 1}), 7u << 3);              // z cell 7
    EXPECT_EQ(key({-5.0f, 100.0f, 16.0f}, {1, 1, 1}), (0u * 64 + 7 * 8 + 7) << 3);  // outside: clamped
    EXPECT_EQ(key({nan, inf, -inf}, {1, 1, 1}), (0u * 64 + 7 * 8 + 0) << 3);         // NaN: 0, +inf: 7, -inf: 0
    EXPECT_EQ(key({0.5f, 0.5f, 0.5f}, {nan, -0.0f, -1}), 1u);  // NaN and -0 are not below 0
}

TEST(RayOrder, SortIsTheStablePermutationByKeyOnAnyThreads) {
    const auto rays = scattered_rays(100000, 3, 10.0f);
    const Aabb<float> scene{{0, 0, 0}, {10, 10, 10}};
    auto at = [&](std::size_t i) { return rays[i]; };
    ThreadPool pool(2);
    const ScratchArray<std::uint32_t> a = detail::sort_rays<float>(rays.size(), at, scene, &pool);
    const ScratchArray<std::uint32_t> b = detail::sort_rays<float>(rays.size(), at, scene, nullptr);
    const Vec3<float> scale{0.8f, 0.8f, 0.8f};
    std::vector<char> seen(rays.size(), 0);
    for (std::size_t k = 0; k < rays.size(); ++k) {
        ASSERT_EQ(a[k], b[k]) << k;
        ASSERT_LT(a[k], rays.size());
        ASSERT_FALSE(seen[a[k]]) << "index " << a[k] << " twice";
        seen[a[k]] = 1;
        if (k == 0) continue;
        const std::uint32_t prev = detail::ray_order_key(rays[a[k - 1]], scene.lo, scale);
        const std::uint32_t cur = detail::ray_order_key(rays[a[k]], scene.lo, scale);
        ASSERT_LE(prev, cur) << k;
        if (prev == cur) {
            ASSERT_LT(a[k - 1], a[k]) << "equal keys out of input order at " << k;
        }
    }
}

TEST(RayOrder, AutomaticSortsOnlyLargeBatchesOfScatteredRaysOverLargeTrees) {
    const Aabb<float> scene{{0, 0, 0}, {10, 10, 10}};
    const std::size_t n = detail::ray_order_threshold, big = detail::ray_order_min_tree_bytes;
    const auto scattered = scattered_rays(n, 5, 10.0f);
    std::vector<Ray<float>> camera(n), bounced(n);  // one origin; origins along a path, as pixels' hits lie
    for (std::size_t i = 0; i < n; ++i) {
        camera[i] = {{5, 5, 20}, 0, scattered[i].dir, inf};
        const float t = float(i) / float(n) * 10.0f;
        bounced[i] = {{t, 5, 5}, 0, scattered[i].dir, inf};
    }
    auto decide = [&](const std::vector<Ray<float>>& rays, RayOrder order, std::size_t count, std::size_t bytes) {
        auto at = [&](std::size_t i) { return rays[i]; };
        return detail::sort_batch<float>(order, count, at, scene, bytes);
    };
    EXPECT_TRUE(decide(scattered, RayOrder::automatic, n, big));
    EXPECT_FALSE(decide(scattered, RayOrder::automatic, n - 1, big));  // too few rays
    EXPECT_FALSE(decide(scattered, RayOrder::automatic, n, big - 1));  // a tree that fits in cache
    EXPECT_FALSE(decide(camera, RayOrder::automatic, n, big));
    EXPECT_FALSE(decide(bounced, RayOrder::automatic, n, big));
    EXPECT_FALSE(decide(scattered, RayOrder::input, n, big));
    EXPECT_TRUE(decide(camera, RayOrder::sorted, 2, 0));
    EXPECT_FALSE(decide(camera, RayOrder::sorted, 1, 0));
    // Non-finite origins do not count as scattered: with most of them gone, the batch stays in input order.
    auto broken = scattered;
    for (std::size_t i = 0; i < n; ++i)
        if (i % 4 != 0) broken[i].org.x = nan;
    EXPECT_FALSE(decide(broken, RayOrder::automatic, n, big));
}

// Every batch entry point, sorted and in input order, on a float mesh (the wide path) and a double one (the
// binary path): the same results bit for bit, the same counters, and the oracle agrees.
template <class T>
void expect_sorted_equals_input(const MeshBvh<T>& mesh, std::span<const Triangle<T>> caller, std::size_t n) {
    const auto fr = scattered_rays(n, 11, 100.0f);
    std::vector<Ray<T>> rays(n);
    for (std::size_t i = 0; i < n; ++i)
        rays[i] = {{T(fr[i].org.x), T(fr[i].org.y), T(fr[i].org.z)}, T(fr[i].tmin),
                   {T(fr[i].dir.x), T(fr[i].dir.y), T(fr[i].dir.z)}, T(fr[i].tmax)};
    ThreadPool pool(2);
    BatchOptions input, sorted;
    input.order = RayOrder::input;
    sorted.order = RayOrder::sorted;
    std::vector<Hit<T>> h_in(n), h_sorted(n), e_in(n), e_sorted(n);
    std::vector<char> o_in(n), o_sorted(n), eo_in(n), eo_sorted(n);
    auto as_bool = [](std::vector<char>& v) { return std::span<bool>(reinterpret_cast<bool*>(v.data()), v.size()); };
    std::vector<TraversalCounters> c_in(n), c_sorted(n), ec_in(n), ec_sorted(n);
    intersect_batch<T>(mesh, rays, h_in, &pool, input, c_in);
    intersect_batch<T>(mesh, rays, h_sorted, &pool, sorted, c_sorted);
    occluded_batch<T>(mesh, rays, as_bool(o_in), &pool, input);
    occluded_batch<T>(mesh, rays, as_bool(o_sorted), &pool, sorted);
    auto at = [&](std::size_t i) { return rays[i]; };
    intersect_each(mesh, n, at, [&](std::size_t i, const Ray<T>&, const Hit<T>& h) { e_in[i] = h; }, &pool, input, ec_in);
    intersect_each(mesh, n, at, [&](std::size_t i, const Ray<T>&, const Hit<T>& h) { e_sorted[i] = h; }, &pool, sorted, ec_sorted);
    occluded_each(mesh, n, at, [&](std::size_t i, const Ray<T>&, bool o) { eo_in[i] = o; }, &pool, input);
    occluded_each(mesh, n, at, [&](std::size_t i, const Ray<T>&, bool o) { eo_sorted[i] = o; }, &pool, sorted);
    std::size_t found = 0;
    for (std::size_t i = 0; i < n; ++i) {
        ASSERT_EQ(h_in[i].t, h_sorted[i].t) << i;
        ASSERT_EQ(h_in[i].prim, h_sorted[i].prim) << i;
        ASSERT_EQ(h_in[i].u, h_sorted[i].u) << i;
        ASSERT_EQ(h_in[i].v, h_sorted[i].v) << i;
        ASSERT_EQ(c_in[i].nodes_visited, c_sorted[i].nodes_visited) << i;
        ASSERT_EQ(c_in[i].prims_tested, c_sorted[i].prims_tested) << i;
        ASSERT_EQ(e_sorted[i].t, h_in[i].t) << i;
        ASSERT_EQ(e_sorted[i].prim, h_in[i].prim) << i;
        ASSERT_EQ(e_in[i].t, h_in[i].t) << i;
        ASSERT_EQ(ec_sorted[i].nodes_visited, ec_in[i].nodes_visited) << i;
        ASSERT_EQ(o_in[i], o_sorted[i]) << i;
        ASSERT_EQ(eo_in[i], eo_sorted[i]) << i;
        ASSERT_EQ(bool(o_sorted[i]), h_in[i].found()) << i;
        found += h_in[i].found();
        if (i % 97 == 0) {
            ASSERT_EQ(compare_with_oracle(caller, rays[i], h_sorted[i]), "") << i;
        }
    }
    EXPECT_GT(found, n / 100);  // the checks above ran on hits, not only misses
}

TEST(RayOrder, SortedBatchesAnswerEveryRayAsTheInputOrderDoes) {
    const auto tris = make_soup(8000, 7);  // dense enough that a few percent of the rays hit
    ThreadPool pool(2);
    const MeshBvh<float> mesh = build_mesh_bvh<float>(tris, {}, &pool);
    ASSERT_FALSE(mesh.wide.empty());
    expect_sorted_equals_input<float>(mesh, tris, sanitized_scale(20000));
    std::vector<Triangle<double>> dtris(tris.size());
    for (std::size_t i = 0; i < tris.size(); ++i)
        dtris[i] = {{tris[i].p0.x, tris[i].p0.y, tris[i].p0.z}, {tris[i].p1.x, tris[i].p1.y, tris[i].p1.z},
                    {tris[i].p2.x, tris[i].p2.y, tris[i].p2.z}};
    const MeshBvh<double> dmesh = build_mesh_bvh<double>(dtris, {}, &pool);
    expect_sorted_equals_input<double>(dmesh, dtris, sanitized_scale(8000));
    // A batch on the wide form alone, through its span entry point.
    const auto rays = scattered_rays(3000, 13, 100.0f);
    std::vector<Hit<float>> a(rays.size()), b(rays.size());
    BatchOptions input, sorted;
    input.order = RayOrder::input;
    sorted.order = RayOrder::sorted;
    intersect_batch(mesh.wide, std::span<const Ray<float>>(rays), std::span<Hit<float>>(a), &pool, input);
    intersect_batch(mesh.wide, std::span<const Ray<float>>(rays), std::span<Hit<float>>(b), &pool, sorted);
    for (std::size_t i = 0; i < rays.size(); ++i) ASSERT_EQ(a[i].t, b[i].t) << i;
}

TEST(RayOrder, SortedSceneBatchesAnswerEveryRayAsTheInputOrderDoes) {
    ThreadPool pool(2);
    auto a = std::make_shared<const MeshBvh<float>>(build_mesh_bvh<float>(make_soup(1500, 21, 20.0f), {}, &pool));
    auto b = std::make_shared<const MeshBvh<float>>(build_mesh_bvh<float>(make_soup(800, 22, 10.0f), {}, &pool));
    Scene<float> scene;
    for (int i = 0; i < 12; ++i)
        scene.add(i % 3 ? a : b, Transform<float>::rigid(normalize(Vec3<float>{1, 2, float(i)}), 0.3f * float(i),
                                                         {float(i % 4) * 25.0f, float(i / 4) * 25.0f, 10.0f}),
                  i % 5 == 4 ? 2u : 1u);
    scene.commit({}, &pool);
    const auto rays = scattered_rays(sanitized_scale(12000), 23, 100.0f);
    BatchOptions input, sorted;
    input.order = RayOrder::input;
    sorted.order = RayOrder::sorted;
    for (const std::uint32_t mask : {Scene<float>::all_masks, 1u}) {
        std::vector<SceneHit<float>> h_in(rays.size()), h_sorted(rays.size());
        std::vector<TraversalCounters> c_in(rays.size()), c_sorted(rays.size());
        std::vector<char> o_in(rays.size()), o_sorted(rays.size());
        scene.intersect_batch(rays, h_in, &pool, input, mask, c_in);
        scene.intersect_batch(rays, h_sorted, &pool, sorted, mask, c_sorted);
        scene.occluded_batch(rays, std::span<bool>(reinterpret_cast<bool*>(o_in.data()), rays.size()), &pool, input, mask);
        scene.occluded_batch(rays, std::span<bool>(reinterpret_cast<bool*>(o_sorted.data()), rays.size()), &pool, sorted, mask);
        std::size_t found = 0;
        for (std::size_t i = 0; i < rays.size(); ++i) {
            ASSERT_EQ(h_in[i].t, h_sorted[i].t) << i;
            ASSERT_EQ(h_in[i].instance, h_sorted[i].instance) << i;
            ASSERT_EQ(h_in[i].prim, h_sorted[i].prim) << i;
            ASSERT_EQ(c_in[i].nodes_visited, c_sorted[i].nodes_visited) << i;
            ASSERT_EQ(o_in[i], o_sorted[i]) << i;
            const SceneHit<float> one = scene.intersect(rays[i], mask);
            ASSERT_EQ(one.t, h_sorted[i].t) << i;
            found += one.found();
        }
        EXPECT_GT(found, rays.size() / 100) << mask;
    }
}

TEST(RayOrder, ASortedBatchNamesTheFirstBadRayByItsIndexAndWritesTheOthers) {
    const auto tris = make_soup(2000, 9);
    ThreadPool pool(2);
    const MeshBvh<float> mesh = build_mesh_bvh<float>(tris, {}, &pool);
    auto rays = scattered_rays(5000, 17, 100.0f);
    // Bad rays whose keys sort them before good ones with lower indices: NaN origins go to cell 0.
    rays[4321].org.x = nan;
    rays[2718].dir = {0, 0, 0};
    rays[1234].org.y = inf;
    BatchOptions sorted;
    sorted.order = RayOrder::sorted;
    auto at = [&](std::size_t i) { return rays[i]; };
    std::vector<char> written(rays.size(), 0);
    try {
        intersect_each(mesh, rays.size(), at, [&](std::size_t i, const Ray<float>&, const Hit<float>&) { written[i] = 1; },
                       &pool, sorted);
        FAIL() << "no error for the bad rays";
    } catch (const InputError& e) {
        EXPECT_EQ(e.index(), 1234u);
        EXPECT_EQ(e.field(), "rays");
    }
    for (std::size_t i = 0; i < rays.size(); ++i)
        ASSERT_EQ(bool(written[i]), i != 1234 && i != 2718 && i != 4321) << i;
}

}  // namespace
}  // namespace boxwood::test
