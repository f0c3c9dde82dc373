#pragma once
// Which triangles of a mesh lie inside or cross a view frustum (any six half-spaces, in fact).
//
// Planes from a view-projection matrix: G. Gribb, K. Hartmann, "Fast Extraction of Viewing Frustum Planes
// from the World-View-Projection Matrix", 2001. A point p is visible iff its clip coordinates
// c = M (p, 1) satisfy -c.w <= c.x, c.y <= c.w and, for the depth, -c.w <= c.z <= c.w (OpenGL) or
// 0 <= c.z <= c.w (Direct3D, Vulkan, Metal); each inequality is a half-space whose coefficients are a sum
// or difference of M's rows.
//
// Culling: nodes are classified against the planes with the corner of their box farthest along (and
// against) each normal; a plane that a node lies fully inside is dropped for its subtree (the plane mask
// of U. Assarsson, T. Moeller, "Optimized View Frustum Culling Algorithms for Bounding Boxes", JGT 2000),
// and a node inside every plane is accepted whole, without further tests.
//
// The triangle test is exact, not conservative: a triangle whose vertices are all inside the remaining
// planes is in, one whose vertices are all outside some plane is out, and any other is clipped against
// the remaining planes (Sutherland-Hodgman, in double): it is in iff something is left. Boundaries are
// closed (touching counts) up to the rounding of the plane evaluations, done in double for float input.
#include <algorithm>
#include <array>
#include <cmath>
#include <cstddef>
#include <cstdint>
#include <span>
#include <string>
#include <vector>

#include "boxwood/input.hpp"
#include "boxwood/mesh_bvh.hpp"
#include "boxwood/traverse/region.hpp"

namespace boxwood {

// The half-space dot(normal, p) + offset >= 0. The normal need not be unit length.
template <class T>
struct Plane {
    Vec3<T> normal;
    T offset = T(0);
};

// How a 4x4 matrix M (clip = M * (x, y, z, 1) with column vectors) is laid out in 16 values.
enum class MatrixLayout : std::uint8_t {
    row_major,     // m[4 r + c] = M(r, c): a C/NumPy array of M
    column_major,  // m[4 c + r] = M(r, c): OpenGL / glm memory order. A Direct3D (row-vector, v * M)
                   // matrix stored row-major is exactly this storage of the column-vector matrix.
};
// Clip-space depth range.
enum class ClipDepth : std::uint8_t {
    negative_one_to_one,  // OpenGL: -w <= z <= w
    zero_to_one,          // Direct3D, Vulkan, Metal: 0 <= z <= w (reversed-z included)
};

template <class T>
struct Frustum {
    std::array<Plane<T>, 6> planes;  // left, right, bottom, top, near, far (any six half-spaces work)

