// The default ray path of a MeshBvh: the 8-wide SIMD form for float meshes, kept in step with the binary
// tree through every change (refit, update, load), and the binary tree for double or when turned off.
#include <gtest/gtest.h>

#include <cstring>
#include <limits>
#include <string>
#include <random>
#include <span>
#include <vector>

#include "boxwood/io/serialize.hpp"
#include "boxwood/mesh_bvh.hpp"
#include "boxwood/update/policy.hpp"
#include "boxwood/update/refit.hpp"
#include "boxwood/extern_templates.hpp"
#include "oracle.hpp"
#include "scenes.hpp"

namespace boxwood::test {
namespace {

std::vector<Ray<float>> random_rays(std::size_t n, std::uint32_t seed, float extent) {
    std::mt19937 rng(seed);
    std::uniform_real_distribution<float> u(0, 1);
    std::vector<Ray<float>> rays(n);
    for (auto& r : rays) {
        r.org = Vec3<float>{u(rng), u(rng), u(rng)} * extent;
        r.dir = Vec3<float>{u(rng), u(rng), u(rng)} * extent - r.org;
        if (u(rng) < 0.2f) r.tmax = 0.5f;  // clipped rays too
    }
    return rays;
}

// Every ray through the MeshBvh entry points (single and batch, closest and any hit) against the oracle
// over the caller-order triangles.
void expect_rays_match(const MeshBvh<float>& mesh, std::span<const Triangle<float>> caller, std::uint32_t seed,
                       const char* what) {
    const auto rays = random_rays(sanitized_scale(1500), seed, 100.0f);
    ThreadPool pool(2);
    std::vector<Hit<float>> hits(rays.size());
    std::vector<char> occ(rays.size());
    intersect_batch<float>(mesh, rays, hits, &pool);
    occluded_batch<float>(mesh, rays, std::span<bool>(reinterpret_cast<bool*>(occ.data()), occ.size()), &pool);
    std::size_t found = 0;
    for (std::size_t i = 0; i < rays.size(); ++i) {
        const Hit<float> single = intersect(mesh, rays[i]);
        ASSERT_EQ(compare_with_oracle(caller, rays[i], single), "") << what << " ray " << i;
        ASSERT_EQ(single.t, hits[i].t) << what;
        ASSERT_EQ(single.prim, hits[i].prim) << what;
        ASSERT_EQ(occluded(mesh, rays[i]), oracle_occluded(caller, rays[i])) << what << " ray " << i;
        ASSERT_EQ(bool(occ[i]), single.found()) << what;
        found += single.found();
    }
    EXPECT_GT(found, rays.size() / 150) << what;  // the checks above ran on hits, not only misses
}

std::vector<Triangle<float>> moved(std::vector<Triangle<float>> tris, std::uint32_t seed, float amount) {
    std::mt19937 rng(seed);
    std::uniform_real_distribution<float> u(-1, 1);
    for (auto& t : tris) {
        const Vec3<float> d{u(rng) * amount, u(rng) * amount, u(rng) * amount};
        t = {t.p0 + d, t.p1 + d, t.p2 + d * 0.5f};
    }
    return tris;
}

TEST(MeshRays, FloatMeshesTraceThroughTheWideForm) {
    const auto tris = make_soup(4000, 3);
    const MeshBvh<float> mesh = build_mesh_bvh<float>(tris);
    ASSERT_FALSE(mesh.wide.empty());
    EXPECT_EQ(mesh.bytes(), mesh.bvh.bytes() + tris.size() * sizeof(Triangle<float>) + mesh.wide.bytes());
    expect_rays_match(mesh, tris, 1, "wide");
    // Counters come from the wide tree: fewer node visits than the binary traversal's.
    const Ray<float> ray{{-10, 50, 50}, 0, {1, 0, 0}};
    TraversalCounters wide_c, binary_c;
    (void)intersect(mesh, ray, &wide_c);
    (void)intersect(mesh.bvh, std::span<const Triangle<float>>(mesh.triangles), ray, &binary_c);
    EXPECT_LT(wide_c.nodes_visited, binary_c.nodes_visited);

    BuildRecipe<float> off;
    off.wide = false;
    const MeshBvh<float> binary = build_mesh_bvh<float>(tris, off);
    EXPECT_TRUE(binary.wide.empty());
    expect_rays_match(binary, tris, 1, "binary");
}

// intersect_each / occluded_each (rays read and hits written by the caller's functions) give the batch's hits
// and counters, on the wide form (float) and the binary tree (double, or float with the wide form off), and
// name the first bad ray after writing every good one.
template <class T>
bool same_hit(const Hit<T>& a, const Hit<T>& b) {  // field by field: a double Hit has padding
    return std::memcmp(&a.t, &b.t, sizeof(T)) == 0 && a.prim == b.prim && std::memcmp(&a.u, &b.u, sizeof(T)) == 0 &&
           std::memcmp(&a.v, &b.v, sizeof(T)) == 0;
}

template <class T>
void expect_each_equals_batch(const MeshBvh<T>& mesh, ThreadPool* pool, const char* what) {
    const auto fr = random_rays(3000, 21, 100.0f);
    std::vector<Ray<T>> rays(fr.size());
    for (std::size_t i = 0; i < fr.size(); ++i)
        rays[i] = {{T(fr[i].org.x), T(fr[i].org.y), T(fr[i].org.z)}, T(fr[i].tmin),
                   {T(fr[i].dir.x), T(fr[i].dir.y), T(fr[i].dir.z)}, T(fr[i].tmax)};
    const std::size_t n = rays.size();
    std::vector<Hit<T>> batch(n), each(n);
    std::vector<TraversalCounters> cb(n), ce(n);
    std::vector<char> ob(n), oe(n, 2);
    intersect_batch<T>(mesh, rays, batch, pool, {}, cb);
    occluded_batch<T>(mesh, rays, std::span<bool>(reinterpret_cast<bool*>(ob.data()), n), pool);
    auto ray_at = [&](std::size_t i) { return rays[i]; };
    intersect_each<T>(mesh, n, ray_at, [&](std::size_t i, const Ray<T>&, const Hit<T>& h) { each[i] = h; }, pool, {}, ce);
    occluded_each<T>(mesh, n, ray_at, [&](std::size_t i, const Ray<T>&, bool o) { oe[i] = char(o); }, pool);
    std::size_t found = 0;
    for (std::size_t i = 0; i < n; ++i) {
        ASSERT_TRUE(same_hit(batch[i], each[i])) << what << " ray " << i;
        ASSERT_EQ(cb[i].nodes_visited, ce[i].nodes_visited) << what << " ray " << i;
        ASSERT_EQ(cb[i].prims_tested, ce[i].prims_tested) << what << " ray " << i;
        ASSERT_EQ(ob[i], oe[i]) << what << " ray " << i;
        found += batch[i].found();
    }
    EXPECT_GT(found, 10u) << what;
    // Two bad rays: the smaller index is named; every good ray is still written, the bad ones are not.
    rays[2500].org.x = std::numeric_limits<T>::quiet_NaN();
    rays[700].dir = Vec3<T>(T(0));
    std::vector<Hit<T>> out(n);
    std::vector<char> written(n, 0);
    try {
        intersect_each<T>(mesh, n, ray_at, [&](std::size_t i, const Ray<T>&, const Hit<T>& h) {
            out[i] = h;
            written[i] = 1;
        }, pool);
        FAIL() << what << ": no error";
    } catch (const InputError& e) {
        EXPECT_EQ(e.index(), 700u) << what;
        EXPECT_NE(std::string(e.what()).find("ray 700: direction has zero length"), std::string::npos) << e.what();
    }
    for (std::size_t i = 0; i < n; ++i) {
        ASSERT_EQ(written[i], i != 700 && i != 2500) << what << " ray " << i;
        if (written[i]) {
            ASSERT_TRUE(same_hit(batch[i], out[i])) << what << " ray " << i;
        }
    }
}

TEST(MeshRays, EachEqualsBatch) {
    const auto tris = make_soup(5000, 17);
    ThreadPool pool(3);
    const MeshBvh<float> wide = build_mesh_bvh<float>(tris);
    ASSERT_FALSE(wide.wide.empty());
    BuildRecipe<float> no_wide;
    no_wide.wide = false;
    const MeshBvh<float> binary = build_mesh_bvh<float>(tris, no_wide);
    ASSERT_TRUE(binary.wide.empty());
    std::vector<Triangle<double>> dt(tris.size());
    auto d = [](const Vec3<float>& p) { return Vec3<double>{p.x, p.y, p.z}; };
    for (std::size_t i = 0; i < tris.size(); ++i) dt[i] = {d(tris[i].p0), d(tris[i].p1), d(tris[i].p2)};
    const MeshBvh<double> dmesh = build_mesh_bvh<double>(dt);
    for (ThreadPool* p : {static_cast<ThreadPool*>(nullptr), &pool}) {
        expect_each_equals_batch<float>(wide, p, "float, wide");
        expect_each_equals_batch<float>(binary, p, "float, binary");
        expect_each_equals_batch<double>(dmesh, p, "double");
    }
}

TEST(MeshRays, DoubleMeshesUseTheBinaryTree) {
    std::vector<Triangle<double>> tris;
    for (const auto& t : make_soup(500, 9))
        tris.push_back({{t.p0.x, t.p0.y, t.p0.z}, {t.p1.x, t.p1.y, t.p1.z}, {t.p2.x, t.p2.y, t.p2.z}});
    const MeshBvh<double> mesh = build_mesh_bvh<double>(tris);
    EXPECT_TRUE(mesh.wide.empty());
    const Ray<double> ray{{50, 50, -10}, 0, {0, 0, 1}};
    EXPECT_EQ(compare_with_oracle<double>(tris, ray, intersect(mesh, ray)), "");
}

TEST(MeshRays, RefitKeepsTheWideFormInStep) {
    const auto tris = make_sphere(5, {50, 50, 50}, 30).triangles();
    MeshBvh<float> mesh = build_mesh_bvh<float>(tris);
    for (int frame = 1; frame <= 3; ++frame) {
        const auto now = moved(tris, std::uint32_t(frame), 2.0f * float(frame));
        ThreadPool pool(2);
        refit<float>(mesh, now, frame == 2 ? &pool : nullptr);
        expect_rays_match(mesh, now, 10 + std::uint32_t(frame), "after refit");
        // The refit wide form answers exactly as one collapsed afresh from the refit binary tree.
        MeshBvh<float> fresh = mesh;
        refresh_wide(fresh);
        for (const Ray<float>& r : random_rays(300, 99, 100.0f)) {
            const Hit<float> a = intersect(mesh, r), b = intersect(fresh, r);
            ASSERT_EQ(a.t, b.t);
            ASSERT_EQ(a.prim, b.prim);
        }
    }
}

TEST(MeshRays, EveryUpdateActionKeepsTheWideFormInStep) {
    const auto tris = make_sphere(5, {50, 50, 50}, 30).triangles();
    MeshBvh<float> mesh = build_mesh_bvh<float>(tris);
    UpdatePolicy<float> policy(mesh);
    // Small motion: refit. A local explosion: partial rebuild (or rebuild). Everything flying apart: rebuild.
    auto local = tris;
    std::mt19937 rng(4);
    std::uniform_real_distribution<float> u(-1, 1);
    for (std::size_t i = 0; i < local.size(); ++i)
        if (local[i].p0.x > 75) {
            const Vec3<float> d{u(rng) * 20, u(rng) * 20, u(rng) * 20};
            local[i] = {local[i].p0 + d, local[i].p1 + d, local[i].p2 + d};
        }
    const std::vector<std::vector<Triangle<float>>> frames{moved(tris, 1, 0.05f), local, moved(tris, 2, 40.0f)};
    std::vector<UpdateAction> actions;
    for (const auto& now : frames) {
        actions.push_back(update<float>(mesh, now, policy).action);
        ASSERT_FALSE(mesh.wide.empty());
        expect_rays_match(mesh, now, 20 + std::uint32_t(actions.size()), "after update");
    }
    EXPECT_EQ(actions.front(), UpdateAction::refit);
    EXPECT_EQ(actions.back(), UpdateAction::full_rebuild);
}

TEST(MeshRays, LoadedMeshesRebuildTheWideForm) {
    const auto tris = make_soup(3000, 5);
    const MeshBvh<float> mesh = build_mesh_bvh<float>(tris);
    const LoadedMeshBvh<float> loaded = deserialize_mesh_bvh<float>(serialize_mesh_bvh(mesh));
    ASSERT_EQ(loaded.mesh.wide.nodes.size(), mesh.wide.nodes.size());
    expect_rays_match(loaded.mesh, tris, 7, "loaded");
}

TEST(MeshRays, SpatialSplitTreesTraceThroughTheWideForm) {
    const auto tris = make_soup(3000, 8);
    BuildRecipe<float> recipe;
    recipe.builder = BuilderKind::spatial_split;
    const MeshBvh<float> mesh = build_mesh_bvh<float>(tris, recipe);
    ASSERT_GT(mesh.triangles.size(), tris.size());  // some references were duplicated
    ASSERT_FALSE(mesh.wide.empty());
    expect_rays_match(mesh, tris, 3, "spatial split");
}

}  // namespace
}  // namespace boxwood::test
