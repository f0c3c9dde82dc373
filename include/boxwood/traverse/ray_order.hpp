#pragma once
// Incoherent ray batches traced in a coherent order.
//
// Rays whose origins are scattered through the scene (random rays, the rays of a photon or path tracer
// gathered from many bounces) each walk a different part of the tree, so every ray starts with cache
// misses. Sorted first by the cell of their origin on a coarse grid over the scene and then by the octant of
// their direction, consecutive rays start in the same region and enter their children in the same order, and
// much of each ray's path is still in cache from the one before: on the protocol's random workload, one
// thread, 1.15x (bunny) to 1.35x (0.9M-triangle dragon) more rays per second, for a sort that costs two
// passes over the rays. This is ray reordering in the sense of Pharr, Kolb, Gershbein and Hanrahan,
// "Rendering Complex Scenes with Memory-Coherent Ray Tracing" (SIGGRAPH 1997) and Moon et al.,
// "Cache-Oblivious Ray Reordering" (TOG 2010), reduced to one counting sort of a 12-bit key: on those
// workloads a finer key (the whole 30-bit Morton code after the octant) gained nothing more.
//
// Rays whose neighbours in the batch already start near each other (camera rays, and secondary rays kept
// in the order of their pixels) are left in input order: sorting those gained nothing on the protocol's
// diffuse rays (1.00-1.05x) and would take their packets apart. The order changes no result: each ray is
// traced alone and its answer written to its own index.
#include <algorithm>
#include <cstddef>
#include <cstdint>
#include <limits>
#include <vector>

#include "boxwood/build/node_storage.hpp"
#include "boxwood/math/aabb.hpp"
#include "boxwood/math/ray.hpp"
#include "boxwood/parallel/thread_pool.hpp"

