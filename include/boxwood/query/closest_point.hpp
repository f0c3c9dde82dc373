#pragma once
// Closest point on a triangle mesh to a query point, and the shrinking-radius traversal it is built on.
//
// The traversal visits nodes ordered by the distance from the point to their boxes (nearer child first) and
// prunes every box farther than the best distance so far, the radius shrinking as better primitives are found
// (the "shrinking radius query" of cuBQL, and the branch-and-bound nearest-neighbour search of Roussopoulos,
// Kelley & Vincent, "Nearest Neighbor Queries", SIGMOD 1995). A leaf callback owns what "best" means, so the
// k-nearest and signed-distance queries reuse it.
#include <algorithm>
#include <cmath>
#include <cstddef>
#include <cstdint>
#include <limits>
#include <span>
#include <stdexcept>
#include <type_traits>

#include "boxwood/build/config.hpp"
#include "boxwood/math/ray_box.hpp"
#include "boxwood/mesh_bvh.hpp"
#include "boxwood/primitive/point_triangle.hpp"
#include "boxwood/query/point_order.hpp"
#include "boxwood/traverse/batch.hpp"
#include "boxwood/traverse/nearest_wide.hpp"

namespace boxwood {

// Squared distance from p to the box (0 inside).
template <class T>
[[nodiscard]] constexpr T box_distance_squared(const Vec3<T>& p, const Vec3<T>& lo, const Vec3<T>& hi) {
    T d2 = T(0);
    for (std::size_t a = 0; a < 3; ++a) {
        const T below = lo[a] - p[a], above = p[a] - hi[a];
        const T d = below > T(0) ? below : above > T(0) ? above : T(0);
        d2 += d * d;
    }
    return d2;
}

// Visits the leaves of `bvh` whose boxes lie within sqrt(radius2) of p, nearer boxes first.
// leaf(begin, end) gets a range of leaf-order slots and may lower radius2 (passed by reference here and read
// after every leaf). A box is pruned only when its computed distance exceeds radius2 by more than its
// rounding error (a few ulps), so a primitive at exactly the radius is still seen.
template <class T, class Leaf>
void traverse_nearest(const BinaryBvh<T>& bvh, const Vec3<T>& p, T& radius2, Leaf&& leaf) {
    if (bvh.nodes.empty()) return;
    // box_distance_squared is within 4 roundings of the true squared distance.
    constexpr T widen = T(1) + T(2) * gamma_bound<T>(4);
    const BinaryNode<T>* nodes = bvh.nodes.data();
    auto within = [&](T d2) { return d2 <= radius2 * widen; };
    if (!within(box_distance_squared(p, nodes[0].lo, nodes[0].hi))) return;

    struct Entry {
        std::uint32_t node;
        T d2;
    };
    Entry stack[max_tree_depth];
    std::size_t size = 0;
    std::uint32_t current = 0;
    for (;;) {
        const BinaryNode<T>& node = nodes[current];
        bool descend = false;
        if (node.is_leaf()) {
            leaf(node.index, node.index + node.prim_count);
        } else {
            const std::uint32_t left = node.index, right = node.index + 1;
            const T dl = box_distance_squared(p, nodes[left].lo, nodes[left].hi);
            const T dr = box_distance_squared(p, nodes[right].lo, nodes[right].hi);
            const bool l_in = within(dl), r_in = within(dr);
            if (l_in && r_in) {
                const bool left_first = dl <= dr;
                stack[size++] = left_first ? Entry{right, dr} : Entry{left, dl};
                current = left_first ? left : right;
                descend = true;
            } else if (l_in || r_in) {
                current = l_in ? left : right;
                descend = true;
            }
        }
        if (descend) continue;
        for (;;) {
            if (size == 0) return;
            const Entry e = stack[--size];
            if (within(e.d2)) {
                current = e.node;
                break;
            }
        }
    }
}

// The closest point of a mesh to a query. prim is the caller's triangle index (invalid_id and distance = inf
// when nothing lies within max_distance); P = (1-u-v) p0 + u p1 + v p2 of that triangle; feature as in
// PointTriangleResult (0 face, 1-3 vertex, 4-6 edge).
template <class T>
struct ClosestPoint {
    T distance = std::numeric_limits<T>::infinity();
    std::uint32_t prim = invalid_id;
    Vec3<T> point{};
    T u = T(0), v = T(0);
    std::uint8_t feature = 0;

