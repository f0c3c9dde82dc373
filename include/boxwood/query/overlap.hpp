#pragma once
// Which triangles of a mesh meet a box or a sphere: the triangle itself, not only its box (closed sets,
// touching counts). Single queries return sorted caller ids; batches return one flat CSR result.
//
// A node whose box lies inside the query is accepted whole (its triangles need no test); triangles whose
// box is inside the query box are accepted without the exact test. The exact tests are
// triangle_box_overlap (Akenine-Moeller's separating axes) and closest_point_on_triangle (the sphere meets
// the triangle iff the nearest point is within the radius).
#include <algorithm>
#include <cmath>
#include <cstddef>
#include <cstdint>
#include <span>
#include <string>
#include <vector>

#include "boxwood/input.hpp"
#include "boxwood/mesh_bvh.hpp"
#include "boxwood/overlap.hpp"  // detail::boxes_overlap
#include "boxwood/primitive/point_triangle.hpp"
#include "boxwood/primitive/triangle_box.hpp"
#include "boxwood/traverse/batch.hpp"
#include "boxwood/traverse/region.hpp"

namespace boxwood {

// Compressed sparse rows: query i's ids are ids[offsets[i], offsets[i + 1]), sorted ascending. Plain
// vectors of NumPy-friendly types, so bindings can hand them over without copying.
struct OverlapIds {
    std::vector<std::int64_t> offsets;  // queries + 1 entries, offsets[0] = 0
    std::vector<std::uint32_t> ids;     // caller triangle indices

