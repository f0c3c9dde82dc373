#pragma once
// Batched ray queries spread over the pool.
#include <cstddef>
#include <span>
#include <stdexcept>

#include "boxwood/parallel/thread_pool.hpp"
#include "boxwood/traverse/ray_single.hpp"

namespace boxwood {

// How a batch is spread: `threads` caps the threads used (0 = the whole pool, 1 = the caller alone);
// rays are handed out in chunks of `chunk` so neighbouring (often coherent) rays stay on one thread.
// `packets`: over a float mesh's 8-wide tree, eight consecutive rays that pass traverse/packet.hpp's
// coherence test (camera rays of neighbouring pixels) are traced as one packet; the results are the same
// (bit for bit, but for the prim of an exact tie). Off, or with counters asked for, every ray goes alone.
struct BatchOptions {
    std::size_t threads = 0;
    std::size_t chunk = 256;
    bool packets = true;
};

// hits[i] = intersect(rays[i]); counters, when not empty, receives each ray's work counts.
template <class T>
void intersect_batch(const BinaryBvh<T>& bvh, std::span<const Triangle<T>> tris, std::span<const Ray<T>> rays,
                     std::span<Hit<T>> hits, ThreadPool* pool, const BatchOptions& options = {},
                     std::span<TraversalCounters> counters = {}) {
    if (hits.size() != rays.size() || (!counters.empty() && counters.size() != rays.size()))
        throw std::invalid_argument("intersect_batch: output spans must match the ray count");
    parallel_for(pool, 0, rays.size(), options.chunk, [&](std::size_t b, std::size_t e) {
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
    parallel_for(pool, 0, rays.size(), options.chunk, [&](std::size_t b, std::size_t e) {
        for (std::size_t i = b; i < e; ++i) {
            if (!counters.empty()) counters[i] = {};
            result[i] = occluded(bvh, tris, rays[i], counters.empty() ? nullptr : &counters[i]);
        }
    }, options.threads);
}

}  // namespace boxwood
