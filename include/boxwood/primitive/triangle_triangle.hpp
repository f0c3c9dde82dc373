#pragma once
// Triangle-triangle intersection (closed: touching counts) and distance with closest points: the narrow
// phase of collide and mesh_distance.
//
// Intersection. Two convex sets meet iff a boundary point of one lies in the other, and a triangle's
// boundary is its three edges; so the triangles meet iff an edge of one meets the other triangle. Each
// edge-triangle test is decided by orientation predicates only, as in O. Devillers, P. Guigue, "Faster
// Triangle-Triangle Intersection Tests", INRIA RR-4488, 2002 (and T. Moeller, "A Fast Triangle-Triangle
// Intersection Test", JGT 2(2), 1997, for the plane-side rejection first):
//  - both edge ends strictly on one side of the other triangle's plane: no contact;
//  - ends on both sides (or one on the plane): the line crosses the plane once, inside the triangle iff
//    the three orientations orient3d(p, q, t_i, t_j) over its edges agree in sign (zeros allowed);
//  - both ends on the plane (coplanar): a 2D test, projected along the normal's largest axis: an end
//    inside the triangle, or the edge meeting one of the triangle's edges.
// Unlike Guigue-Devillers' case analysis this needs no non-degeneracy: a zero-area triangle is the union
// of its edges, which are then tested against the other triangle (segment-segment when both are
// degenerate). It costs a few more predicates than the case analysis, but only after the plane-side
// rejection, which settles most pairs.
//
// Distance. For triangles that do not meet, the closest pair lies on two edges or on a vertex and the
// other triangle (the classic result used by e.g. PQP's TriDist), so the distance is the minimum over the
// nine edge pairs (C. Ericson, "Real-Time Collision Detection", 2005, 5.1.9, closest points of two
// segments) and the six vertex-triangle pairs (5.1.5, via closest_point_on_triangle). Meeting triangles
// have distance 0 with a common point as both closest points.
//
// Precision: float input is evaluated in double, where differences of coordinates are exact and the
// predicates' products nearly so; predicates are exact (hence so are touching and coplanar decisions) for
// coordinates on a coarse power-of-two grid, and otherwise wrong only within rounding of a touching
// configuration. For double input the predicates carry ordinary double rounding.
#include <algorithm>
#include <cmath>
#include <cstddef>
#include <limits>
#include <utility>

#include "boxwood/primitive/point_triangle.hpp"
#include "boxwood/primitive/triangle.hpp"