namespace boxwood {

// Whether a batch is traced in the order of its rays or sorted first (traverse/ray_order.hpp).
enum class RayOrder {
    automatic,  // sorted when the batch and the tree are large and neighbouring rays start far apart (sort_batch)
    input,      // always in input order
    sorted,     // always sorted (batches of at least two rays)
};

namespace detail {

// Batches smaller than this stay in input order under RayOrder::automatic: too few rays share a cell for
// the cache to keep anything between them.
inline constexpr std::size_t ray_order_threshold = std::size_t{1} << 15;
// The grid: 8 cells per axis over the scene box, then the octant (3 bits): 4096 keys.
inline constexpr unsigned ray_order_cells = 8;
inline constexpr std::size_t ray_order_keys = ray_order_cells * ray_order_cells * ray_order_cells * 8;

// Whether the batch's neighbouring rays start far apart: of 64 pairs (i, i + 1) spread over the batch, fewer
// than a quarter have origins within 1/64 of the scene's diagonal of each other. Pairs with a non-finite
// origin do not count; with fewer than 32 finite pairs the answer is no.
template <class T, class RayAt>
[[nodiscard]] bool scattered_rays(std::size_t count, RayAt& ray_at, const Aabb<T>& scene) {
    if (count < 2 || scene.is_empty()) return false;
    const Vec3<T> e = scene.extent();
    const T near2 = dot(e, e) / T(64 * 64);
    constexpr std::size_t samples = 64;
    std::size_t finite = 0, near = 0;
    for (std::size_t s = 0; s < samples; ++s) {
        const std::size_t i = (count - 1) * s / samples;
        const Vec3<T> d = ray_at(i + 1).org - ray_at(i).org;
        const T d2 = dot(d, d);
        if (!(d2 <= std::numeric_limits<T>::max())) continue;  // NaN or infinite
        ++finite;
        near += d2 <= near2;
    }
    return finite >= samples / 2 && near * 4 < finite;
}

// A ray's key: its origin's cell (on each axis: f > 0 ? min(f, cells - 1) : 0, so NaN goes to cell 0 and
// infinities to the edges) and its direction's octant.
template <class T>
[[nodiscard]] std::uint32_t ray_order_key(const Ray<T>& r, const Vec3<T>& lo, const Vec3<T>& scale) {
    std::uint32_t key = 0;
    for (std::size_t a = 0; a < 3; ++a) {
        const T f = (r.org[a] - lo[a]) * scale[a];
        const std::uint32_t cell = f > T(0) ? (f < T(ray_order_cells) ? std::uint32_t(f) : ray_order_cells - 1) : 0;
        key = key * ray_order_cells + cell;
    }
    return key << 3 | std::uint32_t(r.dir.x < T(0)) << 2 | std::uint32_t(r.dir.y < T(0)) << 1 | std::uint32_t(r.dir.z < T(0));
}

// The indices of the rays ray_at(0..count) sorted by ray_order_key, stably (equal keys keep input order), by
// one counting sort: a pass that keys and counts each chunk, a prefix sum over (key, chunk), a pass that places
// each index. The chunks are fixed by the count, so the order does not depend on the threads. Ordinary pages:
// the first huge pages of a process took 80 ms to get here, more than a million rays' sort gains. At most
// 2^32 - 1 rays.
template <class T, class RayAt>
[[nodiscard]] ScratchArray<std::uint32_t> sort_rays(std::size_t count, RayAt& ray_at, const Aabb<T>& scene,
                                                    ThreadPool* pool, std::size_t threads = 0) {
    constexpr std::size_t grain = std::size_t{1} << 15;
    const std::size_t chunks = (count + grain - 1) / grain;
    const Vec3<T> extent = scene.extent();
    Vec3<T> scale;
    for (std::size_t a = 0; a < 3; ++a) scale[a] = extent[a] > T(0) ? T(ray_order_cells) / extent[a] : T(0);
    const ScratchArray<std::uint16_t> keys(count, false);
    std::vector<std::uint32_t> offsets(chunks * ray_order_keys, 0);
    parallel_for(pool, 0, count, grain, [&](std::size_t b, std::size_t e) {
        std::uint32_t* counts = offsets.data() + (b / grain) * ray_order_keys;
        for (std::size_t i = b; i < e; ++i) {
            keys[i] = std::uint16_t(ray_order_key(ray_at(i), scene.lo, scale));
            ++counts[keys[i]];
        }
    }, threads);
    std::uint32_t next = 0;
    for (std::size_t k = 0; k < ray_order_keys; ++k)
        for (std::size_t c = 0; c < chunks; ++c) {
            const std::uint32_t n = offsets[c * ray_order_keys + k];
            offsets[c * ray_order_keys + k] = next;
            next += n;
        }
    ScratchArray<std::uint32_t> order(count, false);
    parallel_for(pool, 0, count, grain, [&](std::size_t b, std::size_t e) {
        std::uint32_t* place = offsets.data() + (b / grain) * ray_order_keys;
        for (std::size_t i = b; i < e; ++i) order[place[keys[i]]++] = std::uint32_t(i);
    }, threads);
    return order;
}

// The sorted rays are traced in blocks of this many. Each block's rays are read into a buffer in a loop of
// their own, with the next block's asked for ahead (prefetch), and its results are kept until its last ray is
// done and then written to their rays' indices in another loop: so the scattered loads and stores overlap one
// another instead of each missing the cache between two traversals (written as each ray was traced, the
// results alone made the sorted batch slower than the unsorted one on the bunny; a sorted copy of the whole
// batch cost more in fresh pages than the order gained on trees that fit in cache).
inline constexpr std::size_t ray_order_block = 256;

// Asks for rays order[b..e) of the batch: through the reader's own prefetch(i) where it has one.
template <class RayAt>
void prefetch_rays(RayAt& ray_at, const std::uint32_t* order, std::size_t b, std::size_t e) {
    if constexpr (requires { ray_at.prefetch(std::size_t{0}); })
        for (std::size_t k = b; k < e; ++k) ray_at.prefetch(order[k]);
}

// The rays of a span, as a reader with prefetch.
template <class T>
struct SpanRays {
    const Ray<T>* rays;
    [[nodiscard]] const Ray<T>& operator()(std::size_t i) const { return rays[i]; }
    void prefetch(std::size_t i) const {
        const char* p = reinterpret_cast<const char*>(rays + i);
        __builtin_prefetch(p);
        __builtin_prefetch(p + sizeof(Ray<T>) - 1);
    }
};

// block(indices, rays, n) for each block of the batch in sorted order (`order`, from sort_rays), spread over
// the pool: rays[k] is ray indices[k] of the batch, k < n <= ray_order_block, read in a loop of their own with
// the next block's asked for ahead.
template <class T, class RayAt, class Block>
void for_sorted_blocks(std::size_t count, RayAt& ray_at, const std::uint32_t* order, ThreadPool* pool,
                       std::size_t threads, std::size_t chunk, Block&& block) {
    parallel_for(pool, 0, count, std::max(chunk, ray_order_block), [&](std::size_t b, std::size_t e) {
        constexpr std::size_t B = ray_order_block;
        Ray<T> rays[B];
        prefetch_rays(ray_at, order, b, std::min(b + B, e));
        for (std::size_t s = b; s < e; s += B) {
            const std::size_t n = std::min(B, e - s);
            for (std::size_t k = 0; k < n; ++k) rays[k] = ray_at(order[s + k]);
            prefetch_rays(ray_at, order, s + n, std::min(s + n + B, e));
            block(order + s, static_cast<const Ray<T>*>(rays), n);
        }
    }, threads);
}


// Trees smaller than this (nodes and leaf triangles, in bytes) are traced in input order under
// RayOrder::automatic: they stay in cache whatever the order, and the sort only costs (on the protocol's
// random rays, 2 cores: 0.8-0.95x on meshes of 70k-100k triangles, 4-6 MB; about even at 12 MB; 1.05-1.15x at
// 15 MB, Crytek Sponza; 1.2-1.4x at 53 MB, the dragon).
inline constexpr std::size_t ray_order_min_tree_bytes = std::size_t{12} << 20;

// Whether a batch of `count` rays over a tree of `tree_bytes` inside `scene` is to be sorted under `order`.
template <class T, class RayAt>
[[nodiscard]] bool sort_batch(RayOrder order, std::size_t count, RayAt& ray_at, const Aabb<T>& scene,
                              std::size_t tree_bytes) {
    if (count < 2 || count > 0xFFFFFFFFu || order == RayOrder::input) return false;
    if (order == RayOrder::sorted) return true;
    return count >= ray_order_threshold && tree_bytes >= ray_order_min_tree_bytes && scattered_rays<T>(count, ray_at, scene);
}

}  // namespace detail
}  // namespace boxwood
