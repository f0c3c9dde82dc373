// traverse/: intersect, occluded and their batch forms against the brute-force oracle, on generated
// scenes and the ray families where traversal goes wrong (inside boxes, inside closed meshes, axis-parallel,
// in a face's plane, clipped intervals, exactly at a hit's t).
#include <gtest/gtest.h>

#include <cmath>
#include <cstdint>
#include <cstring>
#include <limits>
#include <memory>
#include <random>
#include <set>
#include <string>
#include <vector>

#include "boxwood/mesh_bvh.hpp"
#include "boxwood/traverse/batch.hpp"
#include "boxwood/traverse/ray_single.hpp"
#include "boxwood/extern_templates.hpp"
#include "oracle.hpp"
#include "scenes.hpp"
#include "tree_check.hpp"

namespace {

using namespace boxwood;
using namespace boxwood::test;
using Config = BinnedSahBuilder<float>::Config;
constexpr float inf = std::numeric_limits<float>::infinity();
using V = Vec3<float>;

// ------------------------------------------------------------------------------------------ scenes

struct Scene {
    std::string name;
    std::vector<Triangle<float>> tris;
    std::vector<V> inside;  // points known to lie inside a closed surface (rays from them must hit)
};

// A height field over [0, n]^2: integer x, y; random heights, with one flat quarter at z = 2 exactly.
std::vector<Triangle<float>> terrain(int n, std::uint32_t seed) {
    std::mt19937 rng(seed);
    std::uniform_real_distribution<float> h(0, 4);
    std::vector<float> z(std::size_t((n + 1) * (n + 1)));
    for (int j = 0; j <= n; ++j)
        for (int i = 0; i <= n; ++i) z[std::size_t(j * (n + 1) + i)] = (i <= n / 2 && j <= n / 2) ? 2.0f : h(rng);
    auto p = [&](int i, int j) { return V{float(i), float(j), z[std::size_t(j * (n + 1) + i)]}; };
    std::vector<Triangle<float>> tris;
    for (int j = 0; j < n; ++j)
        for (int i = 0; i < n; ++i) {
            tris.push_back({p(i, j), p(i + 1, j), p(i + 1, j + 1)});
            tris.push_back({p(i, j), p(i + 1, j + 1), p(i, j + 1)});
        }
    return tris;
}

// Parallel square layers at z = 0, 1, ..., layers - 1, each two triangles, offset so they overlap
// partially: rays find a nearer layer after visiting a farther leaf.
std::vector<Triangle<float>> layers(int count) {
    std::vector<Triangle<float>> tris;
    for (int k = 0; k < count; ++k) {
        const float z = float(k), o = float(k % 5);
        tris.push_back({{o, o, z}, {o + 10, o, z}, {o + 10, o + 10, z}});
        tris.push_back({{o, o, z}, {o + 10, o + 10, z}, {o, o + 10, z}});
    }
    return tris;
}

std::vector<Scene> scenes() {
    std::vector<Scene> out;
    out.push_back({"soup", make_soup(3000, 1, 25.0f), {}});
    out.push_back({"soup_small", make_soup(40, 2, 10.0f), {}});
    {
        Scene s{"spheres", make_sphere(4, {0, 0, 0}, 10).triangles(), {{0, 0, 0}, {1, 2, 3}, {-2, 0.5f, 0}}};
        const auto inner = make_sphere(3, {1, 1, 1}, 3).triangles();  // a closed sphere nested in another
        s.tris.insert(s.tris.end(), inner.begin(), inner.end());
        s.inside.push_back({1, 1, 1});
        out.push_back(std::move(s));
    }
    out.push_back({"terrain", terrain(40, 3), {}});
    out.push_back({"layers", layers(40), {}});
    {
        // Every triangle twice: ties between distinct prims at exactly the same t.
        std::vector<Triangle<float>> dup = make_soup(800, 4, 20.0f);
        const std::size_t n = dup.size();
        for (std::size_t i = 0; i < n; ++i) dup.push_back(dup[i]);
        out.push_back({"duplicates", dup, {}});
    }
    return out;
}

std::vector<Config> configs() {
    std::vector<Config> out(4);
    out[1].max_leaf_size = 1;
    out[2].bin_count = 2;
    out[2].max_leaf_size = 16;
    out[3].task_threshold = 16;  // exercised with a pool below
    out[3].parallel_binning_threshold = 64;
    out[3].sah.traversal_cost = 3;
    return out;
}

Aabb<float> bounds_of(const std::vector<Triangle<float>>& tris) {
    Aabb<float> b;
    for (const auto& t : tris) b.extend(t.bounds());
    return b;
}

// ---------------------------------------------------------------------------------------------- rays

V random_dir(std::mt19937& rng) {
    std::normal_distribution<float> g;
    for (;;) {
        const V d{g(rng), g(rng), g(rng)};
        if (dot(d, d) > 1e-6f) return d;
    }
}

V random_point(std::mt19937& rng, const Aabb<float>& b) {
    std::uniform_real_distribution<float> u(0, 1);
    return {b.lo.x + u(rng) * (b.hi.x - b.lo.x), b.lo.y + u(rng) * (b.hi.y - b.lo.y), b.lo.z + u(rng) * (b.hi.z - b.lo.z)};
}

// The ray families of this file, for one scene and tree.
std::vector<Ray<float>> make_rays(const Scene& s, const BinaryBvh<float>& bvh, std::uint32_t seed) {
    std::mt19937 rng(seed);
    std::uniform_real_distribution<float> u(0, 1);
    const Aabb<float> box = bounds_of(s.tris);
    const V e = box.extent();
    const Aabb<float> wide{box.lo - e * 0.5f, box.hi + e * 0.5f};
    std::vector<Ray<float>> rays;
    // Random origins around the scene, random directions.
    for (int i = 0; i < 300; ++i) rays.push_back({random_point(rng, wide), 0, random_dir(rng), inf});
    // Origins inside random node boxes (inner and leaf), so the root and children are entered from inside.
    std::uniform_int_distribution<std::size_t> node(0, bvh.nodes.size() - 1);
    for (int i = 0; i < 200; ++i) rays.push_back({random_point(rng, bvh.nodes[node(rng)].bounds()), 0, random_dir(rng), inf});
    // Inside closed surfaces.
    for (const V& p : s.inside)
        for (int i = 0; i < 50; ++i) rays.push_back({p, 0, random_dir(rng), inf});
    // Axis-parallel, with +0 and -0 in the other components, from random origins and from origins on
    // vertex coordinates (so on box planes).
    std::uniform_int_distribution<std::size_t> tri(0, s.tris.size() - 1);
    for (int i = 0; i < 150; ++i) {
        V org = random_point(rng, wide);
        if (i % 2) {
            const V v = s.tris[tri(rng)].p1;
            org[std::size_t(i % 3)] = v[std::size_t(i % 3)];
            org[std::size_t((i + 1) % 3)] = v[std::size_t((i + 1) % 3)];
        }
        V dir{i % 4 == 0 ? -0.0f : 0.0f, i % 5 == 0 ? -0.0f : 0.0f, 0.0f};
        dir[std::size_t(i % 3)] = i % 6 < 3 ? 1.0f : -1.0f;
        rays.push_back({org, 0, dir, inf});
    }
    // Rays in the plane of axis-aligned faces (z = const with dir.z = 0), and aimed at vertices and edges.
    for (int i = 0; i < 100; ++i) {
        const Triangle<float>& t = s.tris[tri(rng)];
        V org = random_point(rng, wide);
        org.z = t.p0.z;
        V dir = random_dir(rng);
        dir.z = 0;
        rays.push_back({org, 0, dir, inf});
        const V target = i % 3 == 0 ? t.p0 : (i % 3 == 1 ? (t.p0 + t.p1) * 0.5f : t.p1 + (t.p2 - t.p1) * u(rng));
        const V from = random_point(rng, wide);
        rays.push_back({from, 0, target - from, inf});
    }
    // Clipped intervals: random [tmin, tmax], negative tmin (line queries), and rays whose interval ends
    // or starts exactly at the closest hit's t (that hit must be filtered: the interval is open).
    const std::size_t base = rays.size();
    for (std::size_t i = 0; i < base && i < 400; ++i) {
        Ray<float> r = rays[i];
        const float len = length(e);
        r.tmin = u(rng) * len / length(r.dir) * 0.5f;
        r.tmax = r.tmin + u(rng) * len / length(r.dir);
        rays.push_back(r);
        r = rays[i];
        r.tmin = i % 2 ? -inf : -u(rng) * len / length(r.dir);
        rays.push_back(r);
        const Hit<float> h = oracle_intersect<float>(s.tris, rays[i]);
        if (h.found()) {
            r = rays[i];
            r.tmax = h.t;
            rays.push_back(r);
            r.tmax = std::nextafter(h.t, inf);
            rays.push_back(r);
            r = rays[i];
            r.tmin = h.t;
            rays.push_back(r);
        }
    }
    return rays;
}

struct Expected {
    Hit<float> hit;
    bool occluded;
};

std::vector<Expected> oracle_results(const Scene& s, const std::vector<Ray<float>>& rays) {
    std::vector<Expected> out;
    for (const auto& r : rays) out.push_back({oracle_intersect<float>(s.tris, r), oracle_occluded<float>(s.tris, r)});
    return out;
}

// --------------------------------------------------------------------------------- single rays

TEST(Traverse, IntersectAndOccludedAgreeWithTheOracle) {
    ThreadPool pool(2);
    for (const Scene& s : scenes()) {
        // Rays are drawn against the default tree (origins inside its node boxes) and reused for all trees.
        const MeshBvh<float> reference = build_mesh_bvh<float>(s.tris, Config{});
        const std::vector<Ray<float>> rays = make_rays(s, reference.bvh, 99);
        const std::vector<Expected> want = oracle_results(s, rays);
        int hits = 0;
        for (const Expected& w : want) hits += w.hit.found();
        EXPECT_GT(hits, int(rays.size()) / 30) << s.name << ": the ray families should hit often";
        for (const Config& config : configs()) {
            const MeshBvh<float> mesh = build_mesh_bvh<float>(s.tris, config, &pool);
            std::vector<Aabb<float>> boxes;
            for (const auto& t : s.tris) boxes.push_back(t.bounds());
            ASSERT_EQ(check_tree<float>(mesh.bvh, boxes, {config.max_leaf_size, true}), "") << s.name;
            int failures = 0;
            for (std::size_t i = 0; i < rays.size() && failures < 5; ++i) {
                const Hit<float> got = intersect<float>(mesh.bvh, mesh.triangles, rays[i]);
                const std::string problem = compare_hits<float>(s.tris, rays[i], got, want[i].hit);
                if (!problem.empty()) {
                    ++failures;
                    ADD_FAILURE() << s.name << " (max_leaf " << config.max_leaf_size << ", bins " << config.bin_count
                                  << ") ray " << i << ": " << problem;
                }
                const bool occ = occluded<float>(mesh.bvh, mesh.triangles, rays[i]);
                if (occ != want[i].occluded) {
                    ++failures;
                    ADD_FAILURE() << s.name << " ray " << i << ": occluded " << occ << ", oracle " << want[i].occluded;
                }
            }
        }
    }
}

TEST(Traverse, RaysFromInsideClosedSpheresAlwaysHit) {
    const Scene s = scenes()[2];
    ASSERT_EQ(s.name, "spheres");
    const MeshBvh<float> mesh = build_mesh_bvh<float>(s.tris, Config{});
    std::mt19937 rng(5);
    for (const V& p : s.inside)
        for (int i = 0; i < 2000; ++i) {
            const Ray<float> r{p, 0, random_dir(rng), inf};
            ASSERT_TRUE(intersect<float>(mesh.bvh, mesh.triangles, r).found()) << "escaped from (" << p.x << ", " << p.y << ", " << p.z << ")";
            ASSERT_TRUE(occluded<float>(mesh.bvh, mesh.triangles, r));
        }
}

TEST(Traverse, RaysAimedAtSphereVerticesAndEdgesNeverPassThroughTheTree) {
    // The watertight test closes the mesh only if traversal never culls the box of the triangle that
    // the test reports: aim from outside at vertices and edge midpoints, and compare with the oracle.
    const IndexedMesh m = make_sphere(5, {0.3f, -1.1f, 2.7f}, 1.9f);
    const std::vector<Triangle<float>> tris = m.triangles();
    const MeshBvh<float> mesh = build_mesh_bvh<float>(tris, Config{});
    std::mt19937 rng(6);
    std::uniform_int_distribution<std::size_t> face(0, m.faces.size() - 1);
    int failures = 0;
    for (int i = 0; i < 3000 && failures < 5; ++i) {
        const Triangle<float>& t = tris[face(rng)];
        const V target = i % 2 ? t.p0 : (t.p1 + t.p2) * 0.5f;
        // From the outer side of the surface (the sphere is convex: outward is away from the centre).
        const V out = target - V{0.3f, -1.1f, 2.7f};
        // Within 30 degrees of the outward normal: no grazing ray at a silhouette vertex, which may
        // legitimately miss.
        const V d = normalize(random_dir(rng));
        const V from = target + (normalize(out) + d * 0.5f) * 6.0f;
        const Ray<float> r{from, 0, target - from, inf};
        const Hit<float> got = intersect<float>(mesh.bvh, mesh.triangles, r);
        const std::string problem = compare_with_oracle<float>(tris, r, got);
        if (!problem.empty() || !got.found() || got.t > 1.0001f) {
            ++failures;
            ADD_FAILURE() << "ray " << i << (problem.empty() ? " missed the surface" : ": " + problem);
        }
    }
}

TEST(Traverse, HitExactlyAtTmaxOrTminIsFiltered) {
    const std::vector<Triangle<float>> tris = layers(10);
    const MeshBvh<float> mesh = build_mesh_bvh<float>(tris, Config{});
    // Straight down through the stack at z = 9, 8, ...: hits at t = 1, 2, ... exactly.
    Ray<float> r{{5.5f, 5.5f, 10}, 0, {0, 0, -1}, inf};
    Hit<float> h = intersect<float>(mesh.bvh, mesh.triangles, r);
    ASSERT_TRUE(h.found());
    EXPECT_EQ(h.t, 1.0f);
    r.tmax = 1.0f;  // open interval: the hit at t = 1 is excluded, nothing nearer
    EXPECT_FALSE(intersect<float>(mesh.bvh, mesh.triangles, r).found());
    EXPECT_FALSE(occluded<float>(mesh.bvh, mesh.triangles, r));
    r.tmax = std::nextafter(1.0f, inf);
    EXPECT_EQ(intersect<float>(mesh.bvh, mesh.triangles, r).t, 1.0f);
    r.tmax = inf;
    r.tmin = 1.0f;  // the hit at t = 1 is excluded: the next layer is at t = 2
    EXPECT_EQ(intersect<float>(mesh.bvh, mesh.triangles, r).t, 2.0f);
    r.tmin = 2.5f;
    r.tmax = 5.0f;
    EXPECT_EQ(intersect<float>(mesh.bvh, mesh.triangles, r).t, 3.0f);
    r.tmin = 3.0f;
    r.tmax = 4.0f;  // (3, 4): both layers on the interval's ends are excluded
    EXPECT_FALSE(intersect<float>(mesh.bvh, mesh.triangles, r).found());
    EXPECT_FALSE(occluded<float>(mesh.bvh, mesh.triangles, r));
}

TEST(Traverse, ClosestOfManyLayersIsFoundFromBothSides) {
    // Shrinking tmax: whichever leaf is visited first, the nearest layer must win.
    const std::vector<Triangle<float>> tris = layers(40);
    ThreadPool pool(2);
    for (const Config& config : configs()) {
        const MeshBvh<float> mesh = build_mesh_bvh<float>(tris, config, &pool);
        std::mt19937 rng(7);
        std::uniform_real_distribution<float> u(0, 1);
        for (int i = 0; i < 500; ++i) {
            const bool down = i % 2;
            const V org{6 + u(rng) * 3, 6 + u(rng) * 3, down ? 50.0f : -10.0f};  // all layers cover [4, 10]^2
            const V dir{u(rng) * 0.1f - 0.05f, u(rng) * 0.1f - 0.05f, down ? -1.0f : 1.0f};
            const Ray<float> r{org, 0, dir, inf};
            const Hit<float> h = intersect<float>(mesh.bvh, mesh.triangles, r);
            ASSERT_EQ(compare_with_oracle<float>(tris, r, h), "");
            ASSERT_TRUE(h.found());
            // Layer z = 39 from above (t ~ 11), z = 0 from below (t ~ 10).
            EXPECT_NEAR(h.t, down ? 11.0f : 10.0f, 0.01f);
        }
    }
}

TEST(Traverse, DuplicateTrianglesTieAndTheReportedOneIsHitAtThatT) {
    const std::vector<Triangle<float>> base = make_soup(500, 12, 10.0f);
    std::vector<Triangle<float>> tris = base;
    tris.insert(tris.end(), base.begin(), base.end());
    const MeshBvh<float> mesh = build_mesh_bvh<float>(tris, Config{});
    std::mt19937 rng(8);
    int hits = 0;
    for (int i = 0; i < 1000; ++i) {
        const Triangle<float>& t = base[std::size_t(i) % base.size()];
        const V target = t.centroid();
        const V from = target + random_dir(rng) * 5.0f;
        const Ray<float> r{from, 0, target - from, inf};
        const Hit<float> h = intersect<float>(mesh.bvh, mesh.triangles, r);
        ASSERT_EQ(compare_with_oracle<float>(tris, r, h), "");
        hits += h.found();
    }
    EXPECT_GT(hits, 900);
}

TEST(Traverse, DoubleSceneAgreesWithTheOracle) {
    std::vector<Triangle<double>> tris;
    for (const auto& t : make_soup(2000, 9, 25.0f))
        tris.push_back({{t.p0.x, t.p0.y, t.p0.z}, {t.p1.x, t.p1.y, t.p1.z}, {t.p2.x, t.p2.y, t.p2.z}});
    ThreadPool pool(2);
    const MeshBvh<double> mesh = build_mesh_bvh<double>(tris, BinnedSahBuilder<double>::Config{}, &pool);
    std::mt19937 rng(10);
    std::uniform_real_distribution<double> u(-5, 30);
    std::normal_distribution<double> g;
    int hits = 0;
    for (int i = 0; i < 2000; ++i) {
        Ray<double> r{{u(rng), u(rng), u(rng)}, 0.0, {g(rng), g(rng), g(rng)}, std::numeric_limits<double>::infinity()};
        if (i % 4 == 0) r.dir = {0, i % 8 == 0 ? 1.0 : -1.0, 0};
        if (i % 5 == 0) r.tmax = 30;
        const Hit<double> h = intersect<double>(mesh.bvh, mesh.triangles, r);
        ASSERT_EQ(compare_with_oracle<double>(tris, r, h), "") << "ray " << i;
        EXPECT_EQ(occluded<double>(mesh.bvh, mesh.triangles, r), oracle_occluded<double>(tris, r));
        hits += h.found();
    }
    EXPECT_GT(hits, 100);
}

// ---------------------------------------------------------------------------------- the template

TEST(Traverse, LeafCallbackSeesEveryLeafHoldingAHitAndCanStopEarly) {
    const std::vector<Triangle<float>> tris = make_soup(2000, 13);
    const MeshBvh<float> mesh = build_mesh_bvh<float>(tris, Config{});
    std::mt19937 rng(11);
    const Aabb<float> b = bounds_of(tris);
    for (int i = 0; i < 300; ++i) {
        Ray<float> r{random_point(rng, b), 0, random_dir(rng), inf};
        // Without shrinking tmax, every slot of a triangle the ray hits must be handed to the callback.
        std::set<std::uint32_t> seen_slots;
        int calls = 0;
        Ray<float> copy = r;
        traverse(mesh.bvh, copy, [&](std::uint32_t begin, std::uint32_t end) {
            ++calls;
            for (std::uint32_t k = begin; k < end; ++k) EXPECT_TRUE(seen_slots.insert(k).second) << "slot seen twice";
            return false;
        });
        for (std::uint32_t k = 0; k < tris.size(); ++k) {
            if (watertight_hit(mesh.triangles[k], r)) {
                EXPECT_TRUE(seen_slots.count(k)) << "a hit triangle's leaf was skipped";
            }
        }
        // Returning true stops at the first leaf.
        int stopped_calls = 0;
        copy = r;
        traverse(mesh.bvh, copy, [&](std::uint32_t, std::uint32_t) { ++stopped_calls; return true; });
        EXPECT_EQ(stopped_calls, calls > 0 ? 1 : 0);
    }
}

// ------------------------------------------------------------------------------------- counters

TEST(TraverseCounters, EmptyBvhVisitsNothingAndMisses) {
    const BinaryBvh<float> empty;
    const std::vector<Triangle<float>> none;
    TraversalCounters c;
    const Ray<float> r{{0, 0, 0}, 0, {1, 0, 0}, inf};
    const Hit<float> h = intersect<float>(empty, none, r, &c);
    EXPECT_FALSE(h.found());
    EXPECT_EQ(h.t, inf);
    EXPECT_EQ(h.prim, invalid_id);
    EXPECT_FALSE(occluded<float>(empty, none, r, &c));
    EXPECT_EQ(c.nodes_visited, 0u);
    EXPECT_EQ(c.prims_tested, 0u);
    // An empty mesh builds an empty tree.
    const MeshBvh<float> mesh = build_mesh_bvh<float>(none, Config{});
    EXPECT_TRUE(mesh.bvh.empty());
    EXPECT_FALSE(intersect<float>(mesh.bvh, mesh.triangles, r, &c).found());
    EXPECT_EQ(c.nodes_visited, 0u);
}

TEST(TraverseCounters, MissingTheRootVisitsNothing) {
    const std::vector<Triangle<float>> tris = make_soup(500, 14);
    const MeshBvh<float> mesh = build_mesh_bvh<float>(tris, Config{});
    TraversalCounters c;
    const Ray<float> away{{-10, -10, -10}, 0, {-1, -1, -1}, inf};
    EXPECT_FALSE(intersect<float>(mesh.bvh, mesh.triangles, away, &c).found());
    EXPECT_FALSE(occluded<float>(mesh.bvh, mesh.triangles, away, &c));
    EXPECT_EQ(c.nodes_visited, 0u);
    EXPECT_EQ(c.prims_tested, 0u);
}

TEST(TraverseCounters, CountsAreConsistentWithTheWorkDone) {
    const std::vector<Triangle<float>> tris = make_soup(3000, 15, 20.0f);
    const MeshBvh<float> mesh = build_mesh_bvh<float>(tris, Config{});
    std::mt19937 rng(12);
    const Aabb<float> b = bounds_of(tris);
    int hits = 0, misses = 0;
    for (int i = 0; i < 1000; ++i) {
        const Ray<float> r{random_point(rng, b), 0, random_dir(rng), inf};
        TraversalCounters ci, co;
        const Hit<float> h = intersect<float>(mesh.bvh, mesh.triangles, r, &ci);
        const bool occ = occluded<float>(mesh.bvh, mesh.triangles, r, &co);
        EXPECT_LE(ci.nodes_visited, mesh.bvh.nodes.size());  // each node at most once
        EXPECT_LE(ci.prims_tested, tris.size());
        if (h.found()) {
            ++hits;
            EXPECT_GE(ci.nodes_visited, 1u);
            EXPECT_GE(ci.prims_tested, 1u);
            EXPECT_GE(co.prims_tested, 1u);
            // Any-hit follows the same order as closest-hit up to its first hit, then stops.
            EXPECT_LE(co.nodes_visited, ci.nodes_visited);
        } else {
            ++misses;
            EXPECT_FALSE(occ);
            // Without a hit nothing shrinks or stops: both kernels do exactly the same work.
            EXPECT_EQ(co.nodes_visited, ci.nodes_visited);
            EXPECT_EQ(co.prims_tested, ci.prims_tested);
        }
    }
    EXPECT_GT(hits, 100);
    EXPECT_GT(misses, 10);
}

TEST(TraverseCounters, SingleTriangleRootHitCountsOneNodeAndOneTest) {
    const std::vector<Triangle<float>> tris{{{0, 0, 0}, {1, 0, 0}, {0, 1, 0}}};
    const MeshBvh<float> mesh = build_mesh_bvh<float>(tris, Config{});
    TraversalCounters c;
    const Hit<float> h = intersect<float>(mesh.bvh, mesh.triangles, {{0.25f, 0.25f, 1}, 0, {0, 0, -1}, inf}, &c);
    EXPECT_TRUE(h.found());
    EXPECT_EQ(c.nodes_visited, 1u);
    EXPECT_EQ(c.prims_tested, 1u);
}

// ------------------------------------------------------------------------------------------ batch

TEST(TraverseBatch, BatchResultsEqualSingleRayResultsForAnyThreadCount) {
    ThreadPool pool(3);
    for (const Scene& s : scenes()) {
        const MeshBvh<float> mesh = build_mesh_bvh<float>(s.tris, Config{}, &pool);
        const std::vector<Ray<float>> rays = make_rays(s, mesh.bvh, 5);
        const std::size_t n = rays.size();
        std::vector<Hit<float>> single(n), h1(n), hn(n), hnull(n);
        std::vector<TraversalCounters> c_single(n), c1(n), cn(n);
        std::unique_ptr<bool[]> o1(new bool[n]), on(new bool[n]);
        std::vector<TraversalCounters> oc_single(n), oc1(n), ocn(n);
        for (std::size_t i = 0; i < n; ++i) single[i] = intersect<float>(mesh.bvh, mesh.triangles, rays[i], &c_single[i]);
        intersect_batch<float>(mesh.bvh, mesh.triangles, rays, h1, &pool, {1, 256}, c1);
        intersect_batch<float>(mesh.bvh, mesh.triangles, rays, hn, &pool, {0, 7}, cn);
        intersect_batch<float>(mesh.bvh, mesh.triangles, rays, hnull, nullptr);
        occluded_batch<float>(mesh.bvh, mesh.triangles, rays, {o1.get(), n}, &pool, {1, 256}, oc1);
        occluded_batch<float>(mesh.bvh, mesh.triangles, rays, {on.get(), n}, &pool, {0, 5}, ocn);
        for (std::size_t i = 0; i < n; ++i) {
            ASSERT_EQ(std::memcmp(&h1[i], &single[i], sizeof(Hit<float>)), 0) << s.name << " ray " << i;
            ASSERT_EQ(std::memcmp(&hn[i], &single[i], sizeof(Hit<float>)), 0) << s.name << " ray " << i;
            ASSERT_EQ(std::memcmp(&hnull[i], &single[i], sizeof(Hit<float>)), 0) << s.name << " ray " << i;
            EXPECT_EQ(c1[i].nodes_visited, c_single[i].nodes_visited);
            EXPECT_EQ(cn[i].nodes_visited, c_single[i].nodes_visited);
            EXPECT_EQ(cn[i].prims_tested, c_single[i].prims_tested);
            const bool occ = occluded<float>(mesh.bvh, mesh.triangles, rays[i], &oc_single[i]);
            ASSERT_EQ(o1[i], occ) << s.name << " ray " << i;
            ASSERT_EQ(on[i], occ) << s.name << " ray " << i;
            EXPECT_EQ(ocn[i].nodes_visited, oc_single[i].nodes_visited);
            EXPECT_EQ(ocn[i].prims_tested, oc_single[i].prims_tested);
        }
    }
}

TEST(TraverseBatch, MismatchedOutputSizesThrow) {
    const std::vector<Triangle<float>> tris = make_soup(10, 1);
    const MeshBvh<float> mesh = build_mesh_bvh<float>(tris, Config{});
    const std::vector<Ray<float>> rays(4, Ray<float>{{0, 0, 0}, 0, {1, 0, 0}, inf});
    std::vector<Hit<float>> three(3), four(4);
    std::vector<TraversalCounters> counters(2);
    bool flags[4];
    EXPECT_THROW(intersect_batch<float>(mesh.bvh, mesh.triangles, rays, three, nullptr), std::invalid_argument);
    EXPECT_THROW(intersect_batch<float>(mesh.bvh, mesh.triangles, rays, four, nullptr, {}, counters), std::invalid_argument);
    EXPECT_THROW(occluded_batch<float>(mesh.bvh, mesh.triangles, rays, {flags, 3}, nullptr), std::invalid_argument);
    EXPECT_THROW(occluded_batch<float>(mesh.bvh, mesh.triangles, rays, {flags, 4}, nullptr, {}, counters),
                 std::invalid_argument);
    EXPECT_NO_THROW(intersect_batch<float>(mesh.bvh, mesh.triangles, rays, four, nullptr));
}

TEST(TraverseBatch, EmptyBatchIsANoOp) {
    const std::vector<Triangle<float>> tris = make_soup(10, 1);
    const MeshBvh<float> mesh = build_mesh_bvh<float>(tris, Config{});
    ThreadPool pool(2);
    std::vector<Hit<float>> none;
    EXPECT_NO_THROW(intersect_batch<float>(mesh.bvh, mesh.triangles, {}, none, &pool));
    EXPECT_NO_THROW(occluded_batch<float>(mesh.bvh, mesh.triangles, {}, {}, &pool));
}

}  // namespace