namespace boxwood {

// Closest points: point_a on the first triangle, point_b on the second; distance_squared = |a - b|^2.
template <class T>
struct TriangleDistance {
    T distance_squared;
    Vec3<T> point_a, point_b;
};

namespace detail {

template <class E>
inline Vec3<E> exact_cross(const Vec3<E>& a, const Vec3<E>& b) {
    return {difference_of_products(a.y, b.z, a.z, b.y), difference_of_products(a.z, b.x, a.x, b.z),
            difference_of_products(a.x, b.y, a.y, b.x)};
}

// > 0 when d lies on the side of plane (a, b, c) that its normal (b - a) x (c - a) points to.
template <class E>
inline E orient3d(const Vec3<E>& a, const Vec3<E>& b, const Vec3<E>& c, const Vec3<E>& d) {
    return dot(exact_cross(b - a, c - a), d - a);
}

template <class E>
inline int sign_of(E x) {
    return (x > E(0)) - (x < E(0));
}

// A 2D point: the two coordinates kept when dropping axis `drop`.
template <class E>
struct Point2 {
    E x, y;
};
template <class E>
inline Point2<E> project_dropping(const Vec3<E>& p, std::size_t drop) {
    return {p[(drop + 1) % 3], p[(drop + 2) % 3]};
}
template <class E>
inline E orient2d(const Point2<E>& a, const Point2<E>& b, const Point2<E>& c) {
    return difference_of_products(b.x - a.x, c.y - a.y, b.y - a.y, c.x - a.x);
}

// Closed 2D segments [a, b] and [c, d], either possibly a point.
template <class E>
inline bool segments_meet_2d(const Point2<E>& a, const Point2<E>& b, const Point2<E>& c, const Point2<E>& d) {
    const int o1 = sign_of(orient2d(a, b, c)), o2 = sign_of(orient2d(a, b, d));
    const int o3 = sign_of(orient2d(c, d, a)), o4 = sign_of(orient2d(c, d, b));
    if (o1 == 0 && o2 == 0 && o3 == 0 && o4 == 0) {
        // Collinear (or points): overlap of the projections on both axes.
        auto overlap = [](E a0, E a1, E b0, E b1) {
            return std::max(std::min(a0, a1), std::min(b0, b1)) <= std::min(std::max(a0, a1), std::max(b0, b1));
        };
        return overlap(a.x, b.x, c.x, d.x) && overlap(a.y, b.y, c.y, d.y);
    }
    return o1 * o2 <= 0 && o3 * o4 <= 0;
}

// Closed 2D triangle (any orientation, non-degenerate) contains p.
template <class E>
inline bool triangle_contains_2d(const Point2<E>& t0, const Point2<E>& t1, const Point2<E>& t2, const Point2<E>& p) {
    const int s0 = sign_of(orient2d(t0, t1, p)), s1 = sign_of(orient2d(t1, t2, p)), s2 = sign_of(orient2d(t2, t0, p));
    return (s0 >= 0 && s1 >= 0 && s2 >= 0) || (s0 <= 0 && s1 <= 0 && s2 <= 0);
}

// Closest points of segments [p1, q1] and [p2, q2] (either may be a point), Ericson 5.1.9 without the
// epsilon: only an exactly zero length is a point. Returns the squared distance.
template <class E>
inline E closest_segment_segment(const Vec3<E>& p1, const Vec3<E>& q1, const Vec3<E>& p2, const Vec3<E>& q2,
                                 Vec3<E>& c1, Vec3<E>& c2) {
    const Vec3<E> d1 = q1 - p1, d2 = q2 - p2, r = p1 - p2;
    const E a = dot(d1, d1), e = dot(d2, d2), f = dot(d2, r);
    auto clamp01 = [](E x) { return x < E(0) ? E(0) : (x > E(1) ? E(1) : x); };  // NaN -> 1 never arises: no 0/0
    E s = 0, t = 0;
    if (a == E(0)) {
        t = e == E(0) ? E(0) : clamp01(f / e);
    } else {
        const E c = dot(d1, r);
        if (e == E(0)) {
            s = clamp01(-c / a);
        } else {
            const E b = dot(d1, d2), denom = difference_of_products(a, e, b, b);
            s = denom > E(0) ? clamp01(difference_of_products(b, f, c, e) / denom) : E(0);
            t = (b * s + f) / e;
            if (t < E(0)) {
                t = 0;
                s = clamp01(-c / a);
            } else if (t > E(1)) {
                t = 1;
                s = clamp01((b - c) / a);
            }
        }
    }
    c1 = p1 + d1 * s;
    c2 = p2 + d2 * t;
    return dot(c1 - c2, c1 - c2);
}

// Closed 3D segments [p, q] and [r, s], either possibly a point; a common point goes to *witness.
template <class E>
inline bool segments_meet(const Vec3<E>& p, const Vec3<E>& q, const Vec3<E>& r, const Vec3<E>& s, Vec3<E>* witness) {
    if (orient3d(p, q, r, s) != E(0)) return false;
    const Vec3<E> n = exact_cross(q - p, s - r);
    bool meet;
    if (n.x != E(0) || n.y != E(0) || n.z != E(0)) {
        const std::size_t k = largest_axis(abs(n));
        meet = segments_meet_2d(project_dropping(p, k), project_dropping(q, k), project_dropping(r, k),
                                project_dropping(s, k));
    } else {
        // Parallel, or one is a point: collinear with the longer one's line, then overlapping along it.
        const bool pq_longer = dot(q - p, q - p) >= dot(s - r, s - r);
        const Vec3<E> base = pq_longer ? p : r, d = pq_longer ? q - p : s - r;
        if (d == Vec3<E>(E(0))) {  // two points
            if (p != r) return false;
            if (witness) *witness = p;
            return true;
        }
        auto on_line = [&](const Vec3<E>& x) {
            const Vec3<E> c = exact_cross(d, x - base);
            return c.x == E(0) && c.y == E(0) && c.z == E(0);
        };
        if (!(on_line(p) && on_line(q) && on_line(r) && on_line(s))) return false;
        const std::size_t k = largest_axis(abs(d));
        meet = std::max(std::min(p[k], q[k]), std::min(r[k], s[k])) <= std::min(std::max(p[k], q[k]), std::max(r[k], s[k]));
    }
    if (meet && witness) {
        Vec3<E> c1, c2;
        closest_segment_segment(p, q, r, s, c1, c2);
        *witness = (c1 + c2) * E(0.5);
    }
    return meet;
}

// A triangle in the evaluation type, with what the edge tests need of it.
template <class E>
struct WideTriangle {
    Vec3<E> v[3];
    Vec3<E> normal;   // (v1 - v0) x (v2 - v0)
    bool degenerate;  // normal is exactly zero
    std::size_t drop; // largest axis of |normal|: the axis dropped for 2D tests in its plane

