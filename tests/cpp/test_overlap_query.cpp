// query/overlap.hpp: box and sphere queries against brute force over every triangle (the same exact
// triangle tests, checked on their own in test_triangle_box), single and batched (CSR), with and without a
// pool, from several threads at once, on generated meshes and a shared mesh.
#include <gtest/gtest.h>

#include <cmath>
#include <cstdint>
#include <algorithm>
#include <limits>
#include <random>
#include <thread>
#include <vector>

#include "boxwood/mesh_bvh.hpp"
#include "boxwood/query/overlap.hpp"
#include "boxwood/extern_templates.hpp"
#include "convert.hpp"
#include "scenes.hpp"

namespace {

using namespace boxwood;
using namespace boxwood::test;

template <class T>
std::vector<std::uint32_t> brute_box(const std::vector<Triangle<T>>& tris, const Aabb<T>& box) {
    std::vector<std::uint32_t> out;
    for (std::size_t i = 0; i < tris.size(); ++i)
        if (triangle_box_overlap(tris[i], box)) out.push_back(std::uint32_t(i));
    return out;
}
template <class T>
std::vector<std::uint32_t> brute_sphere(const std::vector<Triangle<T>>& tris, const Vec3<T>& c, T r) {
    std::vector<std::uint32_t> out;
    for (std::size_t i = 0; i < tris.size(); ++i)
        if (closest_point_on_triangle(c, tris[i]).distance_squared <= r * r) out.push_back(std::uint32_t(i));
    return out;
}

// A grid of unit squares in z = 0 (two triangles each): boxes and spheres that touch only at an edge or
// a vertex are exact here.
template <class T>
std::vector<Triangle<T>> grid(int n) {
    std::vector<Triangle<T>> tris;
    for (int j = 0; j < n; ++j)
        for (int i = 0; i < n; ++i) {
            const Vec3<T> a{T(i), T(j), 0}, b{T(i + 1), T(j), 0}, c{T(i + 1), T(j + 1), 0}, d{T(i), T(j + 1), 0};
            tris.push_back({a, b, c});
            tris.push_back({a, c, d});
        }
    return tris;
}

template <class T>
struct Case {
    std::vector<Triangle<T>> tris;
    std::vector<Aabb<T>> boxes;
    std::vector<Vec3<T>> centres;
    std::vector<T> radii;
};

template <class T>
Case<T> random_case(std::vector<Triangle<T>> tris, std::size_t queries, std::uint32_t seed) {
    Case<T> c{std::move(tris), {}, {}, {}};
    Aabb<T> all;
    for (const auto& t : c.tris) all.extend(t.bounds());
    std::mt19937 rng(seed);
    std::uniform_real_distribution<T> u(T(0), T(1));
    const Vec3<T> e = all.extent();
    const T diag = length(e);
    for (std::size_t q = 0; q < queries; ++q) {
        // Points a little beyond the bounds, so some queries are empty.
        const Vec3<T> p = all.lo - e * T(0.1) + Vec3<T>{u(rng), u(rng), u(rng)} * e * T(1.2);
        const T size = diag * std::exp2(T(-8) + T(7) * u(rng));
        const Vec3<T> h{size * u(rng), size * u(rng), size * u(rng)};
        c.boxes.push_back({p - h, p + h});
        c.centres.push_back(p);
        c.radii.push_back(size * T(0.5));
    }
    return c;
}

template <class T>
void check_case(const Case<T>& c, ThreadPool* pool) {
    const MeshBvh<T> mesh = build_mesh_bvh<T>(c.tris);
    const OverlapIds boxes = overlap_box_batch<T>(mesh, c.boxes, pool);
    const OverlapIds spheres = overlap_sphere_batch<T>(mesh, c.centres, c.radii, pool);
    ASSERT_EQ(boxes.queries(), c.boxes.size());
    ASSERT_EQ(spheres.queries(), c.centres.size());
    std::size_t nonempty = 0, empty = 0;
    for (std::size_t q = 0; q < c.boxes.size(); ++q) {
        const auto want_box = brute_box(c.tris, c.boxes[q]);
        const auto got_box = overlap_box(mesh, c.boxes[q]);
        ASSERT_EQ(got_box, want_box) << "box query " << q;
        ASSERT_TRUE(std::ranges::equal(boxes.of(q), want_box)) << "batched box query " << q;
        const auto want_sphere = brute_sphere(c.tris, c.centres[q], c.radii[q]);
        ASSERT_EQ(overlap_sphere(mesh, c.centres[q], c.radii[q]), want_sphere) << "sphere query " << q;
        ASSERT_TRUE(std::ranges::equal(spheres.of(q), want_sphere)) << "batched sphere query " << q;
        (want_box.empty() ? empty : nonempty)++;
    }
    EXPECT_GT(nonempty, 0u);
    EXPECT_GT(empty, 0u);
    // A tree with spatial splits lists some triangles more than once; each is still reported once.
    const BuildRecipe<T> sbvh = duplicating_recipe<T>();
    const MeshBvh<T> split = build_mesh_bvh<T>(c.tris, sbvh);
    EXPECT_EQ(overlap_box_batch<T>(split, c.boxes, pool).ids, boxes.ids);
    EXPECT_EQ(overlap_sphere_batch<T>(split, c.centres, c.radii, pool).ids, spheres.ids);
}

template <class T>
class OverlapQuery : public ::testing::Test {};
using Scalars = ::testing::Types<float, double>;
TYPED_TEST_SUITE(OverlapQuery, Scalars);

TYPED_TEST(OverlapQuery, GeneratedMeshesMatchBruteForce) {
    using T = TypeParam;
    ThreadPool pool(4);
    check_case(random_case(as_scalar<T>(make_soup(3000, 1, 20.0f)), 300, 1), nullptr);
    check_case(random_case(as_scalar<T>(make_sphere(4, {0, 0, 0}, 5).triangles()), 300, 2), &pool);
    check_case(random_case(grid<T>(30), 300, 3), &pool);
}

TYPED_TEST(OverlapQuery, SharedMeshMatchesBruteForce) {
    using T = TypeParam;
    const auto bunny = load_shared("bunny");
    if (!bunny) GTEST_SKIP() << "bunny.ply not found";
    ThreadPool pool(4);
    check_case(random_case(as_scalar<T>(bunny->triangles()), 120, 4), &pool);
}

TYPED_TEST(OverlapQuery, TouchingOnlyAtEdgesAndVertices) {
    using T = TypeParam;
    const auto tris = grid<T>(4);
    const MeshBvh<T> mesh = build_mesh_bvh<T>(tris);
    // A box whose face lies in z = 0 touches everything beneath it; one lifted off touches nothing.
    EXPECT_EQ(overlap_box(mesh, Aabb<T>{{T(1.25), T(1.25), 0}, {T(1.75), T(1.75), 1}}), brute_box(tris, {{T(1.25), T(1.25), 0}, {T(1.75), T(1.75), 1}}));
    EXPECT_TRUE(overlap_box(mesh, Aabb<T>{{0, 0, T(1e-6)}, {4, 4, 1}}).empty());
    // A point box on a grid vertex touches all six triangles around it (at an interior vertex).
    EXPECT_EQ(overlap_box(mesh, Aabb<T>{{2, 2, 0}, {2, 2, 0}}).size(), 6u);
    // A zero-thickness box along a grid edge x = 2 touches the triangles on both sides.
    const Aabb<T> edge{{2, T(0.5), 0}, {2, T(0.6), 0}};
    EXPECT_EQ(overlap_box(mesh, edge), brute_box(tris, edge));
    EXPECT_EQ(overlap_box(mesh, edge).size(), 2u);  // one triangle on each side has that edge
    // Spheres: radius 0 at a vertex; radius 1 about a point 1 above a vertex (touching at the vertex only).
    EXPECT_EQ(overlap_sphere(mesh, Vec3<T>{2, 2, 0}, T(0)).size(), 6u);
    EXPECT_EQ(overlap_sphere(mesh, Vec3<T>{2, 2, 1}, T(1)).size(), 6u);
    EXPECT_TRUE(overlap_sphere(mesh, Vec3<T>{2, 2, 1}, T(0.999)).empty());
    // Far away; huge query covering everything (whole subtrees accepted).
    EXPECT_TRUE(overlap_sphere(mesh, Vec3<T>{100, 100, 100}, T(1)).empty());
    EXPECT_EQ(overlap_box(mesh, Aabb<T>{{-1, -1, -1}, {5, 5, 5}}).size(), tris.size());
    EXPECT_EQ(overlap_sphere(mesh, Vec3<T>{2, 2, 0}, T(10)).size(), tris.size());
}

TYPED_TEST(OverlapQuery, DegenerateMeshesAndInput) {
    using T = TypeParam;
    const MeshBvh<T> empty = build_mesh_bvh<T>(std::vector<Triangle<T>>{});
    EXPECT_TRUE(overlap_box(empty, Aabb<T>{{0, 0, 0}, {1, 1, 1}}).empty());
    const std::vector<Aabb<T>> qs(3, Aabb<T>{{0, 0, 0}, {1, 1, 1}});
    const OverlapIds none = overlap_box_batch<T>(empty, qs, nullptr);
    EXPECT_EQ(none.offsets, (std::vector<std::int64_t>{0, 0, 0, 0}));
    EXPECT_EQ(overlap_box_batch<T>(empty, {}, nullptr).offsets, std::vector<std::int64_t>{0});

    // One triangle; all-coincident points (zero-area triangles) at one spot.
    const MeshBvh<T> one = build_mesh_bvh<T>(std::vector<Triangle<T>>{{{0, 0, 0}, {1, 0, 0}, {0, 1, 0}}});
    EXPECT_EQ(overlap_sphere(one, Vec3<T>{T(0.25), T(0.25), T(0.5)}, T(0.5)), std::vector<std::uint32_t>{0});
    std::vector<Triangle<T>> points(50, Triangle<T>{{1, 1, 1}, {1, 1, 1}, {1, 1, 1}});
    const MeshBvh<T> pm = build_mesh_bvh<T>(points);
    EXPECT_EQ(overlap_box(pm, Aabb<T>{{1, 1, 1}, {2, 2, 2}}).size(), 50u);
    EXPECT_TRUE(overlap_box(pm, Aabb<T>{{T(1.01), 1, 1}, {2, 2, 2}}).empty());
    EXPECT_EQ(overlap_sphere(pm, Vec3<T>{1, 1, 2}, T(1)).size(), 50u);

    // Invalid input names the field and the first bad index.
    const T nan = std::numeric_limits<T>::quiet_NaN();
    EXPECT_THROW((void)overlap_box(one, Aabb<T>{{1, 0, 0}, {0, 1, 1}}), InputError);
    EXPECT_THROW((void)overlap_sphere(one, Vec3<T>{0, 0, 0}, T(-1)), InputError);
    std::vector<Aabb<T>> bad(5, Aabb<T>{{0, 0, 0}, {1, 1, 1}});
    bad[3].lo.y = nan;
    bad[4].lo.x = 2;
    try {
        (void)overlap_box_batch<T>(one, bad, nullptr);
        ADD_FAILURE() << "no throw";
    } catch (const InputError& e) {
        EXPECT_EQ(e.field(), "boxes");
        EXPECT_EQ(e.index(), 3u);
    }
    std::vector<Vec3<T>> centres(4, Vec3<T>{0, 0, 0});
    std::vector<T> radii{1, 1, nan, 1};
    try {
        (void)overlap_sphere_batch<T>(one, centres, radii, nullptr);
        ADD_FAILURE() << "no throw";
    } catch (const InputError& e) {
        EXPECT_EQ(e.field(), "spheres");
        EXPECT_EQ(e.index(), 2u);
    }
    EXPECT_THROW((void)overlap_sphere_batch<T>(one, centres, std::span<const T>(radii).first(2), nullptr),
                 std::invalid_argument);
}

// The same mesh queried from several threads at once, each also using a shared pool: results identical
// to the single-threaded ones.
TEST(OverlapQueryThreads, ConcurrentBatchesAgree) {
    const auto c = random_case(make_sphere(4, {0, 0, 0}, 5).triangles(), 500, 9);
    const MeshBvh<float> mesh = build_mesh_bvh<float>(c.tris);
    const OverlapIds want_boxes = overlap_box_batch<float>(mesh, c.boxes, nullptr);
    const OverlapIds want_spheres = overlap_sphere_batch<float>(mesh, c.centres, c.radii, nullptr);
    ThreadPool pool(3);
    std::vector<std::thread> threads;
    std::vector<int> ok(4, 0);
    for (int t = 0; t < 4; ++t)
        threads.emplace_back([&, t] {
            const OverlapIds b = overlap_box_batch<float>(mesh, c.boxes, &pool, {0, 16});
            const OverlapIds s = overlap_sphere_batch<float>(mesh, c.centres, c.radii, &pool, {0, 7});
            ok[std::size_t(t)] = b.offsets == want_boxes.offsets && b.ids == want_boxes.ids &&
                                 s.offsets == want_spheres.offsets && s.ids == want_spheres.ids;
        });
    for (auto& th : threads) th.join();
    EXPECT_EQ(ok, std::vector<int>(4, 1));
}

}  // namespace
