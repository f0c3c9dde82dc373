// traverse/wide.hpp and wide_mesh_bvh.hpp's queries: every node layout (WideNode<8>, WideNode<4>,
// CompressedWideNode) and every kernel family this CPU runs (forced one by one) against the brute-force
// oracle and the binary path, closest and any hit, single rays and batches, counters, threads.
#include <gtest/gtest.h>

#include <cmath>
#include <cstdint>
#include <limits>
#include <random>
#include <string>
#include <thread>
#include <vector>

#include "boxwood/mesh_bvh.hpp"
#include "boxwood/traverse/batch.hpp"
#include "boxwood/traverse/ray_single.hpp"
#include "boxwood/wide_mesh_bvh.hpp"
#include "boxwood/extern_templates.hpp"
#include "oracle.hpp"
#include "scenes.hpp"

namespace {

using namespace boxwood;
using namespace boxwood::test;
constexpr float inf = std::numeric_limits<float>::infinity();
using V = Vec3<float>;

std::vector<Isa> isas() {
    std::vector<Isa> out;
    for (Isa isa : {Isa::scalar, Isa::avx2, Isa::avx512})
        if (cpu_supports(isa)) out.push_back(isa);
    return out;
}

// The three layouts over one mesh, plus the binary tree they come from.
struct Trees {
    MeshBvh<float> binary;
    WideMeshBvh<WideNode<8>> w8;
    WideMeshBvh<WideNode<4>> w4;
    WideMeshBvh<CompressedWideNode> wc;
    explicit Trees(const std::vector<Triangle<float>>& tris, std::size_t wide_leaf = 4, ThreadPool* pool = nullptr)
        : binary(build_mesh_bvh<float>(tris, {}, pool)),
          w8(build_wide_mesh_bvh<WideNode<8>>(binary, {wide_leaf}, pool)),
          w4(build_wide_mesh_bvh<WideNode<4>>(binary, {wide_leaf}, pool)),
          wc(build_wide_mesh_bvh<CompressedWideNode>(binary, {wide_leaf}, pool)) {}
};

// Calls f(name, tree) for each layout.
template <class F>
void each_layout(const Trees& t, F&& f) {
    f("wide8", t.w8);
    f("wide4", t.w4);
    f("compressed8", t.wc);
}

struct Scene {
    std::string name;
    std::vector<Triangle<float>> tris;
};

// Degenerate and ordinary scenes: the make_triangles form (zero-area triangles canonical), as meshes get it.
std::vector<Triangle<float>> canonical(std::vector<Triangle<float>> tris) {
    for (auto& t : tris)
        if (is_degenerate(t)) t = canonical_degenerate(t);
    return tris;
}

std::vector<Scene> scenes() {
    std::vector<Scene> out;
    out.push_back({"soup", make_soup(2500, 21, 25.0f)});
    out.push_back({"sphere_in_sphere", make_sphere(4, {0, 0, 0}, 10).triangles()});
    {
        auto inner = make_sphere(2, {1, 1, 1}, 3).triangles();
        out.back().tris.insert(out.back().tris.end(), inner.begin(), inner.end());
    }
    out.push_back({"one", {Triangle<float>{{0, 0, 0}, {1, 0, 0}, {0, 1, 0}}}});
    out.push_back({"identical", std::vector<Triangle<float>>(37, Triangle<float>{{1, 2, 3}, {4, 2, 3}, {1, 5, 3}})});
    {
        // A coplanar sheet of unit squares at z = 0 with zero-area triangles mixed in, and huge + tiny ones.
        std::vector<Triangle<float>> t;
        for (int j = 0; j < 20; ++j)
            for (int i = 0; i < 20; ++i) {
                const float x = float(i), y = float(j);
                t.push_back({{x, y, 0}, {x + 1, y, 0}, {x + 1, y + 1, 0}});
                t.push_back({{x, y, 0}, {x + 1, y + 1, 0}, {x, y + 1, 0}});
                if ((i + j) % 7 == 0) t.push_back({{x, y, 0.5f}, {x + 0.5f, y + 0.5f, 0.5f}, {x + 1, y + 1, 0.5f}});
            }
        t.push_back({{-1e5f, -1e5f, 3}, {1e5f, -1e5f, 3}, {0, 1e5f, 3}});
        const auto tiny = make_soup(200, 22, 1e-3f);
        t.insert(t.end(), tiny.begin(), tiny.end());
        out.push_back({"sheet_degenerate_huge_tiny", canonical(t)});
    }
    {
        std::vector<Triangle<float>> dup = make_soup(500, 23, 15.0f);
        const std::size_t n = dup.size();
        for (std::size_t i = 0; i < n; ++i) dup.push_back(dup[i]);  // exact ties in t
        out.push_back({"duplicates", dup});
    }
    return out;
}

V random_dir(std::mt19937& rng) {
    std::normal_distribution<float> g;
    for (;;) {
        const V d{g(rng), g(rng), g(rng)};
        if (dot(d, d) > 1e-6f) return d;
    }
}

// Rays where wide traversal can go wrong: random, from inside the tree's boxes, axis-parallel with +-0
// components (origins on box planes), aimed at vertices and edge midpoints, starting on a surface,
// clipped and negative intervals, and intervals ending or starting exactly at the closest hit.
//
// The last rays (from *first_boundary on) are the boundary ones. There the oracle is not always the right
// reference: the watertight test's t carries an error relative to the triangle's size and the distances
// involved, not to t (t = -3e-9 for a ray that starts exactly on a face, whose exact t is 0; 2e-4 relative
// at t = 3 on a 2e5-wide triangle), while the box test is accurate to gamma(3) relative, so a box may
// rightly cull a hit that the triangle test reports just inside the interval. The binary path does the same
// (see the lead's notes); the tests accept exactly that: agreement with the binary path on those rays.
std::vector<Ray<float>> make_rays(const std::vector<Triangle<float>>& tris, std::uint32_t seed, std::size_t count,
                                  std::size_t* first_boundary = nullptr) {
    std::mt19937 rng(seed);
    std::uniform_real_distribution<float> u(0, 1);
    Aabb<float> box;
    for (const auto& t : tris) box.extend(t.bounds());
    const V e = box.extent();
    auto point = [&](float margin) {
        return V{box.lo.x - margin * e.x + u(rng) * e.x * (1 + 2 * margin), box.lo.y - margin * e.y + u(rng) * e.y * (1 + 2 * margin),
                 box.lo.z - margin * e.z + u(rng) * e.z * (1 + 2 * margin)};
    };
    std::uniform_int_distribution<std::size_t> tri(0, tris.size() - 1);
    std::vector<Ray<float>> rays;
    for (std::size_t i = 0; i < count; ++i) {
        const Triangle<float>& t = tris[tri(rng)];
        switch (i % 6) {
            case 0: rays.push_back({point(0.5f), 0, random_dir(rng), inf}); break;
            case 1: rays.push_back({point(0.0f), 0, random_dir(rng), inf}); break;
            case 2: {
                V org = point(0.2f);
                if (i % 4 == 0) org = {t.p1.x, org.y, t.p1.z};  // on box planes
                V dir{(i / 6) % 2 ? -0.0f : 0.0f, 0.0f, (i / 12) % 2 ? -0.0f : 0.0f};
                dir[(i / 6) % 3] = (i / 18) % 2 ? -1.0f : 1.0f;
                rays.push_back({org, 0, dir, inf});
                break;
            }
            case 3: {
                const V target = (i / 6) % 3 == 0 ? t.p0 : (i / 6) % 3 == 1 ? (t.p0 + t.p1) * 0.5f : t.centroid();
                const V from = point(0.5f);
                rays.push_back({from, 0, target - from, inf});
                break;
            }
            case 4: {
                // On the surface (a point inside a triangle), leaving in a random direction.
                const float a = u(rng), b = u(rng) * (1 - a);
                rays.push_back({t.p0 + (t.p1 - t.p0) * a + (t.p2 - t.p0) * b, 0, random_dir(rng), inf});
                break;
            }
            default: {
                Ray<float> r{point(0.3f), 0, random_dir(rng), inf};
                const float len = length(e) / length(r.dir);
                switch ((i / 6) % 4) {
                    case 0: r.tmin = u(rng) * len * 0.5f; r.tmax = r.tmin + u(rng) * len; break;
                    case 1: r.tmin = -inf; break;
                    case 2: r.tmin = -u(rng) * len; r.tmax = u(rng) * len; break;
                    default: r.tmax = 0; break;  // an empty interval
                }
                rays.push_back(r);
            }
        }
    }
    // The closest hit exactly at an end of the (open) interval: it must be filtered.
    const std::size_t base = rays.size();
    if (first_boundary) *first_boundary = base;
    for (std::size_t i = 0; i < base; i += 7) {
        const Hit<float> h = oracle_intersect<float>(tris, rays[i]);
        if (!h.found()) continue;
        Ray<float> r = rays[i];
        r.tmax = h.t;
        rays.push_back(r);
        r.tmax = std::nextafter(h.t, inf);
        rays.push_back(r);
        r = rays[i];
        r.tmin = h.t;
        rays.push_back(r);
    }
    return rays;
}

TEST(WideTraverse, EveryLayoutAndIsaAgreesWithTheOracle) {
    for (const Scene& s : scenes()) {
        std::size_t first_boundary = 0;
        const std::vector<Ray<float>> rays = make_rays(s.tris, 31, 1200, &first_boundary);
        std::vector<Hit<float>> want(rays.size());
        std::vector<bool> want_occ(rays.size());
        for (std::size_t i = 0; i < rays.size(); ++i) {
            want[i] = oracle_intersect<float>(s.tris, rays[i]);
            want_occ[i] = oracle_occluded<float>(s.tris, rays[i]);
        }
        for (std::size_t leaf : {std::size_t{1}, std::size_t{4}, std::size_t{16}}) {
            const Trees trees(s.tris, leaf);
            std::size_t binary_only = 0;  // boundary rays where oracle and binary path disagree
            each_layout(trees, [&](const char* layout, const auto& bvh) {
                for (Isa isa : isas()) {
                    int failures = 0;
                    for (std::size_t i = 0; i < rays.size() && failures < 5; ++i) {
                        const Hit<float> got = intersect(bvh, rays[i], nullptr, isa);
                        std::string problem = compare_hits<float>(s.tris, rays[i], got, want[i]);
                        const bool occ = occluded(bvh, rays[i], nullptr, isa);
                        bool occ_ok = occ == want_occ[i];
                        if (i >= first_boundary && (!problem.empty() || !occ_ok)) {
                            const Hit<float> bin = intersect<float>(trees.binary.bvh, trees.binary.triangles, rays[i]);
                            problem = compare_hits<float>(s.tris, rays[i], got, bin);
                            occ_ok = occ == occluded<float>(trees.binary.bvh, trees.binary.triangles, rays[i]);
                            binary_only += problem.empty() && occ_ok;
                        }
                        if (problem.empty() && occ_ok && !std::isnan(got.t)) continue;
                        ++failures;
                        ADD_FAILURE() << s.name << " " << layout << " leaf " << leaf << " " << name(isa) << " ray " << i << ": "
                                      << (problem.empty() ? "occluded differs" : problem);
                    }
                }
            });
            // Such rays are few (at most 5% of the boundary rays, per layout and ISA; a bug would show on many).
            EXPECT_LE(binary_only, (rays.size() - first_boundary) * 3 * isas().size() / 20) << s.name;
        }
    }
}

// The node test against math/ray_box.hpp's, box by box (the scalar family: the SIMD families run the same body
// on lanes with the same IEEE operations): a ray starting at tmin >= 0 takes its far distances with a widened
// reciprocal, so it must accept every box ray_box.hpp accepts; other rays must get exactly its answers. Boxes
// that make rounding matter: far from the origin, flat on an axis, grazed along a face or an edge, holding
// the ray's origin on a plane, with +-0 direction components.
TEST(WideTraverse, NodeBoxTestAcceptsEveryBoxTheSlabTestAccepts) {
    using Lanes = detail::wide_scalar::Lanes<8>;
    std::mt19937 rng(11);
    std::uniform_real_distribution<float> u(-1, 1);
    std::uniform_int_distribution<int> pick(0, 7);
    std::size_t accepted = 0, extra = 0, checked = 0;
    for (int round = 0; round < 40000; ++round) {
        const float scale = std::ldexp(1.0f, pick(rng) * 3 - 6);  // 2^-6 .. 2^15
        const V offset = V{u(rng), u(rng), u(rng)} * (scale * float(pick(rng)));
        WideNode<8> node;
        Aabb<float> boxes[8];
        for (std::size_t l = 0; l < 8; ++l) {
            V a = offset + V{u(rng), u(rng), u(rng)} * scale, b = offset + V{u(rng), u(rng), u(rng)} * scale;
            if (l % 3 == 0) b[l % 3] = a[l % 3];  // flat
            boxes[l] = Aabb<float>{min(a, b), max(a, b)};
            for (std::size_t ax = 0; ax < 3; ++ax) {
                node.bounds[ax][l] = boxes[l].lo[ax];
                node.bounds[ax + 3][l] = boxes[l].hi[ax];
            }
        }
        // Aim at a point on a face (or an edge) of one box, from a point outside or on a plane of it.
        const Aabb<float>& target = boxes[std::size_t(pick(rng))];
        V aim;
        for (std::size_t ax = 0; ax < 3; ++ax) aim[ax] = target.lo[ax] + (u(rng) * 0.5f + 0.5f) * (target.hi[ax] - target.lo[ax]);
        aim[std::size_t(pick(rng)) % 3] = pick(rng) % 2 ? target.lo[std::size_t(round % 3)] : target.hi[std::size_t(round % 3)];
        if (round % 5 == 0) aim[(std::size_t(round) + 1) % 3] = target.hi[(std::size_t(round) + 1) % 3];
        V org = offset + V{u(rng), u(rng), u(rng)} * (scale * 4.0f);
        if (round % 7 == 0) org[std::size_t(round) % 3] = target.lo[std::size_t(round) % 3];  // on a plane
        V dir = aim - org;
        if (round % 11 == 0) dir[std::size_t(round) % 3] = round % 2 ? -0.0f : 0.0f;
        if (!(dot(dir, dir) > 0.0f)) continue;
        Ray<float> ray{org, 0.0f, dir, inf};
        switch (round % 4) {
            case 1: ray.tmax = 1.0f; break;                    // ends at the aimed point
            case 2: ray.tmin = -1.0f; ray.tmax = 2.0f; break;  // starts behind the origin
            case 3: ray.tmin = 0.25f * u(rng) + 0.25f; break;
            default: break;
        }
        const float box_tmax = detail::wide_scalar::widened_tmax(ray.tmax);
        const detail::WideRay r(ray);
        const detail::wide_scalar::SlabRay<Lanes> slab(r, ray.tmin);
        Lanes::vf tn;
        const unsigned mask = detail::wide_scalar::hit_children<Lanes>(node, r, slab, Lanes::set1(box_tmax), tn);
        const RayBoxPrecomputed<float> rb(ray);
        for (std::size_t l = 0; l < 8; ++l) {
            const bool reference = intersect_box(rb, boxes[l], ray.tmin, box_tmax) != inf;
            const bool got = (mask >> l) & 1u;
            ++checked;
            accepted += reference;
            if (ray.tmin >= 0.0f) {
                ASSERT_TRUE(got || !reference) << "round " << round << " lane " << l << ": a box the slab test accepts was rejected";
                extra += got && !reference;
            } else {
                ASSERT_EQ(got, reference) << "round " << round << " lane " << l << ": a ray starting behind its origin";
            }
        }
    }
    EXPECT_GT(accepted, checked / 20);  // the rays do meet their boxes
    EXPECT_LT(extra, checked / 1000);   // and the widening adds a rounding or two, not whole boxes
}

TEST(WideTraverse, EmptyMeshMissesEverything) {
    const Trees trees(std::vector<Triangle<float>>{});
    const Ray<float> r{{0, 0, 0}, 0, {1, 0, 0}, inf};
    each_layout(trees, [&](const char*, const auto& bvh) {
        for (Isa isa : isas()) {
            const Hit<float> h = intersect(bvh, r, nullptr, isa);
            EXPECT_FALSE(h.found());
            EXPECT_EQ(h.t, inf);
            EXPECT_FALSE(occluded(bvh, r, nullptr, isa));
        }
    });
}

// Non-finite origins and directions miss, in every layout and kernel, and never read past the tree (an
// empty lane's infinite box is what keeps traversal out of it, and NaN slab distances would not).
TEST(WideTraverse, NonFiniteRaysMissWithoutReadingOutOfBounds) {
    const Trees trees(make_soup(2000, 1));
    const float nan = std::numeric_limits<float>::quiet_NaN();
    std::vector<Ray<float>> rays;
    for (float bad : {nan, inf, -inf})
        for (int axis = 0; axis < 3; ++axis) {
            Ray<float> o{{0, 0, 0}, 0, {1, 1, 1}, inf}, d = o;
            o.org[std::size_t(axis)] = bad;
            d.dir[std::size_t(axis)] = bad;
            rays.push_back(o);
            rays.push_back(d);
        }
    rays.push_back(Ray<float>{{nan, nan, nan}, 0, {nan, nan, nan}, inf});
    each_layout(trees, [&](const char* layout, const auto& bvh) {
        for (Isa isa : isas())
            for (const Ray<float>& r : rays) {
                EXPECT_FALSE(intersect(bvh, r, nullptr, isa).found()) << layout;
                EXPECT_FALSE(occluded(bvh, r, nullptr, isa)) << layout;
            }
    });
}

TEST(WideTraverse, RaysFromInsideClosedSpheresAlwaysHit) {
    const Trees trees(make_sphere(4, {0, 0, 0}, 10).triangles());
    std::mt19937 rng(5);
    each_layout(trees, [&](const char* layout, const auto& bvh) {
        for (Isa isa : isas())
            for (int i = 0; i < 3000; ++i) {
                const Ray<float> r{{0.5f, -0.25f, 1}, 0, random_dir(rng), inf};
                ASSERT_TRUE(intersect(bvh, r, nullptr, isa).found()) << layout << " " << name(isa) << " escaped";
                ASSERT_TRUE(occluded(bvh, r, nullptr, isa)) << layout << " " << name(isa);
            }
    });
}

// Counters: the same per ray for every kernel family (same arithmetic, same order), nodes >= 1 for a hit,
// prims >= 1 for a hit, and prims within the mesh; the batch fills the same values.
TEST(WideTraverse, CountersAreSaneAndIsaIndependent) {
    const Scene s = scenes()[0];
    const Trees trees(s.tris);
    const std::vector<Ray<float>> rays = make_rays(s.tris, 41, 600);
    ThreadPool pool(2);
    each_layout(trees, [&](const char* layout, const auto& bvh) {
        std::vector<TraversalCounters> first(rays.size());
        for (Isa isa : isas()) {
            std::vector<Hit<float>> hits(rays.size());
            std::vector<TraversalCounters> batch(rays.size());
            intersect_batch(bvh, rays, hits, &pool, {}, batch, isa);
            for (std::size_t i = 0; i < rays.size(); ++i) {
                TraversalCounters c;
                const Hit<float> h = intersect(bvh, rays[i], &c, isa);
                ASSERT_EQ(h.prim, hits[i].prim);
                ASSERT_EQ(c.nodes_visited, batch[i].nodes_visited) << layout;
                ASSERT_EQ(c.prims_tested, batch[i].prims_tested) << layout;
                if (h.found()) {
                    EXPECT_GE(c.nodes_visited, 2u) << layout;  // the root and a leaf
                    EXPECT_GE(c.prims_tested, 1u) << layout;
                }
                EXPECT_LE(c.prims_tested, s.tris.size()) << layout;
                if (isa == isas().front()) {
                    first[i] = c;
                } else {
                    EXPECT_EQ(c.nodes_visited, first[i].nodes_visited) << layout << " " << name(isa) << " ray " << i;
                    EXPECT_EQ(c.prims_tested, first[i].prims_tested) << layout << " " << name(isa) << " ray " << i;
                }
            }
        }
    });
}

// Batches equal single rays, on one thread and on two; several threads query one structure at once.
TEST(WideTraverse, BatchesAndConcurrentQueries) {
    const Scene s = scenes()[1];
    ThreadPool pool(2);
    const Trees trees(s.tris, 4, &pool);
    const std::vector<Ray<float>> rays = make_rays(s.tris, 51, 3000);
    each_layout(trees, [&](const char* layout, const auto& bvh) {
        std::vector<Hit<float>> single(rays.size());
        std::unique_ptr<bool[]> single_occ(new bool[rays.size()]);
        for (std::size_t i = 0; i < rays.size(); ++i) {
            single[i] = intersect(bvh, rays[i]);
            single_occ[i] = occluded(bvh, rays[i]);
        }
        for (std::size_t threads : {std::size_t{1}, std::size_t{0}}) {
            std::vector<Hit<float>> hits(rays.size());
            std::unique_ptr<bool[]> occ(new bool[rays.size()]);
            intersect_batch(bvh, rays, hits, &pool, {threads, 64});
            occluded_batch(bvh, rays, std::span(occ.get(), rays.size()), &pool, {threads, 64});
            for (std::size_t i = 0; i < rays.size(); ++i) {
                ASSERT_EQ(hits[i].prim, single[i].prim) << layout;
                ASSERT_EQ(hits[i].t, single[i].t) << layout;
                ASSERT_EQ(occ[i], single_occ[i]) << layout;
            }
        }
        std::vector<std::thread> workers;
        std::vector<int> bad(3, 0);
        for (int w = 0; w < 3; ++w)
            workers.emplace_back([&, w] {
                for (std::size_t i = std::size_t(w); i < rays.size(); i += 3)
                    bad[std::size_t(w)] += intersect(bvh, rays[i]).prim != single[i].prim || occluded(bvh, rays[i]) != single_occ[i];
            });
        for (auto& t : workers) t.join();
        EXPECT_EQ(bad[0] + bad[1] + bad[2], 0) << layout;
    });
    std::vector<Hit<float>> hits(2);
    EXPECT_THROW(intersect_batch(trees.w8, rays, hits, &pool), std::invalid_argument);
}

// The shared meshes: wide results equal the binary path's (and the binary path is the oracle's, checked in
// test_traverse) on a sample of camera-like and random rays.
TEST(WideTraverse, SharedMeshesMatchTheBinaryPath) {
    ThreadPool pool(2);
    for (const std::string name_ : {"bunny", "sponza_crytek", "dragon"}) {
        const auto mesh = load_shared(name_);
        if (!mesh) GTEST_SKIP() << name_ << " not found";
        const std::vector<Triangle<float>> tris = mesh->triangles();
        const Trees trees(tris, 4, &pool);
        Aabb<float> box;
        for (const auto& t : tris) box.extend(t.bounds());
        std::mt19937 rng(61);
        std::uniform_real_distribution<float> u(0, 1);
        const V eye = box.center() + V{0.9f, 0.6f, 1.4f} * (length(box.extent()) * 0.8f);
        std::vector<Ray<float>> rays;
        const std::size_t count = name_ == std::string("dragon") ? 20000 : 40000;
        for (std::size_t i = 0; i < count; ++i) {
            const V target{box.lo.x + u(rng) * box.extent().x, box.lo.y + u(rng) * box.extent().y, box.lo.z + u(rng) * box.extent().z};
            if (i % 2) rays.push_back({eye, 0, target - eye, inf});                // camera-like
            else rays.push_back({target, 0, random_dir(rng), inf});                // from inside, incoherent
        }
        std::vector<Hit<float>> want(rays.size());
        intersect_batch<float>(trees.binary.bvh, trees.binary.triangles, rays, want, &pool);
        std::unique_ptr<bool[]> want_occ(new bool[rays.size()]), occ(new bool[rays.size()]);
        occluded_batch<float>(trees.binary.bvh, trees.binary.triangles, rays, std::span(want_occ.get(), rays.size()), &pool);
        each_layout(trees, [&](const char* layout, const auto& bvh) {
            for (Isa isa : isas()) {
                std::vector<Hit<float>> got(rays.size());
                intersect_batch(bvh, rays, got, &pool, {}, {}, isa);
                occluded_batch(bvh, rays, std::span(occ.get(), rays.size()), &pool, {}, {}, isa);
                std::size_t bad = 0;
                for (std::size_t i = 0; i < rays.size(); ++i) {
                    const bool same = got[i].t == want[i].t && got[i].found() == want[i].found() && occ[i] == want_occ[i] &&
                                      (got[i].prim == want[i].prim ||
                                       (got[i].found() && watertight_hit(tris[got[i].prim], rays[i]).value_or(TriangleHit<float>{0, 0, 0}).t == got[i].t));
                    if (!same && bad++ < 3)
                        ADD_FAILURE() << name_ << " " << layout << " " << name(isa) << " ray " << i << ": prim " << got[i].prim
                                      << " t " << got[i].t << ", binary prim " << want[i].prim << " t " << want[i].t;
                }
                EXPECT_EQ(bad, 0u) << name_ << " " << layout << " " << name(isa);
            }
        });
    }
}

TEST(WideTraverse, ForcingAnUnsupportedIsaThrowsAndBestResolves) {
    EXPECT_NE(resolve(Isa::best), Isa::best);
    EXPECT_TRUE(cpu_supports(resolve(Isa::best)));
    for (Isa isa : {Isa::avx2, Isa::avx512})
        if (!cpu_supports(isa)) {
            EXPECT_THROW((void)resolve(isa), std::invalid_argument);
        }
}

}  // namespace
