// update/policy.hpp: the policy refits small motion, rebuilds the subtrees of a local deformation and
// rebuilds everything after an explosion; whatever it does, the tree stays valid and rays equal the oracle.
#include <gtest/gtest.h>

#include <limits>

#include <cmath>
#include <cstdint>
#include <cstring>
#include <random>
#include <vector>

#include "boxwood/metrics.hpp"
#include "boxwood/traverse/ray_single.hpp"
#include "boxwood/update/policy.hpp"
#include "boxwood/extern_templates.hpp"
#include "oracle.hpp"
#include "scenes.hpp"
#include "tree_check.hpp"

namespace {

using namespace boxwood;
using namespace boxwood::test;
using V = Vec3<float>;

// Tree valid over the new triangles (tight boxes), triangles in leaf order, rays equal to the oracle.
void expect_valid(const MeshBvh<float>& mesh, const std::vector<Triangle<float>>& tris, std::uint32_t seed) {
    ASSERT_EQ(check_tree<float>(mesh.bvh, boxes_of(tris), {8, true}), "");
    for (std::size_t i = 0; i < tris.size(); ++i)
        ASSERT_EQ(std::memcmp(&mesh.triangles[i], &tris[mesh.bvh.prim_ids[i]], sizeof(Triangle<float>)), 0) << i;
    if (tris.empty()) return;
    std::mt19937 rng(seed);
    std::uniform_int_distribution<std::size_t> pick(0, tris.size() - 1);
    std::normal_distribution<float> g;
    for (int k = 0; k < 150; ++k) {
        const V target = tris[pick(rng)].centroid();
        const V org = target + V{g(rng), g(rng), g(rng)} * 20.0f;
        const Ray<float> ray{org, 0, target - org + (k % 3 ? V{} : V{g(rng), g(rng), g(rng)}) * 1.0f};
        ASSERT_EQ(compare_with_oracle<float>(tris, ray, intersect<float>(mesh.bvh, mesh.triangles, ray)), "") << k;
    }
}

std::vector<Triangle<float>> sphere_mesh() { return make_sphere(6, {0, 0, 0}, 10).triangles(); }

// Moves every vertex by f(vertex).
template <class F>
std::vector<Triangle<float>> moved(const std::vector<Triangle<float>>& tris, F&& f) {
    std::vector<Triangle<float>> out(tris.size());
    for (std::size_t i = 0; i < tris.size(); ++i) out[i] = {f(tris[i].p0), f(tris[i].p1), f(tris[i].p2)};
    return out;
}

TEST(UpdatePolicy, MeasureEqualsComputeMetrics) {
    const auto tris = make_soup(5000, 3);
    ThreadPool pool(3);
    const MeshBvh<float> mesh = build_mesh_bvh<float>(tris, {}, &pool);
    UpdatePolicy<float>::Config config;
    config.sah = {1.5f, 0.75f};
    const UpdatePolicy<float> policy(mesh, config);
    EXPECT_NEAR(policy.build_cost(), compute_metrics(mesh.bvh, config.sah).sah_cost, 1e-9 * policy.build_cost());
}

TEST(UpdatePolicy, SmallMotionRefits) {
    const auto tris = sphere_mesh();
    MeshBvh<float> mesh = build_mesh_bvh<float>(tris);
    UpdatePolicy<float> policy(mesh);
    for (int frame = 1; frame <= 5; ++frame) {
        const float s = 0.01f * float(frame);
        const auto now = moved(tris, [&](const V& p) { return V{p.x + 3.0f * s, p.y + s * std::sin(p.x), p.z}; });
        const UpdateReport r = update<float>(mesh, now, policy);
        EXPECT_EQ(r.action, UpdateAction::refit) << frame;
        EXPECT_EQ(r.cost_after, r.cost_after_refit);
        EXPECT_LE(r.cost_after_refit, policy.config().refit_threshold * r.cost_before);
        EXPECT_GE(r.refit_ms, 0.0);
        expect_valid(mesh, now, std::uint32_t(frame));
    }
}

TEST(UpdatePolicy, ExplosionRebuilds) {
    const auto tris = sphere_mesh();
    MeshBvh<float> mesh = build_mesh_bvh<float>(tris);
    UpdatePolicy<float> policy(mesh);
    // Every triangle flies off along its own random direction.
    std::mt19937 rng(5);
    std::normal_distribution<float> g;
    std::vector<Triangle<float>> now(tris.size());
    for (std::size_t i = 0; i < tris.size(); ++i) {
        const V d = V{g(rng), g(rng), g(rng)} * 30.0f;
        now[i] = {tris[i].p0 + d, tris[i].p1 + d, tris[i].p2 + d};
    }
    const UpdateReport r = update<float>(mesh, now, policy);
    EXPECT_EQ(r.action, UpdateAction::full_rebuild);
    EXPECT_GT(r.cost_after_refit, 2 * r.cost_before);
    EXPECT_LT(r.cost_after, 0.5 * r.cost_after_refit);
    EXPECT_EQ(policy.build_cost(), r.cost_after);
    expect_valid(mesh, now, 1);
    // The rebuilt tree is the new reference: the same positions again only refit.
    EXPECT_EQ(update<float>(mesh, now, policy).action, UpdateAction::refit);
}

// Triangles whose centroid lies within a ball are scattered through it, each keeping its shape (a local
// explosion): the growth is all inside the few subtrees that held them, and a rebuild there wins it back.
std::vector<Triangle<float>> crumple(const std::vector<Triangle<float>>& tris, V centre, float radius,
                                     std::uint32_t seed) {
    std::mt19937 rng(seed);
    std::uniform_real_distribution<float> u(-1, 1);
    std::vector<Triangle<float>> out = tris;
    for (auto& t : out) {
        const V c = t.centroid(), d = c - centre;
        if (dot(d, d) > radius * radius) continue;
        V q;
        do q = V{u(rng), u(rng), u(rng)};
        while (dot(q, q) > 1);
        const V shift = centre + q * radius - c;
        t = {t.p0 + shift, t.p1 + shift, t.p2 + shift};
    }
    return out;
}

TEST(UpdatePolicy, LocalDeformationRebuildsSubtrees) {
    const auto tris = sphere_mesh();
    ThreadPool pool(3);
    for (ThreadPool* p : {static_cast<ThreadPool*>(nullptr), &pool}) {
        MeshBvh<float> mesh = build_mesh_bvh<float>(tris, {}, p);
        UpdatePolicy<float> policy(mesh);
        const auto now = crumple(tris, {10, 0, 0}, 3.0f, 2);
        const UpdateReport r = update<float>(mesh, now, policy, p);
        EXPECT_EQ(r.action, UpdateAction::partial_rebuild);
        EXPECT_GT(r.rebuilt_subtrees, 0u);
        EXPECT_LE(r.rebuilt_primitives, std::size_t(0.25 * double(tris.size())));
        EXPECT_LT(r.cost_after, r.cost_after_refit);
        EXPECT_NEAR(r.cost_after, compute_metrics(mesh.bvh).sah_cost, 1e-9 * r.cost_after);
        expect_valid(mesh, now, 3);
        // Further frames of the same kind keep the tree valid whatever is chosen.
        for (std::uint32_t frame = 0; frame < 4; ++frame) {
            const auto next = crumple(tris, {0, float(frame) * 3 - 5, 10}, 2.5f, frame + 10);
            update<float>(mesh, next, policy, p);
            expect_valid(mesh, next, frame);
        }
    }
}

// After a search for subtrees finds none (an explosion: growth everywhere), the next searches are skipped
// 1, 2, 4... rebuild decisions at a time, up to partial_max_backoff; a search that succeeds resets the backoff;
// 0 searches every time. Skipped or not, the rebuild is the same full rebuild.
TEST(UpdatePolicy, FailedPartialSearchesBackOff) {
    const auto tris = sphere_mesh();
    std::mt19937 rng(9);
    std::normal_distribution<float> g;
    // Frame k: every triangle thrown by its own random offset (a fresh explosion each frame, growth spread out).
    auto explode = [&] {
        std::vector<Triangle<float>> now(tris.size());
        for (std::size_t i = 0; i < tris.size(); ++i) {
            const V d = V{g(rng), g(rng), g(rng)} * 2.0f;
            now[i] = {tris[i].p0 + d, tris[i].p1 + d, tris[i].p2 + d};
        }
        return now;
    };
    for (const std::size_t cap : {std::size_t{4}, std::size_t{0}}) {
        MeshBvh<float> mesh = build_mesh_bvh<float>(tris);
        UpdatePolicy<float>::Config config;
        config.rebuild_threshold = 1e9;  // growth never skips the search by itself
        config.partial_max_backoff = cap;
        UpdatePolicy<float> policy(mesh, config);
        std::string skips;
        for (int frame = 0; frame < 14; ++frame) {
            const auto now = explode();
            const UpdateReport r = update<float>(mesh, now, policy);
            ASSERT_EQ(r.action, UpdateAction::full_rebuild) << frame;
            EXPECT_EQ(r.rebuilt_subtrees, 0u);
            skips += r.partial_skipped ? 's' : 'S';
            expect_valid(mesh, now, std::uint32_t(frame));
        }
        // S: searched (and failed), s: skipped. Waits of 1, 2, 4, then 4 (the cap) after each failure.
        EXPECT_EQ(skips, cap ? "SsSssSssssSsss" : "SSSSSSSSSSSSSS") << "cap " << cap;
    }
    // A successful search resets the backoff: fail, wait one, then a local crumple is rebuilt in part; the
    // next failure waits one again (without the reset it would wait two).
    MeshBvh<float> mesh = build_mesh_bvh<float>(tris);
    UpdatePolicy<float>::Config config;
    config.rebuild_threshold = 1e9;
    UpdatePolicy<float> policy(mesh, config);
    EXPECT_FALSE(update<float>(mesh, explode(), policy).partial_skipped);
    const auto scattered = explode();
    EXPECT_TRUE(update<float>(mesh, scattered, policy).partial_skipped);
    const UpdateReport local = update<float>(mesh, crumple(scattered, scattered[0].centroid(), 4.0f, 3), policy);
    ASSERT_EQ(local.action, UpdateAction::partial_rebuild);
    std::string skips;
    for (int frame = 0; frame < 3; ++frame) skips += update<float>(mesh, explode(), policy).partial_skipped ? 's' : 'S';
    EXPECT_EQ(skips, "SsS");
}

TEST(UpdatePolicy, PartialRebuildBytesDoNotDependOnThreads) {
    const auto tris = sphere_mesh();
    const auto now = crumple(tris, {0, 10, 0}, 3.0f, 4);
    MeshBvh<float> a = build_mesh_bvh<float>(tris);
    MeshBvh<float> b = a;
    UpdatePolicy<float> pa(a), pb(b);
    ThreadPool pool(4);
    EXPECT_EQ(update<float>(a, now, pa).action, UpdateAction::partial_rebuild);
    EXPECT_EQ(update<float>(b, now, pb, &pool).action, UpdateAction::partial_rebuild);
    EXPECT_TRUE(same_tree(a.bvh, b.bvh));
}

TEST(UpdatePolicy, Thresholds) {
    const auto tris = sphere_mesh();
    MeshBvh<float> mesh = build_mesh_bvh<float>(tris);
    {   // A partial budget of zero: what would be partial becomes a full rebuild.
        UpdatePolicy<float>::Config c;
        c.partial_max_fraction = 0;
        MeshBvh<float> m = mesh;
        UpdatePolicy<float> policy(m, c);
        const auto now = crumple(tris, {10, 0, 0}, 3.0f, 2);
        EXPECT_EQ(update<float>(m, now, policy).action, UpdateAction::full_rebuild);
        expect_valid(m, now, 9);
    }
    {   // A huge refit threshold refits even an explosion.
        UpdatePolicy<float>::Config c;
        c.refit_threshold = c.rebuild_threshold = 1e9;
        MeshBvh<float> m = mesh;
        UpdatePolicy<float> policy(m, c);
        const auto now = moved(tris, [](const V& p) { return V{p.x * p.x, p.y * 40, std::sin(p.z) * 50}; });
        EXPECT_EQ(update<float>(m, now, policy).action, UpdateAction::refit);
        expect_valid(m, now, 10);
    }
    auto bad = [&](auto&& edit) {
        UpdatePolicy<float>::Config c;
        edit(c);
        EXPECT_THROW(UpdatePolicy<float>(mesh, c), std::invalid_argument);
    };
    bad([](auto& c) { c.refit_threshold = 0.5; });
    bad([](auto& c) { c.rebuild_threshold = 1.1; });
    bad([](auto& c) { c.partial_max_fraction = 1.5; });
    bad([](auto& c) { c.partial_min_share = 0; });
    bad([](auto& c) { c.partial_max_subtrees = 0; });
    bad([](auto& c) { c.partial_descend_share = 0; });
    bad([](auto& c) { c.ray_ms = -1; });
    bad([](auto& c) { c.ray_ms = std::numeric_limits<double>::quiet_NaN(); });
    bad([](auto& c) { c.rebuild_ms = std::numeric_limits<double>::infinity(); });
    bad([](auto& c) { c.quality_rebuild_ms = -1; });
}

// With the caller's ray time, the loss ray_ms (growth - 1) is summed frame by frame and the tree is rebuilt
// the frame it reaches the rebuild time, whatever the thresholds say; after the rebuild the loss starts again
// from zero and the measured rebuild time becomes the expected one.
TEST(UpdatePolicy, RayTimeWeighsLossAgainstRebuild) {
    const auto tris = sphere_mesh();
    const MeshBvh<float> built = build_mesh_bvh<float>(tris);
    // A slow drift: each frame shears the sphere a little further (growth well under the 1.2 threshold).
    auto frame_tris = [&](int f) {
        const float s = 0.02f * float(f);
        return moved(tris, [&](const V& p) { return V{p.x + s * p.y, p.y + s * std::sin(p.x), p.z}; });
    };
    {   // Expensive rays, a known cheap rebuild: the accumulated loss decides, below the refit threshold.
        MeshBvh<float> mesh = built;
        UpdatePolicy<float>::Config c;
        c.ray_ms = 1000;
        c.rebuild_ms = 2;
        UpdatePolicy<float> policy(mesh, c);
        double lost = 0;
        bool rebuilt = false;
        for (int f = 1; f <= 30 && !rebuilt; ++f) {
            const auto now = frame_tris(f);
            const UpdateReport r = update<float>(mesh, now, policy);
            lost += c.ray_ms * std::max(0.0, r.cost_after_refit / r.cost_before - 1.0);
            EXPECT_NEAR(r.lost_ray_ms, lost, 1e-9 * lost) << f;
            EXPECT_EQ(r.expected_rebuild_ms, 2.0) << f;
            if (r.action == UpdateAction::refit && !r.rebuild_discarded) {
                EXPECT_LT(lost, 2.0) << f;
                continue;
            }
            EXPECT_GE(lost, 2.0) << f;
            EXPECT_LE(r.cost_after_refit, policy.config().refit_threshold * r.cost_before) << "the thresholds would refit";
            expect_valid(mesh, now, std::uint32_t(f));
            rebuilt = true;
            // The loss starts again, weighed against the rebuild just timed (a full one) or the old estimate.
            const UpdateReport next = update<float>(mesh, now, policy);
            EXPECT_EQ(next.action, UpdateAction::refit);
            EXPECT_EQ(next.lost_ray_ms, 0.0);
            const bool full = r.action == UpdateAction::full_rebuild || r.rebuild_discarded;
            EXPECT_EQ(next.expected_rebuild_ms, full ? r.rebuild_ms : 2.0);
        }
        EXPECT_TRUE(rebuilt);
    }
    {   // Cheap rays, an expensive rebuild: even an explosion far past both thresholds only refits.
        MeshBvh<float> mesh = built;
        UpdatePolicy<float>::Config c;
        c.ray_ms = 1e-6;
        c.rebuild_ms = 1e6;
        UpdatePolicy<float> policy(mesh, c);
        const auto now = moved(tris, [](const V& p) { return V{p.x * p.x, p.y * 40, std::sin(p.z) * 50}; });
        const UpdateReport r = update<float>(mesh, now, policy);
        EXPECT_GT(r.cost_after_refit, c.rebuild_threshold * r.cost_before);
        EXPECT_EQ(r.action, UpdateAction::refit);
        expect_valid(mesh, now, 12);
        // ray_ms changed between frames keeps the reference; 0 returns to the thresholds, which rebuild.
        policy.set_ray_ms(0);
        EXPECT_EQ(policy.build_cost(), r.cost_before);
        EXPECT_NE(update<float>(mesh, now, policy).action, UpdateAction::refit);
        EXPECT_THROW(policy.set_ray_ms(-2), std::invalid_argument);
    }
    {   // No rebuild time known yet: the thresholds decide the first rebuild, whose time is then used.
        MeshBvh<float> mesh = built;
        UpdatePolicy<float>::Config c;
        c.ray_ms = 1e-6;
        UpdatePolicy<float> policy(mesh, c);
        const auto now = moved(tris, [](const V& p) { return V{p.x * p.x, p.y * 40, std::sin(p.z) * 50}; });
        const UpdateReport r = update<float>(mesh, now, policy);
        EXPECT_EQ(r.action, UpdateAction::full_rebuild);
        EXPECT_EQ(r.expected_rebuild_ms, 0.0);
        const auto later = moved(tris, [](const V& p) { return V{p.x * 3, p.y * p.y, std::cos(p.z) * 70}; });
        const UpdateReport r2 = update<float>(mesh, later, policy);
        EXPECT_EQ(r2.action, UpdateAction::refit);  // the loss is tiny next to the rebuild just timed
        EXPECT_EQ(r2.expected_rebuild_ms, r.rebuild_ms);
    }
}

// A full rebuild whose tree costs more than the refitted one is dropped: the refitted tree stays (its bytes
// those of a plain refit), the rebuilt tree's cost becomes the reference, and the next frames refit.
TEST(UpdatePolicy, WorseRebuildIsDiscarded) {
    const auto tris = sphere_mesh();
    const MeshBvh<float> built = build_mesh_bvh<float>(tris, preset<float>(Quality::high));
    const auto now = moved(tris, [](const V& p) { return V{p.x * 1.05f, p.y + 0.05f * std::sin(p.x), p.z}; });
    UpdatePolicy<float>::Config c;
    c.refit_threshold = 1.0;  // rebuild at any growth: a fast rebuild of a stretched high-quality tree
    c.partial_max_fraction = 0;
    for (const bool discard : {true, false}) {
        c.discard_worse_rebuilds = discard;
        MeshBvh<float> mesh = built, refitted = built;
        refit<float>(refitted, now);
        UpdatePolicy<float> policy(mesh, c);
        const UpdateReport r = update<float>(mesh, now, policy);
        ASSERT_GT(r.rebuilt_cost, r.cost_after_refit) << "the scene must make LBVH's tree the worse one";
        expect_valid(mesh, now, 5);
        EXPECT_FALSE(r.rebuilt_with_quality);
        EXPECT_GT(r.rebuild_ms, 0.0);
        if (!discard) {
            EXPECT_EQ(r.action, UpdateAction::full_rebuild);
            EXPECT_EQ(r.cost_after, r.rebuilt_cost);
            continue;
        }
        EXPECT_EQ(r.action, UpdateAction::refit);
        EXPECT_TRUE(r.rebuild_discarded);
        EXPECT_EQ(r.cost_after, r.cost_after_refit);
        EXPECT_EQ(policy.build_cost(), r.rebuilt_cost);
        ASSERT_EQ(mesh.bvh.nodes.size(), refitted.bvh.nodes.size());
        EXPECT_EQ(std::memcmp(mesh.bvh.nodes.data(), refitted.bvh.nodes.data(),
                              mesh.bvh.nodes.size() * sizeof(mesh.bvh.nodes[0])), 0);
        const UpdateReport next = update<float>(mesh, now, policy);
        EXPECT_EQ(next.action, UpdateAction::refit);
        EXPECT_FALSE(next.rebuild_discarded);
        EXPECT_EQ(next.cost_before, r.rebuilt_cost);
    }
}

// Two recipes with the caller's ray time: the fast one is tried first (its cost gives rho); a tree whose refit
// beats the fast rebuild's is then rebuilt with the quality recipe once the loss against that recipe's
// expected cost reaches its price; while fast rebuilds are kept, the quality recipe is not bought, however cheap.
TEST(UpdatePolicy, TwoRecipesWeighQualityAgainstPrice) {
    const auto tris = sphere_mesh();
    const BuildRecipe<float> quality = preset<float>(Quality::high);
    const MeshBvh<float> built = build_mesh_bvh<float>(tris, quality);
    const auto now = moved(tris, [](const V& p) { return V{p.x * 1.05f, p.y + 0.05f * std::sin(p.x), p.z}; });
    UpdatePolicy<float>::Config c;
    c.partial_max_fraction = 0;
    c.quality_rebuild = quality;
    c.ray_ms = 1000;
    c.quality_rebuild_ms = 1e-3;  // a cheap quality rebuild: due at once
    {
        MeshBvh<float> mesh = built;
        UpdatePolicy<float> policy(mesh, c);
        const UpdateReport first = update<float>(mesh, now, policy);
        EXPECT_TRUE(first.rebuild_discarded) << "the fast tree is tried first and is the worse";
        EXPECT_FALSE(first.rebuilt_with_quality);
        EXPECT_NEAR(policy.cost_ratio(), first.rebuilt_cost / first.cost_before, 1e-12);
        EXPECT_GT(policy.cost_ratio(), 1.0);
        const UpdateReport second = update<float>(mesh, now, policy);
        EXPECT_TRUE(second.rebuilt_with_quality);
        EXPECT_EQ(second.action, UpdateAction::full_rebuild);
        EXPECT_LT(second.cost_after, second.cost_after_refit);
        expect_valid(mesh, now, 6);
        const MeshBvh<float> direct = build_mesh_bvh<float>(now, quality);
        std::vector<double> terms(direct.bvh.nodes.size());
        EXPECT_EQ(second.cost_after, policy.measure(direct.bvh, terms, nullptr)) << "the quality recipe's tree";
    }
    {   // Fast rebuilds kept (never discarded here): only they are bought, frame after frame.
        UpdatePolicy<float>::Config d = c;
        d.rebuild_ms = 1e-3;
        d.discard_worse_rebuilds = false;
        MeshBvh<float> mesh = built;
        UpdatePolicy<float> policy(mesh, d);
        const UpdateReport first = update<float>(mesh, now, policy);  // rho unknown: the fast one first
        EXPECT_EQ(first.action, UpdateAction::full_rebuild);
        EXPECT_FALSE(first.rebuilt_with_quality);
        const double rho = policy.cost_ratio();
        ASSERT_GT(rho, 0.0);
        int fast = 0;
        for (int f = 2; f < 12; ++f) {
            const float a = 0.05f * float(f);
            const auto frame = moved(tris, [a](const V& p) { return V{p.x * (1 + a), p.y + a * std::sin(p.x), p.z}; });
            const UpdateReport r = update<float>(mesh, frame, policy);
            EXPECT_FALSE(r.rebuilt_with_quality) << f;
            fast += r.action == UpdateAction::full_rebuild;
        }
        EXPECT_GT(fast, 0);
    }
}

TEST(UpdatePolicy, DegenerateInputs) {
    {
        MeshBvh<float> mesh;
        UpdatePolicy<float> policy(mesh);
        const UpdateReport r = update<float>(mesh, std::span<const Triangle<float>>{}, policy);
        EXPECT_EQ(r.action, UpdateAction::refit);
        EXPECT_TRUE(mesh.bvh.empty());
    }
    {
        const std::vector<Triangle<float>> one{{{0, 0, 0}, {1, 0, 0}, {0, 1, 0}}};
        MeshBvh<float> mesh = build_mesh_bvh<float>(one);
        UpdatePolicy<float> policy(mesh);
        const std::vector<Triangle<float>> big{{{0, 0, 0}, {100, 0, 0}, {0, 100, 0}}};
        update<float>(mesh, big, policy);
        expect_valid(mesh, big, 1);
    }
    {   // All triangles collapse to a point (zero-area root), then explode from it.
        const auto tris = make_soup(2000, 8);
        MeshBvh<float> mesh = build_mesh_bvh<float>(tris);
        UpdatePolicy<float> policy(mesh);
        const std::vector<Triangle<float>> point(tris.size(), Triangle<float>{V{1, 1, 1}, V{1, 1, 1}, V{1, 1, 1}});
        update<float>(mesh, point, policy);
        expect_valid(mesh, point, 2);
        update<float>(mesh, tris, policy);
        expect_valid(mesh, tris, 3);
    }
}

TEST(UpdatePolicy, Double) {
    const auto f = sphere_mesh();
    std::vector<Triangle<double>> tris(f.size());
    auto c = [](const V& p) { return Vec3<double>{p.x, p.y, p.z}; };
    for (std::size_t i = 0; i < f.size(); ++i) tris[i] = {c(f[i].p0), c(f[i].p1), c(f[i].p2)};
    MeshBvh<double> mesh = build_mesh_bvh<double>(tris);
    UpdatePolicy<double> policy(mesh);
    std::vector<Triangle<double>> now = tris;
    for (auto& t : now) {
        const Vec3<double> d = t.centroid() * 3.0;
        t = {t.p0 + d, t.p1 + d, t.p2 + d};
    }
    const UpdateReport r = update<double>(mesh, now, policy);
    EXPECT_NE(r.action, UpdateAction::partial_rebuild);
    EXPECT_EQ(check_tree<double>(mesh.bvh, boxes_of(now), {8, true}), "");
}

}  // namespace
