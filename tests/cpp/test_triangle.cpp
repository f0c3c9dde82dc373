// primitive/triangle.hpp: the watertight ray-triangle test, against an independent double-precision
// Moller-Trumbore, and on the cases a watertight test exists for (shared edges and vertices).
#include <gtest/gtest.h>

#include <algorithm>
#include <array>
#include <cmath>
#include <cstdint>
#include <cstring>
#include <limits>
#include <map>
#include <optional>
#include <random>
#include <string>
#include <utility>
#include <vector>

#include "boxwood/input.hpp"
#include "boxwood/primitive/triangle_block.hpp"
#include "oracle.hpp"
#include "scenes.hpp"

namespace {

using namespace boxwood;
using namespace boxwood::test;

template <class T>
Vec3<T> cvt(const Vec3<float>& v) {
    return {T(v.x), T(v.y), T(v.z)};
}
template <class T>
Triangle<T> cvt(const Triangle<float>& t) {
    return {cvt<T>(t.p0), cvt<T>(t.p1), cvt<T>(t.p2)};
}

template <class T>
class TriangleTest : public ::testing::Test {};
using Scalars = ::testing::Types<float, double>;
TYPED_TEST_SUITE(TriangleTest, Scalars);

// ------------------------------------------------------------------------------ agreement with MT

// Random triangles of size ~1 at distance ~1..10, rays aimed at points in and around them (barycentrics
// in [-0.25, 1.25]); outside a tiny band around the edges and away from grazing angles the two tests
// must agree on hit/miss, and on t, u, v to the given tolerance.
template <class T>
void agree_with_moller_trumbore(double tol, std::uint32_t seed) {
    std::mt19937 rng(seed);
    std::uniform_real_distribution<double> u(-1, 1), bary(-0.25, 1.25);
    int compared = 0, hits = 0;
    for (int i = 0; i < 100000; ++i) {
        const Vec3<double> c{u(rng) * 4, u(rng) * 4, u(rng) * 4};
        auto corner = [&] { return cvt<T>(Vec3<float>{float(c.x + u(rng)), float(c.y + u(rng)), float(c.z + u(rng))}); };
        const Triangle<T> tri{corner(), corner(), corner()};
        const double a = bary(rng), b = bary(rng);
        auto d3 = [](const Vec3<T>& p) { return Vec3<double>{double(p.x), double(p.y), double(p.z)}; };
        const Vec3<double> target = d3(tri.p0) + (d3(tri.p1) - d3(tri.p0)) * a + (d3(tri.p2) - d3(tri.p0)) * b;
        const Vec3<double> o{c.x + u(rng) * 10, c.y + u(rng) * 10, c.z + u(rng) * 10};
        Ray<T> ray{{T(o.x), T(o.y), T(o.z)}, T(0), {T(target.x - o.x), T(target.y - o.y), T(target.z - o.z)},
                   std::numeric_limits<T>::infinity()};
        if (i % 4 == 1) ray.tmax = T(1.5);  // some finite intervals
        if (i % 4 == 2) ray.tmin = T(0.5);
        const MtHit mt = moller_trumbore(tri, ray);
        if (mt.cos_angle < 0.01) continue;  // grazing: ill-conditioned for both
        // Rounding the ray-relative coordinates moves the hit point by ~eps * distance, so barycentrics
        // carry an error ~eps * distance / (smallest height * cos): scale the tolerance by that condition.
        const Vec3<double> e1 = d3(tri.p1) - d3(tri.p0), e2 = d3(tri.p2) - d3(tri.p0), e3 = d3(tri.p2) - d3(tri.p1);
        const double twice_area = length(cross(e1, e2));
        const double longest = std::max({length(e1), length(e2), length(e3)});
        const double cond = length(target - o) * longest / (twice_area * mt.cos_angle);
        if (!(cond < 1000)) continue;  // needle-thin, or seen almost edge-on
        const double margin = barycentric_margin(mt);
        if (std::abs(margin) < tol * cond * 10) continue;
        if (std::abs(mt.t - double(ray.tmin)) < 1e-4 || std::abs(mt.t - double(ray.tmax)) < 1e-4) continue;
        ++compared;
        const auto wt = watertight_hit(tri, ray);
        ASSERT_EQ(wt.has_value(), mt.hit) << "case " << i << " margin " << margin << " mt.t " << mt.t;
        if (!wt) continue;
        ++hits;
        // t carries the rounding of coordinates as large as |o| and |target|, over the ray's length (whether the
        // compiler fuses a multiply-add moves it by that much).
        const double t_scale = (length(o) + length(target)) / length(target - o);
        EXPECT_NEAR(double(wt->t), mt.t, tol * std::max(1.0, t_scale) * std::abs(mt.t) / mt.cos_angle) << "case " << i;
        EXPECT_NEAR(double(wt->u), mt.u, tol * std::max(1.0, cond)) << "case " << i << " cond " << cond;
        EXPECT_NEAR(double(wt->v), mt.v, tol * std::max(1.0, cond)) << "case " << i << " cond " << cond;
    }
    EXPECT_GT(compared, 80000);
    EXPECT_GT(hits, 20000);
}

// The ray frame: kz the axis of the largest |d| (ties to x, then y), kx and ky the next two in cyclic order,
// swapped when d[kz] < 0, and the shear from the same divisions, for every sign pattern and every order of
// magnitudes, ties included.
TYPED_TEST(TriangleTest, RayFrameTakesTheLargestAxisAndKeepsTheWinding) {
    using T = TypeParam;
    const T mags[][3] = {{3, 2, 1}, {1, 3, 2}, {1, 2, 3}, {2, 2, 1}, {2, 1, 2}, {1, 2, 2}, {2, 2, 2}, {0, 0, 1},
                         {0, 1, 0}, {1, 0, 0}, {0, 0, 0}, {T(1e-30), T(2e-30), 0}};
    std::size_t checked = 0;
    for (const auto& m : mags)
        for (int signs = 0; signs < 8; ++signs) {
            const Vec3<T> d{signs & 1 ? -m[0] : m[0], signs & 2 ? -m[1] : m[1], signs & 4 ? -m[2] : m[2]};
            const WatertightRay<T> r(Ray<T>{{1, 2, 3}, 0, d, 1});
            const int kz = int(largest_axis(abs(d)));
            int kx = (kz + 1) % 3, ky = (kx + 1) % 3;
            if (d[std::size_t(kz)] < T(0)) std::swap(kx, ky);
            EXPECT_EQ(r.kz, kz) << m[0] << " " << m[1] << " " << m[2] << " signs " << signs;
            EXPECT_EQ(r.kx, kx) << m[0] << " " << m[1] << " " << m[2] << " signs " << signs;
            EXPECT_EQ(r.ky, ky) << m[0] << " " << m[1] << " " << m[2] << " signs " << signs;
            const T dz = d[std::size_t(kz)];
            const T sx = d[std::size_t(kx)] / dz, sy = d[std::size_t(ky)] / dz, sz = T(1) / dz;
            auto same = [](T a, T b) { return (std::isnan(a) && std::isnan(b)) || std::memcmp(&a, &b, sizeof a) == 0; };
            EXPECT_TRUE(same(r.sx, sx) && same(r.sy, sy) && same(r.sz, sz)) << m[0] << " " << m[1] << " " << m[2];
            EXPECT_EQ(r.org, (Vec3<T>{1, 2, 3}));
            ++checked;
        }
    EXPECT_EQ(checked, 12u * 8u);
}

#if BOXWOOD_X86
// The block kernels' frame made straight from a ray equals the one made through WatertightRay, field by field
// and bit for bit: every tie and sign pattern (+-0 included), and random directions, origins on every axis.
TEST(TriangleBlockRay, FromTheRayEqualsFromTheFrame) {
    const float mags[][3] = {{3, 2, 1}, {1, 3, 2}, {1, 2, 3}, {2, 2, 1}, {2, 1, 2}, {1, 2, 2}, {2, 2, 2}, {0, 0, 1},
                             {0, 1, 0}, {1, 0, 0}, {0, 0, 0}, {1e-30f, 2e-30f, 0}, {1e30f, 1e-30f, 1e30f}};
    std::vector<Vec3<float>> dirs;
    for (const auto& m : mags)
        for (int signs = 0; signs < 8; ++signs)
            dirs.push_back({signs & 1 ? -m[0] : m[0], signs & 2 ? -m[1] : m[1], signs & 4 ? -m[2] : m[2]});
    std::mt19937 rng(3);
    std::normal_distribution<float> g;
    for (int i = 0; i < 2000; ++i) dirs.push_back({g(rng), g(rng), g(rng)});
    auto same = [](float a, float b) { return std::memcmp(&a, &b, sizeof a) == 0 || (std::isnan(a) && std::isnan(b)); };
    for (const Vec3<float>& d : dirs) {
        const Ray<float> ray{{1.5f, -2.25f, 3.125f}, 0, d, 1};
        const detail::BlockRay a{WatertightRay<float>(ray)}, b{ray};
        const std::string what = std::to_string(d.x) + " " + std::to_string(d.y) + " " + std::to_string(d.z);
        EXPECT_EQ(a.kx, b.kx) << what;
        EXPECT_EQ(a.ky, b.ky) << what;
        EXPECT_EQ(a.kz, b.kz) << what;
        EXPECT_TRUE(same(a.ox, b.ox) && same(a.oy, b.oy) && same(a.oz, b.oz)) << what;
        EXPECT_TRUE(same(a.sx, b.sx) && same(a.sy, b.sy) && same(a.sz, b.sz)) << what;
    }
}
#endif

TYPED_TEST(TriangleTest, AgreesWithDoubleMollerTrumboreOnRandomRays) {
    agree_with_moller_trumbore<TypeParam>(std::is_same_v<TypeParam, float> ? 1e-6 : 1e-14, 42);
}

TYPED_TEST(TriangleTest, HitPointMatchesBarycentrics) {
    using T = TypeParam;
    std::mt19937 rng(5);
    std::uniform_real_distribution<float> u(-1, 1);
    for (int i = 0; i < 2000; ++i) {
        const Triangle<T> tri{cvt<T>(Vec3<float>{u(rng), u(rng), 0.5f}), cvt<T>(Vec3<float>{u(rng), u(rng), 1.0f}),
                              cvt<T>(Vec3<float>{u(rng), u(rng), 1.5f})};
        const Ray<T> ray{{T(u(rng) * 0.2f), T(u(rng) * 0.2f), T(-3)}, T(0), {T(u(rng) * 0.1f), T(u(rng) * 0.1f), T(1)},
                         std::numeric_limits<T>::infinity()};
        const auto h = watertight_hit(tri, ray);
        if (!h) continue;
        EXPECT_GE(h->u, T(0));
        EXPECT_GE(h->v, T(0));
        EXPECT_LE(h->u + h->v, T(1) + T(1e-6));
        const Vec3<T> p = tri.p0 * (T(1) - h->u - h->v) + tri.p1 * h->u + tri.p2 * h->v;
        const Vec3<T> q = ray.org + ray.dir * h->t;
        EXPECT_NEAR(double(p.x), double(q.x), 1e-5);
        EXPECT_NEAR(double(p.y), double(q.y), 1e-5);
        EXPECT_NEAR(double(p.z), double(q.z), 1e-5);
    }
}

TYPED_TEST(TriangleTest, BothWindingsAreHitWithMatchingBarycentrics) {
    using T = TypeParam;
    const Triangle<T> tri{{0, 0, 1}, {1, 0, 1}, {0, 1, 1}}, flipped{tri.p0, tri.p2, tri.p1};
    for (T dz : {T(1), T(-1)}) {
        const Ray<T> ray{{T(0.25), T(0.5), dz > 0 ? T(0) : T(2)}, T(0), {T(0), T(0), dz}, std::numeric_limits<T>::infinity()};
        const auto a = watertight_hit(tri, ray), b = watertight_hit(flipped, ray);
        ASSERT_TRUE(a && b);
        EXPECT_EQ(a->t, T(1));
        EXPECT_EQ(b->t, T(1));
        EXPECT_EQ(a->u, T(0.25));
        EXPECT_EQ(a->v, T(0.5));
        EXPECT_EQ(b->u, a->v);  // p1 and p2 swapped
        EXPECT_EQ(b->v, a->u);
    }
}

// ------------------------------------------------------------------------------------ degenerate

// Rays aimed at points of a zero-area triangle's segment (or at its vertices) from random directions:
// none may hit (the header promises det == 0 for zero-area triangles).
template <class T>
void expect_never_hit(const std::vector<Triangle<T>>& degenerate, std::uint32_t seed) {
    std::mt19937 rng(seed);
    std::uniform_real_distribution<double> u(-1, 1), s(-0.5, 1.5);
    for (std::size_t k = 0; k < degenerate.size(); ++k) {
        const Triangle<T>& tri = degenerate[k];
        int hits = 0;
        for (int i = 0; i < 20000; ++i) {
            const Vec3<T> a = tri.p0, b = (tri.p1 == tri.p0) ? tri.p2 : tri.p1;
            const Vec3<T> target = i % 8 == 0 ? tri.p0 : (i % 8 == 1 ? tri.p1 : a + (b - a) * T(s(rng)));
            const Vec3<T> org{T(target.x + u(rng) * 5), T(target.y + u(rng) * 5), T(target.z + u(rng) * 5)};
            Ray<T> ray{org, T(0), target - org, std::numeric_limits<T>::infinity()};
            if (i % 3 == 0) ray.dir = ray.dir * T(0.75);  // aimed short of the target: t near 4/3
            const auto h = watertight_hit(tri, ray);
            if (h && ++hits <= 3)
                ADD_FAILURE() << "zero-area triangle " << k << " hit at t " << h->t << ": org (" << org.x << ", " << org.y
                              << ", " << org.z << ") dir (" << ray.dir.x << ", " << ray.dir.y << ", " << ray.dir.z << ")";
        }
        EXPECT_EQ(hits, 0) << "zero-area triangle " << k << " was hit by " << hits << " of 20000 rays";
    }
}

const Vec3<float> deg_p{1, 2, 3}, deg_q{-0.5f, 1.25f, 4}, deg_d{0.5f, -0.25f, 1.5f};

TYPED_TEST(TriangleTest, TrianglesWithARepeatedVertexAreNeverHit) {
    using T = TypeParam;
    const Vec3<T> p = cvt<T>(deg_p), q = cvt<T>(deg_q);
    expect_never_hit<T>({{p, p, q}, {p, q, p}, {q, p, p}, {p, p, p}}, 3);
}

TYPED_TEST(TriangleTest, CollinearTrianglesAreNeverHit) {
    using T = TypeParam;
    // p0 + k d with dyadic d: the three vertices are exactly collinear in T. They are hit-free as stored by
    // the input boundary (make_triangles canonicalises them); the raw sliver-after-shear is not the contract.
    const Vec3<T> p = cvt<T>(deg_p), d = cvt<T>(deg_d);
    const std::vector<Triangle<T>> raw{{p, p + d, p + d * T(3)}, {p + d * T(3), p, p + d}, {p - d, p + d * T(2), p}};
    std::vector<Triangle<T>> stored;
    for (const Triangle<T>& t : raw) {
        ASSERT_TRUE(is_degenerate(t));
        const std::vector<std::array<T, 3>> v{{t.p0.x, t.p0.y, t.p0.z}, {t.p1.x, t.p1.y, t.p1.z}, {t.p2.x, t.p2.y, t.p2.z}};
        const auto tris = make_triangles<T>(3, [&](std::size_t i) { return v[i]; }, 1,
                                            [](std::size_t) { return std::array<std::int64_t, 3>{0, 1, 2}; });
        // Same point set: the canonical form's endpoints are the segment's extremes.
        const Aabb<T> before = t.bounds(), after = tris[0].bounds();
        EXPECT_EQ(before.lo, after.lo);
        EXPECT_EQ(before.hi, after.hi);
        stored.push_back(tris[0]);
    }
    expect_never_hit<T>(stored, 4);
}

TYPED_TEST(TriangleTest, NonDegenerateTrianglesAreNotMistakenForDegenerate) {
    using T = TypeParam;
    const Vec3<T> p = cvt<T>(deg_p), d = cvt<T>(deg_d);
    const Vec3<T> off{T(0), std::nextafter(T(0), T(1)) * T(1 << 20), T(0)};  // a sliver, but not collinear
    EXPECT_FALSE(is_degenerate(Triangle<T>{p, p + d, p + d * T(2) + Vec3<T>{T(0), T(0.125), T(0)}}));
    EXPECT_FALSE(is_degenerate(Triangle<T>{{0, 0, 0}, {1, 0, 0}, off + Vec3<T>{T(0.5), T(0), T(0)}}));
}

TYPED_TEST(TriangleTest, RaysParallelToTheFacePlaneNeverHit) {
    using T = TypeParam;
    const Triangle<T> tri{{0, 0, 0}, {4, 0, 0}, {0, 4, 0}};
    std::mt19937 rng(9);
    std::uniform_real_distribution<double> u(-1, 1);
    for (int i = 0; i < 10000; ++i) {
        // In the plane (z = 0) and above it, directions with dz = 0 through the triangle's area.
        const T z = i % 2 ? T(0) : T(0.25);
        const Vec3<T> target{T(0.5 + std::abs(u(rng))), T(0.5 + std::abs(u(rng))), z};
        const Vec3<T> org{T(target.x + u(rng) * 8), T(target.y + u(rng) * 8), z};
        const Ray<T> ray{org, T(0), target - org, std::numeric_limits<T>::infinity()};
        if (dot(ray.dir, ray.dir) == T(0)) continue;
        EXPECT_FALSE(watertight_hit(tri, ray).has_value()) << "case " << i;
    }
}

TYPED_TEST(TriangleTest, TminAndTmaxAreStrict) {
    using T = TypeParam;
    constexpr T inf = std::numeric_limits<T>::infinity();
    // Exact arithmetic: the hit is at t = 2 exactly.
    const Triangle<T> tri{{-1, -1, 2}, {1, -1, 2}, {0, 1, 2}};
    auto hit = [&](T tmin, T tmax) { return watertight_hit(tri, Ray<T>{{0, 0, 0}, tmin, {0, 0, 1}, tmax}); };
    ASSERT_TRUE(hit(0, inf).has_value());
    EXPECT_EQ(hit(0, inf)->t, T(2));
    EXPECT_FALSE(hit(0, T(2)).has_value());
    EXPECT_TRUE(hit(0, std::nextafter(T(2), inf)).has_value());
    EXPECT_FALSE(hit(T(2), inf).has_value());
    EXPECT_TRUE(hit(std::nextafter(T(2), T(0)), inf).has_value());
    EXPECT_FALSE(hit(T(3), inf).has_value());
    EXPECT_FALSE(hit(T(0), T(1)).has_value());
    // Behind the origin: only with a negative tmin.
    const Ray<T> back{{0, 0, 5}, T(0), {0, 0, 1}, inf};
    EXPECT_FALSE(watertight_hit(tri, back).has_value());
    Ray<T> line = back;
    line.tmin = -inf;
    ASSERT_TRUE(watertight_hit(tri, line).has_value());
    EXPECT_EQ(watertight_hit(tri, line)->t, T(-3));
}

// ------------------------------------------------------------------------ exact edges and vertices

// A flat grid of unit squares, each split along a diagonal, in the plane z = 0; integer vertices.
template <class T>
std::vector<Triangle<T>> grid(int n) {
    std::vector<Triangle<T>> tris;
    for (int i = 0; i < n; ++i)
        for (int j = 0; j < n; ++j) {
            const Vec3<T> a{T(i), T(j), 0}, b{T(i + 1), T(j), 0}, c{T(i + 1), T(j + 1), 0}, d{T(i), T(j + 1), 0};
            if ((i + j) % 2) {
                tris.push_back({a, b, c});
                tris.push_back({a, c, d});
            } else {
                tris.push_back({a, b, d});
                tris.push_back({b, c, d});
            }
        }
    return tris;
}

// Rays whose arithmetic is exact (dyadic coordinates and directions) through grid vertices, edge
// midpoints and diagonal midpoints: the edge functions are exactly zero there, and every ray must hit.
TYPED_TEST(TriangleTest, ExactRaysThroughSharedEdgesAndVerticesOfAGridAlwaysHit) {
    using T = TypeParam;
    const int n = 6;
    const std::vector<Triangle<T>> tris = grid<T>(n);
    const std::vector<Vec3<T>> dirs{{0, 0, -1},          {0, 0, 1},         {T(0.25), T(0.125), -1}, {T(-0.5), T(0.25), 1},
                                    {T(1), T(0.5), T(-0.25)}, {T(-1), T(-0.75), T(0.5)}, {T(0.375), T(-1), T(0.125)}};
    int rays = 0;
    for (int i = 1; i < n; ++i)
        for (int j = 1; j < n; ++j)
            for (const Vec3<T> p : {Vec3<T>{T(i), T(j), 0}, Vec3<T>{T(i) + T(0.5), T(j), 0}, Vec3<T>{T(i), T(j) + T(0.5), 0},
                                    Vec3<T>{T(i) - T(0.5), T(j) - T(0.5), 0}, Vec3<T>{T(i) + T(0.5), T(j) - T(0.5), 0},
                                    Vec3<T>{T(i) + T(0.25), T(j) + T(0.25), 0}})
                for (const Vec3<T>& d : dirs) {
                    const Ray<T> ray{p - d * T(4), T(0), d, std::numeric_limits<T>::infinity()};
                    const Hit<T> h = oracle_intersect<T>(tris, ray);
                    ASSERT_TRUE(h.found()) << "ray through (" << p.x << ", " << p.y << ") dir (" << d.x << ", " << d.y
                                           << ", " << d.z << ") passed through the grid";
                    EXPECT_NEAR(double(h.t), 4.0, 1e-6);
                    ++rays;
                }
    EXPECT_EQ(rays, 25 * 6 * 7);
}

// Adjacency of an indexed mesh: the faces around each vertex and on each side of each edge; `closed`
// when every directed edge appears once and its reverse once (a closed, consistently wound mesh).
struct Adjacency {
    std::vector<std::vector<std::uint32_t>> vertex_faces;
    std::vector<std::array<std::int64_t, 2>> edges;      // undirected, each once
    std::vector<std::array<std::uint32_t, 2>> edge_faces;  // the two faces of edges[k]
    bool closed = true;
};

Adjacency adjacency(const IndexedMesh& m) {
    Adjacency adj;
    adj.vertex_faces.resize(m.vertices.size());
    std::map<std::pair<std::int64_t, std::int64_t>, std::uint32_t> directed;
    for (std::size_t f = 0; f < m.faces.size(); ++f)
        for (int k = 0; k < 3; ++k) {
            const std::int64_t a = m.faces[f][std::size_t(k)], b = m.faces[f][std::size_t((k + 1) % 3)];
            adj.vertex_faces[std::size_t(a)].push_back(std::uint32_t(f));
            if (!directed.emplace(std::pair{a, b}, std::uint32_t(f)).second) adj.closed = false;
        }
    for (const auto& [e, f] : directed) {
        const auto rev = directed.find({e.second, e.first});
        if (rev == directed.end()) {
            adj.closed = false;
            continue;
        }
        if (e.first < e.second) {
            adj.edges.push_back({e.first, e.second});
            adj.edge_faces.push_back({f, rev->second});
        }
    }
    return adj;
}

Vec3<double> face_normal(const Triangle<float>& t) {
    const Vec3<double> a = cvt<double>(t.p0), b = cvt<double>(t.p1), c = cvt<double>(t.p2);
    const Vec3<double> n = cross(b - a, c - a);
    const double len = length(n);
    return len > 0 ? n * (1 / len) : n;
}

Vec3<double> random_unit(std::mt19937& rng) {
    std::normal_distribution<double> g;
    for (;;) {
        const Vec3<double> v{g(rng), g(rng), g(rng)};
        if (length(v) > 1e-3) return normalize(v);
    }
}

// A direction that crosses every face in `faces` from the same side at an angle of at least
// asin(min_cos) to its plane (so a ray aimed at a point the faces share crosses the surface there,
// instead of grazing it), or nothing when none is found in a few tries.
std::optional<Vec3<double>> transversal_direction(std::mt19937& rng, const std::vector<Triangle<float>>& tris,
                                                  const std::vector<std::uint32_t>& faces, double min_cos) {
    for (int attempt = 0; attempt < 64; ++attempt) {
        const Vec3<double> d = random_unit(rng);
        double lo = 1, hi = -1;
        for (std::uint32_t f : faces) {
            const double c = dot(face_normal(tris[f]), d);
            lo = std::min(lo, c);
            hi = std::max(hi, c);
        }
        if (lo >= min_cos || hi <= -min_cos) return d;
    }
    return std::nullopt;
}

struct CrossingStats {
    int rays = 0, vertex_rays = 0, edge_rays = 0;
};

// Rays aimed exactly at vertices (the exact float vertex), at edge midpoints ((a + b) * 0.5 in float)
// and at points a + s (b - a) of edges, from far outside (2 bounding-box diagonals away), in random
// directions that cross the surface there. The ring of faces around the target must report a hit (the
// watertight property); with `global_rays` > 0, that many of the rays are also tested against every
// triangle, and the closest hit must be no farther than the target (t <= 1 + 1e-4: nothing passed through).
CrossingStats expect_no_pass_through(const IndexedMesh& mesh, int local_rays, int global_rays, std::uint32_t seed) {
    CrossingStats stats;
    const std::vector<Triangle<float>> tris = mesh.triangles();
    const Adjacency adj = adjacency(mesh);
    EXPECT_TRUE(adj.closed) << "the mesh is expected to be closed and consistently wound";
    if (!adj.closed) return stats;
    Aabb<float> box;
    for (const auto& t : tris) box.extend(t.bounds());
    const double dist = 2 * length(cvt<double>(box.extent()));
    std::mt19937 rng(seed);
    std::uniform_int_distribution<std::size_t> pick_vertex(0, mesh.vertices.size() - 1), pick_edge(0, adj.edges.size() - 1);
    std::uniform_real_distribution<float> s01(0.02f, 0.98f);
    int failures = 0;
    for (int i = 0; i < local_rays && failures < 5; ++i) {
        const int kind = i % 3;  // 0: vertex, 1: edge midpoint, 2: point along an edge
        Vec3<float> target;
        std::vector<std::uint32_t> ring, cross_faces;
        if (kind == 0) {
            const std::size_t v = pick_vertex(rng);
            const auto& p = mesh.vertices[v];
            target = {p[0], p[1], p[2]};
            ring = adj.vertex_faces[v];
            cross_faces = ring;
        } else {
            const std::size_t e = pick_edge(rng);
            const auto& pa = mesh.vertices[std::size_t(adj.edges[e][0])];
            const auto& pb = mesh.vertices[std::size_t(adj.edges[e][1])];
            const Vec3<float> a{pa[0], pa[1], pa[2]}, b{pb[0], pb[1], pb[2]};
            target = kind == 1 ? (a + b) * 0.5f : a + (b - a) * s01(rng);
            cross_faces = {adj.edge_faces[e][0], adj.edge_faces[e][1]};
            ring = adj.vertex_faces[std::size_t(adj.edges[e][0])];
            for (std::uint32_t f : adj.vertex_faces[std::size_t(adj.edges[e][1])]) ring.push_back(f);
        }
        const auto d = transversal_direction(rng, tris, cross_faces, 0.05);
        if (!d) continue;
        const Vec3<float> org{float(target.x - d->x * dist), float(target.y - d->y * dist), float(target.z - d->z * dist)};
        const Ray<float> ray{org, 0.0f, target - org, std::numeric_limits<float>::infinity()};
        ++stats.rays;
        (kind == 0 ? stats.vertex_rays : stats.edge_rays)++;
        bool ring_hit = false;
        for (std::uint32_t f : ring) ring_hit = ring_hit || watertight_hit(tris[f], ray).has_value();
        if (!ring_hit) {
            ++failures;
            ADD_FAILURE() << "ray aimed at a " << (kind == 0 ? "vertex" : "point on an edge") << " (" << target.x << ", "
                          << target.y << ", " << target.z << ") passed between the faces around it";
        }
        if (stats.rays <= global_rays) {
            const Hit<float> h = oracle_intersect<float>(tris, ray);
            if (!h.found() || h.t > 1.0f + 1e-4f) {
                ++failures;
                ADD_FAILURE() << "ray aimed at a " << (kind == 0 ? "vertex" : "point on an edge") << " (" << target.x
                              << ", " << target.y << ", " << target.z << ") found no hit up to the target (t "
                              << h.t << ")";
            }
        }
    }
    EXPECT_GE(stats.rays, local_rays / 2) << "too few transversal directions were found";
    return stats;
}

TEST(TriangleWatertight, RaysAimedAtVerticesAndEdgesOfAClosedSphereNeverPassThrough) {
    expect_no_pass_through(make_sphere(3), 6000, 2000, 1);
    // Off-centre and scaled, so that coordinates are not symmetric and rounding differs between octants.
    expect_no_pass_through(make_sphere(5, {3.1f, -7.3f, 0.77f}, 2.3f), 30000, 1000, 2);
}

TEST(TriangleWatertight, RaysFromInsideAClosedSphereAlwaysHit) {
    const IndexedMesh m = make_sphere(4, {0.3f, 0.1f, -0.2f}, 1.7f);
    const std::vector<Triangle<float>> tris = m.triangles();
    std::mt19937 rng(4);
    std::uniform_real_distribution<float> u(-1, 1);
    for (int i = 0; i < 3000; ++i) {
        const Vec3<float> org{0.3f + u(rng), 0.1f + u(rng), -0.2f + u(rng)};  // well inside (radius 1.7 > sqrt 3)
        const Vec3<double> d = random_unit(rng);
        const Ray<float> ray{org, 0.0f, {float(d.x), float(d.y), float(d.z)}, std::numeric_limits<float>::infinity()};
        ASSERT_TRUE(oracle_occluded<float>(tris, ray)) << "ray " << i << " escaped the closed sphere";
    }
}

// The closed shared meshes (armadillo, spot, lucy, turbineblade): same checks. Missing files are skipped
// by name, or fail under CI (load_shared throws).
class SharedClosedMesh : public ::testing::TestWithParam<const char*> {};

TEST_P(SharedClosedMesh, RaysAimedAtVerticesAndEdgesNeverPassThrough) {
    const std::optional<IndexedMesh> mesh = load_shared(GetParam());
    if (!mesh) GTEST_SKIP() << "shared mesh not found: " << (scenes_dir() / (std::string(GetParam()) + ".ply")).string();
    // The brute-force (global) check costs rays x triangles: keep it to ~2e7 triangle tests per mesh.
    const int global = int(std::clamp<std::size_t>(20'000'000 / mesh->faces.size(), 60, 600));
    const CrossingStats s = expect_no_pass_through(*mesh, 6000, global, 7);
    EXPECT_GT(s.vertex_rays, 0);
    EXPECT_GT(s.edge_rays, 0);
}

INSTANTIATE_TEST_SUITE_P(Closed, SharedClosedMesh, ::testing::Values("armadillo", "spot", "lucy", "turbineblade"),
                         [](const auto& param_info) { return std::string(param_info.param); });

// The double instantiation on the same closed sphere (vertices widened to double).
TEST(TriangleWatertight, DoubleRaysAimedAtVerticesOfAClosedSphereHitTheRing) {
    const IndexedMesh m = make_sphere(4, {1.1f, 0.2f, -3.3f}, 0.9f);
    const std::vector<Triangle<float>> tf = m.triangles();
    std::vector<Triangle<double>> td;
    for (const auto& t : tf) td.push_back(cvt<double>(t));
    const Adjacency adj = adjacency(m);
    ASSERT_TRUE(adj.closed);
    std::mt19937 rng(8);
    std::uniform_int_distribution<std::size_t> pick(0, m.vertices.size() - 1);
    int rays = 0;
    for (int i = 0; i < 4000; ++i) {
        const std::size_t v = pick(rng);
        const auto d = transversal_direction(rng, tf, adj.vertex_faces[v], 0.05);
        if (!d) continue;
        const Vec3<double> target{m.vertices[v][0], m.vertices[v][1], m.vertices[v][2]};
        const Ray<double> ray{target - *d * 10.0, 0.0, *d * 10.0, std::numeric_limits<double>::infinity()};
        bool hit = false;
        for (std::uint32_t f : adj.vertex_faces[v]) hit = hit || watertight_hit(td[f], ray).has_value();
        ASSERT_TRUE(hit) << "double ray aimed at vertex " << v << " passed through";
        ++rays;
    }
    EXPECT_GT(rays, 2000);
}

}  // namespace

