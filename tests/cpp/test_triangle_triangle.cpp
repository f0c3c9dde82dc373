// primitive/triangle_triangle.hpp: the intersection test against an independent reference (clip one
// triangle by the other's prism, then look for a sign change across its plane; exact in rationals on an
// integer grid, where coplanar, touching, shared-edge and zero-area cases are frequent), and the distance
// against a brute-force minimum (ternary search along edges, closest points on faces).
#include <gtest/gtest.h>

#include <array>
#include <cmath>
#include <limits>
#include <random>
#include <type_traits>
#include <utility>
#include <vector>

#include "boxwood/primitive/triangle_triangle.hpp"
#include "exact.hpp"

namespace {

using namespace boxwood;
using test::Rational;
using test::Wide;

// ------------------------------------------------------------------ exact reference on integer grids

// The reference in any number type S (Rational: exact; double: rounded).
template <class S>
struct Ref {
    using P = std::array<S, 3>;
    static P sub(const P& a, const P& b) { return {a[0] - b[0], a[1] - b[1], a[2] - b[2]}; }
    static P cross(const P& a, const P& b) {
        return {a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]};
    }
    static S dot(const P& a, const P& b) { return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]; }
    static int sign(const S& x) {
        if constexpr (std::is_same_v<S, Rational>) return x.sign();
        else return (x > 0) - (x < 0);
    }
    static bool zero(const P& v) { return sign(v[0]) == 0 && sign(v[1]) == 0 && sign(v[2]) == 0; }

    // B intersected with A's prism (the three half-spaces through A's edges, perpendicular to A, facing in),
    // then: do its points reach both sides of A's plane (or touch it)? Needs A of non-zero area.
    static bool meet(const std::array<P, 3>& a, const std::array<P, 3>& b) {
        const P n = cross(sub(a[1], a[0]), sub(a[2], a[0]));
        std::vector<P> poly(b.begin(), b.end());
        for (int i = 0; i < 3 && !poly.empty(); ++i) {
            const P& p = a[i];
            const P m = cross(n, sub(a[(i + 1) % 3], p));  // points into A for counter-clockwise order about n
            std::vector<P> next;
            for (std::size_t k = 0; k < poly.size(); ++k) {
                const P& x = poly[k];
                const P& y = poly[(k + 1) % poly.size()];
                const S dx = dot(m, sub(x, p)), dy = dot(m, sub(y, p));
                if (sign(dx) >= 0) next.push_back(x);
                if ((sign(dx) >= 0) != (sign(dy) >= 0)) {
                    const S t = dx / (dx - dy);
                    next.push_back({x[0] + (y[0] - x[0]) * t, x[1] + (y[1] - x[1]) * t, x[2] + (y[2] - x[2]) * t});
                }
            }
            poly = std::move(next);
        }
        bool below = false, above = false;
        for (const P& x : poly) {
            const int s = sign(dot(n, sub(x, a[0])));
            if (s == 0) return true;
            (s < 0 ? below : above) = true;
        }
        return below && above;
    }
};

template <class S, class T>
std::array<typename Ref<S>::P, 3> to_ref(const Triangle<T>& t) {
    auto c = [](T x) {
        if constexpr (std::is_same_v<S, Rational>) return Rational(Wide(x));
        else return S(x);
    };
    return {{{c(t.p0.x), c(t.p0.y), c(t.p0.z)}, {c(t.p1.x), c(t.p1.y), c(t.p1.z)}, {c(t.p2.x), c(t.p2.y), c(t.p2.z)}}};
}

// Reference decision, or -1 when both triangles have zero area (not covered by the prism method).
template <class S, class T>
int reference_meet(const Triangle<T>& a, const Triangle<T>& b) {
    const auto ra = to_ref<S>(a), rb = to_ref<S>(b);
    using R = Ref<S>;
    const bool a_flat = R::zero(R::cross(R::sub(ra[1], ra[0]), R::sub(ra[2], ra[0])));
    const bool b_flat = R::zero(R::cross(R::sub(rb[1], rb[0]), R::sub(rb[2], rb[0])));
    if (!a_flat) return R::meet(ra, rb);
    if (!b_flat) return R::meet(rb, ra);
    return -1;
}

