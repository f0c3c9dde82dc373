#pragma once
// Point-query batches in Morton order.
//
// Query points given in any order (uniform random, the usual case) send every query to a different part of
// the tree, so each one starts with cache misses. Visited along the Morton curve of the points, consecutive
// queries fall near each other and find much of their path still in cache; and a query may start from a
// bound its predecessor in the chunk hands it (the closest point's distance from a nearby point is an upper
// bound of the distance from this one, see closest_point.hpp). The order changes no result: each query is
// answered as if alone, and writes to its own index.
//
// The Morton order itself: the points' cells on a 1024^3 grid over the bounds of the finite points,
// interleaved into 30-bit codes (Morton 1966; the same codes the LBVH builder sorts, build/morton.hpp) and
// sorted by the parallel radix sort. Non-finite points get cell 0 (their queries find nothing anyway).
#include <cmath>
#include <cstddef>
#include <cstdint>
#include <memory>
#include <span>
#include <vector>

#include "boxwood/build/morton.hpp"
#include "boxwood/math/vec.hpp"
#include "boxwood/parallel/radix_sort.hpp"
#include "boxwood/parallel/thread_pool.hpp"
#include "boxwood/traverse/batch.hpp"

namespace boxwood {
namespace detail {

// Batches this small are run in input order: sorting them would not pay.
inline constexpr std::size_t point_order_threshold = 1024;

template <class T>
[[nodiscard]] bool finite_point(const Vec3<T>& p) {
    return std::isfinite(p.x) && std::isfinite(p.y) && std::isfinite(p.z);
}

// Indices of `points` along the Morton curve (equal codes in input order): empty when there are fewer than
// point_order_threshold points, meaning input order. At most 2^32 - 1 points.
template <class T>
[[nodiscard]] std::vector<std::uint32_t> morton_point_order(std::span<const Vec3<T>> points, ThreadPool* pool) {
    const std::size_t n = points.size();
    if (n < point_order_threshold || n > 0xFFFFFFFFu) return {};
    constexpr std::size_t grain = 16384;
    const std::size_t chunks = (n + grain - 1) / grain;
    const auto partial = std::make_unique<Aabb<T>[]>(chunks);
    parallel_for(pool, 0, n, grain, [&](std::size_t b, std::size_t e) {
        Aabb<T> box;
        for (std::size_t i = b; i < e; ++i)
            if (finite_point(points[i])) box.extend(points[i]);
        partial[b / grain] = box;
    });
    Aabb<T> bounds;
    for (std::size_t c = 0; c < chunks; ++c) bounds.extend(partial[c]);
    if (bounds.is_empty()) return {};  // no finite point: nothing to order by
    const MortonGrid<T> grid(bounds, 10);
    std::vector<std::uint32_t> codes(n), order(n), code_scratch(n), order_scratch(n);
    parallel_for(pool, 0, n, grain, [&](std::size_t b, std::size_t e) {
        for (std::size_t i = b; i < e; ++i) {
            const Vec3<T>& p = points[i];
            codes[i] = finite_point(p) ? morton_encode30(grid.cell(p.x, 0), grid.cell(p.y, 1), grid.cell(p.z, 2)) : 0u;
            order[i] = static_cast<std::uint32_t>(i);
        }
    });
    RadixSortConfig sort;
    sort.key_bits = 30;
    sort.digit_bits = 10;
    radix_sort_pairs<std::uint32_t>(codes, order, code_scratch, order_scratch, sort, pool);
    return order;
}

// A chunk of a point batch: point indices order[b..e) (or b..e in input order).
struct PointChunk {
    const std::uint32_t* order;
    std::size_t b, e;
    [[nodiscard]] std::size_t operator[](std::size_t k) const { return order ? order[k] : k; }
    // In Morton order a chunk's points (and the results written to their indices) are scattered over the
    // batch: asks for the cache lines of the one `prefetch_distance` queries ahead of k, in `points` and in
    // `out` (for writing). In input order they stream, and nothing is asked. (In closest_point_batch the load
    // of each point missed the cache: 7% of a query on the bunny's 2^18 points.)
    static constexpr std::size_t prefetch_distance = 8;
    template <class P, class Out>
    void prefetch(const P* points, Out* out, std::size_t k) const {
        if (!order || k + prefetch_distance >= e) return;
        const std::size_t i = order[k + prefetch_distance];
        __builtin_prefetch(points + i);
        __builtin_prefetch(out + i, 1);
    }
    // The point alone (results of several entries per point).
    template <class P>
    void prefetch(const P* points, std::size_t k) const {
        if (order && k + prefetch_distance < e) __builtin_prefetch(points + order[k + prefetch_distance]);
    }
};

// chunk(PointChunk) for every chunk of the batch, spread over the pool, the points in Morton order.
template <class T, class Chunk>
void for_each_point_chunk(std::span<const Vec3<T>> points, ThreadPool* pool, const BatchOptions& options,
                          Chunk&& chunk) {
    // The sort keeps to the caller alone when the batch does.
    const std::vector<std::uint32_t> order = morton_point_order(points, options.threads == 1 ? nullptr : pool);
    const std::uint32_t* o = order.empty() ? nullptr : order.data();
    parallel_for(pool, 0, points.size(), options.chunk_for(points.size()), [&](std::size_t b, std::size_t e) { chunk(PointChunk{o, b, e}); },
                 options.threads);
}

}  // namespace detail
}  // namespace boxwood
