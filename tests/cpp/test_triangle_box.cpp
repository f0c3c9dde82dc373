// primitive/triangle_box.hpp: the separating axis test against clipping the triangle by the box's six
// planes in double (an independent reference), on random pairs and on exactly touching configurations.
#include <gtest/gtest.h>

#include <array>
#include <cmath>
#include <utility>
#include <random>
#include <type_traits>
#include <vector>

#include "boxwood/primitive/triangle_box.hpp"
#include "boxwood/query/frustum.hpp"  // detail::clip_triangle, the reference
#include "boxwood/extern_templates.hpp"
#include "exact.hpp"

namespace {

using namespace boxwood;
using test::Rational;
using test::Wide;

// Reference: is anything left of the triangle after clipping by the six slab half-spaces of `box`?
template <class T>
bool clip_reference(const Triangle<T>& tri, const Aabb<T>& box) {
    std::array<Plane<T>, 6> planes;
    for (std::size_t a = 0; a < 3; ++a) {
        Vec3<T> n{};
        n[a] = T(1);
        planes[2 * a] = {n, -box.lo[a]};        // x >= lo
        planes[2 * a + 1] = {-n, box.hi[a]};    // x <= hi
    }
    Vec3<detail::edge_type<T>> poly[9];
    return detail::clip_triangle<T>(tri, planes, 0x3f, poly) != 0;
}

template <class T>
class TriangleBox : public ::testing::Test {};
using Scalars = ::testing::Types<float, double>;
TYPED_TEST_SUITE(TriangleBox, Scalars);

TYPED_TEST(TriangleBox, RandomPairsAgreeWithClipping) {
    using T = TypeParam;
    std::mt19937 rng(7);
    std::uniform_real_distribution<T> u(T(-1), T(1));
    std::uniform_real_distribution<T> s(T(0.01), T(1.5));
    int hits = 0, misses = 0, disagreements = 0;
    for (int k = 0; k < 40000; ++k) {
        const Vec3<T> c{u(rng), u(rng), u(rng)};
        const T size = s(rng);
        auto jitter = [&] { return c + Vec3<T>{u(rng), u(rng), u(rng)} * size; };
        const Triangle<T> tri{jitter(), jitter(), jitter()};
        const Vec3<T> h{s(rng) * T(0.5), s(rng) * T(0.5), s(rng) * T(0.5)};
        const Aabb<T> box{-h, h};
        const bool got = triangle_box_overlap(tri, box), want = clip_reference(tri, box);
        if (got != want) {
            // A disagreement must be a near-touch: growing / shrinking the box by a rounding-sized amount flips
            // the reference.
            const T e = std::is_same_v<T, float> ? T(1e-5) : T(1e-12);
            const Aabb<T> grown{box.lo - Vec3<T>(e), box.hi + Vec3<T>(e)}, shrunk{box.lo + Vec3<T>(e), box.hi - Vec3<T>(e)};
            EXPECT_TRUE(clip_reference(tri, grown) && !clip_reference(tri, shrunk)) << "k " << k;
            ++disagreements;
        }
        (want ? hits : misses)++;
    }
    EXPECT_GT(hits, 5000);
    EXPECT_GT(misses, 5000);
    EXPECT_LE(disagreements, 4);
}

// Exact clipping of an integer triangle by an integer box's six slabs.
template <class T>
bool exact_clip_reference(const Triangle<T>& tri, const Aabb<T>& box) {
    using P = std::array<Rational, 3>;
    auto r = [](T x) { return Rational(Wide(x)); };
    std::vector<P> poly{{r(tri.p0.x), r(tri.p0.y), r(tri.p0.z)}, {r(tri.p1.x), r(tri.p1.y), r(tri.p1.z)},
                        {r(tri.p2.x), r(tri.p2.y), r(tri.p2.z)}};
    for (std::size_t axis = 0; axis < 3 && !poly.empty(); ++axis)
        for (int side = 0; side < 2 && !poly.empty(); ++side) {
            const Rational plane = r(side == 0 ? box.lo[axis] : box.hi[axis]);
            auto dist = [&](const P& x) { return side == 0 ? x[axis] - plane : plane - x[axis]; };
            std::vector<P> next;
            for (std::size_t i = 0; i < poly.size(); ++i) {
                const P& a = poly[i];
                const P& b = poly[(i + 1) % poly.size()];
                const Rational da = dist(a), db = dist(b);
                if (da.sign() >= 0) next.push_back(a);
                if ((da.sign() >= 0) != (db.sign() >= 0)) {
                    const Rational t = da / (da - db);
                    next.push_back({a[0] + (b[0] - a[0]) * t, a[1] + (b[1] - a[1]) * t, a[2] + (b[2] - a[2]) * t});
                }
            }
            poly = std::move(next);
        }
    return !poly.empty();
}

// Triangles on an integer grid against integer boxes: many touch the box exactly (at a corner, along an
// edge or a face), where the SAT's values are exact and must agree with exact clipping.
TYPED_TEST(TriangleBox, GridTrianglesTouchingExactly) {
    using T = TypeParam;
    std::mt19937 rng(11);
    std::uniform_int_distribution<int> g(-3, 3);
    int overlapping = 0;
    for (int k = 0; k < 30000; ++k) {
        auto p = [&] { return Vec3<T>{T(g(rng)), T(g(rng)), T(g(rng))}; };
        const Triangle<T> tri{p(), p(), p()};
        const Vec3<T> lo = p();
        const Aabb<T> box{lo, lo + Vec3<T>{T(1 + (k % 2)), T(1), T(2)}};
        const bool want = exact_clip_reference(tri, box);
        ASSERT_EQ(triangle_box_overlap(tri, box), want)
            << "k " << k << " tri (" << tri.p0.x << "," << tri.p0.y << "," << tri.p0.z << ") (" << tri.p1.x << ","
            << tri.p1.y << "," << tri.p1.z << ") (" << tri.p2.x << "," << tri.p2.y << "," << tri.p2.z << ")";
        overlapping += want;
    }
    EXPECT_GT(overlapping, 1000);
}

TYPED_TEST(TriangleBox, HandMadeCases) {
    using T = TypeParam;
    const Aabb<T> box{{0, 0, 0}, {1, 1, 1}};
    auto tri = [](Vec3<T> a, Vec3<T> b, Vec3<T> c) { return Triangle<T>{a, b, c}; };
    // Vertex exactly on the box's corner, rest outside.
    EXPECT_TRUE(triangle_box_overlap(tri({1, 1, 1}, {2, 1, 1}, {1, 2, 3}), box));
    // Edge along a box edge, triangle outside.
    EXPECT_TRUE(triangle_box_overlap(tri({0, 0, 1}, {1, 0, 1}, {0.5, -1, 2}), box));
    // A triangle in the plane z = 1 (the top face) covering it.
    EXPECT_TRUE(triangle_box_overlap(tri({-5, -5, 1}, {5, -5, 1}, {0, 5, 1}), box));
    // The same plane lifted by a bit: no contact.
    EXPECT_FALSE(triangle_box_overlap(tri({-5, -5, T(1.001)}, {5, -5, T(1.001)}, {0, 5, T(1.001)}), box));
    // Big triangle enclosing the box's cross-section (all vertices far outside): the face cuts the box.
    EXPECT_TRUE(triangle_box_overlap(tri({-10, -10, 0.5}, {10, -10, 0.5}, {0, 10, 0.5}), box));
    // Separated only by an edge cross axis: triangle passing diagonally just past the corner (1,1,*).
    EXPECT_FALSE(triangle_box_overlap(tri({T(2.1), 0, -1}, {0, T(2.1), -1}, {T(1.05), T(1.05), 5}), box));
    EXPECT_TRUE(triangle_box_overlap(tri({2, 0, -1}, {0, 2, -1}, {1, 1, 5}), box));  // touches the edge x = y = 1
    // Degenerate triangles: a segment piercing the box, a segment missing it, points.
    EXPECT_TRUE(triangle_box_overlap(tri({-1, 0.5, 0.5}, {-1, 0.5, 0.5}, {2, 0.5, 0.5}), box));
    EXPECT_FALSE(triangle_box_overlap(tri({-1, 2, 0.5}, {-1, 2, 0.5}, {2, T(1.5), 0.5}), box));
    EXPECT_TRUE(triangle_box_overlap(tri({0.5, 0.5, 0.5}, {0.5, 0.5, 0.5}, {0.5, 0.5, 0.5}), box));
    EXPECT_TRUE(triangle_box_overlap(tri({1, 1, 1}, {1, 1, 1}, {1, 1, 1}), box));
    EXPECT_FALSE(triangle_box_overlap(tri({1, 1, 2}, {1, 1, 2}, {1, 1, 2}), box));
    // Flat box (zero thickness) and a triangle crossing its plane.
    const Aabb<T> flat{{0, 0, 0}, {1, 1, 0}};
    EXPECT_TRUE(triangle_box_overlap(tri({0.5, 0.5, -1}, {T(0.6), 0.5, 1}, {0.5, T(0.6), 1}), flat));
    EXPECT_FALSE(triangle_box_overlap(tri({0.5, 0.5, T(0.1)}, {T(0.6), 0.5, 1}, {0.5, T(0.6), 1}), flat));
    // Point box at a triangle's vertex, on its edge and inside its face.
    const Triangle<T> t = tri({0, 0, 0}, {4, 0, 0}, {0, 4, 0});
    for (const Vec3<T>& q : {Vec3<T>{0, 0, 0}, Vec3<T>{2, 0, 0}, Vec3<T>{1, 1, 0}, Vec3<T>{2, 2, 0}})
        EXPECT_TRUE(triangle_box_overlap(t, Aabb<T>{q, q}));
    EXPECT_FALSE(triangle_box_overlap(t, Aabb<T>{{T(2.5), 2, 0}, {T(2.5), 2, 0}}));
    // Huge and tiny mixed.
    const Triangle<T> huge = tri({-1e6, -1e6, 0}, {1e6, -1e6, 0}, {0, 1e6, 0});
    EXPECT_TRUE(triangle_box_overlap(huge, Aabb<T>{{T(0.25), T(0.25), T(-1e-3)}, {T(0.25) + T(1e-3), T(0.25), T(1e-3)}}));
    EXPECT_FALSE(triangle_box_overlap(huge, Aabb<T>{{0, 0, T(1e-3)}, {T(1e-3), T(1e-3), T(2e-3)}}));
}

}  // namespace
