#pragma once
// Whether a triangle and an axis-aligned box share a point (both closed: touching counts).
//
// Reference: T. Akenine-Moeller, "Fast 3D Triangle-Box Overlap Testing", JGT 6(1), 2001. Separating axis
// test over the 13 candidate axes of a triangle and a box: the box's three face normals, the triangle's
// normal, and the nine cross products of a box axis with a triangle edge. The triangle is first moved so
// that the box centre is the origin, which keeps the projections small.
//
// Degenerate triangles need no special case: a zero edge or normal gives a zero axis, which never
// separates, and the remaining axes (box normals, segment x box axes) are exactly the separating axes of
// a segment or a point against a box.
//
// Precision: float input is evaluated in double, where the centred coordinates are exact and the axis
// products nearly so; a triangle that only touches the box (an edge along a face, a vertex on a corner)
// is reported as overlapping whenever those values are exact, e.g. for coordinates on a grid of
// power-of-two spacing. For double input the same holds up to the rounding of the products.
#include <algorithm>
#include <cmath>

#include "boxwood/primitive/triangle.hpp"

namespace boxwood {

template <class T>
[[nodiscard]] inline bool triangle_box_overlap(const Triangle<T>& tri, const Aabb<T>& box) {
    using E = detail::edge_type<T>;
    const Vec3<E> c{(E(box.lo.x) + E(box.hi.x)) * E(0.5), (E(box.lo.y) + E(box.hi.y)) * E(0.5),
                    (E(box.lo.z) + E(box.hi.z)) * E(0.5)};
    const Vec3<E> h{(E(box.hi.x) - E(box.lo.x)) * E(0.5), (E(box.hi.y) - E(box.lo.y)) * E(0.5),
                    (E(box.hi.z) - E(box.lo.z)) * E(0.5)};
    auto centred = [&](const Vec3<T>& p) { return Vec3<E>{E(p.x) - c.x, E(p.y) - c.y, E(p.z) - c.z}; };
    const Vec3<E> v0 = centred(tri.p0), v1 = centred(tri.p1), v2 = centred(tri.p2);

    // Box face normals: the triangle's extent on each axis against [-h, h].
    for (std::size_t a = 0; a < 3; ++a) {
        const E lo = std::min({v0[a], v1[a], v2[a]}), hi = std::max({v0[a], v1[a], v2[a]});
        if (lo > h[a] || hi < -h[a]) return false;
    }

    // Edge x box-axis: for the axis e_a x f, project the vertices and the box (radius from |f|).
    const Vec3<E> f[3] = {v1 - v0, v2 - v1, v0 - v2};
    for (const Vec3<E>& e : f) {
        for (std::size_t a = 0; a < 3; ++a) {
            const std::size_t i = (a + 1) % 3, j = (a + 2) % 3;  // axis = unit_a x e has components i, j
            auto project = [&](const Vec3<E>& v) { return detail::difference_of_products(e[i], v[j], e[j], v[i]); };
            const E p0 = project(v0), p1 = project(v1), p2 = project(v2);
            const E r = h[i] * std::abs(e[j]) + h[j] * std::abs(e[i]);
            if (std::min({p0, p1, p2}) > r || std::max({p0, p1, p2}) < -r) return false;
        }
    }

    // Triangle plane against the box: the box's radius along the normal.
    const Vec3<E> n = cross(f[0], f[1]);
    const E r = h.x * std::abs(n.x) + h.y * std::abs(n.y) + h.z * std::abs(n.z);
    return std::abs(dot(n, v0)) <= r;
}

}  // namespace boxwood