template <class T>
class TriangleTriangle : public ::testing::Test {};
using Scalars = ::testing::Types<float, double>;
TYPED_TEST_SUITE(TriangleTriangle, Scalars);

TYPED_TEST(TriangleTriangle, GridPairsAgreeWithExactReference) {
    using T = TypeParam;
    std::mt19937 rng(3);
    std::uniform_int_distribution<int> g(-2, 2);
    int meets = 0, coplanar_meets = 0, degenerate = 0;
    for (int k = 0; k < 60000; ++k) {
        auto p = [&] { return Vec3<T>{T(g(rng)), T(g(rng)), T(g(rng) * (k % 3 == 0 ? 0 : 1))}; };  // 1/3 in z = 0
        Triangle<T> a{p(), p(), p()}, b{p(), p(), p()};
        if (k % 7 == 0) b.p0 = a.p1, b.p1 = a.p0;  // a shared edge
        const int want = reference_meet<Rational>(a, b);
        if (want < 0) continue;
        const bool got = triangles_intersect(a, b);
        ASSERT_EQ(got, bool(want)) << "k " << k << " a (" << a.p0.x << "," << a.p0.y << "," << a.p0.z << ") (" << a.p1.x
                                   << "," << a.p1.y << "," << a.p1.z << ") (" << a.p2.x << "," << a.p2.y << "," << a.p2.z
                                   << ") b (" << b.p0.x << "," << b.p0.y << "," << b.p0.z << ") (" << b.p1.x << ","
                                   << b.p1.y << "," << b.p1.z << ") (" << b.p2.x << "," << b.p2.y << "," << b.p2.z << ")";
        EXPECT_EQ(triangles_intersect(b, a), got) << "k " << k;
        meets += got;
        coplanar_meets += got && k % 3 == 0;
        degenerate += is_degenerate(a) || is_degenerate(b);
        // Meeting triangles have distance 0 and a common point on both.
        const TriangleDistance<T> d = triangle_distance(a, b);
        EXPECT_EQ(d.distance_squared == T(0), got) << "k " << k;
    }
    EXPECT_GT(meets, 5000);
    EXPECT_GT(coplanar_meets, 1000);
    EXPECT_GT(degenerate, 1000);
}

TYPED_TEST(TriangleTriangle, RandomPairsAgreeWithReference) {
    using T = TypeParam;
    std::mt19937 rng(5);
    std::uniform_real_distribution<T> u(T(-1), T(1));
    int meets = 0, disagreements = 0;
    const int n = 50000;
    for (int k = 0; k < n; ++k) {
        auto p = [&] { return Vec3<T>{u(rng), u(rng), u(rng)}; };
        const Triangle<T> a{p(), p(), p()}, b{p(), p(), p()};
        const bool want = reference_meet<double>(a, b) == 1, got = triangles_intersect(a, b);
        disagreements += want != got;
        meets += got;
    }
    EXPECT_GT(meets, n / 10);
    EXPECT_LT(meets, n - n / 10);
    EXPECT_LE(disagreements, 2);  // rounding-level near-touches only
}

