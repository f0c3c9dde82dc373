// query/ray_all.hpp: every hit along a ray against the brute-force sorted list of watertight hits, truncation
// (max_hits) with the full count, the CSR batch against the single form, and degenerate meshes.
#include <gtest/gtest.h>

#include <algorithm>
#include <cstdint>
#include <limits>
#include <random>
#include <vector>

#include "boxwood/query/ray_all.hpp"
#include "boxwood/simd/cpu.hpp"
#include "boxwood/extern_templates.hpp"
#include "convert.hpp"
#include "oracle.hpp"
#include "scenes.hpp"

namespace {

using namespace boxwood;
using namespace boxwood::test;
using V = Vec3<float>;

std::vector<Hit<float>> brute_force(const std::vector<Triangle<float>>& tris, const Ray<float>& ray) {
    std::vector<Hit<float>> hits;
    for (std::size_t i = 0; i < tris.size(); ++i)
        if (const auto h = watertight_hit(tris[i], ray)) hits.push_back({h->t, std::uint32_t(i), h->u, h->v});
    std::sort(hits.begin(), hits.end(), [](const Hit<float>& a, const Hit<float>& b) {
        return a.t < b.t || (a.t == b.t && a.prim < b.prim);
    });
    return hits;
}

std::vector<Ray<float>> rays_for(const std::vector<Triangle<float>>& tris, std::size_t n, std::uint32_t seed) {
    std::mt19937 rng(seed);
    std::uniform_real_distribution<float> u(0, 1);
    std::normal_distribution<float> g;
    Aabb<float> box;
    for (const auto& t : tris) box.extend(t.bounds());
    const V c = box.center(), e = box.extent();
    std::vector<Ray<float>> rays;
    for (std::size_t i = 0; i < n; ++i) {
        const V o = c + V{u(rng) - 0.5f, u(rng) - 0.5f, u(rng) - 0.5f} * e * 1.5f;
        V d{g(rng), g(rng), g(rng)};
        if (i % 5 == 0) d = V{0, 0, i % 2 ? 1.0f : -1.0f};  // axis-parallel
        const float tmin = i % 7 == 0 ? u(rng) * length(e) : 0.0f;
        const float tmax = i % 11 == 0 ? u(rng) * length(e) : std::numeric_limits<float>::infinity();
        rays.push_back({o, tmin, d, tmax});
    }
    return rays;
}

void expect_same(const std::vector<Hit<float>>& got, const std::vector<Hit<float>>& want, std::size_t max_hits) {
    ASSERT_EQ(got.size(), std::min(want.size(), max_hits));
    for (std::size_t i = 0; i < got.size(); ++i) {
        EXPECT_EQ(got[i].t, want[i].t);
        EXPECT_EQ(got[i].prim, want[i].prim);
        EXPECT_EQ(got[i].u, want[i].u);
        EXPECT_EQ(got[i].v, want[i].v);
    }
}

std::vector<std::vector<Triangle<float>>> meshes() {
    std::vector<std::vector<Triangle<float>>> out;
    out.push_back(make_soup(2000, 31, 20.0f));
    out.push_back(make_sphere(4, {0, 0, 0}, 3).triangles());
    {
        auto nested = make_sphere(3, {0, 0, 0}, 5).triangles();
        const auto inner = make_sphere(3, {0.5f, 0, 0}, 2).triangles();
        nested.insert(nested.end(), inner.begin(), inner.end());
        out.push_back(nested);
    }
    {
        std::vector<Triangle<float>> dup = make_soup(300, 32, 10.0f);  // every triangle twice: ties in t
        const std::size_t n = dup.size();
        for (std::size_t i = 0; i < n; ++i) dup.push_back(dup[i]);
        out.push_back(dup);
    }
    out.push_back({{{0, 0, 0}, {1, 0, 0}, {0, 1, 0}}});
    if (auto bunny = load_shared("bunny")) out.push_back(bunny->triangles());
    return out;
}

TEST(RayAll, MatchesSortedBruteForce) {
    for (const auto& tris : meshes()) {
      for (bool duplicating : {false, true}) {  // spatial splits: a triangle in several leaves is reported once
        if (duplicating && tris.size() > 10000) continue;
        const MeshBvh<float> mesh =
            build_mesh_bvh<float>(tris, duplicating ? duplicating_recipe<float>() : BuildRecipe<float>{});
        std::vector<Hit<float>> got;
        for (const Ray<float>& ray : rays_for(tris, tris.size() > 10000 ? 100 : 600, 33)) {
            const auto want = brute_force(tris, ray);
            for (std::size_t max_hits : {std::size_t(0), std::size_t(1), std::size_t(3), std::size_t(-1)}) {
                const std::size_t total = intersect_all(mesh, ray, max_hits, got);
                EXPECT_EQ(total, want.size());
                expect_same(got, want, max_hits);
            }
        }
      }
    }
}

// intersect_all runs the 8-wide all-hits kernel on float meshes: each kernel (scalar, AVX2, AVX-512 as the CPU
// allows) called directly, and the binary path (the wide form cleared), give the brute-force hits bit for bit;
// a non-finite ray gives none.
TEST(RayAll, EveryKernelAndTheBinaryPathMatchBruteForce) {
    for (const auto& tris : meshes()) {
        MeshBvh<float> mesh = build_mesh_bvh<float>(tris);
        ASSERT_FALSE(mesh.wide.empty());
        std::vector<Ray<float>> rays = rays_for(tris, tris.size() > 10000 ? 100 : 400, 35);
        rays.push_back({{std::numeric_limits<float>::quiet_NaN(), 0, 0}, 0, {1, 0, 0}});
        rays.push_back({{0, 0, 0}, 0, {std::numeric_limits<float>::infinity(), 0, 0}});
        auto order = [](const Hit<float>& a, const Hit<float>& b) { return a.t < b.t || (a.t == b.t && a.prim < b.prim); };
        for (Isa isa : {Isa::scalar, Isa::avx2, Isa::avx512}) {
            if (!cpu_supports(isa)) continue;
            const WideAllKernel<WideNode<8>> kernel = wide_all_kernel<WideNode<8>>(isa);
            for (const Ray<float>& ray : rays) {
                std::vector<Hit<float>> got;
                kernel(mesh.wide.nodes.data(), mesh.wide.blocks.data(), ray, got);
                std::sort(got.begin(), got.end(), order);
                expect_same(got, brute_force(tris, ray), std::size_t(-1));
            }
        }
        MeshBvh<float> binary = mesh;
        binary.wide = {};
        std::vector<Hit<float>> a, b;
        for (const Ray<float>& ray : rays) {
            EXPECT_EQ(intersect_all(mesh, ray, 1000, a), intersect_all(binary, ray, 1000, b));
            expect_same(a, b, std::size_t(-1));
        }
    }
}

TEST(RayAll, FromInsideAClosedSurfaceCrossingsAreOdd) {
    // From inside a closed sphere every ray (away from edges, with probability 1) leaves once.
    const MeshBvh<float> mesh = build_mesh_bvh<float>(make_sphere(4, {0, 0, 0}, 3).triangles());
    std::vector<Hit<float>> got;
    std::mt19937 rng(34);
    std::normal_distribution<float> g;
    for (int i = 0; i < 200; ++i) {
        const Ray<float> from_inside{{0.1f, 0.2f, 0.3f}, 0, {g(rng), g(rng), g(rng)}};
        EXPECT_EQ(intersect_all(mesh, from_inside, 10, got) % 2, 1u);
    }
}

TEST(RayAll, EmptyMesh) {
    const MeshBvh<float> mesh = build_mesh_bvh<float>(std::span<const Triangle<float>>{});
    std::vector<Hit<float>> got(3);
    EXPECT_EQ(intersect_all(mesh, Ray<float>{{0, 0, 0}, 0, {1, 0, 0}}, 5, got), 0u);
    EXPECT_TRUE(got.empty());
    const std::vector<Ray<float>> rays(4, Ray<float>{{0, 0, 0}, 0, {1, 0, 0}});
    const RayHits<float> r = intersect_all_batch<float>(mesh, rays, 5, nullptr);
    EXPECT_EQ(r.offsets, std::vector<std::int64_t>(5, 0));
    EXPECT_TRUE(r.t.empty());
}

TEST(RayAll, BatchIsCsrOfSingle) {
    const auto tris = make_soup(3000, 35, 15.0f);
    const MeshBvh<float> mesh = build_mesh_bvh<float>(tris);
    const auto rays = rays_for(tris, 3000, 36);
    ThreadPool pool(4);
    for (std::size_t max_hits : {std::size_t(2), std::size_t(-1)}) {
        const RayHits<float> r = intersect_all_batch<float>(mesh, rays, max_hits, &pool, {0, 37});
        ASSERT_EQ(r.offsets.size(), rays.size() + 1);
        ASSERT_EQ(r.total.size(), rays.size());
        EXPECT_EQ(r.offsets[0], 0);
        ASSERT_EQ(std::size_t(r.offsets.back()), r.t.size());
        EXPECT_TRUE(r.u.size() == r.t.size() && r.v.size() == r.t.size() && r.prim.size() == r.t.size());
        std::vector<Hit<float>> got;
        for (std::size_t i = 0; i < rays.size(); ++i) {
            const std::size_t total = intersect_all(mesh, rays[i], max_hits, got);
            EXPECT_EQ(r.total[i], total);
            ASSERT_EQ(std::size_t(r.offsets[i + 1] - r.offsets[i]), got.size());
            for (std::size_t j = 0; j < got.size(); ++j) {
                const auto at = std::size_t(r.offsets[i]) + j;
                EXPECT_EQ(r.t[at], got[j].t);
                EXPECT_EQ(r.prim[at], got[j].prim);
                EXPECT_EQ(r.u[at], got[j].u);
                EXPECT_EQ(r.v[at], got[j].v);
            }
        }
    }
}

TEST(RayAll, DoubleScalar) {
    const auto f = make_soup(500, 37, 10.0f);
    std::vector<Triangle<double>> tris;
    auto c = [](const V& v) { return Vec3<double>{v.x, v.y, v.z}; };
    for (const auto& t : f) tris.push_back({c(t.p0), c(t.p1), c(t.p2)});
    const MeshBvh<double> mesh = build_mesh_bvh<double>(tris);
    std::vector<Hit<double>> got;
    for (const Ray<float>& rf : rays_for(f, 300, 38)) {
        const Ray<double> ray{c(rf.org), rf.tmin, c(rf.dir), rf.tmax};
        std::size_t want = 0;
        for (const auto& t : tris) want += watertight_hit(t, ray).has_value();
        EXPECT_EQ(intersect_all(mesh, ray, 1000, got), want);
        EXPECT_TRUE(std::is_sorted(got.begin(), got.end(), [](auto& a, auto& b) { return a.t < b.t; }));
    }
}

}  // namespace