    [[nodiscard]] std::size_t queries() const { return offsets.empty() ? 0 : offsets.size() - 1; }
    [[nodiscard]] std::span<const std::uint32_t> of(std::size_t query) const {
        return std::span<const std::uint32_t>(ids).subspan(std::size_t(offsets[query]),
                                                            std::size_t(offsets[query + 1] - offsets[query]));
    }
};

namespace detail {

template <class T>
[[nodiscard]] inline T box_point_distance_squared(const Aabb<T>& b, const Vec3<T>& p) {
    const Vec3<T> d = max(max(b.lo - p, p - b.hi), Vec3<T>(T(0)));
    return dot(d, d);
}

// Squared distance from p to the farthest point of b.
template <class T>
[[nodiscard]] inline T box_point_farthest_squared(const Aabb<T>& b, const Vec3<T>& p) {
    const Vec3<T> d = max(abs(b.lo - p), abs(b.hi - p));
    return dot(d, d);
}

struct NoState {};

// Appends the caller ids of mesh triangles passing the region test to `out`, sorted.
template <class T, class Classify, class Exact>
void collect_region(const MeshBvh<T>& mesh, Classify&& classify, Exact&& exact, std::vector<std::uint32_t>& out) {
    const std::size_t first = out.size();
    traverse_region(mesh.bvh, NoState{}, [&](const BinaryNode<T>& node, NoState&) { return classify(node.bounds()); },
                    [&](std::uint32_t begin, std::uint32_t end, const NoState&, bool whole) {
                        for (std::uint32_t i = begin; i < end; ++i)
                            if (whole || exact(mesh.triangles[i])) out.push_back(mesh.bvh.prim_ids[i]);
                    });
    // A tree with spatial splits lists a triangle once per reference: report it once.
    std::sort(out.begin() + std::ptrdiff_t(first), out.end());
    out.erase(std::unique(out.begin() + std::ptrdiff_t(first), out.end()), out.end());
}

template <class T>
[[nodiscard]] bool valid_box(const Aabb<T>& b) {
    return is_finite(b.lo) && is_finite(b.hi) && b.lo.x <= b.hi.x && b.lo.y <= b.hi.y && b.lo.z <= b.hi.z;
}
template <class T>
[[nodiscard]] bool valid_sphere(const Vec3<T>& centre, T radius) {
    return is_finite(centre) && std::isfinite(radius) && radius >= T(0);
}
template <class T>
void check_box(const Aabb<T>& b, const char* field, std::size_t index) {
    if (!valid_box(b))
        throw InputError(field, index, std::string(field) + "[" + std::to_string(index) +
                                           "]: need finite corners with lo <= hi on every axis");
}
template <class T>
void check_sphere(const Vec3<T>& centre, T radius, const char* field, std::size_t index) {
    if (!valid_sphere(centre, radius))
        throw InputError(field, index, std::string(field) + "[" + std::to_string(index) +
                                           "]: need a finite centre and a finite radius >= 0");
}

template <class T>
void overlap_box_into(const MeshBvh<T>& mesh, const Aabb<T>& box, std::vector<std::uint32_t>& out) {
    collect_region(mesh, [&](const Aabb<T>& nb) {
        return !boxes_overlap(nb, box) ? Containment::outside : box.contains(nb) ? Containment::inside : Containment::crossing;
    }, [&](const Triangle<T>& tri) {
        const Aabb<T> tb = tri.bounds();
        return box.contains(tb) || (boxes_overlap(tb, box) && triangle_box_overlap(tri, box));
    }, out);
}

template <class T>
void overlap_sphere_into(const MeshBvh<T>& mesh, const Vec3<T>& centre, T radius, std::vector<std::uint32_t>& out) {
    const T r2 = radius * radius;
    collect_region(mesh, [&](const Aabb<T>& nb) {
        return box_point_distance_squared(nb, centre) > r2         ? Containment::outside
               : box_point_farthest_squared(nb, centre) <= r2 ? Containment::inside
                                                                   : Containment::crossing;
    }, [&](const Triangle<T>& tri) {
        return box_point_distance_squared(tri.bounds(), centre) <= r2 &&
               closest_point_on_triangle(centre, tri).distance_squared <= r2;
    }, out);
}

// Runs query(i, out) for i in [0, n) over the pool, each appending its sorted ids, and packs them into CSR
// in query order (deterministic whatever the thread count).
template <class Query>
[[nodiscard]] OverlapIds overlap_batch(std::size_t n, Query&& query, ThreadPool* pool, const BatchOptions& options) {
    const std::size_t chunk = options.chunk_for(n);
    const std::size_t chunks = (n + chunk - 1) / chunk;
    std::vector<std::vector<std::uint32_t>> chunk_ids(chunks);
    OverlapIds out;
    out.offsets.assign(n + 1, 0);
    parallel_for(pool, 0, n, chunk, [&](std::size_t b, std::size_t e) {
        std::vector<std::uint32_t>& ids = chunk_ids[b / chunk];
        for (std::size_t i = b; i < e; ++i) {
            query(i, ids);
            out.offsets[i + 1] = std::int64_t(ids.size());  // chunk-local end, made global below
        }
    }, options.threads);
    std::vector<std::size_t> chunk_start(chunks + 1, 0);
    for (std::size_t c = 0; c < chunks; ++c) chunk_start[c + 1] = chunk_start[c] + chunk_ids[c].size();
    out.ids.resize(chunk_start[chunks]);
    parallel_for(pool, 0, chunks, 1, [&](std::size_t b, std::size_t e) {
        for (std::size_t c = b; c < e; ++c) {
            std::copy(chunk_ids[c].begin(), chunk_ids[c].end(), out.ids.begin() + std::ptrdiff_t(chunk_start[c]));
            for (std::size_t i = c * chunk; i < std::min(n, (c + 1) * chunk); ++i)
                out.offsets[i + 1] += std::int64_t(chunk_start[c]);
        }
    }, options.threads);
    return out;
}

}  // namespace detail

// Caller ids of the triangles meeting the closed box `box`, sorted. Throws InputError ("box") for a
// non-finite box or one with lo > hi on some axis.
template <class T>
[[nodiscard]] std::vector<std::uint32_t> overlap_box(const MeshBvh<T>& mesh, const Aabb<T>& box) {
    detail::check_box(box, "box", 0);
    std::vector<std::uint32_t> out;
    detail::overlap_box_into(mesh, box, out);
    return out;
}

// Caller ids of the triangles meeting the closed ball (centre, radius), sorted. Throws InputError
// ("sphere") for a non-finite centre or a radius that is negative or not finite.
template <class T>
[[nodiscard]] std::vector<std::uint32_t> overlap_sphere(const MeshBvh<T>& mesh, const Vec3<T>& centre, T radius) {
    detail::check_sphere(centre, radius, "sphere", 0);
    std::vector<std::uint32_t> out;
    detail::overlap_sphere_into(mesh, centre, radius, out);
    return out;
}

// overlap_box for every box, in CSR. Every box is checked first; the first bad one is named (field "boxes").
template <class T>
[[nodiscard]] OverlapIds overlap_box_batch(const MeshBvh<T>& mesh, std::span<const Aabb<T>> boxes, ThreadPool* pool,
                                           const BatchOptions& options = {}) {
    const std::size_t bad = detail::first_bad(boxes.size(), [&](std::size_t i) { return !detail::valid_box(boxes[i]); }, pool);
    if (bad != InputError::npos) detail::check_box(boxes[bad], "boxes", bad);
    return detail::overlap_batch(boxes.size(), [&](std::size_t i, std::vector<std::uint32_t>& out) {
        detail::overlap_box_into(mesh, boxes[i], out);
    }, pool, options);
}

// overlap_sphere for every (centres[i], radii[i]), in CSR; throws std::invalid_argument when the spans differ
// in length and InputError ("spheres") naming the first bad sphere.
template <class T>
[[nodiscard]] OverlapIds overlap_sphere_batch(const MeshBvh<T>& mesh, std::span<const Vec3<T>> centres,
                                              std::span<const T> radii, ThreadPool* pool,
                                              const BatchOptions& options = {}) {
    if (centres.size() != radii.size())
        throw std::invalid_argument("overlap_sphere_batch: centres and radii differ in length");
    const std::size_t bad =
        detail::first_bad(centres.size(), [&](std::size_t i) { return !detail::valid_sphere(centres[i], radii[i]); }, pool);
    if (bad != InputError::npos) detail::check_sphere(centres[bad], radii[bad], "spheres", bad);
    return detail::overlap_batch(centres.size(), [&](std::size_t i, std::vector<std::uint32_t>& out) {
        detail::overlap_sphere_into(mesh, centres[i], radii[i], out);
    }, pool, options);
}

}  // namespace boxwood