TYPED_TEST(TriangleTriangle, HandMadeCases) {
    using T = TypeParam;
    using Tri = Triangle<T>;
    const Tri a{{0, 0, 0}, {4, 0, 0}, {0, 4, 0}};
    // Coplanar: overlapping, one inside the other, touching at a vertex, along an edge, disjoint.
    EXPECT_TRUE(triangles_intersect(a, Tri{{1, 1, 0}, {5, 1, 0}, {1, 5, 0}}));
    EXPECT_TRUE(triangles_intersect(a, Tri{{1, 1, 0}, {2, 1, 0}, {1, 2, 0}}));
    EXPECT_TRUE(triangles_intersect(a, Tri{{4, 0, 0}, {5, 0, 0}, {5, 1, 0}}));
    EXPECT_TRUE(triangles_intersect(a, Tri{{0, 0, 0}, {4, 0, 0}, {2, -3, 0}}));
    EXPECT_TRUE(triangles_intersect(a, Tri{{2, 2, 0}, {5, 5, 0}, {6, 2, 0}}));  // vertex on the hypotenuse
    EXPECT_FALSE(triangles_intersect(a, Tri{{3, 3, 0}, {5, 5, 0}, {6, 2, 0}}));
    // Crossing transversally, piercing the interior with an edge, touching by a vertex from above.
    EXPECT_TRUE(triangles_intersect(a, Tri{{1, 1, -1}, {1, 1, 1}, {3, -2, 0}}));
    EXPECT_TRUE(triangles_intersect(a, Tri{{1, 1, -1}, {1, 1, 1}, {9, 9, 9}}));
    EXPECT_TRUE(triangles_intersect(a, Tri{{1, 1, 0}, {1, 2, 3}, {2, 1, 3}}));
    EXPECT_FALSE(triangles_intersect(a, Tri{{1, 1, T(0.01)}, {1, 2, 3}, {2, 1, 3}}));
    // A shared edge, non-coplanar (neighbours in a mesh): touching.
    EXPECT_TRUE(triangles_intersect(a, Tri{{4, 0, 0}, {0, 4, 0}, {4, 4, 3}}));
    // Zero-area triangles: a segment through the face, a segment beside it, a point on it, two segments.
    EXPECT_TRUE(triangles_intersect(a, Tri{{1, 1, -1}, {1, 1, -1}, {1, 1, 1}}));
    EXPECT_FALSE(triangles_intersect(a, Tri{{5, 5, -1}, {5, 5, -1}, {5, 5, 1}}));
    EXPECT_TRUE(triangles_intersect(a, Tri{{1, 1, 0}, {1, 1, 0}, {1, 1, 0}}));
    EXPECT_TRUE(triangles_intersect(a, Tri{{-1, 2, 0}, {-1, 2, 0}, {1, 2, 0}}));  // coplanar segment entering
    const Tri s1{{0, 0, 0}, {0, 0, 0}, {2, 2, 0}}, s2{{0, 2, 0}, {0, 2, 0}, {2, 0, 0}}, s3{{0, 2, 1}, {0, 2, 1}, {2, 0, 1}};
    EXPECT_TRUE(triangles_intersect(s1, s2));
    EXPECT_FALSE(triangles_intersect(s1, s3));
    EXPECT_TRUE(triangles_intersect(s1, Tri{{1, 1, 0}, {1, 1, 0}, {3, 3, 0}}));    // collinear, overlapping
    EXPECT_FALSE(triangles_intersect(s1, Tri{{3, 3, 0}, {3, 3, 0}, {4, 4, 0}}));   // collinear, apart
    EXPECT_TRUE(triangles_intersect(s1, Tri{{1, 1, 0}, {1, 1, 0}, {1, 1, 0}}));    // point on segment
    EXPECT_FALSE(triangles_intersect(s1, Tri{{1, 2, 0}, {1, 2, 0}, {1, 2, 0}}));
    // Identical triangles.
    EXPECT_TRUE(triangles_intersect(a, a));
}

// ------------------------------------------------------------------------------------------ distance