// TriangleBounds (SSE on x86) gives Aabb::extend's box bit for bit, ties between +0 and -0 included, and never
// reads past a triangle (the last one of an array ends where the page may end: ASan sees the array's end).
TEST(TriangleBounds, EqualsExtendBitForBitWithSignedZeros) {
    std::mt19937 rng(11);
    const float values[] = {0.0f, -0.0f, 1.0f, -1.0f, 0.5f, -2.0f, std::numeric_limits<float>::max(),
                            -std::numeric_limits<float>::denorm_min()};
    std::uniform_int_distribution<int> pick(0, int(std::size(values)) - 1);
    std::uniform_int_distribution<int> run(1, 5);
    for (int trial = 0; trial < 2000; ++trial) {
        const int n = run(rng);
        std::vector<Triangle<float>> tris(static_cast<std::size_t>(n));  // exactly n: the last triangle ends the allocation
        for (auto& t : tris)
            for (Vec3<float>* p : {&t.p0, &t.p1, &t.p2}) *p = {values[pick(rng)], values[pick(rng)], values[pick(rng)]};
        TriangleBounds fast;
        Aabb<float> slow;
        for (const auto& t : tris) {
            fast.add(t);
            slow.extend(t.bounds());
        }
        const Aabb<float> got = fast.box();
        ASSERT_EQ(std::memcmp(&got, &slow, sizeof(got)), 0) << "trial " << trial;
    }
    const Aabb<float> empty = TriangleBounds{}.box(), identity;
    EXPECT_EQ(std::memcmp(&empty, &identity, sizeof(empty)), 0);
}

