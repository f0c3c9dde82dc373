// update/refit.hpp: refit keeps the topology and makes every box the exact union of what it holds; rays
// on a refitted mesh equal the brute-force oracle on the moved triangles.
#include <gtest/gtest.h>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdint>
#include <cstdio>
#include <cstring>
#include <limits>
#include <random>
#include <thread>
#include <vector>

#include "boxwood/mesh_bvh.hpp"
#include "boxwood/traverse/ray_single.hpp"
#include "boxwood/update/refit.hpp"
#include "boxwood/wide_mesh_bvh.hpp"
#include "boxwood/extern_templates.hpp"
#include "oracle.hpp"
#include "scenes.hpp"
#include "tree_check.hpp"

namespace {

using namespace boxwood;
using namespace boxwood::test;

template <class T>
std::vector<Triangle<T>> cast(const std::vector<Triangle<float>>& in) {
    std::vector<Triangle<T>> out(in.size());
    auto c = [](const Vec3<float>& p) { return Vec3<T>{T(p.x), T(p.y), T(p.z)}; };
    for (std::size_t i = 0; i < in.size(); ++i) out[i] = {c(in[i].p0), c(in[i].p1), c(in[i].p2)};
    return out;
}

// Every vertex displaced by a smooth wave plus noise of the given amplitude (deterministic in seed).
template <class T>
std::vector<Triangle<T>> deform(const std::vector<Triangle<T>>& tris, T amplitude, std::uint32_t seed) {
    std::mt19937 rng(seed);
    std::uniform_real_distribution<T> u(-amplitude, amplitude);
    auto move = [&](const Vec3<T>& p) {
        return Vec3<T>{p.x + amplitude * std::sin(p.y), p.y + u(rng), p.z + amplitude * std::cos(p.x)};
    };
    std::vector<Triangle<T>> out(tris.size());
    for (std::size_t i = 0; i < tris.size(); ++i) out[i] = {move(tris[i].p0), move(tris[i].p1), move(tris[i].p2)};
    return out;
}

template <class T>
Aabb<T> bounds_of(const std::vector<Triangle<T>>& tris) {
    Aabb<T> b;
    for (const auto& t : tris) b.extend(t.bounds());
    return b;
}

// The moved mesh is a valid, tight tree over the new boxes, stores the new triangles in leaf order, and
// traces like the brute force over them.
template <class T>
void expect_valid(const MeshBvh<T>& mesh, const std::vector<Triangle<T>>& tris, int rays, std::uint32_t seed) {
    const auto boxes = boxes_of(tris);
    ASSERT_EQ(check_tree<T>(mesh.bvh, boxes, {8, true}), "");
    ASSERT_EQ(mesh.triangles.size(), tris.size());
    for (std::size_t i = 0; i < tris.size(); ++i)
        ASSERT_EQ(std::memcmp(&mesh.triangles[i], &tris[mesh.bvh.prim_ids[i]], sizeof(Triangle<T>)), 0) << i;
    if (tris.empty()) return;
    std::mt19937 rng(seed);
    std::uniform_real_distribution<T> u(0, 1);
    std::normal_distribution<T> g;
    const Aabb<T> b = bounds_of(tris);
    const Vec3<T> e = b.extent();
    std::uniform_int_distribution<std::size_t> pick(0, tris.size() - 1);
    for (int k = 0; k < rays; ++k) {
        Ray<T> ray;
        if (k % 2) {
            ray.org = b.lo - e * T(0.25) + Vec3<T>{u(rng), u(rng), u(rng)} * e * T(1.5);
            ray.dir = {g(rng), g(rng), g(rng) + T(1e-3)};
        } else {  // aimed at a triangle's centroid: mostly hits
            const Triangle<T>& t = tris[pick(rng)];
            ray.org = b.hi + e * T(0.1) + Vec3<T>{u(rng), u(rng), u(rng)};
            ray.dir = t.centroid() - ray.org;
        }
        const Hit<T> got = intersect<T>(mesh.bvh, mesh.triangles, ray);
        ASSERT_EQ(compare_with_oracle<T>(tris, ray, got), "") << "ray " << k;
    }
}

template <class T>
class RefitTyped : public ::testing::Test {};
using Scalars = ::testing::Types<float, double>;
TYPED_TEST_SUITE(RefitTyped, Scalars);

TYPED_TEST(RefitTyped, UnchangedMeshIsByteIdentical) {
    using T = TypeParam;
    ThreadPool pool(4);
    for (const auto& tris : {cast<T>(make_soup(5000, 7)), cast<T>(make_sphere(5, {1, 2, 3}, 4).triangles())}) {
        for (ThreadPool* p : {static_cast<ThreadPool*>(nullptr), &pool}) {
            MeshBvh<T> mesh = build_mesh_bvh<T>(tris, {}, p);
            const MeshBvh<T> before = mesh;
            refit<T>(mesh, tris, p);
            EXPECT_TRUE(same_tree(mesh.bvh, before.bvh));
            EXPECT_EQ(std::memcmp(mesh.triangles.data(), before.triangles.data(), tris.size() * sizeof(Triangle<T>)), 0);
        }
    }
}

TYPED_TEST(RefitTyped, MovedMeshMatchesOracle) {
    using T = TypeParam;
    ThreadPool pool(3);
    const auto tris = cast<T>(make_soup(4000, 11, 30.0f));
    for (ThreadPool* p : {static_cast<ThreadPool*>(nullptr), &pool}) {
        MeshBvh<T> mesh = build_mesh_bvh<T>(tris, {}, p);
        for (int frame = 1; frame <= 4; ++frame) {
            const auto moved = deform<T>(tris, T(frame), std::uint32_t(frame));
            refit<T>(mesh, moved, p);
            expect_valid(mesh, moved, 200, std::uint32_t(frame));
        }
    }
}

TYPED_TEST(RefitTyped, ThreadCountDoesNotChangeBytes) {
    using T = TypeParam;
    const auto tris = cast<T>(make_soup(60000, 5));
    const auto moved = deform<T>(tris, T(2), 9);
    MeshBvh<T> serial = build_mesh_bvh<T>(tris);
    const MeshBvh<T> built = serial;
    refit<T>(serial, moved);
    for (std::size_t threads : {2, 4}) {
        ThreadPool pool(threads);
        MeshBvh<T> mesh = built;
        refit<T>(mesh, moved, &pool);
        EXPECT_TRUE(same_tree(mesh.bvh, serial.bvh)) << threads;
    }
}

// The fast refit sweeps the node array backwards, which is a post-order only under the builders' depth-first
// layout; any other layout must give the same boxes (it falls back to the tree walk). Here the children pairs
// are stored in reverse order, so most children come before their parents.
TYPED_TEST(RefitTyped, AnyNodeLayoutGivesTheSameBoxes) {
    using T = TypeParam;
    const auto tris = cast<T>(make_soup(20000, 3));
    const auto moved = deform<T>(tris, T(3), 4);
    ThreadPool pool(3);
    for (ThreadPool* p : {static_cast<ThreadPool*>(nullptr), &pool}) {
        MeshBvh<T> mesh = build_mesh_bvh<T>(tris, {}, p);
        const std::size_t n = mesh.bvh.nodes.size(), pairs = (n - 1) / 2;
        auto to = [pairs](std::uint32_t i) { return i == 0 ? 0u : std::uint32_t(1 + 2 * (pairs - 1 - (i - 1) / 2) + (i - 1) % 2); };
        MeshBvh<T> shuffled = mesh;
        for (std::uint32_t i = 0; i < n; ++i) {
            BinaryNode<T> node = mesh.bvh.nodes[i];
            if (!node.is_leaf()) node.index = to(node.index);
            shuffled.bvh.nodes[to(i)] = node;
        }
        refit<T>(mesh, moved, p);
        refit<T>(shuffled, moved, p);
        expect_valid(mesh, moved, 50, 5);
        for (std::uint32_t i = 0; i < n; ++i) {
            const Aabb<T> a = mesh.bvh.nodes[i].bounds(), b = shuffled.bvh.nodes[to(i)].bounds();
            ASSERT_EQ(std::memcmp(&a, &b, sizeof a), 0) << "node " << i;
        }
    }
}

// The wide form's refit too: nodes stored children first give the same boxes and blocks.
TEST(Refit, WideAnyNodeOrderGivesTheSameBoxes) {
    const auto tris = make_soup(20000, 8);
    const auto moved = deform<float>(tris, 3.0f, 6);
    ThreadPool pool(2);
    MeshBvh<float> mesh = build_mesh_bvh<float>(tris, {}, &pool);
    ASSERT_FALSE(mesh.wide.empty());
    const auto n = std::uint32_t(mesh.wide.nodes.size());
    auto to = [n](std::uint32_t i) { return i == 0 ? 0u : n - i; };
    WideMeshBvh<WideNode<8>> reversed = mesh.wide;
    for (std::uint32_t i = 0; i < n; ++i) {
        WideNode<8> node = mesh.wide.nodes[i];
        for (std::uint32_t& w : node.child)
            if (w != wide::empty_child && !wide::is_leaf(w)) w = to(w);
        reversed.nodes[to(i)] = node;
    }
    for (ThreadPool* p : {static_cast<ThreadPool*>(nullptr), &pool}) {
        refit<float>(mesh, moved, p);
        refit_wide(reversed, moved, p);
        ASSERT_EQ(std::memcmp(mesh.wide.blocks.data(), reversed.blocks.data(), mesh.wide.blocks.size() * sizeof(TriangleBlock)), 0);
        for (std::uint32_t i = 0; i < n; ++i)
            ASSERT_EQ(std::memcmp(mesh.wide.nodes[i].bounds, reversed.nodes[to(i)].bounds, sizeof mesh.wide.nodes[i].bounds), 0)
                << "node " << i;
        // And the refitted wide form traces like the brute force on the moved triangles.
        std::mt19937 rng(2);
        std::uniform_real_distribution<float> u(-60.0f, 60.0f);
        for (int k = 0; k < 100; ++k) {
            const Ray<float> ray{{u(rng), u(rng), 200.0f}, 0.0f, {u(rng) * 0.01f, u(rng) * 0.01f, -1.0f}};
            ASSERT_EQ(compare_with_oracle<float>(moved, ray, intersect(reversed, ray)), "") << "ray " << k;
        }
    }
}

// A mesh refit fills the wide blocks from the leaf-order triangles through MeshBvh::wide_slots, a hint each lane
// checks: hints gone wrong (shuffled, out of range) give the same bytes, read by id instead.
TEST(Refit, WideSlotHintsOutOfDateGiveTheSameBlocks) {
    const auto tris = make_soup(20000, 9);
    const auto moved = deform<float>(tris, 3.0f, 7);
    ThreadPool pool(2);
    MeshBvh<float> mesh = build_mesh_bvh<float>(tris, {}, &pool);
    ASSERT_TRUE(mesh.wide_slots.empty());
    refit<float>(mesh, moved, &pool);
    ASSERT_EQ(mesh.wide_slots.size(), mesh.wide.blocks.size());
    const WideMeshBvh<WideNode<8>> expected = mesh.wide;
    std::mt19937 rng(5);
    for (int variant = 0; variant < 3; ++variant) {
        refit<float>(mesh, tris, &pool);
        if (variant == 0) std::shuffle(mesh.wide_slots.begin(), mesh.wide_slots.end(), rng);
        if (variant == 1) std::fill(mesh.wide_slots.begin(), mesh.wide_slots.end(), std::uint32_t(tris.size() - 2));
        if (variant == 2) std::fill(mesh.wide_slots.begin(), mesh.wide_slots.end(), 0xfffffff0u);
        refit<float>(mesh, moved, variant == 1 ? nullptr : &pool);
        ASSERT_EQ(std::memcmp(mesh.wide.blocks.data(), expected.blocks.data(), expected.blocks.size() * sizeof(TriangleBlock)), 0)
            << "variant " << variant;
        ASSERT_EQ(std::memcmp(mesh.wide.nodes.data(), expected.nodes.data(), expected.nodes.size() * sizeof(WideNode<8>)), 0)
            << "variant " << variant;
    }
    refresh_wide(mesh, &pool);
    EXPECT_TRUE(mesh.wide_slots.empty());
}

// The exact box of everything under a compressed tree's word (its leaves' triangles, padding aside).
Aabb<float> subtree_box(const WideMeshBvh<CompressedWideNode>& bvh, std::uint32_t word) {
    Aabb<float> box;
    if (wide::is_leaf(word)) {
        for (std::uint32_t k = wide::leaf_first(word), end = k + wide::leaf_count(word); k < end; ++k)
            for (std::size_t l = 0; l < TriangleBlock::lanes; ++l)
                if (bvh.blocks[k].prim[l] != invalid_id) box.extend(bvh.blocks[k].triangle(l).bounds());
        return box;
    }
    for (const std::uint32_t w : bvh.nodes[word].child)
        if (w != wide::empty_child) box.extend(subtree_box(bvh, w));
    return box;
}

// The compressed form refits by re-quantizing: bit for bit the compression of the refitted uncompressed tree,
// every decoded child box holding what lies under it, rays as the brute force on the moved triangles; too
// few triangles throws and changes nothing.
TEST(Refit, CompressedNodesAreQuantizedAgainFromTheMovedBoxes) {
    const auto tris = make_soup(20000, 10);
    ThreadPool pool(2);
    const MeshBvh<float> mesh = build_mesh_bvh<float>(tris, {}, &pool);
    WideMeshBvh<CompressedWideNode> compressed = build_wide_mesh_bvh<CompressedWideNode>(mesh, {}, &pool);
    WideMeshBvh<WideNode<8>> exact = build_wide_mesh_bvh<WideNode<8>>(mesh, {}, &pool);
    ASSERT_GT(compressed.nodes.size(), 100u);
    std::uint32_t seed = 11;
    for (ThreadPool* p : {static_cast<ThreadPool*>(nullptr), &pool}) {
        for (const float amplitude : {3.0f, 40.0f}) {  // a wave, then a scramble far beyond the old boxes
            const auto moved = deform<float>(tris, amplitude, seed++);
            refit_wide(compressed, moved, p);
            refit_wide(exact, moved, p);
            ASSERT_EQ(std::memcmp(compressed.blocks.data(), exact.blocks.data(), exact.blocks.size() * sizeof(TriangleBlock)), 0);
            for (std::size_t i = 0; i < exact.nodes.size(); ++i) {
                const CompressedWideNode want = CompressedWideNode::encode(exact.nodes[i]);
                ASSERT_EQ(std::memcmp(&compressed.nodes[i], &want, sizeof want), 0) << "node " << i;
                for (std::size_t l = 0; l < 8; ++l) {
                    const std::uint32_t w = compressed.nodes[i].child[l];
                    if (w == wide::empty_child) continue;
                    const Aabb<float> decoded = compressed.nodes[i].box(l), inside = subtree_box(compressed, w);
                    for (std::size_t a = 0; a < 3; ++a)
                        ASSERT_TRUE(decoded.lo[a] <= inside.lo[a] && inside.hi[a] <= decoded.hi[a])
                            << "node " << i << " lane " << l << " axis " << a;
                }
            }
            std::mt19937 rng(seed);
            std::uniform_real_distribution<float> u(-60.0f, 60.0f);
            for (int k = 0; k < 200; ++k) {
                const Ray<float> ray{{u(rng), u(rng), 300.0f}, 0.0f, {u(rng) * 0.01f, u(rng) * 0.01f, -1.0f}};
                ASSERT_EQ(compare_with_oracle<float>(moved, ray, intersect(compressed, ray)), "") << "ray " << k;
            }
        }
    }
    const WideMeshBvh<CompressedWideNode> before = compressed;
    EXPECT_THROW(refit_wide(compressed, std::span<const Triangle<float>>(tris).first(tris.size() - 1), &pool),
                 std::invalid_argument);
    EXPECT_EQ(std::memcmp(compressed.nodes.data(), before.nodes.data(), before.nodes.size() * sizeof(CompressedWideNode)), 0);
    ASSERT_EQ(compressed.blocks.size(), before.blocks.size());
    EXPECT_EQ(std::memcmp(compressed.blocks.data(), before.blocks.data(), before.blocks.size() * sizeof(TriangleBlock)), 0);
}

TYPED_TEST(RefitTyped, BoxesOnlyRefit) {
    using T = TypeParam;
    std::mt19937 rng(3);
    std::uniform_real_distribution<T> u(0, 100);
    std::vector<Aabb<T>> boxes(3000);
    for (auto& b : boxes) {
        const Vec3<T> c{u(rng), u(rng), u(rng)};
        b = {c, c + Vec3<T>{u(rng), u(rng), u(rng)} * T(0.05)};
    }
    BinaryBvh<T> bvh = BinnedSahBuilder<T>::build(boxes, {});
    for (auto& b : boxes) {  // every box grows and drifts
        b.lo = b.lo - Vec3<T>(u(rng) * T(0.1));
        b.hi = b.hi + Vec3<T>{u(rng), u(rng), u(rng)};
    }
    const auto prim_ids = bvh.prim_ids;
    refit<T>(bvh, boxes);
    EXPECT_EQ(check_tree<T>(bvh, boxes, {8, true}), "");
    EXPECT_EQ(bvh.prim_ids, prim_ids);
    EXPECT_THROW(refit<T>(bvh, std::span<const Aabb<T>>(boxes).first(10)), std::invalid_argument);
}

TYPED_TEST(RefitTyped, DegenerateInputs) {
    using T = TypeParam;
    using V = Vec3<T>;
    {  // empty mesh
        MeshBvh<T> mesh;
        refit<T>(mesh, std::span<const Triangle<T>>{});
        EXPECT_TRUE(mesh.bvh.empty());
    }
    std::vector<std::vector<Triangle<T>>> scenes;
    scenes.push_back({{{0, 0, 0}, {1, 0, 0}, {0, 1, 0}}});  // one triangle
    {
        std::vector<Triangle<T>> s;  // zero-area triangles (points and segments) among real ones
        for (int i = 0; i < 200; ++i) {
            const T x = T(i);
            s.push_back(i % 3 == 0 ? Triangle<T>{V{x, 0, 0}, V{x, 0, 0}, V{x, 0, 0}}
                        : i % 3 == 1 ? Triangle<T>{V{x, 0, 0}, V{x, 0, 0}, V{x, 1, 1}}
                                     : Triangle<T>{V{x, 0, 0}, V{x + 1, 0, 0}, V{x, 1, 0}});
        }
        scenes.push_back(s);
    }
    scenes.emplace_back(300, Triangle<T>{V{5, 5, 5}, V{5, 5, 5}, V{5, 5, 5}});  // all coincident
    {
        std::vector<Triangle<T>> s = cast<T>(make_soup(500, 4, 1e-3f));  // tiny next to huge
        for (int i = 0; i < 20; ++i) {
            const T k = T(1e6) * T(i + 1);
            s.push_back({V{-k, -k, 0}, V{k, -k, 0}, V{0, k, T(i)}});
        }
        scenes.push_back(s);
    }
    {
        std::vector<Triangle<T>> s;  // a coplanar sheet
        for (int j = 0; j < 20; ++j)
            for (int i = 0; i < 20; ++i)
                s.push_back({V{T(i), T(j), 0}, V{T(i + 1), T(j), 0}, V{T(i), T(j + 1), 0}});
        scenes.push_back(s);
    }
    std::uint32_t seed = 1;
    for (const auto& tris : scenes) {
        MeshBvh<T> mesh = build_mesh_bvh<T>(tris);
        const auto moved = deform<T>(tris, T(0.5), seed);
        refit<T>(mesh, moved);
        expect_valid(mesh, moved, 100, seed++);
        // Collapse everything onto one point, then move back.
        std::vector<Triangle<T>> point(tris.size(), Triangle<T>{V{1, 1, 1}, V{1, 1, 1}, V{1, 1, 1}});
        refit<T>(mesh, point);
        expect_valid(mesh, point, 10, seed++);
        refit<T>(mesh, tris);
        expect_valid(mesh, tris, 50, seed++);
    }
}

TEST(Refit, RejectsBadTriangles) {
    const auto tris = make_soup(100, 1);
    MeshBvh<float> mesh = build_mesh_bvh<float>(tris);
    const MeshBvh<float> before = mesh;
    auto bad = tris;
    bad[37].p1.y = std::numeric_limits<float>::quiet_NaN();
    bad[60].p0.x = std::numeric_limits<float>::infinity();
    try {
        refit<float>(mesh, bad);
        FAIL() << "no throw";
    } catch (const InputError& e) {
        EXPECT_EQ(e.field(), "triangles");
        EXPECT_EQ(e.index(), 37u);
    }
    EXPECT_TRUE(same_tree(mesh.bvh, before.bvh));  // nothing changed
    EXPECT_THROW(refit<float>(mesh, std::span<const Triangle<float>>(tris).first(99)), InputError);
}

TEST(Refit, IndexedVertices) {
    const IndexedMesh sphere = make_sphere(4, {0, 0, 0}, 5);
    const auto tris = sphere.triangles();
    MeshBvh<float> mesh = build_mesh_bvh<float>(tris);
    auto verts = sphere.vertices;
    for (auto& v : verts) v = {v[0] * 1.5f, v[1] + std::sin(v[0]), v[2]};
    refit_vertices<float>(mesh, verts.size(), [&](std::size_t i) { return verts[i]; }, sphere.faces.size(),
                          [&](std::size_t i) { return sphere.faces[i]; });
    const auto moved = make_triangles<float>(verts.size(), [&](std::size_t i) { return verts[i]; }, sphere.faces.size(),
                                             [&](std::size_t i) { return sphere.faces[i]; });
    expect_valid(mesh, moved, 200, 4);
    // Collapse a face's vertices onto a segment: stored canonically, as a build would.
    const auto f = sphere.faces[10];
    verts[std::size_t(f[2])] = verts[std::size_t(f[0])];
    refit_vertices<float>(mesh, verts.size(), [&](std::size_t i) { return verts[i]; }, sphere.faces.size(),
                          [&](std::size_t i) { return sphere.faces[i]; });
    for (std::size_t i = 0; i < mesh.triangles.size(); ++i)
        if (mesh.bvh.prim_ids[i] == 10) {
            EXPECT_TRUE(mesh.triangles[i].p0 == mesh.triangles[i].p1);
        }
    // Bad input names the field and the first bad index.
    verts[7][1] = std::numeric_limits<float>::quiet_NaN();
    try {
        refit_vertices<float>(mesh, verts.size(), [&](std::size_t i) { return verts[i]; }, sphere.faces.size(),
                              [&](std::size_t i) { return sphere.faces[i]; });
        FAIL() << "no throw";
    } catch (const InputError& e) {
        EXPECT_EQ(e.field(), "vertices");
        EXPECT_EQ(e.index(), 7u);
    }
    EXPECT_THROW(refit_vertices<float>(mesh, verts.size(), [&](std::size_t i) { return verts[i]; }, 5,
                                       [&](std::size_t i) { return sphere.faces[i]; }),
                 InputError);
}

// Several threads refit their own meshes at once through one shared pool (TSan: RefitThreads.*).
TEST(RefitThreads, ConcurrentRefitsShareOnePool) {
    ThreadPool pool(4);
    const auto tris = make_soup(40000, 21);
    const MeshBvh<float> built = build_mesh_bvh<float>(tris, {}, &pool);
    std::vector<std::vector<Triangle<float>>> moved;
    std::vector<MeshBvh<float>> expect;
    for (std::uint32_t k = 0; k < 3; ++k) {
        moved.push_back(deform<float>(tris, float(k + 1), k));
        expect.push_back(built);
        refit<float>(expect.back(), moved.back());
    }
    std::vector<MeshBvh<float>> meshes(3, built);
    std::vector<std::thread> threads;
    for (std::size_t k = 0; k < 3; ++k)
        threads.emplace_back([&, k] {
            for (int rep = 0; rep < 3; ++rep) refit<float>(meshes[k], moved[k], &pool);
        });
    for (auto& t : threads) t.join();
    for (std::size_t k = 0; k < 3; ++k) EXPECT_TRUE(same_tree(meshes[k].bvh, expect[k].bvh)) << k;
}

// The dragon (871k triangles): refit after a wave, checked against the oracle, and timed against a rebuild.
TEST(RefitShared, Dragon) {
    const auto mesh_in = load_shared("dragon");
    if (!mesh_in) {
        GTEST_SKIP() << "dragon.ply not found";
    }
    const auto tris = mesh_in->triangles();
    ThreadPool pool(2);
    MeshBvh<float> mesh = build_mesh_bvh<float>(tris, {}, &pool);
    const MeshBvh<float> built = mesh;
    const Aabb<float> b = bounds_of(tris);
    const float amp = 0.02f * b.extent().x;
    std::vector<Triangle<float>> moved(tris.size());
    auto wave = [&](const Vec3<float>& p) { return Vec3<float>{p.x + amp * std::sin(p.y * 20), p.y, p.z}; };
    for (std::size_t i = 0; i < tris.size(); ++i) moved[i] = {wave(tris[i].p0), wave(tris[i].p1), wave(tris[i].p2)};
    refit<float>(mesh, tris, &pool);
    EXPECT_TRUE(same_tree(mesh.bvh, built.bvh));
    refit<float>(mesh, moved, &pool);
    expect_valid(mesh, moved, 40, 8);

#if defined(__SANITIZE_ADDRESS__) || defined(__SANITIZE_THREAD__)
    GTEST_SKIP() << "timing skipped under sanitizers";
#endif
    // Timing, A/B interleaved, median of 5: refit on 1 and 2 threads, binned SAH rebuild on 2.
    using clock = std::chrono::steady_clock;
    std::vector<double> t1, t2, tb;
    ThreadPool one(1);
    for (int rep = 0; rep < 5; ++rep) {
        auto time = [](auto&& f) {
            const auto a = clock::now();
            f();
            return std::chrono::duration<double, std::milli>(clock::now() - a).count();
        };
        t1.push_back(time([&] { refit<float>(mesh, rep % 2 ? tris : moved, &one); }));
        t2.push_back(time([&] { refit<float>(mesh, rep % 2 ? moved : tris, &pool); }));
        tb.push_back(time([&] { const auto m = build_mesh_bvh<float>(moved, {}, &pool); (void)m; }));
    }
    auto median = [](std::vector<double> v) { std::sort(v.begin(), v.end()); return v[v.size() / 2]; };
    std::printf("dragon %zu tris: refit 1 thread %.1f ms, 2 threads %.1f ms; binned SAH rebuild (2 threads) %.1f ms\n",
                tris.size(), median(t1), median(t2), median(tb));
}

}  // namespace