    [[nodiscard]] constexpr bool found() const { return prim != invalid_id; }
};

namespace detail {
// The search radius a query starts from: max_distance, or less where the caller knows an upper bound of
// the squared distance to the mesh (bound2, inclusive; NaN or inf: none).
template <class T>
[[nodiscard]] T start_radius2(T max_distance, T bound2) {
    const T r2 = max_distance * max_distance;
    return bound2 < r2 ? bound2 : r2;
}

// An upper bound of the squared distance from q to the mesh, from `on`, a closest point the query returned
// for another point: on lies on its triangle but for the rounding of its coordinates (half an ulp each of
// the largest), and |q - on| is evaluated with a few roundings more; 128 epsilons of the largest coordinate
// and of the distance cover both. Starting q's search from it changes nothing in the answer (the triangle
// it finds is within the bound, so is every box on the way to it, and the traversal visits them in the
// same order), only how much is pruned before the first candidate is found.
template <class T>
[[nodiscard]] T distance_bound_squared(const Vec3<T>& q, const Vec3<T>& on) {
    constexpr T slack = T(128) * std::numeric_limits<T>::epsilon();
    const Vec3<T> d = q - on;
    T m = T(0);
    for (std::size_t a = 0; a < 3; ++a) m = std::max(m, std::max(std::fabs(q[a]), std::fabs(on[a])));
    const T r = std::sqrt(dot(d, d)) * (T(1) + slack) + m * slack;
    return r * r * (T(1) + slack);
}

// What a chunk of a batch carries from one query to the next: the last closest point found, for the bound
// it gives the next query.
template <class T>
struct DistanceHint {
    Vec3<T> on{};
    bool found = false;
    [[nodiscard]] T bound2(const Vec3<T>& q) const {
        return found ? distance_bound_squared(q, on) : std::numeric_limits<T>::infinity();
    }
    void update(bool f, const Vec3<T>& p) {
        if (f) on = p, found = true;
    }
};

// Closest point with the leaf-order slot it came from (what signed distance needs to find the feature's
// normal). `skip(slot)` excludes slots from the search; bound2 as in start_radius2.
template <class T, class Skip>
[[nodiscard]] std::uint32_t closest_slot(const MeshBvh<T>& mesh, const Vec3<T>& p, T max_distance,
                                         PointTriangleResult<T>& best, Skip&& skip,
                                         T bound2 = std::numeric_limits<T>::infinity()) {
    T radius2 = start_radius2(max_distance, bound2);
    std::uint32_t slot = invalid_id;
    const Triangle<T>* tris = mesh.triangles.data();
    traverse_nearest(mesh.bvh, p, radius2, [&](std::uint32_t begin, std::uint32_t end) {
        for (std::uint32_t i = begin; i < end; ++i) {
            if (skip(i)) continue;
            const PointTriangleResult<T> r = closest_point_on_triangle(p, tris[i]);
            // The first candidate may sit exactly at max_distance; later ones must be strictly nearer.
            if (r.distance_squared < radius2 || (slot == invalid_id && r.distance_squared <= radius2)) {
                radius2 = r.distance_squared;
                best = r;
                slot = i;
            }
        }
    });
    return slot;
}

// The closest point as the caller's primitive id (invalid_id when none lies within max_distance), skipping
// primitives for which skip(prim) holds: over the 8-wide form of a float mesh where it is built (the same
// exact test on the same triangles, so the same distance; between exact ties the prim may differ), else over
// the binary tree. bound2 as in start_radius2 (with a skip, a bound over the primitives not skipped).
template <class T, class Skip>
[[nodiscard]] std::uint32_t closest_prim(const MeshBvh<T>& mesh, const Vec3<T>& p, T max_distance,
                                         PointTriangleResult<T>& best, Skip&& skip,
                                         T bound2 = std::numeric_limits<T>::infinity()) {
    if constexpr (std::is_same_v<T, float>) {
        if (!mesh.wide.empty()) {
            T radius2 = start_radius2(max_distance, bound2);
            std::uint32_t prim = invalid_id;
            traverse_nearest_wide(mesh.wide.nodes.data(), mesh.wide.blocks.data(), p, radius2,
                                  [&](const TriangleBlock& block, unsigned lane) {
                                      if (skip(block.prim[lane])) return;
                                      const PointTriangleResult<T> r = closest_point_on_triangle(p, block.triangle(lane));
                                      // The first candidate may sit exactly at max_distance; later ones must
                                      // be strictly nearer.
                                      if (r.distance_squared < radius2 || (prim == invalid_id && r.distance_squared <= radius2)) {
                                          radius2 = r.distance_squared;
                                          best = r;
                                          prim = block.prim[lane];
                                      }
                                  });
            return prim;
        }
    }
    const std::uint32_t slot = closest_slot(
        mesh, p, max_distance, best, [&](std::uint32_t i) { return skip(mesh.bvh.prim_ids[i]); }, bound2);
    return slot == invalid_id ? invalid_id : mesh.bvh.prim_ids[slot];
}

template <class T>
void check_max_distance(T max_distance) {
    if (!(max_distance >= T(0))) throw std::invalid_argument("max_distance must be >= 0 (inf for no limit)");
}

// closest_point with the search started from bound2 (as in start_radius2; inf: none). The caller checks
// max_distance.
template <class T>
[[nodiscard]] ClosestPoint<T> closest_point_bounded(const MeshBvh<T>& mesh, const Vec3<T>& p, T max_distance, T bound2) {
    PointTriangleResult<T> r{};
    ClosestPoint<T> out;
    out.prim = closest_prim(mesh, p, max_distance, r, [](std::uint32_t) { return false; }, bound2);
    if (out.prim == invalid_id) return out;
    out.distance = std::sqrt(r.distance_squared);
    out.point = r.point;
    out.u = r.u;
    out.v = r.v;
    out.feature = r.feature;
    return out;
}
}  // namespace detail

// The closest point of `mesh` to p within max_distance (inclusive; compared as squared distances).
template <class T>
[[nodiscard]] ClosestPoint<T> closest_point(const MeshBvh<T>& mesh, const Vec3<T>& p,
                                            T max_distance = std::numeric_limits<T>::infinity()) {
    detail::check_max_distance(max_distance);
    return detail::closest_point_bounded(mesh, p, max_distance, std::numeric_limits<T>::infinity());
}

// out[i] = closest_point(mesh, points[i], max_distance), spread over the pool. The points are visited in
// Morton order (query/point_order.hpp), each search starting from the bound the previous point's answer
// gives (detail::distance_bound_squared): the same answers, found sooner.
template <class T>
void closest_point_batch(const MeshBvh<T>& mesh, std::span<const Vec3<T>> points, std::span<ClosestPoint<T>> out,
                         ThreadPool* pool, const BatchOptions& options = {},
                         T max_distance = std::numeric_limits<T>::infinity()) {
    if (out.size() != points.size())
        throw std::invalid_argument("closest_point_batch: out must have one entry per point");
    detail::check_max_distance(max_distance);
    detail::for_each_point_chunk(points, pool, options, [&](const detail::PointChunk& chunk) {
        detail::DistanceHint<T> hint;
        for (std::size_t k = chunk.b; k < chunk.e; ++k) {
            chunk.prefetch(points.data(), out.data(), k);
            const std::size_t i = chunk[k];
            out[i] = detail::closest_point_bounded(mesh, points[i], max_distance, hint.bound2(points[i]));
            hint.update(out[i].found(), out[i].point);
        }
    });
}

}  // namespace boxwood
