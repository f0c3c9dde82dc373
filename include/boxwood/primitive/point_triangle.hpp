#pragma once
// The closest point of a triangle to a point, with its barycentrics and the feature (face, edge, vertex) it
// lies on: the leaf test of closest-point, nearest, signed-distance and distance queries.
//
// Reference: C. Ericson, "Real-Time Collision Detection", Morgan Kaufmann 2005, section 5.1.5: the point is
// classified against the Voronoi regions of the three vertices, then the three edges, and only then projected
// onto the face, using six dot products and three 2x2 determinants (va, vb, vc: the unnormalised barycentrics).
//
// Robustness. Ericson's code divides by |ab|^2-like terms and by va + vb + vc = |ab x ac|^2, both zero for
// zero-area triangles (make_triangles stores those as (a, a, b)), where it would return NaN. Here:
//  - an edge's Voronoi region is taken only for an edge of non-zero length (so no division is by zero);
//  - the determinants are differences of products with the error of one product recovered (Kahan, via
//    detail::difference_of_products), and float input is evaluated in double, where differences of floats
//    and their products are exact, so region signs are right far below float's resolution;
//  - a triangle whose face region is reached with va + vb + vc <= tau * L^4 (L its longest edge, tau = 2^-40,
//    i.e. height / L below about 1e-6) is also treated as the union of its three segments, and the nearer
//    of the projection and the segment answer wins. Every candidate lies on the triangle, so taking the
//    minimum can only help; the degenerate cases (collinear, coincident) then come out exact.
// The result is never NaN for finite input.
#include <algorithm>
#include <cstdint>

#include "boxwood/primitive/triangle.hpp"