    template <class T>
    explicit WideTriangle(const Triangle<T>& t)
        : v{{E(t.p0.x), E(t.p0.y), E(t.p0.z)}, {E(t.p1.x), E(t.p1.y), E(t.p1.z)}, {E(t.p2.x), E(t.p2.y), E(t.p2.z)}},
          normal(exact_cross(v[1] - v[0], v[2] - v[0])),
          degenerate(normal.x == E(0) && normal.y == E(0) && normal.z == E(0)),
          drop(largest_axis(abs(normal))) {}
};

// Segment [p, q] against non-degenerate triangle t, with op, oq their orient3d against t's plane.
template <class E>
inline bool segment_meets_triangle(const Vec3<E>& p, const Vec3<E>& q, E op, E oq, const WideTriangle<E>& t,
                                   Vec3<E>* witness) {
    const int sp = sign_of(op), sq = sign_of(oq);
    if (sp * sq > 0) return false;
    if (sp == 0 && sq == 0) {
        const std::size_t k = t.drop;
        const Point2<E> a = project_dropping(t.v[0], k), b = project_dropping(t.v[1], k), c = project_dropping(t.v[2], k);
        const Point2<E> p2 = project_dropping(p, k), q2 = project_dropping(q, k);
        for (const auto& [end, end3] : {std::pair{p2, p}, std::pair{q2, q}})
            if (triangle_contains_2d(a, b, c, end)) {
                if (witness) *witness = end3;
                return true;
            }
        for (int i = 0; i < 3; ++i)
            if (segments_meet_2d(p2, q2, project_dropping(t.v[i], k), project_dropping(t.v[(i + 1) % 3], k))) {
                if (witness) {
                    Vec3<E> c1, c2;
                    closest_segment_segment(p, q, t.v[i], t.v[(i + 1) % 3], c1, c2);
                    *witness = (c1 + c2) * E(0.5);
                }
                return true;
            }
        return false;
    }
    const int s0 = sign_of(orient3d(p, q, t.v[0], t.v[1])), s1 = sign_of(orient3d(p, q, t.v[1], t.v[2])),
              s2 = sign_of(orient3d(p, q, t.v[2], t.v[0]));
    if (!((s0 >= 0 && s1 >= 0 && s2 >= 0) || (s0 <= 0 && s1 <= 0 && s2 <= 0))) return false;
    if (witness) *witness = sp == 0 ? p : sq == 0 ? q : p + (q - p) * (op / (op - oq));
    return true;
}

// Edges of `a` against triangle `b` (non-degenerate), with `side[i]` = orient3d of a.v[i] against b's plane.
template <class E>
inline bool edges_meet_triangle(const WideTriangle<E>& a, const E (&side)[3], const WideTriangle<E>& b,
                                Vec3<E>* witness) {
    for (int i = 0; i < 3; ++i) {
        const int j = (i + 1) % 3;
        if (segment_meets_triangle(a.v[i], a.v[j], side[i], side[j], b, witness)) return true;
    }
    return false;
}

// Never inlined: one compiled body for every caller, so that collide's walks, mesh_distance and a brute force
// get the same answer for the same pair. (Inlined, GCC may fuse a product and a sum into one fma at one call
// site and not at another, and near a touching configuration that flips the answer: the dragon's self-collision
// differed by four pairs between two programs.)
template <class E>
[[gnu::noinline]] inline bool wide_triangles_meet(const WideTriangle<E>& a, const WideTriangle<E>& b, Vec3<E>* witness) {
    if (a.degenerate && b.degenerate) {
        for (int i = 0; i < 3; ++i)
            for (int j = 0; j < 3; ++j)
                if (segments_meet(a.v[i], a.v[(i + 1) % 3], b.v[j], b.v[(j + 1) % 3], witness)) return true;
        return false;
    }
    E sa[3] = {0, 0, 0}, sb[3] = {0, 0, 0};  // a's vertices against b's plane, b's against a's
    if (!b.degenerate) {
        for (int i = 0; i < 3; ++i) sa[i] = orient3d(b.v[0], b.v[1], b.v[2], a.v[i]);
        if ((sa[0] > E(0) && sa[1] > E(0) && sa[2] > E(0)) || (sa[0] < E(0) && sa[1] < E(0) && sa[2] < E(0)))
            return false;
    }
    if (!a.degenerate) {
        for (int i = 0; i < 3; ++i) sb[i] = orient3d(a.v[0], a.v[1], a.v[2], b.v[i]);
        if ((sb[0] > E(0) && sb[1] > E(0) && sb[2] > E(0)) || (sb[0] < E(0) && sb[1] < E(0) && sb[2] < E(0)))
            return false;
    }
    // A degenerate triangle is its edges: only they need testing against the other.
    if (!b.degenerate && edges_meet_triangle(a, sa, b, witness)) return true;
    if (!a.degenerate && edges_meet_triangle(b, sb, a, witness)) return true;
    return false;
}

}  // namespace detail

template <class T>
[[nodiscard]] inline bool triangles_intersect(const Triangle<T>& a, const Triangle<T>& b) {
    using E = detail::edge_type<T>;
    return detail::wide_triangles_meet(detail::WideTriangle<E>(a), detail::WideTriangle<E>(b), static_cast<Vec3<E>*>(nullptr));
}

template <class T>
[[nodiscard]] inline TriangleDistance<T> triangle_distance(const Triangle<T>& a, const Triangle<T>& b) {
    using E = detail::edge_type<T>;
    const detail::WideTriangle<E> wa(a), wb(b);
    auto narrow = [](const Vec3<E>& p) { return Vec3<T>{T(p.x), T(p.y), T(p.z)}; };
    Vec3<E> common;
    if (detail::wide_triangles_meet(wa, wb, &common)) return {T(0), narrow(common), narrow(common)};

    E best = std::numeric_limits<E>::infinity();
    Vec3<E> best_a, best_b;
    for (int i = 0; i < 3; ++i)
        for (int j = 0; j < 3; ++j) {
            Vec3<E> c1, c2;
            const E d2 = detail::closest_segment_segment(wa.v[i], wa.v[(i + 1) % 3], wb.v[j], wb.v[(j + 1) % 3], c1, c2);
            if (d2 < best) best = d2, best_a = c1, best_b = c2;
        }
    const Vec3<T> va[3] = {a.p0, a.p1, a.p2}, vb[3] = {b.p0, b.p1, b.p2};
    for (int i = 0; i < 3; ++i) {
        const PointTriangleResult<T> on_b = closest_point_on_triangle(va[i], b);
        const Vec3<E> qb{E(on_b.point.x), E(on_b.point.y), E(on_b.point.z)};
        if (const E d2 = dot(qb - wa.v[i], qb - wa.v[i]); d2 < best) best = d2, best_a = wa.v[i], best_b = qb;
        const PointTriangleResult<T> on_a = closest_point_on_triangle(vb[i], a);
        const Vec3<E> qa{E(on_a.point.x), E(on_a.point.y), E(on_a.point.z)};
        if (const E d2 = dot(qa - wb.v[i], qa - wb.v[i]); d2 < best) best = d2, best_a = qa, best_b = wb.v[i];
    }
    return {T(best), narrow(best_a), narrow(best_b)};
}

namespace detail {
// How far y lies strictly on one side of x's plane, rounding allowed for (see plane_separation_squared), as the
// signed vertex value n . (v - o) less its allowance, 0 where it does not (or x has no plane to speak of);
// divided by |n| (the distance) when Distance, else left as it is (only its sign is wanted).
template <bool Distance, class T>
[[nodiscard]] inline edge_type<T> plane_gap(const Triangle<T>& x, const Triangle<T>& y) {
    using E = edge_type<T>;
    constexpr E u = std::numeric_limits<E>::epsilon() / E(2);
    auto largest = [](const Vec3<E>& v) { return std::max({std::abs(v.x), std::abs(v.y), std::abs(v.z)}); };
    const Vec3<E> o = widen_vec<E>(x.p0), e1 = widen_vec<E>(x.p1) - o, e2 = widen_vec<E>(x.p2) - o;
    const Vec3<E> n = cross(e1, e2);
    const E scale = largest(e1) * largest(e2) * (E(64) * u), n2 = dot(n, n);
    if (!(n2 > scale * scale)) return E(0);  // no plane to speak of
    const Vec3<E> d[3] = {widen_vec<E>(y.p0) - o, widen_vec<E>(y.p1) - o, widen_vec<E>(y.p2) - o};
    E above = std::numeric_limits<E>::infinity(), below = std::numeric_limits<E>::infinity();
    for (const Vec3<E>& v : d) {
        const E s = dot(n, v), err = scale * largest(v);
        above = std::min(above, s - err);   // > 0 for all: strictly above, by at least this
        below = std::min(below, -s - err);  // > 0 for all: strictly below
    }
    const E gap = std::max(above, below);
    if (!(gap > E(0))) return E(0);
    if constexpr (Distance) return gap / (std::sqrt(n2) + scale);
    return gap;
}
}  // namespace detail

// A lower bound of triangle_distance(a, b).distance_squared from the triangles' planes: where b lies strictly on
// one side of a's plane, no point of b is nearer to a than b's nearest vertex is to that plane (and the same
// with a and b swapped); the larger of the two, 0 where neither plane separates them or a triangle has no
// plane. Between surfaces facing each other across a small gap (meshes that nearly touch) it rejects most of
// the triangle pairs their boxes cannot, at a tenth of triangle_distance's cost (two cross products and six
// dot products, in double for float input).
//
// Rounding: each signed vertex-plane value s = n . (v - o) is moved toward 0 by 64 ulps of |e1| |e2| |v - o|
// (maxima of components; with n's own error and the differences', at most about 54), |n| is enlarged by as
// much, and the square is shrunk by 2^-20 relative, so the bound stays below the exact distance squared.
// (triangle_distance rounds its closest points to T, so its figure may be lower than the exact one by that
// rounding, as it may be lower than a box bound.)
template <class T>
[[nodiscard]] inline T plane_separation_squared(const Triangle<T>& a, const Triangle<T>& b) {
    using E = detail::edge_type<T>;
    const E gap = std::max(detail::plane_gap<true>(a, b), detail::plane_gap<true>(b, a));
    return T(gap * gap * (E(1) - E(0x1p-20)));
}

namespace detail {
// Whether one of the triangles lies strictly on one side of the other's plane by more than rounding
// (plane_separation_squared > 0, without its square roots and divisions): then they do not meet, and
// triangles_intersect, whose first step is that plane-side test in exact-sign predicates, says so too. The
// narrow phases ask it first, since most pairs whose boxes overlap are settled by it.
template <class T>
[[nodiscard]] inline bool separated(const Triangle<T>& a, const Triangle<T>& b) {
    return plane_gap<false>(a, b) > 0 || plane_gap<false>(b, a) > 0;
}
}  // namespace detail

}  // namespace boxwood
