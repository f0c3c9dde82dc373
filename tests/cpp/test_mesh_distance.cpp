// query/distance.hpp: mesh_distance against the brute-force minimum of triangle_distance over all pairs
// (itself checked in test_triangle_triangle), at several offsets and placements, with and without a pool,
// colliding meshes (distance 0), degenerate meshes and concurrent use.
#include <gtest/gtest.h>

#include <cmath>
#include <cstdint>
#include <limits>
#include <random>
#include <thread>
#include <vector>

#include "boxwood/mesh_bvh.hpp"
#include "boxwood/query/distance.hpp"
#include "boxwood/extern_templates.hpp"
#include "convert.hpp"
#include "scenes.hpp"

namespace {

using namespace boxwood;
using namespace boxwood::test;

// Brute force in double over every pair, b placed by m (applied in double).
template <class T>
double brute_distance(const std::vector<Triangle<T>>& a, const std::vector<Triangle<T>>& b, const Transform<T>& m) {
    Transform<double> md;
    for (std::size_t i = 0; i < 3; ++i) {
        md.rows[i] = {double(m.rows[i].x), double(m.rows[i].y), double(m.rows[i].z)};
        md.translation[i] = double(m.translation[i]);
    }
    auto w = [](const Vec3<T>& p) { return Vec3<double>{double(p.x), double(p.y), double(p.z)}; };
    std::vector<Triangle<double>> da, db;
    for (const auto& t : a) da.push_back({w(t.p0), w(t.p1), w(t.p2)});
    for (const auto& t : b) db.push_back({md.apply_point(w(t.p0)), md.apply_point(w(t.p1)), md.apply_point(w(t.p2))});
    // Every pair, skipping only those whose boxes are already farther apart than the best so far.
    std::vector<Aabb<double>> boxes_b;
    for (const auto& y : db) boxes_b.push_back(y.bounds());
    double best = std::numeric_limits<double>::infinity();
    for (const auto& x : da) {
        const Aabb<double> bx = x.bounds();
        for (std::size_t j = 0; j < db.size(); ++j)
            if (detail::box_box_distance_squared(bx, boxes_b[j]) < best)
                best = std::min(best, triangle_distance(x, db[j]).distance_squared);
    }
    return std::sqrt(best);
}

template <class T>
double diagonal(const std::vector<Triangle<T>>& tris) {
    Aabb<T> b;
    for (const auto& t : tris) b.extend(t.bounds());
    return double(length(b.extent()));
}

// The result's own consistency: its points lie on the named triangles (b's placed) and are `distance` apart.
template <class T>
void check_result(const MeshDistance<T>& d, const std::vector<Triangle<T>>& a, const std::vector<Triangle<T>>& b,
                  const Transform<T>& m, double tol) {
    ASSERT_LT(d.prim_a, a.size());
    ASSERT_LT(d.prim_b, b.size());
    const Triangle<T>& tb = b[d.prim_b];
    const Triangle<T> placed{m.apply_point(tb.p0), m.apply_point(tb.p1), m.apply_point(tb.p2)};
    EXPECT_LE(std::sqrt(double(closest_point_on_triangle(d.point_a, a[d.prim_a]).distance_squared)), tol);
    EXPECT_LE(std::sqrt(double(closest_point_on_triangle(d.point_b, placed).distance_squared)), tol);
    EXPECT_NEAR(double(length(d.point_a - d.point_b)), double(d.distance), tol);
}

template <class T>
void check_pair(const std::vector<Triangle<T>>& a, const std::vector<Triangle<T>>& b, const Transform<T>& m,
                ThreadPool* pool, int* zero_count = nullptr) {
    const MeshBvh<T> ma = build_mesh_bvh<T>(a), mb = build_mesh_bvh<T>(b);
    const double want = brute_distance(a, b, m);
    const double tol = 1e-5 * std::max(diagonal(a), diagonal(b));
    const MeshDistance<T> got = mesh_distance(ma, mb, m, {}, pool);
    EXPECT_NEAR(double(got.distance), want, tol);
    check_result(got, a, b, m, tol);
    if (got.distance == T(0)) {
        if (zero_count) ++*zero_count;
        const Triangle<T>& tb = b[got.prim_b];
        EXPECT_TRUE(triangles_intersect(a[got.prim_a], Triangle<T>{m.apply_point(tb.p0), m.apply_point(tb.p1), m.apply_point(tb.p2)}));
    }
    // Without a pool the answer is the same distance, and with the pool's tasks from the start (solo_pairs 0)
    // or after a few pairs on one thread (the tasks continuing from its best distance).
    if (pool) {
        EXPECT_EQ(mesh_distance(ma, mb, m).distance, got.distance);
        for (std::size_t solo : {std::size_t(0), std::size_t(4)}) {
            MeshDistanceConfig config;
            config.solo_pairs = solo;
            EXPECT_EQ(mesh_distance(ma, mb, m, config, pool).distance, got.distance) << "solo_pairs " << solo;
        }
    }
}

template <class T>
class MeshDistanceTest : public ::testing::Test {};
using Scalars = ::testing::Types<float, double>;
TYPED_TEST_SUITE(MeshDistanceTest, Scalars);

TYPED_TEST(MeshDistanceTest, SpheresAtOffsetsMatchBruteForce) {
    using T = TypeParam;
    const auto a = as_scalar<T>(make_sphere(3, {0, 0, 0}, 1).triangles());
    const auto b = as_scalar<T>(make_sphere(3, {0, 0, 0}, 0.5f).triangles());
    std::mt19937 rng(1);
    std::normal_distribution<T> g;
    ThreadPool pool(4);
    int zeros = 0;
    for (int k = 0; k < 10; ++k) {
        const Vec3<T> axis = normalize(Vec3<T>{g(rng), g(rng), g(rng)});
        const T offset = T(0.1) + T(0.3) * T(k);  // nested, crossing, touching-ish, far apart
        const Transform<T> m = Transform<T>::rigid(axis, T(k), normalize(Vec3<T>{g(rng), g(rng), g(rng)}) * offset);
        check_pair(a, b, m, k % 2 ? &pool : nullptr, &zeros);
    }
    EXPECT_GT(zeros, 0);
}

TYPED_TEST(MeshDistanceTest, SoupsAndAffinePlacements) {
    using T = TypeParam;
    const auto a = as_scalar<T>(make_soup(600, 2, 5.0f)), b = as_scalar<T>(make_soup(500, 3, 5.0f));
    ThreadPool pool(3);
    for (T shift : {T(0), T(6), T(20)}) {
        Transform<T> m = Transform<T>::rigid(normalize(Vec3<T>{1, 2, 3}), T(0.7), {shift, T(1), T(-2)});
        m.rows[2] = m.rows[2] * T(0.5);
        check_pair(a, b, m, &pool);
    }
}

// Every n-th triangle: a shared mesh small enough for the brute force.
template <class T>
std::vector<Triangle<T>> every_nth(const std::vector<Triangle<T>>& all, std::size_t n) {
    std::vector<Triangle<T>> out;
    for (std::size_t i = 0; i < all.size(); i += n) out.push_back(all[i]);
    return out;
}

TYPED_TEST(MeshDistanceTest, SharedMeshSubsample) {
    using T = TypeParam;
    const auto bunny = load_shared("bunny");
    if (!bunny) GTEST_SKIP() << "bunny.ply not found";
    const auto sub = every_nth(as_scalar<T>(bunny->triangles()), 30);
    ThreadPool pool(4);
    for (T dx : {T(0.05), T(0.2)}) {
        const Transform<T> m = Transform<T>::rigid(normalize(Vec3<T>{0, 1, 0}), T(2), {dx, 0, 0});
        check_pair(sub, sub, m, &pool);
    }
}

TYPED_TEST(MeshDistanceTest, DegenerateCases) {
    using T = TypeParam;
    const MeshBvh<T> empty = build_mesh_bvh<T>(std::vector<Triangle<T>>{});
    const std::vector<Triangle<T>> one{{{0, 0, 0}, {1, 0, 0}, {0, 1, 0}}};
    const MeshBvh<T> m1 = build_mesh_bvh<T>(one);
    const MeshDistance<T> none = mesh_distance(empty, m1);
    EXPECT_EQ(none.distance, std::numeric_limits<T>::infinity());
    EXPECT_EQ(none.prim_a, invalid_id);
    // One triangle against itself lifted by 2: distance 2, face to face.
    Transform<T> up;
    up.translation = {0, 0, 2};
    EXPECT_EQ(mesh_distance(m1, m1, up).distance, T(2));
    EXPECT_EQ(mesh_distance(m1, m1).distance, T(0));
    // All-coincident points against a sheet: the points' distance to the sheet.
    const std::vector<Triangle<T>> points(40, Triangle<T>{{T(0.25), T(0.25), 3}, {T(0.25), T(0.25), 3}, {T(0.25), T(0.25), 3}});
    const MeshBvh<T> mp = build_mesh_bvh<T>(points);
    EXPECT_EQ(mesh_distance(mp, m1).distance, T(3));
    // Huge and tiny: a big sheet and a tiny triangle far above it.
    const std::vector<Triangle<T>> big{{{-1e4, -1e4, 0}, {1e4, -1e4, 0}, {0, 1e4, 0}}};
    const std::vector<Triangle<T>> tiny{{{0, 0, 5}, {T(1e-4), 0, 5}, {0, T(1e-4), T(5.0001)}}};
    EXPECT_NEAR(double(mesh_distance(build_mesh_bvh<T>(big), build_mesh_bvh<T>(tiny)).distance), 5.0, 1e-4);
    Transform<T> singular;
    singular.rows[1] = {0, 0, 0};
    EXPECT_THROW((void)mesh_distance(m1, m1, singular), std::invalid_argument);
}

// Far apart next to their size: the view-frame bounds (distance.hpp) do the pruning. Rigid placements at
// several rotations, and non-rigid ones (anisotropic scale, shear, mirror), all against brute force, with and
// without a pool (same distance and same pair).
TYPED_TEST(MeshDistanceTest, FarApartRotationsMatchBruteForce) {
    using T = TypeParam;
    const auto bunny = load_shared("bunny");
    if (!bunny) GTEST_SKIP() << "bunny.ply not found";
    const auto sub = every_nth(as_scalar<T>(bunny->triangles()), 25);
    const T diag = T(diagonal(sub));
    Aabb<T> box;
    for (const auto& t : sub) box.extend(t.bounds());
    const Vec3<T> c = box.center();
    const MeshBvh<T> m = build_mesh_bvh<T>(sub);
    ThreadPool pool(3);
    int k = 0;
    for (T angle : {T(0), T(0.5), T(1.3), T(2.9)})
        for (T offset : {T(0.8), T(1.2), T(3)}) {
            const Vec3<T> axis = normalize(Vec3<T>{T(0.3) * T(k % 3), T(1), T(0.2) * T(k % 2)});
            Transform<T> t = Transform<T>::rigid(axis, angle, {});
            const Vec3<T> dir = normalize(Vec3<T>{T(1), T(0.3) * T(k % 2), T(-0.2) * T(k % 3)});
            t.translation = c - t.apply_direction(c) + dir * (offset * diag);
            ++k;
            check_pair(sub, sub, t, &pool);
            const MeshDistance<T> one = mesh_distance(m, m, t), many = mesh_distance(m, m, t, {}, &pool);
            EXPECT_EQ(one.prim_a, many.prim_a);
            EXPECT_EQ(one.prim_b, many.prim_b);
            EXPECT_GT(one.distance, T(0));
        }
    // Non-rigid: the view frame is orthonormal in a's frame, so its bounds hold for any affine placement.
    for (int variant = 0; variant < 3; ++variant) {
        Transform<T> t = Transform<T>::rigid(normalize(Vec3<T>{1, 2, 3}), T(0.9), {});
        if (variant == 0) t.rows[0] = t.rows[0] * T(2.5), t.rows[2] = t.rows[2] * T(0.3);
        if (variant == 1) t.rows[1] = t.rows[1] + t.rows[0] * T(0.8);
        if (variant == 2) t.rows[2] = -t.rows[2];
        t.translation = c - t.apply_direction(c) + Vec3<T>{T(1.5) * diag, T(0.2) * diag, 0};
        check_pair(sub, sub, t, &pool);
    }
}

// Many pairs at exactly the same distance (two parallel grids): the smallest (prim_a, prim_b) among the pairs
// whose triangle_distance equals the reported one, whatever the threads.
TYPED_TEST(MeshDistanceTest, FarApartTiesPickSmallestPair) {
    using T = TypeParam;
    std::vector<Triangle<T>> grid;
    for (int y = 0; y < 12; ++y)
        for (int x = 0; x < 12; ++x) {
            const T x0 = T(x), y0 = T(y);
            grid.push_back({{x0, y0, 0}, {x0 + 1, y0, 0}, {x0, y0 + 1, 0}});
            grid.push_back({{x0 + 1, y0, 0}, {x0 + 1, y0 + 1, 0}, {x0, y0 + 1, 0}});
        }
    const MeshBvh<T> m = build_mesh_bvh<T>(grid);
    ThreadPool pool(4);
    for (T gap : {T(3), T(40)}) {
        Transform<T> t;
        t.translation = {T(0.25), T(0.5), gap};
        const MeshDistance<T> got = mesh_distance(m, m, t), threaded = mesh_distance(m, m, t, {}, &pool);
        MeshDistanceConfig tasks_first;  // the pool's tasks from the start, and after a few pairs alone
        tasks_first.solo_pairs = 0;
        MeshDistanceConfig after_few;
        after_few.solo_pairs = 4;
        const MeshDistance<T> tasks = mesh_distance(m, m, t, tasks_first, &pool), later = mesh_distance(m, m, t, after_few, &pool);
        std::uint32_t ia = invalid_id, ib = invalid_id;
        T best = std::numeric_limits<T>::infinity();
        for (std::uint32_t i = 0; i < grid.size(); ++i)
            for (std::uint32_t j = 0; j < grid.size(); ++j) {
                const Triangle<T>& tb = grid[j];
                const T d2 = triangle_distance(grid[i], Triangle<T>{t.apply_point(tb.p0), t.apply_point(tb.p1), t.apply_point(tb.p2)})
                                 .distance_squared;
                if (d2 < best) best = d2, ia = i, ib = j;  // first in (i, j) order among equals
            }
        EXPECT_EQ(got.distance, std::sqrt(best));
        EXPECT_EQ(got.prim_a, ia);
        EXPECT_EQ(got.prim_b, ib);
        EXPECT_EQ(threaded.distance, got.distance);
        EXPECT_EQ(threaded.prim_a, ia);
        EXPECT_EQ(threaded.prim_b, ib);
        for (const MeshDistance<T>* d : {&tasks, &later}) {
            EXPECT_EQ(d->distance, got.distance);
            EXPECT_EQ(d->prim_a, ia);
            EXPECT_EQ(d->prim_b, ib);
        }
    }
}

TEST(MeshDistanceThreads, ConcurrentQueriesAgree) {
    const auto a = make_sphere(4, {0, 0, 0}, 1).triangles(), b = make_sphere(3, {0, 0, 0}, 0.5f).triangles();
    const MeshBvh<float> ma = build_mesh_bvh<float>(a), mb = build_mesh_bvh<float>(b);
    Transform<float> m;
    m.translation = {1.8f, 0.2f, 0.1f};
    const MeshDistance<float> want = mesh_distance(ma, mb, m);
    ThreadPool pool(3);
    std::vector<int> ok(4, 0);
    std::vector<std::thread> threads;
    for (int t = 0; t < 4; ++t)
        threads.emplace_back([&, t] {
            const MeshDistance<float> d = mesh_distance(ma, mb, m, {}, &pool);
            ok[std::size_t(t)] = d.distance == want.distance && d.prim_a == want.prim_a && d.prim_b == want.prim_b;
        });
    for (auto& th : threads) th.join();
    EXPECT_EQ(ok, std::vector<int>(4, 1));
}

}  // namespace
