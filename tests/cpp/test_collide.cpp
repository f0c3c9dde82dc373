// query/collide.hpp: collide and self_collide against all-pairs brute force (the same exact triangle test,
// checked on its own in test_triangle_triangle), over random rigid and affine placements, both box culls,
// with and without a pool, first-contact consistency, and concurrent use.
#include <gtest/gtest.h>

#include <algorithm>
#include <array>
#include <cmath>
#include <cstdint>
#include <random>
#include <thread>
#include <vector>

#include "boxwood/math/transform.hpp"
#include "boxwood/mesh_bvh.hpp"
#include "boxwood/query/collide.hpp"
#include "boxwood/extern_templates.hpp"
#include "convert.hpp"
#include "scenes.hpp"

namespace {

using namespace boxwood;
using namespace boxwood::test;

template <class T>
Triangle<T> place(const Transform<T>& m, const Triangle<T>& t) {
    return {m.apply_point(t.p0), m.apply_point(t.p1), m.apply_point(t.p2)};
}

template <class T>
std::vector<ContactPair> brute_collide(const std::vector<Triangle<T>>& a, const std::vector<Triangle<T>>& b,
                                       const Transform<T>& m) {
    std::vector<Triangle<T>> pb;
    std::vector<Aabb<T>> boxes_b;
    for (const auto& t : b) pb.push_back(place(m, t)), boxes_b.push_back(pb.back().bounds());
    std::vector<ContactPair> out;
    for (std::size_t i = 0; i < a.size(); ++i) {
        const Aabb<T> ba = a[i].bounds();
        for (std::size_t j = 0; j < pb.size(); ++j)
            if (detail::boxes_overlap(ba, boxes_b[j]) && triangles_intersect(a[i], pb[j]))
                out.push_back({std::uint32_t(i), std::uint32_t(j)});
    }
    return out;
}

template <class T>
Transform<T> random_rigid(std::mt19937& rng, T offset) {
    std::normal_distribution<T> g;
    std::uniform_real_distribution<T> u(T(0), T(6.2831853));
    const Vec3<T> axis = normalize(Vec3<T>{g(rng), g(rng), g(rng)});
    return Transform<T>::rigid(axis, u(rng), normalize(Vec3<T>{g(rng), g(rng), g(rng)}) * offset);
}

template <class T>
void check_pair(const std::vector<Triangle<T>>& a, const std::vector<Triangle<T>>& b, const Transform<T>& m,
                ThreadPool* pool, std::size_t* total = nullptr) {
    const MeshBvh<T> ma = build_mesh_bvh<T>(a), mb = build_mesh_bvh<T>(b);
    const auto want = brute_collide(a, b, m);
    if (total) *total += want.size();
    for (BoxCull cull : {BoxCull::oriented, BoxCull::aabb}) {
        CollideConfig config;
        config.cull = cull;
        ASSERT_EQ(collide(ma, mb, m, config, pool), want) << "cull " << int(cull);
        config.stop = CollideStop::first_contact;
        const auto first = collide(ma, mb, m, config, pool);
        ASSERT_EQ(first.size(), want.empty() ? 0u : 1u);
        // Spatial splits (a triangle referenced from several leaves) give the same pairs, once each.
        const BuildRecipe<T> sbvh = duplicating_recipe<T>();
        config.stop = CollideStop::all_pairs;
        ASSERT_EQ(collide(build_mesh_bvh<T>(a, sbvh), build_mesh_bvh<T>(b, sbvh), m, config, pool), want);
        if (!first.empty()) {
            EXPECT_TRUE(std::binary_search(want.begin(), want.end(), first[0]));
        }
    }
}

template <class T>
class Collide : public ::testing::Test {};
using Scalars = ::testing::Types<float, double>;
TYPED_TEST_SUITE(Collide, Scalars);

TYPED_TEST(Collide, SpheresUnderRandomRigidTransforms) {
    using T = TypeParam;
    const auto a = as_scalar<T>(make_sphere(4, {0, 0, 0}, 1).triangles());
    const auto b = as_scalar<T>(make_sphere(3, {0, 0, 0}, 0.7f).triangles());
    std::mt19937 rng(1);
    ThreadPool pool(4);
    std::size_t total = 0;
    for (int k = 0; k < 12; ++k) {
        const T offset = T(0.2) + T(0.15) * T(k);  // from nested (no contact) through crossing to apart
        check_pair(a, b, random_rigid<T>(rng, offset), k % 2 ? &pool : nullptr, &total);
    }
    EXPECT_GT(total, 100u);
}

TYPED_TEST(Collide, MayCollideIsFalseOnlyWhereNothingTouches) {
    // may_collide lets a caller skip a call's set-up (the Python binding does, for meshes apart): false must
    // mean no pair at all, and it must check the transform as collide does.
    using T = TypeParam;
    const auto a = as_scalar<T>(make_sphere(3, {0, 0, 0}, 1).triangles());
    const auto b = as_scalar<T>(make_sphere(3, {0, 0, 0}, 0.7f).triangles());
    const MeshBvh<T> ma = build_mesh_bvh<T>(a), mb = build_mesh_bvh<T>(b);
    std::mt19937 rng(5);
    int apart = 0, maybe = 0;
    for (int k = 0; k < 24; ++k) {
        const Transform<T> m = random_rigid<T>(rng, T(0.25) * T(k));
        if (may_collide(ma, mb, m)) {
            ++maybe;
        } else {
            ++apart;
            EXPECT_TRUE(brute_collide(a, b, m).empty()) << k;
            EXPECT_TRUE(collide(ma, mb, m).empty()) << k;
        }
    }
    EXPECT_GT(apart, 4);
    EXPECT_GT(maybe, 4);
    EXPECT_TRUE(may_collide(ma, mb));
    EXPECT_FALSE(may_collide(ma, MeshBvh<T>{}));
    Transform<T> singular = Transform<T>::identity();
    singular.rows[2] = Vec3<T>{0, 0, 0};
    EXPECT_THROW((void)may_collide(ma, mb, singular), std::invalid_argument);
}

TYPED_TEST(Collide, SoupsUnderAffineTransforms) {
    using T = TypeParam;
    const auto a = as_scalar<T>(make_soup(1500, 3, 10.0f)), b = as_scalar<T>(make_soup(1200, 4, 10.0f));
    std::mt19937 rng(2);
    ThreadPool pool(3);
    std::size_t total = 0;
    for (int k = 0; k < 4; ++k) {
        Transform<T> m = random_rigid<T>(rng, T(3));
        m.rows[0] = m.rows[0] * T(1.3);  // a non-uniform scale and a shear
        m.rows[1].x += T(0.4);
        check_pair(a, b, m, &pool, &total);
    }
    check_pair(a, b, Transform<T>::identity(), &pool, &total);
    EXPECT_GT(total, 20u);
}

TYPED_TEST(Collide, SharedMeshSubsample) {
    using T = TypeParam;
    const auto bunny = load_shared("bunny");
    if (!bunny) GTEST_SKIP() << "bunny.ply not found";
    const auto all = as_scalar<T>(bunny->triangles());
    std::vector<Triangle<T>> sub;
    for (std::size_t i = 0; i < all.size(); i += 20) sub.push_back(all[i]);
    std::mt19937 rng(3);
    ThreadPool pool(4);
    std::size_t total = 0;
    Aabb<T> bounds;
    for (const auto& t : sub) bounds.extend(t.bounds());
    const Vec3<T> c = bounds.center();
    for (T offset : {T(0.005), T(0.02), T(0.05)}) {
        // Rotated about the bunny's centre, then shifted: the copies interpenetrate.
        Transform<T> to_origin, back;
        to_origin.translation = -c;
        back.translation = c;
        check_pair(sub, sub, back * random_rigid<T>(rng, offset) * to_origin, &pool, &total);
    }
    EXPECT_GT(total, 10u);
}

TYPED_TEST(Collide, EmptyAndSingleTriangle) {
    using T = TypeParam;
    const MeshBvh<T> empty = build_mesh_bvh<T>(std::vector<Triangle<T>>{});
    const MeshBvh<T> one = build_mesh_bvh<T>(std::vector<Triangle<T>>{{{0, 0, 0}, {1, 0, 0}, {0, 1, 0}}});
    EXPECT_TRUE(collide(empty, one).empty());
    EXPECT_TRUE(collide(one, empty).empty());
    EXPECT_TRUE(self_collide(empty).empty());
    EXPECT_EQ(collide(one, one), (std::vector<ContactPair>{{0, 0}}));
    EXPECT_TRUE(self_collide(one).empty());
    Transform<T> singular;
    singular.rows[2] = {0, 0, 0};
    EXPECT_THROW((void)collide(one, one, singular), std::invalid_argument);
}

// ------------------------------------------------------------------------------------ self-collision

template <class T>
std::vector<ContactPair> brute_self(const std::vector<Triangle<T>>& tris, const IndexedMesh* faces) {
    std::vector<ContactPair> out;
    for (std::size_t i = 0; i < tris.size(); ++i)
        for (std::size_t j = i + 1; j < tris.size(); ++j) {
            bool adjacent = false;
            if (faces) {
                for (auto x : faces->faces[i])
                    for (auto y : faces->faces[j]) adjacent |= x == y;
            } else {
                for (const auto& x : {tris[i].p0, tris[i].p1, tris[i].p2})
                    for (const auto& y : {tris[j].p0, tris[j].p1, tris[j].p2}) adjacent |= x == y;
            }
            if (!adjacent && triangles_intersect(tris[i], tris[j])) out.push_back({std::uint32_t(i), std::uint32_t(j)});
        }
    return out;
}

// Two interpenetrating closed spheres in one index buffer: the only self-intersections are between them.
IndexedMesh two_spheres() {
    IndexedMesh m = make_sphere(3, {0, 0, 0}, 1.0f);
    const IndexedMesh s = make_sphere(3, {0.8f, 0.3f, 0.1f}, 0.9f);
    const auto base = std::int64_t(m.vertices.size());
    m.vertices.insert(m.vertices.end(), s.vertices.begin(), s.vertices.end());
    for (auto f : s.faces) m.faces.push_back({f[0] + base, f[1] + base, f[2] + base});
    return m;
}

TYPED_TEST(Collide, SelfCollisionMatchesBruteForce) {
    using T = TypeParam;
    const IndexedMesh spheres = two_spheres();
    const auto tris = as_scalar<T>(spheres.triangles());
    const MeshBvh<T> mesh = build_mesh_bvh<T>(tris);
    ThreadPool pool(4);
    const auto by_index = brute_self(tris, &spheres);
    const auto by_position = brute_self(tris, nullptr);
    EXPECT_GT(by_index.size(), 50u);
    const std::size_t half = spheres.faces.size() / 2;
    for (const ContactPair& p : by_index) EXPECT_TRUE(p.a < half && p.b >= half);  // one from each sphere
    for (ThreadPool* p : {static_cast<ThreadPool*>(nullptr), &pool}) {
        EXPECT_EQ(self_collide<T>(mesh, spheres.faces, {}, p), by_index);
        EXPECT_EQ(self_collide<T>(mesh, {}, {}, p), by_position);
        CollideConfig first;
        first.stop = CollideStop::first_contact;
        const auto one = self_collide<T>(mesh, spheres.faces, first, p);
        ASSERT_EQ(one.size(), 1u);
        EXPECT_TRUE(std::binary_search(by_index.begin(), by_index.end(), one[0]));
    }
    const BuildRecipe<T> sbvh = duplicating_recipe<T>();
    const MeshBvh<T> split = build_mesh_bvh<T>(tris, sbvh);
    EXPECT_EQ(self_collide<T>(split, spheres.faces, {}, &pool), by_index);
    EXPECT_EQ(self_collide<T>(split, {}, {}, &pool), by_position);
    // A soup crosses itself at random.
    const auto soup = as_scalar<T>(make_soup(2000, 5, 8.0f));
    const MeshBvh<T> ms = build_mesh_bvh<T>(soup);
    const auto want = brute_self(soup, nullptr);
    EXPECT_GT(want.size(), 10u);
    EXPECT_EQ(self_collide<T>(ms, {}, {}, &pool), want);
    const MeshBvh<T> soup_split = build_mesh_bvh<T>(soup, sbvh);
    ASSERT_GT(soup_split.bvh.prim_ids.size(), soup.size());  // some triangles are referenced twice
    EXPECT_EQ(self_collide<T>(soup_split, {}, {}, &pool), want);
    EXPECT_EQ(collide(soup_split, soup_split, Transform<T>::identity(), {}, &pool), collide(ms, ms));
    // A closed sphere alone has no self-intersection once neighbours are skipped.
    const IndexedMesh one_sphere = make_sphere(4);
    EXPECT_TRUE(self_collide<T>(build_mesh_bvh<T>(as_scalar<T>(one_sphere.triangles())), one_sphere.faces).empty());
    EXPECT_THROW((void)self_collide<T>(mesh, std::span(spheres.faces).first(3)), std::invalid_argument);
}

TEST(CollideThreads, ConcurrentQueriesAgree) {
    const auto a = make_sphere(4, {0, 0, 0}, 1).triangles(), b = make_sphere(4, {0.5f, 0, 0}, 1).triangles();
    const MeshBvh<float> ma = build_mesh_bvh<float>(a), mb = build_mesh_bvh<float>(b);
    const auto want = collide(ma, mb);
    ASSERT_GT(want.size(), 10u);
    ThreadPool pool(3);
    std::vector<int> ok(4, 0);
    std::vector<std::thread> threads;
    for (int t = 0; t < 4; ++t)
        threads.emplace_back([&, t] {
            CollideConfig config;
            config.cull = t % 2 ? BoxCull::aabb : BoxCull::oriented;
            ok[std::size_t(t)] = collide(ma, mb, Transform<float>::identity(), config, &pool) == want &&
                                 self_collide<float>(ma, {}, config, &pool).empty();
        });
    for (auto& th : threads) th.join();
    EXPECT_EQ(ok, std::vector<int>(4, 1));
}

}  // namespace
