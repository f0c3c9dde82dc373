// Two-level scenes: instances of shared meshes under a TLAS, checked against brute force over every
// instance's triangles (in object space with the library's own test, and in world space in double).
#include "boxwood/scene.hpp"
#include "boxwood/extern_templates.hpp"

#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <memory>
#include <random>
#include <utility>
#include <vector>

#include "oracle.hpp"
#include "scenes.hpp"

namespace boxwood::test {
namespace {

using MeshPtr = std::shared_ptr<const MeshBvh<float>>;

MeshPtr share(const std::vector<Triangle<float>>& tris) {
    return std::make_shared<const MeshBvh<float>>(build_mesh_bvh<float>(tris));
}

// The caller-order triangles of a MeshBvh (its triangles are stored in leaf order).
std::vector<Triangle<float>> caller_order(const MeshBvh<float>& mesh) {
    std::vector<Triangle<float>> out(mesh.triangles.size());
    for (std::size_t i = 0; i < out.size(); ++i) out[mesh.bvh.prim_ids[i]] = mesh.triangles[i];
    return out;
}

Transform<float> random_placement(std::mt19937& rng, bool similarity) {
    std::uniform_real_distribution<float> u(-1, 1);
    Vec3<float> axis{u(rng), u(rng), u(rng)};
    axis = normalize(axis + Vec3<float>{0.01f, 0, 0});
    Transform<float> t = Transform<float>::rigid(axis, 3.0f * u(rng), Vec3<float>{u(rng), u(rng), u(rng)} * 6.0f);
    const float s = 0.5f + 0.5f * (u(rng) + 1);
    for (auto& row : t.rows) row = row * s;
    if (!similarity) t.rows[0] = t.rows[0] * 1.7f + t.rows[1] * 0.3f;  // shear and non-uniform scale
    return t;
}

struct Fixture {
    std::vector<MeshPtr> meshes;
    std::vector<std::vector<Triangle<float>>> caller;  // per mesh
    std::vector<std::size_t> mesh_of;                  // per instance
    Scene<float> scene;
};

// Instances of a sphere and of a soup, some sharing a BLAS, placed by random similarities and (when
// `affine`) general affine maps.
Fixture make_fixture(std::uint32_t seed, std::size_t count, bool affine) {
    Fixture f;
    f.meshes.push_back(share(make_sphere(3).triangles()));
    f.meshes.push_back(share(make_soup(400, seed, 2.0f)));
    for (const MeshPtr& m : f.meshes) f.caller.push_back(caller_order(*m));
    std::mt19937 rng(seed);
    for (std::size_t i = 0; i < count; ++i) {
        const std::size_t which = i % 2;
        f.scene.add(f.meshes[which], random_placement(rng, !(affine && i % 3 == 0)), i % 4 == 3 ? 2u : 1u | 2u);
        f.mesh_of.push_back(which);
    }
    f.scene.commit();
    return f;
}

std::vector<Ray<float>> scene_rays(std::uint32_t seed, std::size_t n) {
    std::mt19937 rng(seed);
    std::uniform_real_distribution<float> u(-1, 1);
    std::vector<Ray<float>> rays(n);
    for (auto& r : rays) {
        r.org = Vec3<float>{u(rng), u(rng), u(rng)} * 14.0f;
        const Vec3<float> target = Vec3<float>{u(rng), u(rng), u(rng)} * 6.0f;
        r.dir = target - r.org;
    }
    return rays;
}

// Brute force: every visible instance, its object-space ray as the scene computes it, every triangle.
SceneHit<float> brute_intersect(const Fixture& f, const Ray<float>& ray, std::uint32_t mask) {
    SceneHit<float> best;
    for (std::uint32_t id = 0; id < f.scene.size(); ++id) {
        const auto& inst = f.scene.instance(id);
        if (!inst.alive || !(inst.mask & mask)) continue;
        Ray<float> r = ray;
        r.org = inst.to_object.apply_point(ray.org);
        r.dir = inst.to_object.apply_direction(ray.dir);
        const Hit<float> h = oracle_intersect<float>(f.caller[f.mesh_of[id]], r);
        if (h.found() && h.t < best.t) best = {h.t, id, h.prim, h.u, h.v};
    }
    return best;
}

Triangle<double> world_triangle(const Fixture& f, std::uint32_t id, std::uint32_t prim) {
    const auto& inst = f.scene.instance(id);
    const Triangle<float>& t = f.caller[f.mesh_of[id]][prim];
    auto w = [&](const Vec3<float>& p) {
        Vec3<double> out;
        for (std::size_t i = 0; i < 3; ++i)
            out[i] = double(inst.to_world.rows[i].x) * p.x + double(inst.to_world.rows[i].y) * p.y +
                     double(inst.to_world.rows[i].z) * p.z + double(inst.to_world.translation[i]);
        return out;
    };
    return {w(t.p0), w(t.p1), w(t.p2)};
}

TEST(Scene, IntersectEqualsBruteForceOverInstances) {
    for (const bool affine : {false, true}) {
        Fixture f = make_fixture(7, 12, affine);
        const auto rays = scene_rays(11, sanitized_scale(3000));
        std::size_t hits = 0;
        for (const std::uint32_t mask : {Scene<float>::all_masks, 1u}) {
            for (const Ray<float>& ray : rays) {
                const SceneHit<float> got = f.scene.intersect(ray, mask);
                const SceneHit<float> want = brute_intersect(f, ray, mask);
                ASSERT_EQ(got.found(), want.found());
                if (!got.found()) continue;
                ++hits;
                ASSERT_EQ(got.t, want.t);
                // The reported triangle is hit at that t (ties between instances or triangles go either way).
                const auto& inst = f.scene.instance(got.instance);
                Ray<float> r = ray;
                r.org = inst.to_object.apply_point(ray.org);
                r.dir = inst.to_object.apply_direction(ray.dir);
                const auto mine = watertight_hit(f.caller[f.mesh_of[got.instance]][got.prim], r);
                ASSERT_TRUE(mine && mine->t == got.t);
                ASSERT_TRUE(mask & inst.mask);
                // Independently: the world-space triangle, in double, is hit at (almost) the same t.
                const MtHit mt = moller_trumbore(world_triangle(f, got.instance, got.prim),
                                                 Ray<double>{{ray.org.x, ray.org.y, ray.org.z}, 0,
                                                             {ray.dir.x, ray.dir.y, ray.dir.z}, INFINITY});
                if (barycentric_margin(mt) > 1e-4) {
                    EXPECT_NEAR(mt.t, got.t, 1e-4 * std::abs(mt.t));
                }
                ASSERT_EQ(f.scene.occluded(ray, mask), true);
            }
        }
        EXPECT_GT(hits, rays.size() / 4);
        for (const Ray<float>& ray : rays) ASSERT_EQ(f.scene.occluded(ray), brute_intersect(f, ray, ~0u).found());
    }
}

// A float scene walks its TLAS in the 8-wide form; asking for counters takes the binary walk. Over a scene big
// enough for a TLAS several wide levels deep, and over one instance alone (a TLAS that is one leaf), both walks
// give the same hits bit for bit, and brute force agrees on a sample.
TEST(Scene, WideAndBinaryTlasWalksAgree) {
    for (const std::size_t count : {std::size_t(1), std::size_t(300)}) {
        Fixture f = make_fixture(13, count, true);
        const auto rays = scene_rays(17, sanitized_scale(2000));
        std::size_t hits = 0;
        for (std::size_t i = 0; i < rays.size(); ++i) {
            TraversalCounters c{};
            const SceneHit<float> wide = f.scene.intersect(rays[i]);
            const SceneHit<float> binary = f.scene.intersect(rays[i], Scene<float>::all_masks, &c);
            ASSERT_EQ(wide.found(), binary.found()) << "ray " << i;
            ASSERT_EQ(wide.t, binary.t) << "ray " << i;
            ASSERT_EQ(wide.instance, binary.instance) << "ray " << i;
            ASSERT_EQ(wide.prim, binary.prim) << "ray " << i;
            ASSERT_EQ(f.scene.occluded(rays[i]), f.scene.occluded(rays[i], Scene<float>::all_masks, &c)) << "ray " << i;
            hits += wide.found();
            if (i % 10 == 0) {
                const SceneHit<float> want = brute_intersect(f, rays[i], Scene<float>::all_masks);
                ASSERT_EQ(wide.found(), want.found()) << "ray " << i;
                ASSERT_EQ(wide.t, want.t) << "ray " << i;
            }
        }
        EXPECT_GT(hits, 0u);
    }
}

TEST(Scene, BatchEqualsSingleAcrossThreads) {
    Fixture f = make_fixture(3, 20, true);
    const auto rays = scene_rays(5, 4000);
    ThreadPool pool(2);
    std::vector<SceneHit<float>> hits(rays.size());
    std::vector<TraversalCounters> counters(rays.size());
    f.scene.intersect_batch(rays, hits, &pool, {}, Scene<float>::all_masks, counters);
    std::vector<char> occ(rays.size());
    std::span<bool> occ_span(reinterpret_cast<bool*>(occ.data()), occ.size());
    f.scene.occluded_batch(rays, occ_span, &pool);
    for (std::size_t i = 0; i < rays.size(); ++i) {
        const SceneHit<float> one = f.scene.intersect(rays[i]);
        ASSERT_EQ(one.t, hits[i].t);
        ASSERT_EQ(one.instance, hits[i].instance);
        ASSERT_EQ(one.prim, hits[i].prim);
        ASSERT_EQ(bool(occ[i]), one.found());
        ASSERT_GT(counters[i].nodes_visited, 0u);
    }
}

TEST(Scene, MovingRemovingAndMasksTakeEffectAtCommit) {
    Fixture f = make_fixture(9, 6, false);
    std::mt19937 rng(2);
    const auto rays = scene_rays(13, 1500);
    for (int frame = 0; frame < 5; ++frame) {
        for (std::uint32_t id = 0; id < f.scene.size(); ++id)
            if (f.scene.instance(id).alive) f.scene.set_transform(id, random_placement(rng, true));
        EXPECT_THROW((void)f.scene.intersect(rays[0]), std::logic_error);  // moved but not committed
        if (frame == 2) f.scene.remove(1);
        if (frame == 3) {
            f.mesh_of.push_back(0);
            f.scene.add(f.meshes[0], random_placement(rng, true));
        }
        f.scene.commit();
        for (const Ray<float>& ray : rays) {
            const SceneHit<float> got = f.scene.intersect(ray), want = brute_intersect(f, ray, ~0u);
            ASSERT_EQ(got.t, want.t);
            if (frame >= 2) {
                ASSERT_NE(got.instance, 1u);  // removed
            }
        }
    }
    f.scene.set_mask(0, 0);  // masks apply at query time, no commit needed
    for (const Ray<float>& ray : rays) ASSERT_NE(f.scene.intersect(ray).instance, 0u);
    EXPECT_THROW(f.scene.remove(1), std::invalid_argument);  // already removed
    EXPECT_THROW(f.scene.set_transform(99, {}), std::invalid_argument);
}

TEST(Scene, BadTransformsAreRejectedWithoutChangingTheScene) {
    Fixture f = make_fixture(4, 3, false);
    Transform<float> singular;
    singular.rows[2] = {0, 0, 0};
    Transform<float> nan;
    nan.translation.y = NAN;
    const Transform<float> before = f.scene.instance(1).to_world;
    try {
        f.scene.set_transform(1, singular);
        FAIL() << "a singular transform was accepted";
    } catch (const InputError& e) {
        EXPECT_EQ(e.index(), 1u);
        EXPECT_NE(std::string(e.what()).find("singular"), std::string::npos);
    }
    EXPECT_THROW(f.scene.add(f.meshes[0], nan), InputError);
    EXPECT_THROW(f.scene.add(nullptr), std::invalid_argument);
    EXPECT_EQ(f.scene.instance(1).to_world, before);
    EXPECT_EQ(f.scene.size(), 3u);
    // The scene is still committed and queryable: nothing changed.
    (void)f.scene.intersect(scene_rays(1, 1)[0]);
}

TEST(Scene, EmptyScenesAndEmptyMeshes) {
    Scene<float> scene;
    EXPECT_THROW((void)scene.intersect({}), std::logic_error);
    scene.commit();
    Ray<float> ray{{0, 0, -5}, 0, {0, 0, 1}};
    EXPECT_FALSE(scene.intersect(ray).found());
    EXPECT_FALSE(scene.occluded(ray));
    EXPECT_FALSE(scene.closest_point({0, 0, 0}).found());
    scene.add(std::make_shared<const MeshBvh<float>>());  // a mesh with no triangles is never hit
    scene.commit();
    EXPECT_FALSE(scene.intersect(ray).found());
}

TEST(Scene, ClosestPointEqualsBruteForceInTheWorld) {
    Fixture f = make_fixture(21, 10, false);
    std::mt19937 rng(8);
    std::uniform_real_distribution<float> u(-1, 1);
    for (int i = 0; i < 600; ++i) {
        const Vec3<float> p = Vec3<float>{u(rng), u(rng), u(rng)} * 12.0f;
        const SceneClosestPoint<float> got = f.scene.closest_point(p);
        double best = INFINITY;
        for (std::uint32_t id = 0; id < f.scene.size(); ++id)
            for (std::uint32_t prim = 0; prim < f.caller[f.mesh_of[id]].size(); ++prim) {
                const auto r = closest_point_on_triangle(Vec3<double>{p.x, p.y, p.z}, world_triangle(f, id, prim));
                best = std::min(best, std::sqrt(r.distance_squared));
            }
        ASSERT_TRUE(got.found());
        ASSERT_NEAR(got.distance, best, 1e-5 * 30);
        // The point lies on the reported instance's triangle, in the world.
        const auto on = closest_point_on_triangle(Vec3<double>{got.point.x, got.point.y, got.point.z},
                                                  world_triangle(f, got.instance, got.prim));
        ASSERT_LT(std::sqrt(on.distance_squared), 1e-4);
        // A max_distance below the answer finds nothing; above it, the same answer.
        EXPECT_FALSE(f.scene.closest_point(p, float(best) * 0.999f).found());
        EXPECT_NEAR(f.scene.closest_point(p, float(best) * 1.01f + 1e-4f).distance, got.distance, 1e-6);
    }
}

TEST(Scene, ClosestPointRefusesShearedInstancesInReach) {
    Fixture f = make_fixture(5, 6, true);  // instances 0 and 3 are sheared
    ASSERT_EQ(f.scene.instance(0).scale, 0.0f);
    ASSERT_GT(f.scene.instance(1).scale, 0.0f);
    try {
        (void)f.scene.closest_point(f.scene.instance(0).to_world.apply_point({0, 0, 0}));
        FAIL() << "closest_point on a sheared instance did not raise";
    } catch (const InputError& e) {
        EXPECT_EQ(e.field(), "instances");
        EXPECT_EQ(f.scene.instance(std::uint32_t(e.index())).scale, 0.0f);  // the one it names is sheared
    }
    // Masked out, the sheared instances are not in reach and the query answers.
    for (const std::uint32_t id : {0u, 3u}) f.scene.set_mask(id, 0);
    EXPECT_TRUE(f.scene.closest_point({0, 0, 0}).found());
}

TEST(Scene, OverlapEqualsBruteForceOnWorldTriangles) {
    Fixture f = make_fixture(17, 10, true);
    std::mt19937 rng(4);
    std::uniform_real_distribution<float> u(-1, 1);
    std::size_t found = 0;
    for (int q = 0; q < 300; ++q) {
        const Vec3<float> c = Vec3<float>{u(rng), u(rng), u(rng)} * 8.0f;
        const float h = 0.2f + 2.0f * (u(rng) + 1);
        const Aabb<float> box{c - Vec3<float>(h), c + Vec3<float>(h)};
        std::vector<std::uint32_t> inst_box, prim_box, inst_sphere, prim_sphere;
        f.scene.overlap_box(box, inst_box, prim_box);
        f.scene.overlap_sphere(c, h, inst_sphere, prim_sphere);
        std::vector<std::pair<std::uint32_t, std::uint32_t>> want_box, want_sphere;
        for (std::uint32_t id = 0; id < f.scene.size(); ++id) {
            const auto& inst = f.scene.instance(id);
            for (std::uint32_t prim = 0; prim < f.caller[f.mesh_of[id]].size(); ++prim) {
                const Triangle<float>& t = f.caller[f.mesh_of[id]][prim];
                const Triangle<float> w{inst.to_world.apply_point(t.p0), inst.to_world.apply_point(t.p1),
                                        inst.to_world.apply_point(t.p2)};
                if (triangle_box_overlap(w, box)) want_box.push_back({id, prim});
                if (closest_point_on_triangle(c, w).distance_squared <= h * h) want_sphere.push_back({id, prim});
            }
        }
        std::vector<std::pair<std::uint32_t, std::uint32_t>> got_box, got_sphere;
        for (std::size_t i = 0; i < inst_box.size(); ++i) got_box.push_back({inst_box[i], prim_box[i]});
        for (std::size_t i = 0; i < inst_sphere.size(); ++i) got_sphere.push_back({inst_sphere[i], prim_sphere[i]});
        ASSERT_EQ(got_box, want_box);  // both sorted by (instance, prim)
        ASSERT_EQ(got_sphere, want_sphere);
        found += got_box.size();
    }
    EXPECT_GT(found, 100u);
}

TEST(Scene, OneSharedMeshManyInstances) {
    const MeshPtr sphere = share(make_sphere(2).triangles());
    Scene<float> scene;
    for (int i = 0; i < 500; ++i) {
        Transform<float> t;
        t.translation = {float(i % 25) * 3.0f, float(i / 25) * 3.0f, 0};
        scene.add(sphere, t);
    }
    scene.commit();
    EXPECT_EQ(sphere.use_count(), 501);  // shared, not copied
    // A ray down the z axis through each sphere's centre hits that instance at t = 4 (unit radius, origin z = -5).
    for (int i = 0; i < 500; i += 7) {
        const Ray<float> ray{{float(i % 25) * 3.0f, float(i / 25) * 3.0f, -5}, 0, {0, 0, 1}};
        const SceneHit<float> h = scene.intersect(ray);
        ASSERT_EQ(h.instance, std::uint32_t(i));
        ASSERT_NEAR(h.t, 4.0f, 1e-5f);
    }
}

}  // namespace
}  // namespace boxwood::test
