// query/closest_point.hpp and query/nearest.hpp against brute force over every triangle: random scenes, the
// shared bunny, degenerate meshes, max_distance cut-offs, k beyond the triangle count, k = 1 against the
// closest point, and one tree queried from several threads.
#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <limits>
#include <random>
#include <string>
#include <thread>
#include <vector>

#include "boxwood/query/closest_point.hpp"
#include "boxwood/query/nearest.hpp"
#include "boxwood/query/point_order.hpp"
#include "boxwood/extern_templates.hpp"
#include "convert.hpp"
#include "point_oracle.hpp"
#include "scenes.hpp"

namespace {

using namespace boxwood;
using namespace boxwood::test;

struct NamedScene {
    std::string name;
    std::vector<Triangle<float>> tris;
};

// Generated scenes, including the degenerate ones the brief lists.
std::vector<NamedScene> scenes() {
    std::vector<NamedScene> out;
    out.push_back({"soup", make_soup(2000, 5, 30.0f)});
    out.push_back({"sphere", make_sphere(4, {1, 2, 3}, 5).triangles()});
    out.push_back({"one", {{{0, 0, 0}, {1, 0, 0}, {0, 1, 0}}}});
    {
        std::vector<Triangle<float>> zero = make_soup(300, 6, 10.0f);
        for (std::size_t i = 0; i < zero.size(); i += 3) zero[i].p2 = zero[i].p0 + (zero[i].p1 - zero[i].p0) * 0.5f;
        for (std::size_t i = 1; i < zero.size(); i += 3) zero[i].p1 = zero[i].p2 = zero[i].p0;
        out.push_back({"zero_area", zero});
    }
    out.push_back({"coincident", std::vector<Triangle<float>>(50, Triangle<float>{{1, 1, 1}, {1, 1, 1}, {1, 1, 1}})});
    {
        // Coplanar sheets: a grid of triangles in z = 0 and a second in z = 1e-3.
        std::vector<Triangle<float>> sheet;
        for (int layer = 0; layer < 2; ++layer)
            for (int i = 0; i < 20; ++i)
                for (int j = 0; j < 20; ++j) {
                    const float x = float(i), y = float(j), z = float(layer) * 1e-3f;
                    sheet.push_back({{x, y, z}, {x + 1, y, z}, {x + 1, y + 1, z}});
                    sheet.push_back({{x, y, z}, {x + 1, y + 1, z}, {x, y + 1, z}});
                }
        out.push_back({"coplanar", sheet});
    }
    {
        // Huge and tiny together.
        std::vector<Triangle<float>> mix = make_soup(200, 7, 1e-3f);
        const auto big = make_soup(50, 8, 1e5f);
        mix.insert(mix.end(), big.begin(), big.end());
        mix.push_back({{-1e6f, -1e6f, 0}, {1e6f, -1e6f, 0}, {0, 1e6f, 0}});
        out.push_back({"huge_tiny", mix});
    }
    if (auto bunny = load_shared("bunny")) {
        // Checked on fewer points (brute force over 69k triangles).
        out.push_back({"bunny", bunny->triangles()});
    }
    return out;
}

template <class T>
class ClosestPointTest : public ::testing::Test {};
using Scalars = ::testing::Types<float, double>;
TYPED_TEST_SUITE(ClosestPointTest, Scalars);

// The tree's answer against the oracle: the same squared distance bit for bit (the leaf test is the same),
// and the reported triangle attains it with the reported point.
template <class T>
void expect_closest(std::span<const Triangle<T>> tris, const Vec3<T>& p,
                    const ClosestPoint<T>& got, const std::string& where) {
    const auto [best, id] = oracle_closest(tris, p);
    ASSERT_TRUE(got.found()) << where;
    ASSERT_LT(got.prim, tris.size()) << where;
    const PointTriangleResult<T> mine = closest_point_on_triangle(p, tris[got.prim]);
    EXPECT_EQ(mine.distance_squared, best) << where << " prim " << got.prim << " oracle prim " << id;
    EXPECT_EQ(got.distance, std::sqrt(best)) << where;
    EXPECT_TRUE(got.point == mine.point && got.u == mine.u && got.v == mine.v && got.feature == mine.feature) << where;
}

TYPED_TEST(ClosestPointTest, MatchesBruteForce) {
    using T = TypeParam;
    for (const NamedScene& s : scenes()) {
        const std::vector<Triangle<T>> tris = as_scalar<T>(s.tris);
        const MeshBvh<T> mesh = build_mesh_bvh<T>(tris);
        const std::size_t n = s.name == "bunny" ? 100 : 1500;
        const auto points = query_points_around<T>(tris, n, 21);
        for (std::size_t i = 0; i < points.size(); ++i)
            expect_closest(std::span<const Triangle<T>>(tris), points[i], closest_point(mesh, points[i]),
                           s.name + " point " + std::to_string(i));
    }
}

TYPED_TEST(ClosestPointTest, MaxDistanceCutsOff) {
    using T = TypeParam;
    const std::vector<Triangle<T>> tris = as_scalar<T>(make_soup(1000, 9, 20.0f));
    const MeshBvh<T> mesh = build_mesh_bvh<T>(tris);
    const auto points = query_points_around<T>(tris, 800, 22);
    for (const Vec3<T>& p : points) {
        const auto [best, id] = oracle_closest(std::span<const Triangle<T>>(tris), p);
        const T d = std::sqrt(best);
        if (d > T(0)) {
            EXPECT_FALSE(closest_point(mesh, p, d * T(0.99)).found());
        }
        if (d * d == best) {
            EXPECT_TRUE(closest_point(mesh, p, d).found());  // inclusive
        }
        EXPECT_TRUE(closest_point(mesh, p, d * T(1.01) + T(1e-30)).found());
        EXPECT_EQ(closest_point(mesh, p, d * T(1.01) + T(1e-30)).distance, d);
    }
    const ClosestPoint<T> miss = closest_point(mesh, Vec3<T>{1000, 0, 0}, T(1));
    EXPECT_EQ(miss.distance, std::numeric_limits<T>::infinity());
    EXPECT_EQ(miss.prim, invalid_id);
    EXPECT_THROW((void)closest_point(mesh, Vec3<T>{}, T(-1)), std::invalid_argument);
    EXPECT_THROW((void)closest_point(mesh, Vec3<T>{}, std::numeric_limits<T>::quiet_NaN()), std::invalid_argument);
}

TYPED_TEST(ClosestPointTest, EmptyMesh) {
    using T = TypeParam;
    const MeshBvh<T> mesh = build_mesh_bvh<T>(std::span<const Triangle<T>>{});
    EXPECT_FALSE(closest_point(mesh, Vec3<T>{}).found());
    std::vector<Neighbor<T>> k(3);
    EXPECT_EQ(nearest(mesh, Vec3<T>{}, std::span<Neighbor<T>>(k)), 0u);
    for (const auto& nb : k) EXPECT_EQ(nb.prim, invalid_id);
}

TYPED_TEST(ClosestPointTest, NearestMatchesSortedBruteForce) {
    using T = TypeParam;
    for (const NamedScene& s : scenes()) {
      for (bool duplicating : {false, true}) {  // spatial splits list triangles in several leaves
        if (s.name == "bunny" || (duplicating && s.name != "soup")) continue;
        const std::vector<Triangle<T>> tris = as_scalar<T>(s.tris);
        const MeshBvh<T> mesh = build_mesh_bvh<T>(tris, duplicating ? duplicating_recipe<T>() : BuildRecipe<T>{});
        if (duplicating) {
            ASSERT_GT(mesh.triangles.size(), tris.size());
        }
        const auto points = query_points_around<T>(tris, 300, 23);
        for (const Vec3<T>& p : points) {
            const std::vector<T> d2 = all_distances_squared(std::span<const Triangle<T>>(tris), p);
            std::vector<T> sorted = d2;
            std::sort(sorted.begin(), sorted.end());
            for (std::size_t k : {std::size_t(1), std::size_t(5), std::size_t(17), tris.size() + 3}) {
                std::vector<Neighbor<T>> got(k);
                const std::size_t count = nearest(mesh, p, std::span<Neighbor<T>>(got));
                ASSERT_EQ(count, std::min(k, tris.size())) << s.name;
                for (std::size_t j = 0; j < count; ++j) {
                    EXPECT_EQ(got[j].distance, std::sqrt(sorted[j])) << s.name << " k " << k << " j " << j;
                    ASSERT_LT(got[j].prim, tris.size());
                    EXPECT_EQ(d2[got[j].prim], sorted[j]) << s.name;  // the id has that distance
                }
                std::vector<std::uint32_t> ids;
                for (std::size_t j = 0; j < count; ++j) ids.push_back(got[j].prim);
                std::sort(ids.begin(), ids.end());
                EXPECT_TRUE(std::adjacent_find(ids.begin(), ids.end()) == ids.end()) << "an id repeats";
                for (std::size_t j = count; j < k; ++j) EXPECT_EQ(got[j].prim, invalid_id);
                if (k == 1) {
                    EXPECT_EQ(got[0].distance, closest_point(mesh, p).distance);
                }
            }
        }
      }
    }
}

TYPED_TEST(ClosestPointTest, NearestMaxDistance) {
    using T = TypeParam;
    const std::vector<Triangle<T>> tris = as_scalar<T>(make_soup(500, 10, 10.0f));
    const MeshBvh<T> mesh = build_mesh_bvh<T>(tris);
    std::vector<Neighbor<T>> got(50);
    for (const Vec3<T>& p : query_points_around<T>(tris, 200, 24)) {
        const std::vector<T> d2 = all_distances_squared(std::span<const Triangle<T>>(tris), p);
        const T limit = T(1.5);
        const auto within = std::size_t(std::count_if(d2.begin(), d2.end(), [&](T d) { return d <= limit * limit; }));
        EXPECT_EQ(nearest(mesh, p, std::span<Neighbor<T>>(got), limit), std::min<std::size_t>(within, 50));
    }
}

TYPED_TEST(ClosestPointTest, BatchesAndThreadsAgree) {
    using T = TypeParam;
    const std::vector<Triangle<T>> tris = as_scalar<T>(make_soup(4000, 11, 30.0f));
    const MeshBvh<T> mesh = build_mesh_bvh<T>(tris);
    const auto points = query_points_around<T>(tris, 4000, 25);
    std::vector<ClosestPoint<T>> single(points.size());
    for (std::size_t i = 0; i < points.size(); ++i) single[i] = closest_point(mesh, points[i]);
    ThreadPool pool(4);
    std::vector<ClosestPoint<T>> batch(points.size());
    closest_point_batch<T>(mesh, points, batch, &pool, {0, 64});
    const std::size_t k = 4;
    std::vector<std::uint32_t> ids(points.size() * k);
    std::vector<T> dist(points.size() * k);
    nearest_batch<T>(mesh, points, k, ids, dist, &pool, {0, 64});
    // Plain threads querying the one tree at once (run under TSan).
    std::vector<ClosestPoint<T>> threaded(points.size());
    std::vector<std::thread> threads;
    for (std::size_t t = 0; t < 4; ++t)
        threads.emplace_back([&, t] {
            for (std::size_t i = t; i < points.size(); i += 4) threaded[i] = closest_point(mesh, points[i]);
        });
    for (auto& th : threads) th.join();
    for (std::size_t i = 0; i < points.size(); ++i) {
        EXPECT_EQ(batch[i].prim, single[i].prim);
        EXPECT_EQ(batch[i].distance, single[i].distance);
        EXPECT_EQ(threaded[i].distance, single[i].distance);
        EXPECT_EQ(dist[i * k], single[i].distance);
        std::vector<Neighbor<T>> row(k);
        nearest(mesh, points[i], std::span<Neighbor<T>>(row));
        for (std::size_t j = 0; j < k; ++j) EXPECT_EQ(dist[i * k + j], row[j].distance);
    }
    std::vector<ClosestPoint<T>> wrong(3);
    EXPECT_THROW(closest_point_batch<T>(mesh, points, wrong, &pool), std::invalid_argument);
    EXPECT_THROW(nearest_batch<T>(mesh, points, k, std::span<std::uint32_t>(ids).first(5), dist, &pool),
                 std::invalid_argument);
}

// Batches run their points in Morton order, each search bounded by the previous point's answer: on every
// generated scene (degenerate ones included), both scalars and both layouts, with and without a distance
// limit, and with non-finite points mixed in, every answer equals the single query's bit for bit (prim
// included) and the oracle's distance.
TYPED_TEST(ClosestPointTest, SortedBoundedBatchesEqualSingleQueries) {
    using T = TypeParam;
    ThreadPool pool(2);
    for (const NamedScene& s : scenes()) {
        const std::vector<Triangle<T>> tris = as_scalar<T>(s.tris);
        std::vector<MeshBvh<T>> meshes;
        meshes.push_back(build_mesh_bvh<T>(tris));
        if (!meshes[0].wide.empty()) {
            meshes.push_back(meshes[0]);
            meshes.back().wide = {};
        }
        std::vector<Vec3<T>> points = query_points_around<T>(tris, s.name == "bunny" ? 2048 : 3000, 31);
        ASSERT_GE(points.size(), detail::point_order_threshold);
        constexpr T inf = std::numeric_limits<T>::infinity();
        points[17] = {std::numeric_limits<T>::quiet_NaN(), T(0), T(0)};
        points[1000] = {inf, T(1), T(2)};
        Aabb<T> box;
        for (const auto& t : tris) box.extend(t.bounds());
        const T diagonal = length(box.extent());
        for (const MeshBvh<T>& mesh : meshes)
            for (const T limit : {inf, diagonal * T(0.05)}) {
                std::vector<ClosestPoint<T>> batch(points.size());
                closest_point_batch<T>(mesh, points, batch, &pool, {0, 128}, limit);
                const std::string where = s.name + (mesh.wide.empty() ? " binary" : " wide") + " limit " + std::to_string(limit);
                for (std::size_t i = 0; i < points.size(); ++i) {
                    const ClosestPoint<T> one = closest_point(mesh, points[i], limit);
                    ASSERT_EQ(batch[i].prim, one.prim) << where << " point " << i;
                    ASSERT_EQ(batch[i].distance, one.distance) << where << " point " << i;
                    ASSERT_TRUE(batch[i].point == one.point && batch[i].u == one.u && batch[i].v == one.v) << where;
                    if (i % 97 == 0 && detail::finite_point(points[i])) {
                        const T best = oracle_closest(std::span<const Triangle<T>>(tris), points[i]).first;
                        ASSERT_EQ(one.found(), best <= limit * limit) << where << " point " << i;
                        if (one.found()) {
                            EXPECT_EQ(one.distance, std::sqrt(best)) << where << " point " << i;
                        }
                    }
                }
            }
    }
}

// The bound a batch starts each search from never lies below the true distance, however close the point is
// to the surface (on it, within rounding of it) or far from it: checked against the oracle for points around
// every generated scene, each bounded by the closest points of all the others.
TYPED_TEST(ClosestPointTest, DistanceBoundIsNeverBelowTheDistance) {
    using T = TypeParam;
    for (const NamedScene& s : scenes()) {
        if (s.name == "bunny") continue;
        const std::vector<Triangle<T>> tris = as_scalar<T>(s.tris);
        const MeshBvh<T> mesh = build_mesh_bvh<T>(tris);
        const auto points = query_points_around<T>(tris, 120, 37);
        std::vector<Vec3<T>> on;
        for (const auto& p : points) on.push_back(closest_point(mesh, p).point);
        for (const auto& q : points) {
            const T best = oracle_closest(std::span<const Triangle<T>>(tris), q).first;
            for (const auto& c : on) ASSERT_GE(detail::distance_bound_squared(q, c), best) << s.name;
        }
    }
}

TEST(PointOrder, IsAPermutationAlongTheMortonCurve) {
    std::mt19937 rng(5);
    std::uniform_real_distribution<float> u(-3.0f, 7.0f);
    std::vector<Vec3<float>> points(5000);
    for (auto& p : points) p = {u(rng), u(rng), u(rng)};
    points[3] = {std::numeric_limits<float>::quiet_NaN(), 0.0f, 0.0f};
    points[4] = {0.0f, -std::numeric_limits<float>::infinity(), 0.0f};
    ThreadPool pool(2);
    for (ThreadPool* p : {static_cast<ThreadPool*>(nullptr), &pool}) {
        const std::vector<std::uint32_t> order = detail::morton_point_order<float>(points, p);
        ASSERT_EQ(order.size(), points.size());
        std::vector<char> seen(points.size(), 0);
        for (const std::uint32_t i : order) {
            ASSERT_LT(i, points.size());
            ASSERT_FALSE(seen[i]);
            seen[i] = 1;
        }
        // Non-finite points come first (code 0, input order), then consecutive points are near each other:
        // the mean step along the order is far below the mean distance between random points.
        EXPECT_EQ(order[0], 3u);
        EXPECT_EQ(order[1], 4u);
        double step = 0, random_step = 0;
        for (std::size_t k = 3; k < order.size(); ++k) {
            step += length(points[order[k]] - points[order[k - 1]]);
            if (k > 5) random_step += length(points[k] - points[k - 1]);
        }
        EXPECT_LT(step, 0.25 * random_step);
    }
    EXPECT_TRUE(detail::morton_point_order<float>(std::span<const Vec3<float>>(points).first(100), &pool).empty());
}

}  // namespace