namespace boxwood {

// Feature codes of PointTriangleResult::feature.
enum : std::uint8_t {
    feature_face = 0,
    feature_vertex0 = 1, feature_vertex1 = 2, feature_vertex2 = 3,
    feature_edge01 = 4, feature_edge12 = 5, feature_edge20 = 6,
};

// P = (1-u-v) p0 + u p1 + v p2; feature: 0 = face interior, 1,2,3 = vertex p0,p1,p2, 4,5,6 = edge p0p1,p1p2,p2p0.
// distance_squared = |P - query|^2.
template <class T>
struct PointTriangleResult {
    Vec3<T> point;
    T u, v;
    T distance_squared;
    std::uint8_t feature;
};

namespace detail {

// Working result in the evaluation type E (double for float input).
template <class E>
struct PointTriangleWork {
    E u, v;
    std::uint8_t feature;
};

// Closest point of segment [a, a + d] to p as the parameter s in [0, 1] (0 when d is zero).
template <class E>
inline E segment_parameter(const Vec3<E>& ap, const Vec3<E>& d) {
    const E dd = dot(d, d), t = dot(ap, d);
    if (!(dd > E(0)) || t <= E(0)) return E(0);
    return t >= dd ? E(1) : t / dd;
}

// Nearest of the three segments (the triangle's boundary), for degenerate and near-degenerate triangles.
template <class E>
inline PointTriangleWork<E> closest_on_boundary(const Vec3<E>& p, const Vec3<E>& a, const Vec3<E>& b,
                                                const Vec3<E>& c) {
    // One candidate per edge: its squared distance, parameter along the edge and feature (a vertex when the
    // parameter is an end).
    struct Candidate { E d2, t; std::uint8_t feature; };
    auto edge = [&](const Vec3<E>& s, const Vec3<E>& e, std::uint8_t edge_feature, std::uint8_t start_vertex,
                    std::uint8_t end_vertex) {
        const E t = segment_parameter(p - s, e - s);
        const Vec3<E> q = s + (e - s) * t;
        const std::uint8_t f = t == E(0) ? start_vertex : t == E(1) ? end_vertex : edge_feature;
        return Candidate{dot(p - q, p - q), t, f};
    };
    const Candidate e01 = edge(a, b, feature_edge01, feature_vertex0, feature_vertex1);
    const Candidate e12 = edge(b, c, feature_edge12, feature_vertex1, feature_vertex2);
    const Candidate e20 = edge(c, a, feature_edge20, feature_vertex2, feature_vertex0);
    if (e01.d2 <= e12.d2 && e01.d2 <= e20.d2) return {e01.t, E(0), e01.feature};
    if (e12.d2 <= e20.d2) return {E(1) - e12.t, e12.t, e12.feature};
    return {E(0), E(1) - e20.t, e20.feature};
}

template <class E>
inline Vec3<E> barycentric_point(const Vec3<E>& a, const Vec3<E>& b, const Vec3<E>& c, E u, E v) {
    return a + (b - a) * u + (c - a) * v;
}

}  // namespace detail

template <class T>
[[nodiscard]] inline PointTriangleResult<T> closest_point_on_triangle(const Vec3<T>& query, const Triangle<T>& tri) {
    using E = detail::edge_type<T>;
    auto widen = [](const Vec3<T>& x) { return Vec3<E>{E(x.x), E(x.y), E(x.z)}; };
    const Vec3<E> p = widen(query), a = widen(tri.p0), b = widen(tri.p1), c = widen(tri.p2);

    auto finish = [&](const detail::PointTriangleWork<E>& w) {
        const Vec3<E> q = w.feature == feature_vertex0   ? a
                          : w.feature == feature_vertex1 ? b
                          : w.feature == feature_vertex2 ? c
                                                         : detail::barycentric_point(a, b, c, w.u, w.v);
        const Vec3<E> d = p - q;
        return PointTriangleResult<T>{Vec3<T>{T(q.x), T(q.y), T(q.z)}, T(w.u), T(w.v), T(dot(d, d)), w.feature};
    };
    // An edge's region is taken only when the edge has non-zero length (n + m > 0): Ericson's tests put a
    // point in the region of a zero-length edge whenever it is beside it, which is wrong for (a, a, b).
    auto ratio = [](E n, E m) { return n / (n + m); };

    const Vec3<E> ab = b - a, ac = c - a, ap = p - a;
    const E d1 = dot(ab, ap), d2 = dot(ac, ap);
    if (d1 <= E(0) && d2 <= E(0)) return finish({E(0), E(0), feature_vertex0});

    const Vec3<E> bp = p - b;
    const E d3 = dot(ab, bp), d4 = dot(ac, bp);
    if (d3 >= E(0) && d4 <= d3) return finish({E(1), E(0), feature_vertex1});

    const E vc = detail::difference_of_products(d1, d4, d3, d2);
    if (vc <= E(0) && d1 >= E(0) && d3 <= E(0) && d1 - d3 > E(0)) return finish({ratio(d1, -d3), E(0), feature_edge01});

    const Vec3<E> cp = p - c;
    const E d5 = dot(ab, cp), d6 = dot(ac, cp);
    if (d6 >= E(0) && d5 <= d6) return finish({E(0), E(1), feature_vertex2});

    const E vb = detail::difference_of_products(d5, d2, d1, d6);
    if (vb <= E(0) && d2 >= E(0) && d6 <= E(0) && d2 - d6 > E(0)) return finish({E(0), ratio(d2, -d6), feature_edge20});

    const E va = detail::difference_of_products(d3, d6, d5, d4);
    if (va <= E(0) && d4 - d3 >= E(0) && d5 - d6 >= E(0) && (d4 - d3) + (d5 - d6) > E(0)) {
        const E s = ratio(d4 - d3, d5 - d6);
        return finish({E(1) - s, s, feature_edge12});
    }

    // Face region: project, unless the triangle is too thin for the determinants to be trusted.
    const E denom = va + vb + vc;
    const Vec3<E> bc = c - b;
    const E l2 = std::max(dot(ab, ab), std::max(dot(ac, ac), dot(bc, bc)));
    constexpr E tau = E(1) / E(1ull << 40);
    if (denom > tau * l2 * l2) return finish({vb / denom, vc / denom, feature_face});

    const detail::PointTriangleWork<E> boundary = detail::closest_on_boundary(p, a, b, c);
    if (denom > E(0) && va > E(0) && vb > E(0) && vc > E(0)) {
        const Vec3<E> qf = detail::barycentric_point(a, b, c, vb / denom, vc / denom);
        const Vec3<E> qb = detail::barycentric_point(a, b, c, boundary.u, boundary.v);
        if (dot(p - qf, p - qf) < dot(p - qb, p - qb)) return finish({vb / denom, vc / denom, feature_face});
    }
    return finish(boundary);
}

}  // namespace boxwood
