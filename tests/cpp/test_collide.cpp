// query/collide.hpp: collide and self_collide against all-pairs brute force (the same exact triangle test,
// checked on its own in test_triangle_triangle), over random rigid and affine placements, both box culls,
// with and without a pool, first-contact consistency, and concurrent use.
#include <gtest/gtest.h>

#include <algorithm>
#include <array>
#include <cmath>
#include <cstdint>
#include <random>
#include <string>
#include <thread>
#include <type_traits>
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

// Every walk collide has for T: the binary walk with each cull, and for float the wide walk (query/collide_wide.hpp)
// with each kernel this CPU runs.
template <class T>
std::vector<CollideConfig> walk_variants() {
    std::vector<CollideConfig> out;
    for (BoxCull cull : {BoxCull::oriented, BoxCull::aabb}) out.push_back({.cull = cull, .wide = false});
    if constexpr (std::is_same_v<T, float>)
        for (Isa isa : {Isa::scalar, Isa::avx2})  // (AVX-512 machines run the AVX2 kernel)
            if (cpu_supports(isa)) out.push_back({.cull = BoxCull::aabb, .wide = true, .isa = isa});
    return out;
}

template <class T>
void check_pair(const std::vector<Triangle<T>>& a, const std::vector<Triangle<T>>& b, const Transform<T>& m,
                ThreadPool* pool, std::size_t* total = nullptr) {
    const MeshBvh<T> ma = build_mesh_bvh<T>(a), mb = build_mesh_bvh<T>(b);
    const auto want = brute_collide(a, b, m);
    if (total) *total += want.size();
    for (const CollideConfig& variant : walk_variants<T>()) {
        CollideConfig config = variant;
        const std::string cull = "cull " + std::to_string(int(config.cull)) + ", wide " + std::to_string(config.wide) +
                                 ", isa " + std::string(name(config.isa));
        ASSERT_EQ(collide(ma, mb, m, config, pool), want) << cull;
        config.stop = CollideStop::first_contact;
        const auto first = collide(ma, mb, m, config, pool);
        ASSERT_EQ(first.size(), want.empty() ? 0u : 1u) << cull;
        // Spatial splits (a triangle referenced from several leaves) give the same pairs, once each.
        const BuildRecipe<T> sbvh = duplicating_recipe<T>();
        config.stop = CollideStop::all_pairs;
        ASSERT_EQ(collide(build_mesh_bvh<T>(a, sbvh), build_mesh_bvh<T>(b, sbvh), m, config, pool), want) << cull;
        if (!first.empty()) {
            EXPECT_TRUE(std::binary_search(want.begin(), want.end(), first[0])) << cull;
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

TYPED_TEST(Collide, FarFromTheOrigin) {
    // b's vertices far from the origin and placed back next to a: the transform's products and translation
    // cancel (the placed boxes' widening for that is tested on its own in CollideWide.PlacedChildBoxes...).
    using T = TypeParam;
    const auto a = as_scalar<T>(make_sphere(4, {0, 0, 0}, 1).triangles());
    std::vector<Triangle<T>> b = as_scalar<T>(make_sphere(4, {0, 0, 0}, 1).triangles());
    const Vec3<T> far{T(3000), T(-2000), T(1000)};
    for (auto& t : b) t = {t.p0 + far, t.p1 + far, t.p2 + far};
    std::mt19937 rng(11);
    std::size_t total = 0;
    for (int k = 0; k < 3; ++k) {
        Transform<T> back;
        back.translation = -far;
        check_pair(a, b, random_rigid<T>(rng, T(0.3) + T(0.4) * T(k)) * back, nullptr, &total);
    }
    EXPECT_GT(total, 50u);
}

TEST(CollideWide, PlacedChildBoxesHoldEveryPlacedPoint) {
    // The wide walk's cull carries b's child boxes into a's frame (detail::place_box and each kernel's
    // placed_children): every point of a box, placed by Transform::apply_point as the narrow phase places
    // triangles, must land inside, also where the transform's products and translation cancel (boxes far from
    // the origin brought back to it), and the mask must be the lanes whose placed box overlaps the query box.
    std::mt19937 rng(21);
    std::uniform_real_distribution<float> unit(0.0f, 1.0f);
    std::normal_distribution<float> g;
    std::vector<Isa> isas{Isa::scalar};
    if (cpu_supports(Isa::avx2)) isas.push_back(Isa::avx2);
    for (int trial = 0; trial < 400; ++trial) {
        const float reach = std::pow(10.0f, 4.0f * unit(rng));  // 1 to 1e4 from the origin
        const Vec3<float> far = normalize(Vec3<float>{g(rng), g(rng), g(rng)}) * reach;
        const Transform<float> turn = Transform<float>::rigid(normalize(Vec3<float>{g(rng), g(rng), g(rng)}), 6.28f * unit(rng), {0, 0, 0});
        Transform<float> m = turn;
        m.translation = -turn.apply_direction(far) + Vec3<float>{g(rng), g(rng), g(rng)} * 0.01f;
        const detail::WideCollideFrame frame(m);
        WideNode<8> node;
        for (std::size_t l = 0; l < 7; ++l) {  // lane 7 stays empty
            const Vec3<float> c = far + Vec3<float>{g(rng), g(rng), g(rng)} * 0.1f;
            const Vec3<float> h = Vec3<float>{unit(rng), unit(rng), unit(rng)} * std::pow(10.0f, -3.0f * unit(rng));
            node.set_box(l, {c - h, c + h});
            node.child[l] = std::uint32_t(l);
        }
        const float query[6] = {-0.05f, -0.05f, -0.05f, 0.05f, 0.05f, 0.05f};
        for (Isa isa : isas) {
            alignas(32) float out[6][8];
            const unsigned mask = isa == Isa::scalar ? detail::collide_wide_scalar::placed_children(node, detail::collide_wide_scalar::Frame(frame), query, out)
#if BOXWOOD_X86
                                                     : detail::collide_wide_avx2::placed_children(node, detail::collide_wide_avx2::Frame(frame), query, out);
#else
                                                     : 0u;
#endif
            EXPECT_EQ(mask & 0x80u, 0u) << "the empty lane";
            for (std::size_t l = 0; l < 7; ++l) {
                const float placed[6] = {out[0][l], out[1][l], out[2][l], out[3][l], out[4][l], out[5][l]};
                EXPECT_EQ((mask >> l) & 1u, unsigned(detail::boxes6_overlap(placed, query))) << trial << " lane " << l;
                const Aabb<float> b = node.box(l);
                for (int k = 0; k < 16; ++k) {
                    Vec3<float> p;
                    for (std::size_t a = 0; a < 3; ++a)
                        p[a] = k < 8 ? ((k >> a) & 1 ? b.hi[a] : b.lo[a]) : b.lo[a] + (b.hi[a] - b.lo[a]) * unit(rng);
                    const Vec3<float> q = m.apply_point(p);
                    for (std::size_t a = 0; a < 3; ++a)
                        ASSERT_TRUE(placed[a] <= q[a] && q[a] <= placed[a + 3])
                            << name(isa) << " trial " << trial << " lane " << l << " axis " << a << ": " << q[a] << " outside ["
                            << placed[a] << ", " << placed[a + 3] << "], reach " << reach;
                }
            }
        }
    }
}

TEST(CollideWide, EqualsTheBinaryWalkOnSharedMeshes) {
    // Whole shared meshes against a rotated copy (too many triangles for brute force): the wide walk's pairs,
    // every kernel, on 1 thread and on a pool, against the binary walk's, from touching to apart.
    for (const char* scene : {"bunny", "armadillo"}) {
        const auto mesh = load_shared(scene);
        if (!mesh) GTEST_SKIP() << scene << ".ply not found";
        const auto tris = mesh->triangles();
        const MeshBvh<float> m = build_mesh_bvh<float>(tris);
        ASSERT_FALSE(m.wide.empty());
        const Aabb<float> box = m.bvh.nodes[0].bounds();
        const Vec3<float> c = box.center();
        const float diagonal = length(box.hi - box.lo);
        ThreadPool pool(3);
        std::size_t total = 0;
        for (float shift : {0.0f, 0.2f, 0.45f, 0.55f}) {
            Transform<float> to_origin, back;
            to_origin.translation = -c;
            back.translation = c + Vec3<float>{shift * diagonal, 0, 0};
            const Transform<float> place = back * Transform<float>::rigid({0, 0, 1}, 0.5f, {0, 0, 0}) * to_origin;
            const auto want = collide(m, m, place, {.wide = false});
            total += want.size();
            for (const CollideConfig& config : walk_variants<float>()) {
                if (!config.wide) continue;
                for (ThreadPool* p : {static_cast<ThreadPool*>(nullptr), &pool}) {
                    ASSERT_EQ(collide(m, m, place, config, p), want) << scene << " shift " << shift << " " << name(config.isa);
                    CollideConfig first = config;
                    first.stop = CollideStop::first_contact;
                    const auto one = collide(m, m, place, first, p);
                    ASSERT_EQ(one.size(), want.empty() ? 0u : 1u);
                    if (!one.empty()) {
                        EXPECT_TRUE(std::binary_search(want.begin(), want.end(), one[0]));
                    }
                }
            }
        }
        EXPECT_GT(total, 1000u) << scene;
    }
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

TEST(CollideWide, SelfCollisionOfADragonCropMatchesBruteForce) {
    // The dragon's scan has vertices duplicated at the same positions, so its self-collision (by index) has many
    // touching pairs of non-adjacent triangles, decided within rounding: every walk must get the brute force's
    // answer for each (the exact test compiled once, not inlined where GCC may fuse differently: inlined, this
    // test failed on both wide kernels).
    const auto dragon = load_shared("dragon");
    if (!dragon) GTEST_SKIP() << "dragon.ply not found";
    const auto all = dragon->triangles();
    const Vec3<float> c{0.035f, 0.06f, -0.0005f};
    IndexedMesh crop;  // faces only (brute_self reads them for adjacency)
    std::vector<Triangle<float>> tris;
    for (std::size_t i = 0; i < all.size(); ++i) {
        const Vec3<float> m = (all[i].p0 + all[i].p1 + all[i].p2) * (1.0f / 3.0f);
        if (std::abs(m.x - c.x) < 0.004f && std::abs(m.y - c.y) < 0.004f && std::abs(m.z - c.z) < 0.004f)
            tris.push_back(all[i]), crop.faces.push_back(dragon->faces[i]);
    }
    ASSERT_GT(tris.size(), 1000u);
    const auto want = brute_self(tris, &crop);
    EXPECT_GT(want.size(), 500u);
    const MeshBvh<float> mesh = build_mesh_bvh<float>(tris);
    ThreadPool pool(3);
    for (const CollideConfig& config : walk_variants<float>())
        for (ThreadPool* p : {static_cast<ThreadPool*>(nullptr), &pool})
            EXPECT_EQ(self_collide<float>(mesh, crop.faces, config, p), want)
                << "cull " << int(config.cull) << ", wide " << config.wide << ", isa " << name(config.isa);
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