// The 8-wide nearest traversal (traverse/nearest_wide.hpp) with each kernel the CPU runs, against brute force:
// the scalar kernel tests every triangle whose box is in reach, the AVX2 one skips triangles by a double
// estimate and its slack, which must never skip the answer. Far points (40 diagonals away) and tiny triangles
// far from the point are where the estimate's error is largest.
TEST(ClosestPointWide, EveryKernelMatchesBruteForce) {
    std::vector<NamedScene> all = scenes();
    {
        // Tiny triangles (1e-4) spread over a 1e3 box: points are 1e7 triangle sizes away.
        std::vector<Triangle<float>> tiny = make_soup(3000, 9, 1e3f);
        for (Triangle<float>& t : tiny) {
            t.p1 = t.p0 + (t.p1 - t.p0) * 1e-7f;
            t.p2 = t.p0 + (t.p2 - t.p0) * 1e-7f;
        }
        all.push_back({"tiny_far", tiny});
    }
    for (const NamedScene& s : all) {
        const MeshBvh<float> mesh = build_mesh_bvh<float>(s.tris);
        ASSERT_FALSE(mesh.wide.empty()) << s.name;
        const std::size_t n = s.name == "bunny" ? 100 : 1500;
        const auto points = query_points_around<float>(s.tris, n, 23);
        for (Isa isa : {Isa::scalar, Isa::avx2, Isa::avx512}) {
            if (!cpu_supports(isa)) continue;
            for (std::size_t i = 0; i < points.size(); ++i) {
                const Vec3<float>& p = points[i];
                float radius2 = std::numeric_limits<float>::infinity();
                ClosestPoint<float> got;
                PointTriangleResult<float> best{};
                traverse_nearest_wide(mesh.wide.nodes.data(), mesh.wide.blocks.data(), p, radius2,
                                      [&](const TriangleBlock& block, unsigned lane) {
                                          const auto r = closest_point_on_triangle(p, block.triangle(lane));
                                          if (r.distance_squared < radius2 || !got.found()) {
                                              radius2 = r.distance_squared;
                                              best = r;
                                              got.prim = block.prim[lane];
                                          }
                                      }, isa);
                got.distance = std::sqrt(best.distance_squared);
                got.point = best.point;
                got.u = best.u;
                got.v = best.v;
                got.feature = best.feature;
                expect_closest(std::span<const Triangle<float>>(s.tris), p, got,
                               s.name + " " + std::string(name(isa)) + " point " + std::to_string(i));
            }
        }
    }
}