// Brute force in double: vertex-triangle distances by closest_point_on_triangle, edge-edge by ternary search
// of the convex function s -> distance(edge_a(s), edge_b).
double point_segment(const Vec3<double>& p, const Vec3<double>& a, const Vec3<double>& b) {
    const Vec3<double> d = b - a;
    const double dd = dot(d, d);
    const double t = dd > 0 ? std::clamp(dot(p - a, d) / dd, 0.0, 1.0) : 0.0;
    return length(p - (a + d * t));
}
double segment_segment(const Vec3<double>& a0, const Vec3<double>& a1, const Vec3<double>& b0, const Vec3<double>& b1) {
    double lo = 0, hi = 1;
    for (int i = 0; i < 200; ++i) {
        const double m1 = lo + (hi - lo) / 3, m2 = hi - (hi - lo) / 3;
        if (point_segment(a0 + (a1 - a0) * m1, b0, b1) < point_segment(a0 + (a1 - a0) * m2, b0, b1)) hi = m2;
        else lo = m1;
    }
    return point_segment(a0 + (a1 - a0) * lo, b0, b1);
}
template <class T>
double brute_distance(const Triangle<T>& a, const Triangle<T>& b) {
    auto w = [](const Vec3<T>& p) { return Vec3<double>{double(p.x), double(p.y), double(p.z)}; };
    const Triangle<double> da{w(a.p0), w(a.p1), w(a.p2)}, db{w(b.p0), w(b.p1), w(b.p2)};
    const Vec3<double> va[3] = {da.p0, da.p1, da.p2}, vb[3] = {db.p0, db.p1, db.p2};
    double best = INFINITY;
    for (int i = 0; i < 3; ++i) {
        best = std::min(best, std::sqrt(closest_point_on_triangle(va[i], db).distance_squared));
        best = std::min(best, std::sqrt(closest_point_on_triangle(vb[i], da).distance_squared));
        for (int j = 0; j < 3; ++j) best = std::min(best, segment_segment(va[i], va[(i + 1) % 3], vb[j], vb[(j + 1) % 3]));
    }
    return best;
}

TYPED_TEST(TriangleTriangle, DistanceMatchesBruteForce) {
    using T = TypeParam;
    std::mt19937 rng(9);
    std::uniform_real_distribution<T> u(T(-1), T(1));
    const double tol = std::is_same_v<T, float> ? 2e-6 : 1e-9;
    int separated = 0;
    for (int k = 0; k < 4000; ++k) {
        auto p = [&](T shift) { return Vec3<T>{u(rng) + shift, u(rng), u(rng)}; };
        const T shift = T(k % 4) * T(0.7);
        Triangle<T> a{p(0), p(0), p(0)}, b{p(shift), p(shift), p(shift)};
        if (k % 10 == 0) b.p2 = b.p1;  // zero-area
        if (k % 10 == 1) a = Triangle<T>{a.p0, a.p0, a.p0};
        const TriangleDistance<T> d = triangle_distance(a, b);
        const bool meet = triangles_intersect(a, b);
        ASSERT_EQ(d.distance_squared == T(0), meet) << k;
        // The closest points lie on their triangles and are as far apart as reported.
        const double on_a = closest_point_on_triangle(d.point_a, a).distance_squared;
        const double on_b = closest_point_on_triangle(d.point_b, b).distance_squared;
        EXPECT_LE(std::sqrt(on_a), tol * 4) << k;
        EXPECT_LE(std::sqrt(on_b), tol * 4) << k;
        const Vec3<T> gap = d.point_a - d.point_b;
        if (meet) {
            EXPECT_LE(length(gap), T(tol * 4)) << k;
            continue;
        }
        ++separated;
        EXPECT_NEAR(std::sqrt(double(d.distance_squared)), double(length(gap)), tol * 4) << k;
        EXPECT_NEAR(std::sqrt(double(d.distance_squared)), brute_distance(a, b), tol) << k;
    }
    EXPECT_GT(separated, 1000);
}

TYPED_TEST(TriangleTriangle, DistanceHandMade) {
    using T = TypeParam;
    using Tri = Triangle<T>;
    const Tri a{{0, 0, 0}, {4, 0, 0}, {0, 4, 0}};
    // Parallel, 2 above: distance 2 (face-vertex); edge over edge, 3 apart in z and crossing in xy.
    EXPECT_EQ(triangle_distance(a, Tri{{1, 1, 2}, {2, 1, 2}, {1, 2, 2}}).distance_squared, T(4));
    const auto e = triangle_distance(a, Tri{{2, -1, 3}, {2, 1, 3}, {2, 0, 9}});
    EXPECT_NEAR(double(e.distance_squared), 9.0, 1e-6);
    EXPECT_NEAR(double(e.point_a.x), 2.0, 1e-6);
    EXPECT_NEAR(double(e.point_a.y), 0.0, 1e-6);
    // Coplanar, apart by 1 along x.
    EXPECT_NEAR(double(triangle_distance(a, Tri{{5, 0, 0}, {6, 0, 0}, {5, 1, 0}}).distance_squared), 1.0, 1e-6);
    // Both points: distance between the points.
    EXPECT_EQ(triangle_distance(Tri{{1, 2, 3}, {1, 2, 3}, {1, 2, 3}}, Tri{{1, 2, 5}, {1, 2, 5}, {1, 2, 5}}).distance_squared, T(4));
}

