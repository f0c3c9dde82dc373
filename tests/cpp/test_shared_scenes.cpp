// The thirteen shared meshes (../shared/scenes): each is built on a two-thread pool, the tree is checked,
// and intersect/occluded are compared with the brute-force oracle for a few hundred rays. A missing mesh
// is skipped by name, or fails under CI (load_shared throws).
#include <gtest/gtest.h>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdint>
#include <cstring>
#include <limits>
#include <map>
#include <random>
#include <string>
#include <vector>

#include "boxwood/mesh_bvh.hpp"
#include "boxwood/metrics.hpp"
#include "boxwood/traverse/batch.hpp"
#include "boxwood/traverse/ray_single.hpp"
#include "boxwood/extern_templates.hpp"
#include "oracle.hpp"
#include "scenes.hpp"
#include "tree_check.hpp"

namespace {

using namespace boxwood;
using namespace boxwood::test;
using V = Vec3<float>;
constexpr float inf = std::numeric_limits<float>::infinity();

ThreadPool& pool() {
    static ThreadPool p(2);
    return p;
}

// The oracle costs rays x triangles: about this many triangle tests per mesh (dragon: 64 rays).
constexpr std::size_t oracle_budget = 30'000'000;

class SharedScene : public ::testing::TestWithParam<const char*> {};

TEST_P(SharedScene, BuildsAValidTreeAndAgreesWithTheOracle) {
    const std::string name = GetParam();
    const auto start = std::chrono::steady_clock::now();
    const std::optional<IndexedMesh> mesh = load_shared(name);
    if (!mesh) GTEST_SKIP() << "shared mesh not found: " << (scenes_dir() / (name + ".ply")).string();
    // The manifest's counts, so that a truncated or replaced file is noticed.
    const std::map<std::string, std::size_t> manifest{
        {"smallpine", 1650},        {"spot", 5856},        {"teapot", 6320},         {"balloon", 35698},
        {"sponza_dabrovic", 66454}, {"conference", 69047}, {"bunny", 69451},         {"sibenik", 76529},
        {"armadillo", 86482},       {"lucy", 99970},       {"turbineblade", 199034}, {"sponza_crytek", 262267},
        {"dragon", 871414}};
    EXPECT_EQ(mesh->faces.size(), manifest.at(name)) << name;
    const std::vector<Triangle<float>> tris = mesh->triangles();  // also checks the file's indices and values

    const BinnedSahBuilder<float>::Config config;
    const MeshBvh<float> bvh = build_mesh_bvh<float>(tris, config, &pool());
    std::vector<Aabb<float>> boxes(tris.size());
    for (std::size_t i = 0; i < tris.size(); ++i) boxes[i] = tris[i].bounds();
    ASSERT_EQ(check_tree<float>(bvh.bvh, boxes, {config.max_leaf_size, true}), "") << name;
    for (std::size_t i = 0; i < tris.size(); ++i)
        ASSERT_EQ(std::memcmp(&bvh.triangles[i], &tris[bvh.bvh.prim_ids[i]], sizeof(Triangle<float>)), 0) << name;
    const TreeMetrics metrics = compute_metrics(bvh.bvh);
    EXPECT_TRUE(std::isfinite(metrics.sah_cost) && metrics.sah_cost >= 1.0) << name << " SAH " << metrics.sah_cost;

    // Rays: half camera-like (from a sphere around the mesh towards random points inside random
    // triangles), half random (origins in and around the box, random directions).
    Aabb<float> box;
    for (const auto& b : boxes) box.extend(b);
    const V centre = box.center();
    const float radius = length(box.extent());
    const std::size_t n_rays = std::clamp<std::size_t>(oracle_budget / tris.size(), 64, 400);
    std::mt19937 rng(std::uint32_t(std::hash<std::string>{}(name)));
    std::uniform_real_distribution<float> u(0, 1);
    std::normal_distribution<float> g;
    std::uniform_int_distribution<std::size_t> pick(0, tris.size() - 1);
    auto unit = [&] {
        for (;;) {
            const V d{g(rng), g(rng), g(rng)};
            if (dot(d, d) > 1e-6f) return normalize(d);
        }
    };
    std::vector<Ray<float>> rays;
    std::vector<char> must_hit;  // aimed at a triangle's interior at a non-grazing angle: must hit by t = 1
    while (rays.size() < n_rays / 2) {
        const Triangle<float>& t = tris[pick(rng)];
        float a = 0.05f + 0.9f * u(rng), b = 0.05f + 0.9f * u(rng);
        if (a + b > 0.95f) {
            a = 1.0f - a;
            b = 1.0f - b;
        }
        a = std::clamp(a, 0.05f, 0.9f);
        b = std::clamp(b, 0.05f, 0.95f - a);
        const V target = t.p0 + (t.p1 - t.p0) * a + (t.p2 - t.p0) * b;
        const V eye = centre + unit() * radius;
        const Ray<float> r{eye, 0, target - eye, inf};
        const MtHit mt = moller_trumbore(t, r);
        rays.push_back(r);
        must_hit.push_back(mt.cos_angle > 0.1 && barycentric_margin(mt) > 0.01);
    }
    const Aabb<float> wide{box.lo - box.extent() * 0.25f, box.hi + box.extent() * 0.25f};
    while (rays.size() < n_rays) {
        const V org{wide.lo.x + u(rng) * (wide.hi.x - wide.lo.x), wide.lo.y + u(rng) * (wide.hi.y - wide.lo.y),
                    wide.lo.z + u(rng) * (wide.hi.z - wide.lo.z)};
        rays.push_back({org, 0, unit(), inf});
        must_hit.push_back(false);
    }

    std::vector<Hit<float>> batch(rays.size());
    intersect_batch<float>(bvh.bvh, bvh.triangles, rays, batch, &pool(), {0, 16});
    int failures = 0, hits = 0;
    for (std::size_t i = 0; i < rays.size() && failures < 5; ++i) {
        const Hit<float> got = intersect<float>(bvh.bvh, bvh.triangles, rays[i]);
        const Hit<float> want = oracle_intersect<float>(tris, rays[i]);
        const std::string problem = compare_hits<float>(tris, rays[i], got, want);
        if (!problem.empty()) {
            ++failures;
            ADD_FAILURE() << name << " ray " << i << ": " << problem;
        }
        if (std::memcmp(&batch[i], &got, sizeof got) != 0) {
            ++failures;
            ADD_FAILURE() << name << " ray " << i << ": the batch result differs from the single-ray one";
        }
        const bool occ = occluded<float>(bvh.bvh, bvh.triangles, rays[i]);
        if (occ != want.found()) {  // with tmax = inf, any hit exists iff a closest hit does
            ++failures;
            ADD_FAILURE() << name << " ray " << i << ": occluded " << occ << " but oracle found " << want.found();
        }
        if (must_hit[i] && (!got.found() || got.t > 1.0f + 1e-4f)) {
            ++failures;
            ADD_FAILURE() << name << " ray " << i << " aimed inside a triangle hit nothing up to it (t " << got.t << ")";
        }
        hits += got.found();
    }
    EXPECT_GE(hits, int(rays.size()) / 2 - 1) << name << ": camera rays should hit";
    const double seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
    std::printf("[ %-15s ] %zu triangles, %zu nodes, SAH %.2f, %zu rays, %d hits, %.2f s\n", name.c_str(), tris.size(),
                bvh.bvh.nodes.size(), metrics.sah_cost, rays.size(), hits, seconds);
}

INSTANTIATE_TEST_SUITE_P(Scenes, SharedScene,
                         ::testing::Values("smallpine", "spot", "teapot", "balloon", "sponza_dabrovic", "conference",
                                           "bunny", "sibenik", "armadillo", "lucy", "turbineblade", "sponza_crytek",
                                           "dragon"),
                         [](const auto& param_info) { return std::string(param_info.param); });

}  // namespace