#if BOXWOOD_X86
// The AVX-512 kernel's pair forms against the AVX2 block forms they widen: for two blocks (random, thin and
// tiny triangles, padding lanes) and points near and far, pair_candidates is block_candidates of the first
// block in bits 0-3 and of the second in bits 4-7, bit for bit, and pair_estimates gives each lane the block
// form's estimate within the two slacks (the kernels' may_beat margin) and a slack within 1e-12 of its own.
TEST(ClosestPointWide, PairFormsEqualTheBlockForms) {
    if (!cpu_supports(Isa::avx512)) GTEST_SKIP() << "this CPU has no AVX-512: the pair forms are never used here";
    std::mt19937 rng(31);
    std::uniform_real_distribution<float> u(-1, 1);
    auto vertex = [&](float scale) { return Vec3<float>{u(rng) * scale, u(rng) * scale, u(rng) * scale}; };
    std::size_t estimated = 0;
    for (int round = 0; round < 3000; ++round) {
        TriangleBlock blocks[2];
        for (TriangleBlock& b : blocks)
            for (std::uint32_t lane = 0; lane < 4; ++lane) {
                const int kind = int(rng() % 5);
                const Vec3<float> p0 = vertex(10);
                Triangle<float> t{p0, p0 + vertex(1), p0 + vertex(1)};
                if (kind == 1) t.p2 = t.p0 + (t.p1 - t.p0) * 0.5f + vertex(1e-6f);  // thin
                if (kind == 2) t = {p0, p0 + vertex(1e-5f), p0 + vertex(1e-5f)};     // tiny
                b.set(lane, t, kind == 3 ? invalid_id : std::uint32_t(round * 8 + int(lane)));
            }
        const float q[3] = {u(rng) * (round % 2 ? 400.0f : 12.0f), u(rng) * 12, u(rng) * 12};
        const detail::nearest_avx512::Point point(q);
        const float limit = round % 3 ? std::numeric_limits<float>::infinity() : float(rng() % 400);
        const unsigned pair = detail::nearest_avx512::pair_candidates(blocks[0], blocks[1], point, limit);
        const unsigned one = detail::nearest_avx2::block_candidates(blocks[0], point, limit),
                       two = detail::nearest_avx2::block_candidates(blocks[1], point, limit);
        ASSERT_EQ(pair, one | (two << 4)) << "round " << round;
        alignas(64) double e8[8], s8[8];
        alignas(32) double e4[8], s4[8];
        detail::nearest_avx512::pair_estimates(blocks[0], blocks[1], point, e8, s8);
        detail::nearest_avx2::block_estimates(blocks[0], point, e4, s4);
        detail::nearest_avx2::block_estimates(blocks[1], point, e4 + 4, s4 + 4);
        for (int l = 0; l < 8; ++l) {
            if (blocks[l >> 2].prim[l & 3] == invalid_id) continue;
            EXPECT_LE(std::abs(e8[l] - e4[l]), s8[l] + s4[l]) << "round " << round << " lane " << l;
            EXPECT_NEAR(s8[l], s4[l], 1e-12 * std::max(1.0, s4[l])) << "round " << round << " lane " << l;
            estimated += e4[l] > 0;
        }
    }
    EXPECT_GT(estimated, 10000u);  // most lanes get an estimate (not the 0 of an untrusted one)
}
#endif

// closest_point on a float mesh takes the wide path when the wide form is built and the binary one when it is
// not; both give the oracle's distance.
TEST(ClosestPointWide, WideAndBinaryPathsAgree) {
    const std::vector<Triangle<float>> tris = make_sphere(4, {1, 2, 3}, 5).triangles();
    const MeshBvh<float> wide = build_mesh_bvh<float>(tris);
    MeshBvh<float> binary = wide;
    binary.wide = {};
    for (const Vec3<float>& p : query_points_around<float>(tris, 2000, 29)) {
        for (float limit : {std::numeric_limits<float>::infinity(), 0.5f}) {
            const ClosestPoint<float> a = closest_point(wide, p, limit), b = closest_point(binary, p, limit);
            ASSERT_EQ(a.found(), b.found());
            EXPECT_EQ(a.distance, b.distance);
        }
    }
}