TYPED_TEST(TriangleTriangle, PlaneSeparationBoundsTheDistance) {
    // plane_separation_squared is a lower bound of triangle_distance (mesh_distance prunes with it): on random
    // pairs, on nearly parallel pairs across small gaps (where it is nearly the distance), far from the origin,
    // and with degenerate triangles; and it is not trivially 0.
    using T = TypeParam;
    std::mt19937 rng(12);
    std::uniform_real_distribution<T> u(T(-1), T(1));
    std::normal_distribution<T> g;
    int tight = 0;
    for (int k = 0; k < 10000; ++k) {
        const T reach = std::pow(T(10), T(k % 5));  // 1 to 10^4 from the origin
        const Vec3<T> at = Vec3<T>{u(rng), u(rng), u(rng)} * reach;
        auto p = [&](const Vec3<T>& o) { return o + Vec3<T>{u(rng), u(rng), u(rng)}; };
        Triangle<T> a{p(at), p(at), p(at)}, b;
        if (k % 2 == 0) {
            // b: a copy of a moved along a's normal by a small gap and jittered.
            const Vec3<T> n = normalize(cross(a.p1 - a.p0, a.p2 - a.p0));
            const T gap = std::pow(T(10), T(-4) * std::abs(u(rng))) * T(0.1);
            auto jitter = [&](const Vec3<T>& v) { return v + n * gap + Vec3<T>{g(rng), g(rng), g(rng)} * (gap * T(0.01)); };
            b = {jitter(a.p0), jitter(a.p1), jitter(a.p2)};
        } else {
            const Vec3<T> shift{u(rng) * T(2), u(rng), u(rng)};
            b = {p(at + shift), p(at + shift), p(at + shift)};
        }
        if (k % 17 == 0) b.p2 = b.p1;  // zero-area
        if (k % 19 == 0) a = Triangle<T>{a.p0, a.p0, a.p1};
        const T bound = plane_separation_squared(a, b);
        const T d2 = triangle_distance(a, b).distance_squared;
        const double exact = brute_distance(a, b);
        ASSERT_GE(bound, T(0)) << k;
        ASSERT_LE(double(bound), exact * exact) << k << " at " << reach;
        // triangle_distance rounds its closest points to T, so its figure may be lower by that rounding.
        const double rounding = 4.0 * double(std::numeric_limits<T>::epsilon()) * (double(reach) + 4.0);
        ASSERT_LE(std::sqrt(double(bound)), std::sqrt(double(d2)) + rounding) << k << " at " << reach;
        if (k % 2 == 0 && bound >= d2 * T(0.9)) ++tight;
    }
    EXPECT_GT(tight, 2500);  // of the 5000 near-parallel pairs
    // Parallel, 2 apart, overlapping in projection: the bound is the distance (less its rounding allowance).
    const Triangle<T> a{{0, 0, 0}, {4, 0, 0}, {0, 4, 0}}, above{{1, 1, 2}, {2, 1, 2}, {1, 2, 2}};
    EXPECT_NEAR(double(plane_separation_squared(a, above)), 4.0, 1e-5);
    EXPECT_NEAR(double(plane_separation_squared(above, a)), 4.0, 1e-5);
    // Crossing planes, or one triangle cutting the other's plane: 0.
    EXPECT_EQ(plane_separation_squared(a, Triangle<T>{{1, 1, -1}, {2, 1, 1}, {1, 2, 1}}), T(0));
}

}  // namespace
