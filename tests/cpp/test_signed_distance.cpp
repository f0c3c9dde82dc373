// query/signed_distance.hpp and mesh_topology.hpp: on closed meshes (generated spheres, nested shells, the
// shared closed meshes) the three sign methods agree with each other and with the exact winding number away
// from the surface, and the magnitude is the brute-force distance; on an open mesh the methods are only
// required to be what their documentation says; topology and validation.
#include <gtest/gtest.h>

#include <cmath>
#include <limits>
#include <memory>
#include <string>
#include <thread>
#include <vector>

#include "boxwood/query/signed_distance.hpp"
#include "boxwood/extern_templates.hpp"
#include "convert.hpp"
#include "point_oracle.hpp"
#include "scenes.hpp"

namespace {

using namespace boxwood;
using namespace boxwood::test;

// Everything the three methods need, for one indexed mesh.
template <class T>
struct Fixture {
    std::vector<Vec3<T>> vertices;
    std::vector<Triangle<T>> tris;
    MeshBvh<T> mesh;
    MeshTopology topology;
    WindingData<T> winding;
    Pseudonormals<T> normals;

    explicit Fixture(const IndexedMesh& m) {
        for (const auto& v : m.vertices) vertices.push_back({T(v[0]), T(v[1]), T(v[2])});
        tris = make_triangles<T>(
            m.vertices.size(), [&](std::size_t i) { return m.vertices[i]; }, m.faces.size(),
            [&](std::size_t i) { return m.faces[i]; });
        mesh = build_mesh_bvh<T>(tris);
        topology = build_mesh_topology(m.vertices.size(), m.faces);
        winding = build_winding_data(mesh);
        normals = build_pseudonormals<T>(vertices, topology);
    }
    [[nodiscard]] SignSources<T> sources() const { return {&winding, &normals}; }
};

template <class T>
SignedDistanceConfig<T> config(SignMethod m) { return {m, {}, 3}; }

// Points off the surface by more than `margin` of the diagonal: every method must agree with the exact
// winding number (rounded), and |signed distance| must be the brute-force distance.
template <class T>
void check_closed(const IndexedMesh& m, std::size_t n, const std::string& name) {
    const Fixture<T> f(m);
    ASSERT_TRUE(f.topology.closed()) << name;
    const auto points = query_points_around<T>(std::span<const Triangle<T>>(f.tris), n, 51);
    Aabb<T> box;
    for (const auto& t : f.tris) box.extend(t.bounds());
    const double margin = 1e-4 * double(length(box.extent()));
    std::size_t inside = 0, checked = 0;
    for (std::size_t i = 0; i < points.size(); ++i) {
        const Vec3<T>& p = points[i];
        const auto [best, id] = oracle_closest(std::span<const Triangle<T>>(f.tris), p);
        const double d = std::sqrt(double(best));
        for (SignMethod method : {SignMethod::winding, SignMethod::pseudonormal, SignMethod::parity}) {
            const T sd = signed_distance(f.mesh, p, config<T>(method), f.sources());
            EXPECT_EQ(std::abs(sd), std::sqrt(best)) << name << " point " << i;
        }
        if (d < margin) continue;
        ++checked;
        const bool want = std::round(double(oracle_winding(std::span<const Triangle<T>>(f.tris), p))) != 0;
        inside += want;
        for (SignMethod method : {SignMethod::winding, SignMethod::pseudonormal, SignMethod::parity}) {
            EXPECT_EQ(contains(f.mesh, p, config<T>(method), f.sources()), want)
                << name << " method " << int(method) << " point " << i;
            EXPECT_EQ(signed_distance(f.mesh, p, config<T>(method), f.sources()) < 0, want)
                << name << " method " << int(method) << " point " << i;
        }
    }
    EXPECT_GT(inside, checked / 20) << name << ": too few inside points to test the sign";
}

template <class T>
class SignedDistanceTest : public ::testing::Test {};
using Scalars = ::testing::Types<float, double>;
TYPED_TEST_SUITE(SignedDistanceTest, Scalars);

TYPED_TEST(SignedDistanceTest, SpheresAgree) {
    check_closed<TypeParam>(make_sphere(4, {1, 2, 3}, 4), 800, "sphere");
    check_closed<TypeParam>(make_sphere(1, {0, 0, 0}, 1), 400, "coarse_sphere");
}

TYPED_TEST(SignedDistanceTest, DuplicatingTreeParityAndPseudonormal) {
    // A spatial-split tree lists triangles in several leaves: parity must count each crossing once, and the
    // pseudonormal method is unaffected (winding refuses such trees; see test_winding).
    using T = TypeParam;
    // A sphere stretched 30x along a diagonal direction: long triangles that spatial splits cut.
    IndexedMesh m = make_sphere(3, {0, 0, 0}, 1);
    for (auto& v : m.vertices) {
        const float x = v[0] * 30, y = v[1];
        v[0] = 0.6f * x - 0.8f * y;
        v[1] = 0.8f * x + 0.6f * y;
    }
    const Fixture<T> f(m);
    const MeshBvh<T> dup = build_mesh_bvh<T>(f.tris, duplicating_recipe<T>());
    ASSERT_GT(dup.triangles.size(), f.tris.size());
    const SignSources<T> src{nullptr, &f.normals};
    for (const Vec3<T>& p : query_points_around<T>(std::span<const Triangle<T>>(f.tris), 400, 53)) {
        const T want = signed_distance(f.mesh, p, config<T>(SignMethod::pseudonormal), f.sources());
        EXPECT_EQ(signed_distance(dup, p, config<T>(SignMethod::pseudonormal), src), want);
        if (std::abs(want) > T(1e-3)) {
            EXPECT_EQ(contains(dup, p, config<T>(SignMethod::parity), src), want < 0);
        }
    }
}

TYPED_TEST(SignedDistanceTest, SharedClosedMeshes) {
    for (const char* name : {"spot", "armadillo"}) {
        auto m = load_shared(name);
        if (!m) GTEST_SKIP() << "shared mesh " << name << " not found";
        check_closed<TypeParam>(*m, std::string(name) == "spot" ? 300 : 80, name);
    }
}

TYPED_TEST(SignedDistanceTest, OpenMeshWindingIsRobust) {
    using T = TypeParam;
    // A sphere with a few faces removed: winding still says inside at the centre; pseudonormal and parity
    // are allowed to fail there (documented), so only winding is checked.
    IndexedMesh m = make_sphere(3, {0, 0, 0}, 1);
    m.faces.erase(m.faces.begin(), m.faces.begin() + 6);
    const Fixture<T> f(m);
    EXPECT_FALSE(f.topology.closed());
    EXPECT_TRUE(contains(f.mesh, Vec3<T>{0, 0, 0}, config<T>(SignMethod::winding), f.sources()));
    EXPECT_FALSE(contains(f.mesh, Vec3<T>{3, 0, 0}, config<T>(SignMethod::winding), f.sources()));
    EXPECT_LT(signed_distance(f.mesh, Vec3<T>{0, 0, 0}, config<T>(SignMethod::winding), f.sources()), T(0));
}

TYPED_TEST(SignedDistanceTest, SurfacePointsAndDegenerateFaces) {
    using T = TypeParam;
    IndexedMesh m = make_sphere(3, {0, 0, 0}, 2);
    // A zero-area face on an existing edge (the mesh is then not closed; the pseudonormal method skips the
    // face, and the other methods never see it hit).
    m.faces.push_back({m.faces[0][0], m.faces[0][1], m.faces[0][0]});
    const Fixture<T> f(m);
    for (const auto& v : f.vertices)
        for (SignMethod method : {SignMethod::winding, SignMethod::pseudonormal, SignMethod::parity})
            EXPECT_EQ(signed_distance(f.mesh, v, config<T>(method), f.sources()), T(0));
    for (SignMethod method : {SignMethod::winding, SignMethod::pseudonormal, SignMethod::parity}) {
        EXPECT_TRUE(contains(f.mesh, Vec3<T>{T(0.1), T(0.2), T(-0.3)}, config<T>(method), f.sources()));
        EXPECT_GT(signed_distance(f.mesh, Vec3<T>{5, 0, 0}, config<T>(method), f.sources()), T(0));
    }
}

TYPED_TEST(SignedDistanceTest, BatchesThreadsAndValidation) {
    using T = TypeParam;
    const Fixture<T> f(make_sphere(4, {0, 0, 0}, 1));
    const auto points = query_points_around<T>(std::span<const Triangle<T>>(f.tris), 2000, 52);
    ThreadPool pool(4);
    for (SignMethod method : {SignMethod::winding, SignMethod::pseudonormal, SignMethod::parity}) {
        std::vector<T> out(points.size());
        signed_distance_batch<T>(f.mesh, points, out, &pool, {0, 32}, config<T>(method), f.sources());
        std::unique_ptr<bool[]> in(new bool[points.size()]);
        contains_batch<T>(f.mesh, points, std::span<bool>(in.get(), points.size()), &pool, {0, 32}, config<T>(method),
                          f.sources());
        std::vector<T> threaded(points.size());
        std::vector<std::thread> threads;
        for (std::size_t t = 0; t < 3; ++t)
            threads.emplace_back([&, t] {
                for (std::size_t i = t; i < points.size(); i += 3)
                    threaded[i] = signed_distance(f.mesh, points[i], config<T>(method), f.sources());
            });
        for (auto& th : threads) th.join();
        for (std::size_t i = 0; i < points.size(); ++i) {
            EXPECT_EQ(out[i], signed_distance(f.mesh, points[i], config<T>(method), f.sources()));
            EXPECT_EQ(threaded[i], out[i]);
            EXPECT_EQ(in[i], contains(f.mesh, points[i], config<T>(method), f.sources()));
        }
    }
    EXPECT_THROW((void)signed_distance(f.mesh, Vec3<T>{}, config<T>(SignMethod::winding)), std::invalid_argument);
    EXPECT_THROW((void)signed_distance(f.mesh, Vec3<T>{}, config<T>(SignMethod::pseudonormal)), std::invalid_argument);
    SignedDistanceConfig<T> even = config<T>(SignMethod::parity);
    even.parity_rays = 2;
    EXPECT_THROW((void)contains(f.mesh, Vec3<T>{}, even), std::invalid_argument);
    even.parity_rays = 9;
    EXPECT_THROW((void)contains(f.mesh, Vec3<T>{}, even), std::invalid_argument);
    std::vector<T> short_out(3);
    EXPECT_THROW(signed_distance_batch<T>(f.mesh, points, short_out, &pool, {}, config<T>(SignMethod::parity)),
                 std::invalid_argument);
    // Empty mesh: +inf, outside.
    const MeshBvh<T> empty = build_mesh_bvh<T>(std::span<const Triangle<T>>{});
    EXPECT_EQ(signed_distance(empty, Vec3<T>{}, config<T>(SignMethod::parity)), std::numeric_limits<T>::infinity());
}

TEST(MeshTopology, EdgesAndClosedness) {
    const IndexedMesh sphere = make_sphere(2);
    const MeshTopology t = build_mesh_topology(sphere.vertices.size(), sphere.faces);
    EXPECT_TRUE(t.closed());
    EXPECT_EQ(t.edges.size() * 2, sphere.faces.size() * 3);  // closed: every edge in two faces
    EXPECT_EQ(sphere.vertices.size() + sphere.faces.size() - t.edges.size(), 2u);  // Euler characteristic
    for (std::size_t f = 0; f < t.faces.size(); ++f)
        for (std::size_t k = 0; k < 3; ++k) {
            const auto& e = t.edges[t.face_edges[f][k]];
            const std::uint32_t a = t.faces[f][k], b = t.faces[f][(k + 1) % 3];
            EXPECT_EQ(e[0], std::min(a, b));
            EXPECT_EQ(e[1], std::max(a, b));
        }
    IndexedMesh flipped = sphere;
    std::swap(flipped.faces[3][0], flipped.faces[3][1]);
    EXPECT_FALSE(build_mesh_topology(flipped.vertices.size(), flipped.faces).closed());
    IndexedMesh bad = sphere;
    bad.faces[7][2] = std::int64_t(sphere.vertices.size());
    try {
        (void)build_mesh_topology(bad.vertices.size(), bad.faces);
        ADD_FAILURE() << "no throw";
    } catch (const std::invalid_argument& e) {
        EXPECT_NE(std::string(e.what()).find("faces[7]"), std::string::npos);
    }
}

}  // namespace
