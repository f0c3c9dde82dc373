#pragma once
// Batched ray queries spread over the pool.
#include <algorithm>
#include <cstddef>
#include <span>
#include <stdexcept>

#include "boxwood/parallel/thread_pool.hpp"
#include "boxwood/traverse/ray_order.hpp"
#include "boxwood/traverse/ray_single.hpp"

namespace boxwood {

// How a batch is spread: `threads` caps the threads used (0 = the whole pool, 1 = the caller alone);
// rays are handed out in chunks of `chunk` so neighbouring (often coherent) rays stay on one thread.
// `packets`: over a float mesh's 8-wide tree, eight consecutive rays that pass traverse/packet.hpp's
// coherence test (camera rays of neighbouring pixels) are traced as one packet; the results are the same
// (bit for bit, but for the prim of an exact tie). Off, or with counters asked for, every ray goes alone.
// `order`: whether the rays are sorted first (traverse/ray_order.hpp; automatic: batches of scattered
// rays); the results are the same either way, each at its ray's index.
struct BatchOptions {
    std::size_t threads = 0;
    // Rays (or points) per chunk; 0: automatic, chunk_for's choice.
    std::size_t chunk = 0;
    bool packets = true;
    RayOrder order = RayOrder::automatic;

    // The chunk of a batch of `count`: `chunk` when set, else 256, and on the packet path (`packet_path`:
    // a float mesh's 8-wide tree with packets on) 1024 for batches of 65,536 rays or more. Each packet-path
    // chunk walks its first groups together to learn whether the hybrid walk pays (traverse/packet.hpp,
    // HybridChoice); on incoherent rays those walks can cost more than the same rays alone, and a chunk of 1024
    // spreads them over four times the rays (diffuse rays, chunks of 256 against 1024 alternated in one process:
    // 0-3% more rays per second on the dragon, the bunny, the armadillo, Crytek Sponza and the conference room,
    // never fewer beyond 0.5%). The choice depends on the count alone, never on the threads, so neither do the
    // results.
    [[nodiscard]] std::size_t chunk_for(std::size_t count, bool packet_path = false) const {
        if (chunk != 0) return chunk;
        return packet_path && count >= 65536 ? 1024 : 256;
    }
};

namespace detail {
// When options.order calls for it (detail::sort_batch, over a tree of tree_bytes inside scene): the rays in
// sorted order, ray_order_block at a time, through batch(rays, their results, their counters) (one thread, in
// input order, no packets: see ray_order.hpp), each result and counter copied to its ray's index; returns
// whether it did. Result: Hit<T> or bool.
template <class T, class Result, class Batch>
bool batch_in_ray_order(std::span<const Ray<T>> rays, std::span<Result> results, std::span<TraversalCounters> counters,
                        const Aabb<T>& scene, std::size_t tree_bytes, ThreadPool* pool, const BatchOptions& options,
                        Batch&& batch) {
    SpanRays<T> ray_at{rays.data()};
    if (!sort_batch<T>(options.order, rays.size(), ray_at, scene, tree_bytes)) return false;
    const ScratchArray<std::uint32_t> order = sort_rays<T>(rays.size(), ray_at, scene, pool, options.threads);
    BatchOptions inner = options;
    inner.threads = 1;
    inner.order = RayOrder::input;
    inner.packets = false;
    for_sorted_blocks<T>(rays.size(), ray_at, order.data(), pool, options.threads, options.chunk_for(rays.size()),
                         [&](const std::uint32_t* index, const Ray<T>* block, std::size_t n) {
        Result out[ray_order_block];
        TraversalCounters work[ray_order_block];
        const std::span<TraversalCounters> c = counters.empty() ? std::span<TraversalCounters>{} : std::span(work, n);
        batch(std::span<const Ray<T>>(block, n), std::span<Result>(out, n), c, inner);
        for (std::size_t k = 0; k < n; ++k) {
            results[index[k]] = out[k];
            if (!counters.empty()) counters[index[k]] = work[k];
        }
    });
    return true;
}

// Bytes a binary mesh tree's traversal reads from: its nodes and triangles.
template <class T>
[[nodiscard]] std::size_t tree_bytes(const BinaryBvh<T>& bvh, std::span<const Triangle<T>> tris) {
    return bvh.nodes.size() * sizeof(BinaryNode<T>) + tris.size() * sizeof(Triangle<T>);
}
}  // namespace detail

// hits[i] = intersect(rays[i]); counters, when not empty, receives each ray's work counts.
template <class T>
void intersect_batch(const BinaryBvh<T>& bvh, std::span<const Triangle<T>> tris, std::span<const Ray<T>> rays,
                     std::span<Hit<T>> hits, ThreadPool* pool, const BatchOptions& options = {},
                     std::span<TraversalCounters> counters = {}) {
    if (hits.size() != rays.size() || (!counters.empty() && counters.size() != rays.size()))
        throw std::invalid_argument("intersect_batch: output spans must match the ray count");
    if (!bvh.nodes.empty() && detail::batch_in_ray_order<T>(rays, hits, counters, bvh.nodes[0].bounds(), detail::tree_bytes(bvh, tris), pool, options,
                                                           [&](auto r, auto h, auto c, const BatchOptions& o) {
                                                               intersect_batch(bvh, tris, r, h, pool, o, c);
                                                           }))
        return;
    parallel_for(pool, 0, rays.size(), options.chunk_for(rays.size()), [&](std::size_t b, std::size_t e) {
        for (std::size_t i = b; i < e; ++i) {
            if (!counters.empty()) counters[i] = {};
            hits[i] = intersect(bvh, tris, rays[i], counters.empty() ? nullptr : &counters[i]);
        }
    }, options.threads);
}

// occluded[i] = occluded(rays[i]) as 0 or 1 (bytes, so the output can be a NumPy bool array).
template <class T>
void occluded_batch(const BinaryBvh<T>& bvh, std::span<const Triangle<T>> tris, std::span<const Ray<T>> rays,
                    std::span<bool> result, ThreadPool* pool, const BatchOptions& options = {},
                    std::span<TraversalCounters> counters = {}) {
    if (result.size() != rays.size() || (!counters.empty() && counters.size() != rays.size()))
        throw std::invalid_argument("occluded_batch: output spans must match the ray count");
    if (!bvh.nodes.empty() && detail::batch_in_ray_order<T>(rays, result, counters, bvh.nodes[0].bounds(), detail::tree_bytes(bvh, tris), pool, options,
                                                           [&](auto r, auto o_, auto c, const BatchOptions& o) {
                                                               occluded_batch(bvh, tris, r, o_, pool, o, c);
                                                           }))
        return;
    parallel_for(pool, 0, rays.size(), options.chunk_for(rays.size()), [&](std::size_t b, std::size_t e) {
        for (std::size_t i = b; i < e; ++i) {
            if (!counters.empty()) counters[i] = {};
            result[i] = occluded(bvh, tris, rays[i], counters.empty() ? nullptr : &counters[i]);
        }
    }, options.threads);
}

}  // namespace boxwood
