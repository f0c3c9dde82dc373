// primitive/point_triangle.hpp: closest point on a triangle against an independent long-double reference
// (minimum over the plane projection, the three segments and the three vertices), on random, thin, degenerate
// and huge+tiny triangles, for float and double.
#include <gtest/gtest.h>

#include <cmath>
#include <cstdint>
#include <random>

#include "boxwood/primitive/point_triangle.hpp"

namespace {

using namespace boxwood;
using L = long double;

struct Ref {
    L d2;
};

// Independent reference: not Voronoi regions but the minimum over every candidate point.
template <class T>
Ref reference(const Vec3<T>& q, const Triangle<T>& t) {
    auto w = [](const Vec3<T>& x) { return Vec3<L>{L(x.x), L(x.y), L(x.z)}; };
    const Vec3<L> p = w(q), a = w(t.p0), b = w(t.p1), c = w(t.p2);
    auto d2 = [&](const Vec3<L>& x) { return dot(p - x, p - x); };
    L best = std::min({d2(a), d2(b), d2(c)});
    auto seg = [&](const Vec3<L>& s, const Vec3<L>& e) {
        const Vec3<L> d = e - s;
        const L dd = dot(d, d);
        if (dd > 0) {
            const L u = std::clamp(dot(p - s, d) / dd, L(0), L(1));
            best = std::min(best, d2(s + d * u));
        }
    };
    seg(a, b); seg(b, c); seg(c, a);
    const Vec3<L> e1 = b - a, e2 = c - a, ap = p - a;
    const L m11 = dot(e1, e1), m12 = dot(e1, e2), m22 = dot(e2, e2), r1 = dot(e1, ap), r2 = dot(e2, ap);
    const L det = m11 * m22 - m12 * m12;
    if (det > 0) {
        const L u = (r1 * m22 - r2 * m12) / det, v = (r2 * m11 - r1 * m12) / det;
        if (u >= 0 && v >= 0 && u + v <= 1) best = std::min(best, d2(a + e1 * u + e2 * v));
    }
    return {best};
}

// Checks one query: finite, the point matches (u, v) and the feature, and the distance is the reference's
// within `rel` of the triangle's scale (squared distances compared through their square roots).
template <class T>
void check(const Vec3<T>& q, const Triangle<T>& t, double rel) {
    const PointTriangleResult<T> r = closest_point_on_triangle(q, t);
    ASSERT_TRUE(is_finite(r.point) && std::isfinite(r.u) && std::isfinite(r.v) && std::isfinite(r.distance_squared));
    ASSERT_LE(r.feature, 6);
    EXPECT_GE(r.u, T(0));
    EXPECT_GE(r.v, T(0));
    EXPECT_LE(r.u + r.v, T(1) + T(4) * std::numeric_limits<T>::epsilon());
    const Vec3<double> a{t.p0.x, t.p0.y, t.p0.z}, b{t.p1.x, t.p1.y, t.p1.z}, c{t.p2.x, t.p2.y, t.p2.z};
    const double scale = std::max({length(b - a), length(c - a), length(c - b), 1e-300}) +
                         length(Vec3<double>{q.x, q.y, q.z} - a);
    const Vec3<double> from_uv = a + (b - a) * double(r.u) + (c - a) * double(r.v);
    EXPECT_LE(length(from_uv - Vec3<double>{r.point.x, r.point.y, r.point.z}), rel * scale);
    const Ref ref = reference(q, t);
    const double got = std::sqrt(double(r.distance_squared)), want = std::sqrt(double(ref.d2));
    EXPECT_LE(got - want, rel * scale) << "q " << q.x << " " << q.y << " " << q.z;
    EXPECT_GE(got - want, -rel * scale);
    switch (r.feature) {
        case feature_vertex0: EXPECT_TRUE(r.point == t.p0); break;
        case feature_vertex1: EXPECT_TRUE(r.point == t.p1); break;
        case feature_vertex2: EXPECT_TRUE(r.point == t.p2); break;
        case feature_edge01: EXPECT_EQ(r.v, T(0)); break;
        case feature_edge20: EXPECT_EQ(r.u, T(0)); break;
        case feature_edge12: EXPECT_NEAR(double(r.u) + double(r.v), 1.0, 4 * double(std::numeric_limits<T>::epsilon())); break;
        default: EXPECT_GT(r.u, T(0)); EXPECT_GT(r.v, T(0)); break;
    }
}

template <class T>
class PointTriangle : public ::testing::Test {};
using Scalars = ::testing::Types<float, double>;
TYPED_TEST_SUITE(PointTriangle, Scalars);

TYPED_TEST(PointTriangle, RandomTrianglesAndPoints) {
    using T = TypeParam;
    std::mt19937 rng(7);
    std::uniform_real_distribution<T> u(-1, 1);
    auto rp = [&](T s) { return Vec3<T>{u(rng) * s, u(rng) * s, u(rng) * s}; };
    const double rel = sizeof(T) == 4 ? 1e-5 : 1e-12;
    for (int i = 0; i < 20000; ++i) {
        const Triangle<T> t{rp(1), rp(1), rp(1)};
        check(rp(i % 3 == 0 ? T(0.3) : T(3)), t, rel);
    }
}

TYPED_TEST(PointTriangle, FeaturesAreReported) {
    using T = TypeParam;
    const Triangle<T> t{{0, 0, 0}, {2, 0, 0}, {0, 2, 0}};
    EXPECT_EQ(closest_point_on_triangle<T>({T(0.5), T(0.5), 1}, t).feature, feature_face);
    EXPECT_EQ(closest_point_on_triangle<T>({-1, -1, 1}, t).feature, feature_vertex0);
    EXPECT_EQ(closest_point_on_triangle<T>({3, -1, 0}, t).feature, feature_vertex1);
    EXPECT_EQ(closest_point_on_triangle<T>({-1, 3, 5}, t).feature, feature_vertex2);
    EXPECT_EQ(closest_point_on_triangle<T>({1, -1, 0}, t).feature, feature_edge01);
    EXPECT_EQ(closest_point_on_triangle<T>({2, 2, 0}, t).feature, feature_edge12);
    EXPECT_EQ(closest_point_on_triangle<T>({-1, 1, -2}, t).feature, feature_edge20);
    // On the triangle: distance exactly zero, at vertices, on edges and inside.
    for (const Vec3<T>& q : {t.p0, t.p1, t.p2, Vec3<T>{1, 0, 0}, Vec3<T>{1, 1, 0}, Vec3<T>{0, 1, 0},
                             Vec3<T>{T(0.25), T(0.5), 0}}) {
        const auto r = closest_point_on_triangle(q, t);
        EXPECT_EQ(r.distance_squared, T(0));
        EXPECT_TRUE(r.point == q);
    }
    const auto r = closest_point_on_triangle<T>({T(0.5), T(0.25), 3}, t);
    EXPECT_EQ(r.u, T(0.25));
    EXPECT_EQ(r.v, T(0.125));
    EXPECT_EQ(r.distance_squared, T(9));
}

TYPED_TEST(PointTriangle, DegenerateTrianglesNeverNaN) {
    using T = TypeParam;
    std::mt19937 rng(11);
    std::uniform_real_distribution<T> u(-2, 2);
    auto rp = [&] { return Vec3<T>{u(rng), u(rng), u(rng)}; };
    const double rel = sizeof(T) == 4 ? 1e-5 : 1e-12;
    for (int i = 0; i < 5000; ++i) {
        const Vec3<T> a = rp(), b = rp(), q = rp();
        const T s = T(i % 7) / T(6);
        const Vec3<T> mid = a + (b - a) * s;  // collinear, in any order
        check(q, Triangle<T>{a, a, a}, rel);
        check(q, Triangle<T>{a, a, b}, rel);
        check(q, Triangle<T>{a, b, a}, rel);
        check(q, Triangle<T>{b, a, a}, rel);
        check(q, Triangle<T>{a, b, mid}, rel);
        check(q, Triangle<T>{mid, a, b}, rel);
        check(q, Triangle<T>{a, mid, b}, rel);
        // Query on the degenerate triangle itself.
        check(mid, Triangle<T>{a, b, mid}, rel);
    }
}

TYPED_TEST(PointTriangle, ThinAndHugeTinyTriangles) {
    using T = TypeParam;
    std::mt19937 rng(13);
    std::uniform_real_distribution<T> u(-1, 1);
    auto rp = [&](T s) { return Vec3<T>{u(rng) * s, u(rng) * s, u(rng) * s}; };
    const double rel = sizeof(T) == 4 ? 1e-5 : 1e-11;
    for (int i = 0; i < 5000; ++i) {
        const Vec3<T> a = rp(1), b = rp(1);
        const T eps = std::pow(T(10), -T(i % 12));
        const Triangle<T> sliver{a, b, a + (b - a) * T(0.3) + rp(eps)};  // height ~ eps
        check(rp(2), sliver, rel);
        const Triangle<T> needle{a, a + rp(eps), b};  // one very short edge
        check(rp(2), needle, rel);
        // Huge and tiny together: a 1e4 triangle queried from a 1e-4 neighbourhood of a vertex.
        const Triangle<T> huge{rp(1e4), rp(1e4), rp(1e4)};
        check(huge.p1 + rp(T(1e-4)), huge, rel);
    }
}

}  // namespace
