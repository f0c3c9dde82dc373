#pragma once
// The k nearest triangles of a mesh to a query point.
//
// Branch-and-bound k-nearest-neighbour search (Roussopoulos, Kelley & Vincent, SIGMOD 1995) over the
// shrinking-radius traversal of query/closest_point.hpp: the k best so far are kept in a bounded max-heap
// (in the caller's output span, so no allocation), and once it is full its top is the search radius.
#include <algorithm>
#include <cmath>
#include <cstddef>
#include <cstdint>
#include <limits>
#include <span>
#include <stdexcept>
#include <type_traits>
#include <vector>

#include "boxwood/query/closest_point.hpp"

namespace boxwood {

// One neighbour: its distance and the caller's triangle index. Unfilled slots are {inf, invalid_id}.
template <class T>
struct Neighbor {
    T distance = std::numeric_limits<T>::infinity();
    std::uint32_t prim = invalid_id;
};

// The out.size() nearest triangles to p within max_distance (inclusive), ascending by distance (ties in any
// order), written to out; slots past the returned count (fewer triangles, or fewer within max_distance) are
// set to {inf, invalid_id}. Returns how many were found.
template <class T>
std::size_t nearest(const MeshBvh<T>& mesh, const Vec3<T>& p, std::span<Neighbor<T>> out,
                    T max_distance = std::numeric_limits<T>::infinity()) {
    detail::check_max_distance(max_distance);
    const std::size_t k = out.size();
    std::size_t count = 0;
    const T limit2 = max_distance * max_distance;
    T radius2 = limit2;
    // While searching, out[0, count) is a max-heap on squared distance, holding caller ids. A spatial-split
    // tree may list a triangle in several leaves; its copies have the same distance, so a candidate already
    // in the heap is skipped (a scan of k entries, only for candidates that would enter).
    auto less = [](const Neighbor<T>& a, const Neighbor<T>& b) { return a.distance < b.distance; };
    const auto held = [&](std::uint32_t id) {
        return std::any_of(out.begin(), out.begin() + std::ptrdiff_t(count), [&](const Neighbor<T>& x) { return x.prim == id; });
    };
    // A candidate triangle with the caller's id: enters the heap when it is among the k nearest so far.
    auto consider = [&](const Triangle<T>& tri, std::uint32_t id) {
        const T d2 = closest_point_on_triangle(p, tri).distance_squared;
        if (count < k) {
            if (!(d2 <= limit2) || held(id)) return;
            out[count++] = {d2, id};
            std::push_heap(out.begin(), out.begin() + std::ptrdiff_t(count), less);
            if (count == k) radius2 = out[0].distance;
        } else if (d2 < out[0].distance && !held(id)) {
            std::pop_heap(out.begin(), out.end(), less);
            out[k - 1] = {d2, id};
            std::push_heap(out.begin(), out.end(), less);
            radius2 = out[0].distance;
        }
    };
    bool done = k == 0;
    if constexpr (std::is_same_v<T, float>) {
        // Float meshes: the 8-wide form where it is built (query/closest_point.hpp); its filters skip only
        // triangles farther than radius2, which no candidate beyond the heap's top can enter.
        if (!done && !mesh.wide.empty()) {
            traverse_nearest_wide(mesh.wide.nodes.data(), mesh.wide.blocks.data(), p, radius2,
                                  [&](const TriangleBlock& block, unsigned lane) { consider(block.triangle(lane), block.prim[lane]); });
            done = true;
        }
    }
    if (!done) {
        const Triangle<T>* tris = mesh.triangles.data();
        const std::uint32_t* ids = mesh.bvh.prim_ids.data();
        traverse_nearest(mesh.bvh, p, radius2, [&](std::uint32_t begin, std::uint32_t end) {
            for (std::uint32_t i = begin; i < end; ++i) consider(tris[i], ids[i]);
        });
    }
    std::sort_heap(out.begin(), out.begin() + std::ptrdiff_t(count), less);
    for (std::size_t j = 0; j < count; ++j) out[j].distance = std::sqrt(out[j].distance);
    std::fill(out.begin() + std::ptrdiff_t(count), out.end(), Neighbor<T>{});
    return count;
}

// Row i of the (points.size() x k) row-major outputs holds nearest(mesh, points[i], k): ids[i*k + j] and
// distances[i*k + j], padded with invalid_id and inf. Two flat arrays (not Neighbor records) so that each can
// be handed to NumPy as it is. Points are visited in Morton order (query/point_order.hpp).
template <class T>
void nearest_batch(const MeshBvh<T>& mesh, std::span<const Vec3<T>> points, std::size_t k,
                   std::span<std::uint32_t> ids, std::span<T> distances, ThreadPool* pool,
                   const BatchOptions& options = {}, T max_distance = std::numeric_limits<T>::infinity()) {
    if (ids.size() != points.size() * k || distances.size() != points.size() * k)
        throw std::invalid_argument("nearest_batch: ids and distances must have points.size() * k entries");
    detail::check_max_distance(max_distance);
    detail::for_each_point_chunk(points, pool, options, [&](const detail::PointChunk& chunk) {
        std::vector<Neighbor<T>> row(k);
        for (std::size_t c = chunk.b; c < chunk.e; ++c) {
            chunk.prefetch(points.data(), c);
            const std::size_t i = chunk[c];
            nearest(mesh, points[i], std::span<Neighbor<T>>(row), max_distance);
            for (std::size_t j = 0; j < k; ++j) {
                ids[i * k + j] = row[j].prim;
                distances[i * k + j] = row[j].distance;
            }
        }
    });
}

}  // namespace boxwood