    // Gribb-Hartmann. Throws InputError ("matrix") naming the first non-finite entry.
    [[nodiscard]] static Frustum from_matrix(std::span<const T, 16> m, MatrixLayout layout, ClipDepth depth) {
        for (std::size_t i = 0; i < 16; ++i)
            if (!std::isfinite(m[i]))
                throw InputError("matrix", i, "matrix[" + std::to_string(i) + "] is not finite");
        auto at = [&](std::size_t r, std::size_t c) { return layout == MatrixLayout::row_major ? m[4 * r + c] : m[4 * c + r]; };
        struct Row { T x, y, z, w; };
        auto row = [&](std::size_t r) { return Row{at(r, 0), at(r, 1), at(r, 2), at(r, 3)}; };
        const Row r0 = row(0), r1 = row(1), r2 = row(2), r3 = row(3);
        auto plane = [](const Row& a, T s, const Row& b) {
            return Plane<T>{{a.x + s * b.x, a.y + s * b.y, a.z + s * b.z}, a.w + s * b.w};
        };
        Frustum f;
        f.planes = {plane(r3, T(1), r0), plane(r3, T(-1), r0), plane(r3, T(1), r1), plane(r3, T(-1), r1),
                    depth == ClipDepth::negative_one_to_one ? plane(r3, T(1), r2) : plane(r2, T(0), r2),
                    plane(r3, T(-1), r2)};
        return f;
    }
};

namespace detail {

// Signed plane value in the evaluation type (double for float).
template <class T>
[[nodiscard]] inline edge_type<T> plane_value(const Plane<T>& p, const Vec3<T>& x) {
    using E = edge_type<T>;
    return E(p.normal.x) * E(x.x) + E(p.normal.y) * E(x.y) + E(p.normal.z) * E(x.z) + E(p.offset);
}

// The part of `tri` inside every plane of `mask` (bit k: planes[k]), as a convex polygon of at most 9
// vertices written to `poly`: Sutherland-Hodgman clipping in the evaluation type. Returns the vertex count,
// 0 when nothing is left; a polygon that only touches a plane keeps its vertices on it.
template <class T>
std::size_t clip_triangle(const Triangle<T>& tri, std::span<const Plane<T>> planes, unsigned mask,
                          Vec3<edge_type<T>> (&poly)[9]) {
    using E = edge_type<T>;
    using P = Vec3<E>;
    P next[9];  // a convex polygon cut by k <= 6 planes has at most 3 + k vertices
    std::size_t count = 3;
    poly[0] = {E(tri.p0.x), E(tri.p0.y), E(tri.p0.z)};
    poly[1] = {E(tri.p1.x), E(tri.p1.y), E(tri.p1.z)};
    poly[2] = {E(tri.p2.x), E(tri.p2.y), E(tri.p2.z)};
    for (std::size_t k = 0; k < planes.size() && count; ++k) {
        if (!(mask >> k & 1u)) continue;
        const P n{E(planes[k].normal.x), E(planes[k].normal.y), E(planes[k].normal.z)};
        const E off = E(planes[k].offset);
        std::size_t out = 0;
        for (std::size_t i = 0; i < count && out < 9; ++i) {
            const P& a = poly[i];
            const P& b = poly[(i + 1) % count];
            const E da = dot(n, a) + off, db = dot(n, b) + off;
            if (da >= E(0)) next[out++] = a;
            if ((da >= E(0)) != (db >= E(0)) && out < 9) next[out++] = a + (b - a) * (da / (da - db));
        }
        count = out;
        std::copy(next, next + count, poly);
    }
    return count;
}

}  // namespace detail

// Caller ids of the triangles inside or crossing the region inside all six planes, sorted. Throws
// InputError ("planes") naming the first plane with a non-finite coefficient.
template <class T>
[[nodiscard]] std::vector<std::uint32_t> overlap_frustum(const MeshBvh<T>& mesh, const Frustum<T>& frustum) {
    using E = detail::edge_type<T>;
    const std::span<const Plane<T>> planes(frustum.planes);
    for (std::size_t k = 0; k < planes.size(); ++k)
        if (!is_finite(planes[k].normal) || !std::isfinite(planes[k].offset))
            throw InputError("planes", k, "planes[" + std::to_string(k) + "] is not finite");
    std::vector<std::uint32_t> out;
    // mask: bit k set while plane k is still to be tested in this subtree.
    auto classify = [&](const BinaryNode<T>& node, std::uint8_t& mask) {
        for (std::size_t k = 0; k < planes.size(); ++k) {
            if (!(mask >> k & 1u)) continue;
            const Vec3<T>& n = planes[k].normal;
            // The box corners farthest along and against the normal.
            const Vec3<T> along{n.x >= T(0) ? node.hi.x : node.lo.x, n.y >= T(0) ? node.hi.y : node.lo.y,
                              n.z >= T(0) ? node.hi.z : node.lo.z};
            const Vec3<T> against{n.x >= T(0) ? node.lo.x : node.hi.x, n.y >= T(0) ? node.lo.y : node.hi.y,
                               n.z >= T(0) ? node.lo.z : node.hi.z};
            if (detail::plane_value(planes[k], along) < E(0)) return Containment::outside;
            if (detail::plane_value(planes[k], against) >= E(0)) mask = std::uint8_t(mask & ~(1u << k));
        }
        return mask == 0 ? Containment::inside : Containment::crossing;
    };
    auto exact = [&](const Triangle<T>& tri, std::uint8_t mask) {
        bool all_in = true;
        for (std::size_t k = 0; k < planes.size(); ++k) {
            if (!(mask >> k & 1u)) continue;
            const E d0 = detail::plane_value(planes[k], tri.p0), d1 = detail::plane_value(planes[k], tri.p1),
                    d2 = detail::plane_value(planes[k], tri.p2);
            if (d0 < E(0) && d1 < E(0) && d2 < E(0)) return false;
            all_in = all_in && d0 >= E(0) && d1 >= E(0) && d2 >= E(0);
        }
        Vec3<E> poly[9];
        return all_in || detail::clip_triangle(tri, planes, mask, poly) != 0;
    };
    traverse_region(mesh.bvh, std::uint8_t{0x3f}, classify,
                    [&](std::uint32_t begin, std::uint32_t end, const std::uint8_t& mask, bool whole) {
                        for (std::uint32_t i = begin; i < end; ++i)
                            if (whole || exact(mesh.triangles[i], mask)) out.push_back(mesh.bvh.prim_ids[i]);
                    });
    std::sort(out.begin(), out.end());
    out.erase(std::unique(out.begin(), out.end()), out.end());  // spatial splits: one entry per reference
    return out;
}

}  // namespace boxwood