#if BOXWOOD_X86
namespace boxwood::test {
namespace {
// Both kernels on blocks[0..1]: the pair test's mask and lanes, and the block test's on each block (mask bits
// 4-7 and lanes 4-7 for the second). Lanes outside a mask are left zero. Compiled for AVX-512 on its own, so
// that the test builds on any CPU (and runs only where the CPU has it).
BOXWOOD_TARGET_AVX512 void run_pair_and_blocks(const detail::BlockRay& br, const TriangleBlock* blocks, float tmax,
                                               unsigned& m, float* pt, float* pu, float* pv, unsigned& ms, float* st,
                                               float* su, float* sv) {
    __m256 t8 = _mm256_setzero_ps(), u8 = t8, v8 = t8;
    m = intersect_block_pair_avx512(br, blocks[0], blocks[1], 0.0f, tmax, t8, u8, v8);
    _mm256_storeu_ps(pt, t8), _mm256_storeu_ps(pu, u8), _mm256_storeu_ps(pv, v8);
    ms = 0;
    for (int k = 0; k < 2; ++k) {
        __m128 t4 = _mm_setzero_ps(), u4 = t4, v4 = t4;
        ms |= intersect_block_avx2(br, blocks[k], 0.0f, tmax, t4, u4, v4) << (4 * k);
        _mm_storeu_ps(st + 4 * k, t4), _mm_storeu_ps(su + 4 * k, u4), _mm_storeu_ps(sv + 4 * k, v4);
    }
}

// The AVX-512 pair test (two blocks of a leaf at once, the wide kernels' leaf loop) against the four-lane block
// test run on each block, bit for bit: masks, t, u, v, on rays from outside, rays that start on the triangles
// (where cancellation makes every rounding show) and padding lanes.
TEST(TriangleBlockPair, EqualsEachBlockAlone) {
    if (!cpu_supports(Isa::avx512)) GTEST_SKIP() << "this CPU has no AVX-512: the pair test is never used here";
    std::mt19937 rng(31);
    std::uniform_real_distribution<float> u(-1, 1);
    auto point = [&] { return Vec3<float>{u(rng), u(rng), u(rng)}; };
    std::size_t hits = 0;
    for (int trial = 0; trial < 4000; ++trial) {
        Triangle<float> tris[8];
        std::uint32_t ids[8];
        const std::size_t n = 5 + std::size_t(trial % 4);  // 5-8 triangles: the second block padded
        for (std::size_t k = 0; k < n; ++k) {
            tris[k] = {point(), point(), point()};
            if (trial % 7 == 0 && k > 0) tris[k].p0 = tris[0].p1;  // shared vertices
            ids[k] = std::uint32_t(k);
        }
        TriangleBlock blocks[2];
        pack_triangle_blocks(std::span<const Triangle<float>>(tris, n), std::span<const std::uint32_t>(ids, n), blocks);
        Ray<float> ray{point() * 3.0f, 0, point(), std::numeric_limits<float>::infinity()};
        if (trial % 3 == 0) {  // from a point on one of the triangles
            const Triangle<float>& t = tris[std::size_t(trial) % n];
            const float a = std::fabs(u(rng)) * 0.5f, b = std::fabs(u(rng)) * 0.5f;
            ray.org = t.p0 + (t.p1 - t.p0) * a + (t.p2 - t.p0) * b;
        }
        if (ray.dir.x == 0 && ray.dir.y == 0 && ray.dir.z == 0) continue;
        const float tmax = trial % 5 == 0 ? 0.5f : std::numeric_limits<float>::infinity();
        alignas(32) float pt[8], pu[8], pv[8], st[8], su[8], sv[8];
        unsigned m = 0, ms = 0;
        run_pair_and_blocks(detail::BlockRay(ray), blocks, tmax, m, pt, pu, pv, ms, st, su, sv);
        ASSERT_EQ(m, ms) << "trial " << trial;
        for (unsigned l = 0; l < 8; ++l) {
            if (!(m >> l & 1u)) continue;
            ++hits;
            ASSERT_EQ(std::memcmp(&pt[l], &st[l], 4), 0) << "trial " << trial << " lane " << l;
            ASSERT_EQ(std::memcmp(&pu[l], &su[l], 4), 0) << "trial " << trial << " lane " << l;
            ASSERT_EQ(std::memcmp(&pv[l], &sv[l], 4), 0) << "trial " << trial << " lane " << l;
        }
    }
    EXPECT_GT(hits, 1000u);
}
}  // namespace
}  // namespace boxwood::test
#endif
