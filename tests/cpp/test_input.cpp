// input.hpp: the API boundary. make_triangles and check_rays report the first bad element (field, index,
// a message naming it) and build nothing from bad input.
#include <gtest/gtest.h>

#include <array>
#include <cmath>
#include <cstdint>
#include <cstring>
#include <limits>
#include <string>
#include <vector>

#include "boxwood/input.hpp"
#include "boxwood/mesh_bvh.hpp"
#include "boxwood/extern_templates.hpp"

namespace {

using namespace boxwood;
constexpr double dnan = std::numeric_limits<double>::quiet_NaN();
constexpr double dinf = std::numeric_limits<double>::infinity();

template <class V>
struct Mesh {
    std::vector<std::array<V, 3>> vertices;
    std::vector<std::array<std::int64_t, 3>> faces;
};

// A valid grid mesh of n x n quads (2 n^2 faces, (n+1)^2 vertices).
template <class V>
Mesh<V> grid(int n) {
    Mesh<V> m;
    for (int j = 0; j <= n; ++j)
        for (int i = 0; i <= n; ++i) m.vertices.push_back({V(i), V(j), V((i * j) % 3)});
    for (int j = 0; j < n; ++j)
        for (int i = 0; i < n; ++i) {
            const std::int64_t a = j * (n + 1) + i, b = a + 1, c = a + n + 2, d = a + n + 1;
            m.faces.push_back({a, b, c});
            m.faces.push_back({a, c, d});
        }
    return m;
}

template <class T, class V>
std::vector<Triangle<T>> make(const Mesh<V>& m, ThreadPool* pool = nullptr) {
    return make_triangles<T>(
        m.vertices.size(), [&](std::size_t i) { return m.vertices[i]; }, m.faces.size(),
        [&](std::size_t i) { return m.faces[i]; }, pool);
}

// Runs f, which must throw InputError; returns it.
template <class F>
InputError expect_input_error(F&& f) {
    try {
        f();
    } catch (const InputError& e) {
        return e;
    } catch (const std::exception& e) {
        ADD_FAILURE() << "threw something other than InputError: " << e.what();
        return InputError("", 0, "");
    }
    ADD_FAILURE() << "did not throw";
    return InputError("", 0, "");
}

bool mentions(const InputError& e, std::size_t index) {
    return std::string(e.what()).find(std::to_string(index)) != std::string::npos;
}

TEST(Input, ValidMeshGivesTrianglesInFaceOrder) {
    const Mesh<float> m = grid<float>(10);
    const std::vector<Triangle<float>> tris = make<float>(m);
    ASSERT_EQ(tris.size(), m.faces.size());
    for (std::size_t f = 0; f < tris.size(); ++f) {
        const auto& v0 = m.vertices[std::size_t(m.faces[f][0])];
        const auto& v2 = m.vertices[std::size_t(m.faces[f][2])];
        EXPECT_EQ(tris[f].p0, (Vec3<float>{v0[0], v0[1], v0[2]}));
        EXPECT_EQ(tris[f].p2, (Vec3<float>{v2[0], v2[1], v2[2]}));
    }
    // The same through a pool, and from double input into double triangles.
    ThreadPool pool(2);
    const std::vector<Triangle<float>> pooled = make<float>(m, &pool);
    for (std::size_t f = 0; f < tris.size(); ++f) EXPECT_EQ(std::memcmp(&pooled[f], &tris[f], sizeof tris[f]), 0);
    EXPECT_EQ(make<double>(grid<double>(3)).size(), 18u);
}

TEST(Input, ZeroAreaTrianglesAreAccepted) {
    Mesh<float> m = grid<float>(2);
    m.faces.push_back({0, 0, 1});
    m.faces.push_back({4, 4, 4});
    EXPECT_EQ(make<float>(m).size(), m.faces.size());
}

TEST(Input, EmptyMeshIsRejected) {
    const Mesh<float> empty;
    const InputError e = expect_input_error([&] { (void)make<float>(empty); });
    EXPECT_EQ(e.field(), "faces");
    EXPECT_EQ(e.index(), InputError::npos);
    // Vertices but no faces: still no mesh.
    Mesh<float> vertices_only = grid<float>(2);
    vertices_only.faces.clear();
    EXPECT_EQ(expect_input_error([&] { (void)make<float>(vertices_only); }).field(), "faces");
}

TEST(Input, NonFiniteVertexReportsTheFirstBadIndex) {
    for (double bad : {dnan, dinf, -dinf}) {
        Mesh<double> m = grid<double>(6);
        m.vertices[31][2] = bad;
        m.vertices[17][0] = bad;  // the first bad one
        m.vertices[40][1] = bad;
        const InputError e = expect_input_error([&] { (void)make<float>(m); });
        EXPECT_EQ(e.field(), "vertices");
        EXPECT_EQ(e.index(), 17u);
        EXPECT_TRUE(mentions(e, 17)) << e.what();
        const InputError ed = expect_input_error([&] { (void)make<double>(m); });
        EXPECT_EQ(ed.index(), 17u);
    }
}

TEST(Input, FirstBadVertexIsFoundAcrossParallelChunks) {
    // Bad vertices in several 2^15-element scan chunks: the lowest index wins whatever thread finds it first.
    Mesh<float> m;
    m.vertices.assign(200000, {1, 2, 3});
    m.faces.push_back({0, 1, 2});
    for (std::size_t i : {190000u, 140001u, 70000u, 99999u}) m.vertices[i][1] = std::numeric_limits<float>::quiet_NaN();
    ThreadPool pool(4);
    for (int round = 0; round < 5; ++round) {
        const InputError e = expect_input_error([&] { (void)make<float>(m, &pool); });
        EXPECT_EQ(e.field(), "vertices");
        EXPECT_EQ(e.index(), 70000u);
        EXPECT_TRUE(mentions(e, 70000)) << e.what();
    }
}

TEST(Input, DoubleVertexThatOverflowsFloatIsRejectedForFloatOnly) {
    Mesh<double> m = grid<double>(3);
    m.vertices[5][0] = 1e39;  // finite in double, +inf in float
    m.vertices[9][2] = -1e300;
    const InputError e = expect_input_error([&] { (void)make<float>(m); });
    EXPECT_EQ(e.field(), "vertices");
    EXPECT_EQ(e.index(), 5u);
    EXPECT_TRUE(mentions(e, 5)) << e.what();
    EXPECT_NO_THROW((void)make<double>(m));
    // The largest float is fine.
    m.vertices[5][0] = double(std::numeric_limits<float>::max());
    m.vertices[9][2] = -double(std::numeric_limits<float>::max());
    EXPECT_NO_THROW((void)make<float>(m));
}

TEST(Input, FaceIndexOutOfRangeReportsTheFirstBadFace) {
    const Mesh<float> good = grid<float>(5);
    const auto nv = std::int64_t(good.vertices.size());
    for (std::int64_t bad : {std::int64_t(-1), nv, nv + 100, std::numeric_limits<std::int64_t>::min(),
                             std::numeric_limits<std::int64_t>::max()}) {
        for (int corner = 0; corner < 3; ++corner) {
            Mesh<float> m = good;
            m.faces[33][std::size_t(corner)] = bad;
            m.faces[12][std::size_t((corner + 1) % 3)] = bad;  // the first bad one
            const InputError e = expect_input_error([&] { (void)make<float>(m); });
            EXPECT_EQ(e.field(), "faces");
            EXPECT_EQ(e.index(), 12u) << "bad index " << bad;
            EXPECT_TRUE(mentions(e, 12)) << e.what();
        }
    }
    // The last vertex is a valid index.
    Mesh<float> m = good;
    m.faces[0] = {nv - 1, 0, 1};
    EXPECT_NO_THROW((void)make<float>(m));
}

TEST(Input, VerticesAreCheckedBeforeFaces) {
    Mesh<float> m = grid<float>(3);
    m.faces[0][0] = -5;
    m.vertices[7][1] = std::numeric_limits<float>::infinity();
    EXPECT_EQ(expect_input_error([&] { (void)make<float>(m); }).field(), "vertices");
}

TEST(Input, BadInputBuildsNothing) {
    // The call fails before any output exists: the caller's previous triangles stay as they were.
    Mesh<float> m = grid<float>(4);
    std::vector<Triangle<float>> tris = make<float>(m);
    const std::vector<Triangle<float>> before = tris;
    m.faces[3][1] = 1000;
    EXPECT_THROW(tris = make<float>(m), InputError);
    ASSERT_EQ(tris.size(), before.size());
    EXPECT_EQ(std::memcmp(tris.data(), before.data(), tris.size() * sizeof(tris[0])), 0);
    // The face accessor is never asked to gather triangles once a check failed: count gather calls.
    std::size_t face_calls = 0;
    m = grid<float>(4);
    m.vertices[0][0] = std::numeric_limits<float>::quiet_NaN();
    EXPECT_THROW((void)make_triangles<float>(m.vertices.size(), [&](std::size_t i) { return m.vertices[i]; },
                                             m.faces.size(), [&](std::size_t i) { ++face_calls; return m.faces[i]; }),
                 InputError);
    EXPECT_EQ(face_calls, 0u);
}

TEST(Input, InputErrorIsAnInvalidArgument) {
    const InputError e("rays", 3, "ray 3: direction has zero length");
    const std::invalid_argument& base = e;
    EXPECT_STREQ(base.what(), "ray 3: direction has zero length");
    EXPECT_EQ(e.field(), "rays");
    EXPECT_EQ(e.index(), 3u);
}

// ------------------------------------------------------------------------------------------ rays

std::vector<Ray<float>> good_rays(std::size_t n) {
    std::vector<Ray<float>> rays(n);
    for (std::size_t i = 0; i < n; ++i) rays[i] = {{float(i), 0, 0}, 0, {0, 1, 0}, std::numeric_limits<float>::infinity()};
    return rays;
}

TEST(InputRays, ValidRaysPass) {
    std::vector<Ray<float>> rays = good_rays(100);
    rays[5].tmin = -std::numeric_limits<float>::infinity();  // a line query is valid
    rays[6].tmax = 0;                                          // an empty interval is valid
    rays[7].dir = {1e-30f, 0, 0};                              // tiny but non-zero
    EXPECT_NO_THROW(check_rays<float>(rays));
    EXPECT_NO_THROW(check_rays<float>({}));
}

TEST(InputRays, ZeroLengthDirectionReportsTheFirstBadRay) {
    std::vector<Ray<float>> rays = good_rays(50);
    rays[40].dir = {0, 0, 0};
    rays[23].dir = {0, -0.0f, 0};
    const InputError e = expect_input_error([&] { check_rays<float>(rays); });
    EXPECT_EQ(e.field(), "rays");
    EXPECT_EQ(e.index(), 23u);
    EXPECT_TRUE(mentions(e, 23)) << e.what();
}

TEST(InputRays, NonFiniteOriginOrDirectionOrNaNIntervalIsRejected) {
    const float nan = std::numeric_limits<float>::quiet_NaN(), inf = std::numeric_limits<float>::infinity();
    auto first_bad = [&](auto edit) {
        std::vector<Ray<float>> rays = good_rays(30);
        edit(rays[19]);
        edit(rays[11]);
        const InputError e = expect_input_error([&] { check_rays<float>(rays); });
        EXPECT_EQ(e.field(), "rays");
        EXPECT_TRUE(mentions(e, 11)) << e.what();
        return e.index();
    };
    EXPECT_EQ(first_bad([&](Ray<float>& r) { r.dir.x = nan; }), 11u);
    EXPECT_EQ(first_bad([&](Ray<float>& r) { r.dir.y = inf; }), 11u);
    EXPECT_EQ(first_bad([&](Ray<float>& r) { r.org.z = nan; }), 11u);
    EXPECT_EQ(first_bad([&](Ray<float>& r) { r.org.x = -inf; }), 11u);
    EXPECT_EQ(first_bad([&](Ray<float>& r) { r.tmin = nan; }), 11u);
    EXPECT_EQ(first_bad([&](Ray<float>& r) { r.tmax = nan; }), 11u);
}

// The vector form of the ray check (float, SSE) says what the scalar one says, for every special value in
// every one of a ray's eight floats, alone and mixed.
TEST(InputRays, VectorCheckEqualsTheScalarCheck) {
    const float inf = std::numeric_limits<float>::infinity(), nan = std::numeric_limits<float>::quiet_NaN();
    const std::vector<float> values = {0.0f, -0.0f, 1.0f, -2.5f, 1e-30f, std::numeric_limits<float>::denorm_min(),
                                       std::numeric_limits<float>::max(), -std::numeric_limits<float>::max(), inf, -inf, nan};
    auto slots = [](Ray<float>& r) {
        return std::array<float*, 8>{&r.org.x, &r.org.y, &r.org.z, &r.tmin, &r.dir.x, &r.dir.y, &r.dir.z, &r.tmax};
    };
    std::size_t bad = 0, checked = 0;
    auto check = [&](const Ray<float>& r) {
        const bool scalar = detail::bad_ray_scalar(r);
        ASSERT_EQ(detail::bad_ray(r), scalar) << r.org.x << " " << r.org.y << " " << r.org.z << " " << r.tmin << " "
                                              << r.dir.x << " " << r.dir.y << " " << r.dir.z << " " << r.tmax;
        bad += scalar;
        ++checked;
    };
    // One slot at a time, and every pair of slots, set to each value over a good ray.
    const Ray<float> good{{1, 2, 3}, 0.0f, {0, 0, 1}, inf};
    for (std::size_t a = 0; a < 8; ++a)
        for (std::size_t b = a; b < 8; ++b)
            for (const float x : values)
                for (const float y : values) {
                    Ray<float> r = good;
                    *slots(r)[a] = x;
                    *slots(r)[b] = y;
                    check(r);
                }
    // Directions made of zeros and signed zeros only (zero length), and with one tiny component (not).
    for (unsigned mask = 0; mask < 8; ++mask)
        for (const float t : {0.0f, -0.0f, 1e-30f}) {
            Ray<float> r = good;
            r.dir = {mask & 1 ? t : 0.0f, mask & 2 ? -0.0f : 0.0f, mask & 4 ? t : -0.0f};
            check(r);
        }
    EXPECT_GT(bad, checked / 4);       // both kinds were seen
    EXPECT_LT(bad, checked - checked / 10);
}

TEST(InputRays, FirstBadRayIsFoundAcrossParallelChunks) {
    std::vector<Ray<float>> rays = good_rays(150000);
    for (std::size_t i : {140000u, 33000u, 70001u}) rays[i].dir = {0, 0, 0};
    ThreadPool pool(3);
    for (int round = 0; round < 5; ++round) {
        const InputError e = expect_input_error([&] { check_rays<float>(rays, &pool); });
        EXPECT_EQ(e.index(), 33000u);
    }
}

TEST(InputRays, DoubleRays) {
    std::vector<Ray<double>> rays(10, Ray<double>{{0, 0, 0}, 0, {0, 0, 1}, 1});
    EXPECT_NO_THROW(check_rays<double>(rays));
    rays[4].dir = {0, 0, 0};
    EXPECT_EQ(expect_input_error([&] { check_rays<double>(rays); }).index(), 4u);
}

}  // namespace
