// update/vertex_refit.hpp: a refit from vertex positions through a VertexRefitMap makes what refit(mesh,
// make_triangles(vertices, faces)) makes (the blocks and the binary form bit for bit, the wide boxes equal),
// canonicalises zero-area faces as make_triangles does, and refuses bad input before changing anything.
#include <gtest/gtest.h>

#include <algorithm>
#include <array>
#include <chrono>
#include <cmath>
#include <cstdint>
#include <cstdio>
#include <cstring>
#include <limits>
#include <random>
#include <vector>

#include "boxwood/mesh_bvh.hpp"
#include "boxwood/update/vertex_refit.hpp"
#include "boxwood/extern_templates.hpp"
#include "oracle.hpp"
#include "scenes.hpp"
#include "tree_check.hpp"

namespace {

using namespace boxwood;
using namespace boxwood::test;

std::vector<float> flat(const std::vector<std::array<float, 3>>& v) {
    std::vector<float> out;
    out.reserve(v.size() * 3);
    for (const auto& p : v) out.insert(out.end(), p.begin(), p.end());
    return out;
}

std::vector<Triangle<float>> triangles_of(const std::vector<float>& xyz, const std::vector<std::array<std::int64_t, 3>>& faces,
                                          ThreadPool* pool = nullptr) {
    return make_triangles<float>(
        xyz.size() / 3, [&](std::size_t i) { return std::array<float, 3>{xyz[3 * i], xyz[3 * i + 1], xyz[3 * i + 2]}; },
        faces.size(), [&](std::size_t i) { return faces[i]; }, pool);
}

VertexRefitMap map_of(const MeshBvh<float>& mesh, std::size_t vertex_count, const std::vector<std::array<std::int64_t, 3>>& faces) {
    return make_vertex_refit_map(mesh, vertex_count, faces.size(), [&](std::size_t i) { return faces[i]; });
}

// The vertices moved by a wave and noise, deterministic in seed.
std::vector<float> moved(const std::vector<float>& xyz, float amplitude, std::uint32_t seed) {
    std::mt19937 rng(seed);
    std::uniform_real_distribution<float> u(-amplitude, amplitude);
    std::vector<float> out(xyz.size());
    for (std::size_t i = 0; i < xyz.size(); i += 3) {
        out[i] = xyz[i] + amplitude * std::sin(3 * xyz[i + 1]);
        out[i + 1] = xyz[i + 1] + u(rng);
        out[i + 2] = xyz[i + 2] + amplitude * std::cos(2 * xyz[i]);
    }
    return out;
}

// A sphere with zero-area faces mixed in: faces that repeat a vertex in every position (so canonical_degenerate
// reorders some of them), and faces over three collinear points. Leaves of every size, so padding lanes and
// blocks whose lane 0 is zero-area both occur.
IndexedMesh degenerate_mix(int subdivisions) {
    IndexedMesh m = make_sphere(subdivisions);
    const std::size_t proper = m.faces.size();
    std::mt19937 rng(5);
    std::uniform_int_distribution<std::int64_t> vertex(0, std::int64_t(m.vertices.size()) - 1);
    for (std::size_t k = 0; k < proper / 3; ++k) {
        const std::int64_t a = vertex(rng), b = vertex(rng);
        switch (k % 5) {
            case 0: m.faces.push_back({a, a, b}); break;
            case 1: m.faces.push_back({b, a, a}); break;
            case 2: m.faces.push_back({a, b, a}); break;
            case 3: m.faces.push_back({a, a, a}); break;
            default: {  // three collinear points: a, the midpoint of a and b, b (in shuffled order)
                const auto& p = m.vertices[std::size_t(a)];
                const auto& q = m.vertices[std::size_t(b)];
                m.vertices.push_back({(p[0] + q[0]) * 0.5f, (p[1] + q[1]) * 0.5f, (p[2] + q[2]) * 0.5f});
                m.faces.push_back({std::int64_t(m.vertices.size()) - 1, b, a});
            }
        }
    }
    std::shuffle(m.faces.begin(), m.faces.end(), rng);
    return m;
}

// A mesh, its flat vertices, its tree and the tree's vertex refit map.
struct Refittable {
    IndexedMesh m;
    std::vector<float> xyz;
    MeshBvh<float> mesh;
    VertexRefitMap map;
    explicit Refittable(IndexedMesh in)
        : m(std::move(in)), xyz(flat(m.vertices)), mesh(build_mesh_bvh<float>(triangles_of(xyz, m.faces))),
          map(map_of(mesh, m.vertices.size(), m.faces)) {}
};

// The midpoint faces move off their line under a non-linear motion; an affine one keeps them collinear only
// up to rounding. Either way the refits must agree.
void expect_same_mesh(const MeshBvh<float>& got, const MeshBvh<float>& want) {
    ASSERT_TRUE(same_tree(got.bvh, want.bvh));
    ASSERT_EQ(got.triangles.size(), want.triangles.size());
    ASSERT_EQ(std::memcmp(got.triangles.data(), want.triangles.data(), got.triangles.size() * sizeof(Triangle<float>)), 0);
    ASSERT_EQ(got.wide.blocks.size(), want.wide.blocks.size());
    for (std::size_t k = 0; k < got.wide.blocks.size(); ++k)
        ASSERT_EQ(std::memcmp(&got.wide.blocks[k], &want.wide.blocks[k], sizeof(TriangleBlock)), 0) << "block " << k;
    ASSERT_EQ(got.wide.nodes.size(), want.wide.nodes.size());
    for (std::size_t i = 0; i < got.wide.nodes.size(); ++i)
        for (std::size_t l = 0; l < 8; ++l) {
            ASSERT_EQ(got.wide.nodes[i].child[l], want.wide.nodes[i].child[l]);
            for (std::size_t r = 0; r < 6; ++r)  // == : +0 and -0 may meet in another order
                ASSERT_EQ(got.wide.nodes[i].bounds[r][l], want.wide.nodes[i].bounds[r][l]) << i << " " << l << " " << r;
        }
}

TEST(VertexRefit, EqualsRefitFromTriangles) {
    ThreadPool pool(3);
    for (const IndexedMesh& m : {make_sphere(5, {1, 2, 3}, 4), degenerate_mix(4), degenerate_mix(6)}) {
        const std::vector<float> xyz = flat(m.vertices);
        for (ThreadPool* p : {static_cast<ThreadPool*>(nullptr), &pool}) {
            const MeshBvh<float> built = build_mesh_bvh<float>(triangles_of(xyz, m.faces), {}, p);
            const VertexRefitMap map = map_of(built, m.vertices.size(), m.faces);
            ASSERT_EQ(map.max_vertex, m.vertices.size() - 1);  // the last vertex is read (in bounds: ASan)
            ASSERT_FALSE(map.top.empty());  // the collapse's layout: subtrees swept one by one
            VertexRefitMap unplanned = map;  // the other path: leaves first, then the inner slots
            unplanned.subtrees.clear();
            unplanned.top.clear();
            MeshBvh<float> mesh = built, want = built, other = built;
            for (int frame = 0; frame < 4; ++frame) {
                // Frame 0 is the mesh as built; then larger and larger motions, and an affine one.
                std::vector<float> v = frame == 0 ? xyz : moved(xyz, 0.05f * float(frame), std::uint32_t(frame));
                if (frame == 3)
                    for (std::size_t i = 0; i < v.size(); ++i) v[i] = 1.5f * xyz[i] + (i % 3 == 1 ? -2.0f : 0.25f);
                refit<float>(want, triangles_of(v, m.faces), p);
                refit_vertices(mesh, map, v, p);
                expect_same_mesh(mesh, want);
                refit_vertices(other, unplanned, v, p);
                expect_same_mesh(other, want);
            }
        }
    }
}

TEST(VertexRefit, ZeroAreaLanesAndPaddingAreCovered) {
    // The cases the fill treats apart, present in the mesh EqualsRefitFromTriangles refits.
    const IndexedMesh m = degenerate_mix(6);
    const MeshBvh<float> mesh = build_mesh_bvh<float>(triangles_of(flat(m.vertices), m.faces));
    std::size_t reordered_first_with_padding = 0, padded = 0;
    for (const TriangleBlock& b : mesh.wide.blocks) {
        const bool padding = b.prim[3] == invalid_id;
        padded += padding;
        const auto& f = m.faces[b.prim[0]];
        const Vec3<float> first{m.vertices[std::size_t(f[0])][0], m.vertices[std::size_t(f[0])][1], m.vertices[std::size_t(f[0])][2]};
        // Lane 0 canonicalised to another first point: the padding must follow it.
        reordered_first_with_padding += padding && !(b.triangle(0).p0 == first);
    }
    EXPECT_GT(padded, 0u);
    EXPECT_GT(reordered_first_with_padding, 0u);
}

TEST(VertexRefit, WideOnlyLeavesTheBinaryFormAndTraces) {
    Refittable r(degenerate_mix(5));
    const IndexedMesh& m = r.m;
    const std::vector<float>& xyz = r.xyz;
    const VertexRefitMap& map = r.map;
    MeshBvh<float>& mesh = r.mesh;
    const MeshBvh<float> built = mesh;
    const std::vector<float> v = moved(xyz, 0.1f, 3);
    const std::vector<Triangle<float>> tris = triangles_of(v, m.faces);
    refit_wide_vertices(mesh.wide, map, v);
    EXPECT_TRUE(same_tree(mesh.bvh, built.bvh));
    EXPECT_EQ(std::memcmp(mesh.triangles.data(), built.triangles.data(), built.triangles.size() * sizeof(Triangle<float>)), 0);
    std::mt19937 rng(7);
    std::uniform_real_distribution<float> u(-2.0f, 2.0f);
    for (int k = 0; k < 300; ++k) {
        Ray<float> ray;
        ray.org = {u(rng), u(rng), u(rng)};
        ray.dir = Vec3<float>{u(rng), u(rng), u(rng)} - ray.org;
        ASSERT_EQ(compare_with_oracle<float>(tris, ray, intersect(mesh.wide, ray)), "") << "ray " << k;
    }
    refit_binary_from_wide(mesh, map);
    MeshBvh<float> want = built;
    refit<float>(want, tris);
    expect_same_mesh(mesh, want);
}

#if BOXWOOD_X86
// The float filter that spares most lanes the exact zero-area test never passes a lane is_degenerate calls
// zero-area: triangles that are exactly or nearly collinear, at every scale from subnormal to huge, and with
// coordinates of far-apart exponents.
TEST(VertexRefit, FilterNeverPassesAZeroAreaTriangle) {
    std::mt19937 rng(11);
    std::uniform_real_distribution<float> u(-1.0f, 1.0f);
    std::uniform_int_distribution<int> scale_exp(-140, 120), pick(0, 5);
    std::size_t degenerate = 0, plain_count = 0, passed = 0;
    for (int trial = 0; trial < 200000; ++trial) {
        __m128 rows[3][3];
        Triangle<float> lane[4];
        bool plain[4];  // clearly proper, at a scale where nothing underflows or overflows
        for (int l = 0; l < 4; ++l) {
            const int e = scale_exp(rng);
            const float s = std::ldexp(1.0f, e);
            const Vec3<float> p{u(rng) * s, u(rng) * s, u(rng) * s}, d{u(rng) * s, u(rng) * s, u(rng) * s};
            const float a = u(rng), b = u(rng);
            Triangle<float> t;
            const int c = pick(rng);
            plain[l] = c == 5 && e > -40 && e < 40;
            switch (c) {
                case 0: t = {p, p + d * a, p + d * b}; break;                                 // collinear, rounded
                case 1: t = {p, p, p + d}; break;                                             // a repeated point
                case 2: t = {p, p + d, p + d * 2.0f}; break;                                  // collinear, exact steps
                case 3: t = {p, p + d, p + d + Vec3<float>{0, 0, std::ldexp(1.0f, -149)}}; break;  // one subnormal off
                case 4: t = {p * 1e20f, p * 1e20f + d, p * 1e20f - d * a}; break;             // far-apart exponents
                default: t = {p, p + d, p + Vec3<float>{d.y, d.z, d.x}}; break;              // proper
            }
            lane[l] = t;
        }
        for (int k = 0; k < 3; ++k)
            for (int a = 0; a < 3; ++a) {
                alignas(16) float r[4];
                for (int l = 0; l < 4; ++l) r[l] = (k == 0 ? lane[l].p0 : k == 1 ? lane[l].p1 : lane[l].p2)[a];
                rows[k][a] = _mm_load_ps(r);
            }
        const unsigned sure = detail::surely_proper(rows);
        for (int l = 0; l < 4; ++l) {
            const bool flat = is_degenerate(lane[l]);
            degenerate += flat;
            plain_count += plain[l];
            passed += plain[l] && ((sure >> l) & 1u);
            ASSERT_FALSE(flat && ((sure >> l) & 1u)) << "trial " << trial << " lane " << l;
        }
    }
    // The hard cases are there, and the filter passes the plainly proper lanes.
    EXPECT_GT(degenerate, 100000u);
    EXPECT_GT(plain_count, 10000u);
    EXPECT_GE(double(passed), 0.99 * double(plain_count));
}
#endif

TEST(VertexRefit, BadVerticesChangeNothing) {
    Refittable r(make_sphere(4));
    const std::vector<float>& xyz = r.xyz;
    const VertexRefitMap& map = r.map;
    MeshBvh<float>& mesh = r.mesh;
    const MeshBvh<float> built = mesh;
    for (const float bad : {std::numeric_limits<float>::quiet_NaN(), std::numeric_limits<float>::infinity()}) {
        std::vector<float> v = moved(xyz, 0.1f, 1);
        v[3 * 17 + 1] = bad;
        v[3 * 40] = bad;
        try {
            refit_vertices(mesh, map, v);
            FAIL() << "no error";
        } catch (const InputError& e) {
            EXPECT_EQ(e.field(), "vertices");
            EXPECT_EQ(e.index(), 17u);
            EXPECT_NE(std::string(e.what()).find("vertices[17]"), std::string::npos) << e.what();
        }
        expect_same_mesh(mesh, built);
    }
    // Too few vertices for the faces, a ragged array, a map of another tree.
    std::vector<float> few(xyz.begin(), xyz.end() - 3);
    EXPECT_THROW(refit_vertices(mesh, map, few), InputError);
    std::vector<float> ragged(xyz.begin(), xyz.end() - 1);
    EXPECT_THROW(refit_vertices(mesh, map, ragged), InputError);
    const IndexedMesh other = make_sphere(3);
    const MeshBvh<float> other_mesh = build_mesh_bvh<float>(triangles_of(flat(other.vertices), other.faces));
    EXPECT_THROW(refit_vertices(mesh, map_of(other_mesh, other.vertices.size(), other.faces), xyz), std::invalid_argument);
    expect_same_mesh(mesh, built);
}

TEST(VertexRefit, MapRefusesWhatItCannotServe) {
    const IndexedMesh m = make_sphere(4);
    const std::vector<float> xyz = flat(m.vertices);
    const MeshBvh<float> mesh = build_mesh_bvh<float>(triangles_of(xyz, m.faces));
    // A face out of range (the first bad one by index is named), and a face count of another mesh.
    auto faces = m.faces;
    faces[30][2] = std::int64_t(m.vertices.size());
    faces[90][0] = -1;
    try {
        (void)map_of(mesh, m.vertices.size(), faces);
        FAIL() << "no error";
    } catch (const InputError& e) {
        EXPECT_EQ(e.field(), "faces");
        EXPECT_EQ(e.index(), 30u);
    }
    faces = m.faces;
    faces.pop_back();
    EXPECT_THROW((void)map_of(mesh, m.vertices.size(), faces), InputError);
    // No wide form.
    BuildRecipe<float> binary_only;
    binary_only.wide = false;
    const MeshBvh<float> narrow = build_mesh_bvh<float>(triangles_of(xyz, m.faces), binary_only);
    EXPECT_THROW((void)map_of(narrow, m.vertices.size(), m.faces), std::invalid_argument);
    // A spatial split build that lists triangles more than once.
    const std::vector<Triangle<float>> soup = make_soup(3000, 3, 10.0f);
    std::vector<std::array<float, 3>> sv;
    std::vector<std::array<std::int64_t, 3>> sf;
    for (const Triangle<float>& t : soup) {
        for (const Vec3<float>& p : {t.p0, t.p1, t.p2}) sv.push_back({p.x, p.y, p.z});
        sf.push_back({std::int64_t(sv.size()) - 3, std::int64_t(sv.size()) - 2, std::int64_t(sv.size()) - 1});
    }
    // Long slivers across the box, so that the builder splits references.
    for (std::size_t i = 0; i < sv.size(); i += 9) sv[i] = {sv[i][0] * 0.1f, sv[i][1], 95.0f - sv[i][2]};
    BuildRecipe<float> sbvh;
    sbvh.builder = BuilderKind::spatial_split;
    const MeshBvh<float> split = build_mesh_bvh<float>(triangles_of(flat(sv), sf), sbvh);
    ASSERT_GT(split.triangles.size(), sf.size());
    EXPECT_THROW((void)map_of(split, sv.size(), sf), std::invalid_argument);
}

// The map made by the pool's threads is the serial one, field for field; the first bad face by index is named
// when bad faces lie in several chunks; a wide form that breaks the rules (an id twice, an id outside the
// mesh, padding in lane 0) is refused.
TEST(VertexRefit, MapFromThreadsEqualsTheSerialMap) {
    const IndexedMesh m = make_sphere(6);  // 32,768 faces: two chunks of faces
    ASSERT_GE(m.faces.size(), std::size_t{1} << 15);
    const std::vector<float> xyz = flat(m.vertices);
    ThreadPool pool(3);
    MeshBvh<float> mesh = build_mesh_bvh<float>(triangles_of(xyz, m.faces), {}, &pool);
    auto face = [&](const std::vector<std::array<std::int64_t, 3>>& faces) {
        return [&faces](std::size_t i) { return faces[i]; };
    };
    const VertexRefitMap serial = map_of(mesh, m.vertices.size(), m.faces);
    const VertexRefitMap threaded = make_vertex_refit_map(mesh, m.vertices.size(), m.faces.size(), face(m.faces), &pool);
    EXPECT_EQ(threaded.corners, serial.corners);
    EXPECT_EQ(threaded.lanes, serial.lanes);
    EXPECT_EQ(threaded.slots, serial.slots);
    EXPECT_EQ(threaded.max_vertex, serial.max_vertex);
    EXPECT_EQ(threaded.node_count, serial.node_count);
    ASSERT_EQ(threaded.subtrees.size(), serial.subtrees.size());
    for (std::size_t i = 0; i < serial.subtrees.size(); ++i) {
        EXPECT_EQ(threaded.subtrees[i].node, serial.subtrees[i].node);
        EXPECT_EQ(threaded.subtrees[i].begin, serial.subtrees[i].begin);
        EXPECT_EQ(threaded.subtrees[i].end, serial.subtrees[i].end);
    }
    EXPECT_EQ(threaded.top, serial.top);
    std::uint32_t top = 0;
    for (const auto& f : m.faces) top = std::max({top, std::uint32_t(f[0]), std::uint32_t(f[1]), std::uint32_t(f[2])});
    EXPECT_EQ(serial.max_vertex, top);
    auto faces = m.faces;
    faces[30000][1] = std::int64_t(m.vertices.size()) + 5;
    faces[20000][0] = -3;
    for (ThreadPool* p : {static_cast<ThreadPool*>(nullptr), &pool}) {
        try {
            (void)make_vertex_refit_map(mesh, m.vertices.size(), faces.size(), face(faces), p);
            FAIL() << "no error";
        } catch (const InputError& e) {
            EXPECT_EQ(e.field(), "faces");
            EXPECT_EQ(e.index(), 20000u);
            EXPECT_NE(std::string(e.what()).find("faces[20000]"), std::string::npos) << e.what();
        }
    }
    // Wide forms that no longer hold the binary slots one each.
    const WideMeshBvh<WideNode<8>> good = mesh.wide;
    for (int variant = 0; variant < 3; ++variant) {
        mesh.wide = good;
        TriangleBlock& block = mesh.wide.blocks[5];
        if (variant == 0) block.prim[1] = mesh.wide.blocks[9].prim[0];  // an id twice (and one missing)
        if (variant == 1) block.prim[2] = std::uint32_t(m.faces.size());  // outside the mesh
        if (variant == 2) block.prim[0] = invalid_id;  // padding in lane 0
        for (ThreadPool* p : {static_cast<ThreadPool*>(nullptr), &pool})
            EXPECT_THROW((void)make_vertex_refit_map(mesh, m.vertices.size(), m.faces.size(), face(m.faces), p),
                         std::logic_error)
                << "variant " << variant;
    }
}

TEST(VertexRefit, UpdateFromVerticesEqualsUpdateFromTriangles) {
    // The policy on a vertex refit decides and rebuilds as on a refit from triangles: the same actions, costs
    // and trees, frame after frame, with the map made again after each rebuild.
    const IndexedMesh m = degenerate_mix(5);
    const std::vector<float> xyz = flat(m.vertices);
    auto face = [&](std::size_t i) { return m.faces[i]; };
    MeshBvh<float> a = build_mesh_bvh<float>(triangles_of(xyz, m.faces));
    MeshBvh<float> b = a;
    UpdatePolicy<float>::Config config;
    config.refit_threshold = 1.05;
    UpdatePolicy<float> pa(a, config), pb(b, config);
    VertexRefitMap map = map_of(a, m.vertices.size(), m.faces);
    std::mt19937 rng(2);
    std::vector<UpdateAction> actions;
    for (int frame = 0; frame < 7; ++frame) {
        std::vector<float> v = moved(xyz, 0.01f * float(frame), std::uint32_t(frame));
        if (frame == 2 || frame == 5)  // a local crumple: the vertices near one point thrown about
            for (std::size_t i = 0; i < v.size(); i += 3)
                if (xyz[i] > 0.75f)
                    for (std::size_t axis = 0; axis < 3; ++axis)
                        v[i + axis] += std::uniform_real_distribution<float>(-0.6f, 0.6f)(rng);
        if (frame == 4)  // every vertex somewhere else
            for (std::size_t i = 0; i < v.size(); ++i) v[i] = std::uniform_real_distribution<float>(-1.0f, 1.0f)(rng);
        const UpdateReport ra = update_vertices(a, map, v, m.faces.size(), face, pa);
        const UpdateReport rb = update<float>(b, triangles_of(v, m.faces), pb);
        ASSERT_EQ(ra.action, rb.action) << "frame " << frame;
        ASSERT_EQ(ra.cost_after_refit, rb.cost_after_refit) << "frame " << frame;
        ASSERT_EQ(ra.cost_after, rb.cost_after) << "frame " << frame;
        expect_same_mesh(a, b);
        actions.push_back(ra.action);
        if (ra.action != UpdateAction::refit) map = map_of(a, m.vertices.size(), m.faces);
    }
    EXPECT_NE(std::find(actions.begin(), actions.end(), UpdateAction::refit), actions.end());
    EXPECT_NE(std::find(actions.begin(), actions.end(), UpdateAction::full_rebuild), actions.end());
    EXPECT_NE(std::find(actions.begin(), actions.end(), UpdateAction::partial_rebuild), actions.end());
}

TEST(VertexRefitShared, Dragon) {
    const auto m = load_shared("dragon");
    if (!m) GTEST_SKIP() << "dragon.ply not found";
    const std::vector<float> xyz = flat(m->vertices);
    ThreadPool pool(2), one(1);
    MeshBvh<float> mesh = build_mesh_bvh<float>(m->triangles(), {}, &pool);
    const VertexRefitMap map = map_of(mesh, m->vertices.size(), m->faces);
    MeshBvh<float> want = mesh;
    const std::vector<float> v = moved(xyz, 0.002f, 4);
    const std::vector<Triangle<float>> tris = triangles_of(v, m->faces);
    refit<float>(want, tris, &pool);
    refit_vertices(mesh, map, v, &pool);
    expect_same_mesh(mesh, want);
#if defined(__SANITIZE_ADDRESS__) || defined(__SANITIZE_THREAD__)
    GTEST_SKIP() << "timing skipped under sanitizers";
#endif
    // Timing, interleaved, median of 7: the wide form alone, then the binary form from it, against refit from
    // triangles (make_triangles included, as a vertex refit includes its checks).
    using clock = std::chrono::steady_clock;
    auto time = [](auto&& f) {
        const auto a = clock::now();
        f();
        return std::chrono::duration<double, std::milli>(clock::now() - a).count();
    };
    auto median = [](std::vector<double> t) {
        std::sort(t.begin(), t.end());
        return t[t.size() / 2];
    };
    for (ThreadPool* p : {&one, &pool}) {
        std::vector<double> wide_ms, binary_ms, full_ms;
        for (int rep = 0; rep < 7; ++rep) {
            const std::vector<float>& at = rep % 2 ? v : xyz;
            wide_ms.push_back(time([&] { refit_wide_vertices(mesh.wide, map, at, p); }));
            binary_ms.push_back(time([&] { refit_binary_from_wide(mesh, map, p); }));
            full_ms.push_back(time([&] { refit<float>(want, triangles_of(at, m->faces, p), p); }));
        }
        std::vector<double> map_ms;  // made again after every rebuild
        for (int rep = 0; rep < 5; ++rep)
            map_ms.push_back(time([&] {
                (void)make_vertex_refit_map(mesh, m->vertices.size(), m->faces.size(),
                                            [&](std::size_t i) { return m->faces[i]; }, p);
            }));
        std::printf("dragon, %zu thread(s): vertex refit of the wide form %.2f ms, binary form from it %.2f ms; "
                    "make_triangles + refit %.2f ms; the map %.2f ms\n",
                    p->size(), median(wide_ms), median(binary_ms), median(full_ms), median(map_ms));
    }
}

}  // namespace
