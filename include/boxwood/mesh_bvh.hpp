#pragma once
// A triangle mesh's BVH together with its triangles in leaf order, and, for float meshes, the 8-wide SIMD
// form of the same tree: what every query reads. Ray queries on a MeshBvh use the wide form when it is
// there (the default for float) and the binary tree otherwise; the other queries (closest point, overlap,
// collision...) read the binary tree.
#include <algorithm>
#include <atomic>
#include <concepts>
#include <cstddef>
#include <span>
#include <stdexcept>
#include <type_traits>
#include <utility>
#include <vector>

#include "boxwood/build/node_storage.hpp"
#include "boxwood/build/builder.hpp"
#include "boxwood/input.hpp"
#include "boxwood/parallel/thread_pool.hpp"
#include "boxwood/primitive/triangle.hpp"
#include "boxwood/traverse/batch.hpp"
#include "boxwood/traverse/packet.hpp"
#include "boxwood/traverse/ray_single.hpp"
#include "boxwood/wide_mesh_bvh.hpp"

namespace boxwood {

template <class T>
struct MeshBvh {
    BinaryBvh<T> bvh;
    // triangles[i] is the caller's triangle bvh.prim_ids[i]. One per reference: a spatial split build
    // lists some triangles more than once, so there may be more of these than the caller's triangles.
    std::vector<Triangle<T>> triangles;
    // Float meshes: bvh collapsed to 8-wide nodes over 4-triangle blocks (wide_mesh_bvh.hpp), built by
    // build_mesh_bvh unless the recipe turns it off, and rebuilt by whatever changes bvh or triangles
    // (refit, update, load) through refresh_wide. Always empty for double.
    WideMeshBvh<WideNode<8>> wide;
    // A refit's cache (update/refit.hpp): the index into triangles of each wide block's lane 0, so a refit
    // fills the blocks from the leaf-order triangles nearly in order. Made by the first refit, cleared by
    // refresh_wide; only ever a hint: a refit checks each lane's id against it.
    std::vector<std::uint32_t> wide_slots;

    [[nodiscard]] std::size_t bytes() const {
        return bvh.bytes() + triangles.size() * sizeof(Triangle<T>) + wide.bytes() +
               wide_slots.size() * sizeof(std::uint32_t);
    }
};

// The wide form of a float mesh's tree, with a chosen node type and collapse settings.
template <class Node = WideNode<8>>
[[nodiscard]] WideMeshBvh<Node> build_wide_mesh_bvh(const MeshBvh<float>& mesh, const WideCollapseConfig<Node>& config = {},
                                                    ThreadPool* pool = nullptr) {
    return build_wide_mesh_bvh<Node>(mesh.bvh, std::span<const Triangle<float>>(mesh.triangles), config, pool);
}

// Rebuilds mesh.wide from mesh.bvh and mesh.triangles (float; a no-op for double), or clears it when
// `enabled` is false. Call after changing either. `optimal_cut` (the default): the binary tree cut into wide
// nodes at the least wide SAH cost (build/wide_collapse.hpp, Optimal) rather than greedily: fewer nodes and
// primitive tests per ray (bunny diffuse rays: 4% fewer nodes, 9% fewer tests; Crytek Sponza 23% and 43%),
// for a serial pass over the binary tree (about 20 ms on the 0.9M-triangle dragon); build_mesh_bvh takes the
// greedy cut after the fast builders (optimal_wide_cut).
template <class T>
void refresh_wide(MeshBvh<T>& mesh, ThreadPool* pool = nullptr, bool enabled = true, bool optimal_cut = true) {
    mesh.wide_slots.clear();
    if constexpr (std::is_same_v<T, float>) {
        // Leaves of up to 8 triangles (two blocks), not the collapse's 4: fewer, shallower nodes, 10-15%
        // faster rays on the 0.9M-triangle dragon for a few percent on meshes that fit in cache.
        mesh.wide = enabled ? build_wide_mesh_bvh<WideNode<8>>(mesh, {.max_leaf_size = 8, .optimal = optimal_cut}, pool)
                            : WideMeshBvh<WideNode<8>>{};
    }
}

// Boxes of triangles: the builders' input.
template <class T>
void triangle_bounds(std::span<const Triangle<T>> tris, std::span<Aabb<T>> boxes, ThreadPool* pool = nullptr) {
    parallel_for(pool, 0, tris.size(), 1 << 14, [&](std::size_t b, std::size_t e) {
        for (std::size_t i = b; i < e; ++i) boxes[i] = tris[i].bounds();
    });
}

// Builds over the triangles' boxes as the recipe says (by default: binned SAH; spatial_split over the
// triangles themselves), then stores the triangles in leaf order so a leaf's triangles are contiguous in
// memory.
template <class T>
[[nodiscard]] MeshBvh<T> build_mesh_bvh(std::span<const Triangle<T>> tris, const BuildRecipe<T>& recipe = {},
                                        ThreadPool* pool = nullptr) {
    MeshBvh<T> out;
    if (recipe.builder == BuilderKind::spatial_split) {
        out.bvh = detail::finish_recipe(SpatialSplitBuilder<T>::build(tris, recipe.spatial_split, pool), recipe, pool);
    } else {
        std::vector<Aabb<T>> boxes;
        resize_huge(boxes, tris.size());
        triangle_bounds<T>(tris, boxes, pool);
        out.bvh = build_bvh<T>(boxes, recipe, pool);
    }
    const std::size_t refs = out.bvh.prim_ids.size();
    resize_huge(out.triangles, refs);
    parallel_for(pool, 0, refs, 1 << 14, [&](std::size_t b, std::size_t e) {
        for (std::size_t i = b; i < e; ++i) out.triangles[i] = tris[out.bvh.prim_ids[i]];
    });
    refresh_wide(out, pool, recipe.wide, optimal_wide_cut(recipe));
    return out;
}

// Ray queries on a mesh: the 8-wide SIMD kernels (the widest ISA the CPU runs) where mesh.wide is built, the
// binary traversal otherwise. Both give the same hits (the same watertight test; see tests/cpp/test_wide_*);
// counters count the nodes of whichever tree ran.
template <class T>
[[nodiscard]] Hit<T> intersect(const MeshBvh<T>& mesh, const Ray<T>& ray, TraversalCounters* counters = nullptr) {
    if constexpr (std::is_same_v<T, float>) {
        if (!mesh.wide.empty()) return intersect(mesh.wide, ray, counters);
    }
    return intersect(mesh.bvh, std::span<const Triangle<T>>(mesh.triangles), ray, counters);
}

template <class T>
[[nodiscard]] bool occluded(const MeshBvh<T>& mesh, const Ray<T>& ray, TraversalCounters* counters = nullptr) {
    if constexpr (std::is_same_v<T, float>) {
        if (!mesh.wide.empty()) return occluded(mesh.wide, ray, counters);
    }
    return occluded(mesh.bvh, std::span<const Triangle<T>>(mesh.triangles), ray, counters);
}

template <class T>
void intersect_batch(const MeshBvh<T>& mesh, std::span<const Ray<T>> rays, std::span<Hit<T>> hits, ThreadPool* pool,
                     const BatchOptions& options = {}, std::span<TraversalCounters> counters = {}) {
    if constexpr (std::is_same_v<T, float>) {
        if (!mesh.wide.empty()) return intersect_batch(mesh.wide, rays, hits, pool, options, counters);
    }
    intersect_batch(mesh.bvh, std::span<const Triangle<T>>(mesh.triangles), rays, hits, pool, options, counters);
}

template <class T>
void occluded_batch(const MeshBvh<T>& mesh, std::span<const Ray<T>> rays, std::span<bool> result, ThreadPool* pool,
                    const BatchOptions& options = {}, std::span<TraversalCounters> counters = {}) {
    if constexpr (std::is_same_v<T, float>) {
        if (!mesh.wide.empty()) return occluded_batch(mesh.wide, rays, result, pool, options, counters);
    }
    occluded_batch(mesh.bvh, std::span<const Triangle<T>>(mesh.triangles), rays, result, pool, options, counters);
}

namespace detail {
// The loop of intersect_each / occluded_each: trace(ray, counters) for every good ray, write(i, ray, result);
// the first bad ray's index is kept (the smallest, whatever the threads) and thrown after the batch. With
// `packets`, each chunk is taken eight rays at a time and packet(i, results, hybrid) tries rays [i, i + 8) as
// one packet or one hybrid walk (packet.hpp; `hybrid` is the chunk's HybridChoice), returning false when
// they take neither, and then they go alone; it must refuse any bad ray.
//
// When options.order calls for it (detail::sort_batch, over a tree of tree_bytes inside `scene`), the rays
// are traced alone in sorted order, a block at a time (traverse/ray_order.hpp; a reader may offer
// `void prefetch(i) const` to have ray i asked for ahead); each result is still written to its ray's index, and
// a bad ray is still named by its index.
template <class T, class RayAt, class Trace, class Packet, class Write>
void each_ray(std::size_t count, RayAt& ray_at, Trace&& trace, Packet&& packet, bool packets, Write& write,
              ThreadPool* pool, const BatchOptions& options, std::span<TraversalCounters> counters,
              const Aabb<T>& scene, std::size_t tree_bytes) {
    if (!counters.empty() && counters.size() != count)
        throw std::invalid_argument("counters must have one entry per ray");
    using Result = decltype(trace(std::declval<const Ray<T>&>(), static_cast<TraversalCounters*>(nullptr)));
    std::atomic<std::size_t> first_bad{InputError::npos};
    const auto tracer = trace;  // a local copy (see trace_each)
    TraversalCounters* const counted = counters.empty() ? nullptr : counters.data();
    auto traced = [&](std::size_t i, const Ray<T>& ray) {
        TraversalCounters* c = counted ? counted + i : nullptr;
        if (c) *c = {};
        write(i, ray, tracer(ray, c));
    };
    auto note_bad = [&](std::size_t i) {
        std::size_t seen = first_bad.load(std::memory_order_relaxed);
        while (i < seen && !first_bad.compare_exchange_weak(seen, i, std::memory_order_relaxed)) {}
    };
    auto one = [&](std::size_t i, const Ray<T>& ray) {
        if (!bad_ray(ray)) return traced(i, ray);
        note_bad(i);
    };
    if (sort_batch<T>(options.order, count, ray_at, scene, tree_bytes)) {
        const ScratchArray<std::uint32_t> order = sort_rays<T>(count, ray_at, scene, pool, options.threads);
        for_sorted_blocks<T>(count, ray_at, order.data(), pool, options.threads, options.chunk_for(count),
                             [&](const std::uint32_t* index, const Ray<T>* rays, std::size_t n) {
            Result out[ray_order_block];
            bool good[ray_order_block];
            for (std::size_t k = 0; k < n; ++k) {
                good[k] = !bad_ray(rays[k]);
                if (!good[k]) {
                    note_bad(index[k]);
                    continue;
                }
                TraversalCounters* c = counted ? counted + index[k] : nullptr;
                if (c) *c = {};
                out[k] = tracer(rays[k], c);
            }
            for (std::size_t k = 0; k < n; ++k)
                if (good[k]) write(std::size_t(index[k]), rays[k], out[k]);
        });
    } else {
        // The batch's probe first (packet.hpp: whether the chunks try the hybrid walk at all).
        const bool walk = !packets || hybrid_worth_trying<Result>(count, Isa::best, packet);
        parallel_for(pool, 0, count, options.chunk_for(count, packets), [&](std::size_t b, std::size_t e) {
            HybridChoice hybrid(Isa::best, walk);  // per chunk, so that the choice does not depend on the thread count
            for_each_group(b, e, packets, [&](std::size_t i) {
                // A packet is only ever made of good rays (make_packet checks them in lanes), so the rays of a
                // packet need no check of their own (it was a tenth of a camera ray's time); the others are
                // checked one by one.
                Result results[packet_width];
                if (packet(i, results, hybrid)) {
                    for (std::size_t k = 0; k < packet_width; ++k) write(i + k, ray_at(i + k), results[k]);
                    return true;
                }
                for (std::size_t k = 0; k < packet_width; ++k) one(i + k, ray_at(i + k));
                return false;
            }, [&](std::size_t i) { one(i, ray_at(i)); });
        }, options.threads);
    }
    if (const std::size_t bad = first_bad.load(); bad != InputError::npos) throw_bad_ray<T>(bad, ray_at(bad));
}

// intersect_each (AnyHit false: a Hit per ray) and occluded_each (true: a bool), with the kernel chosen once.
template <bool AnyHit, class T, class RayAt, class Write>
void trace_each(const MeshBvh<T>& mesh, std::size_t count, RayAt& ray_at, Write& write, ThreadPool* pool,
                const BatchOptions& options, std::span<TraversalCounters> counters) {
    if constexpr (std::is_same_v<T, float>) {
        if (!mesh.wide.empty()) {
            const WideKernel<WideNode<8>> kernel = wide_kernel<WideNode<8>, AnyHit>();
            const WideNode<8>* nodes = mesh.wide.nodes.data();
            const TriangleBlock* blocks = mesh.wide.blocks.data();
            const bool packets = options.packets && counters.empty() && packets_supported();
            const float spread = packets ? packet_origin_spread(nodes[0]) : 0.0f;
            using Result = std::conditional_t<AnyHit, bool, Hit<float>>;
            return each_ray<T>(
                count, ray_at,
                // By value: each_ray keeps its own copy, whose members can stay in registers across the
                // kernel calls (through references they were loaded again after every ray).
                [kernel, nodes, blocks](const Ray<T>& ray, TraversalCounters* c) {
                    Hit<T> hit;
                    const bool any = kernel(nodes, blocks, ray, hit, c);
                    if constexpr (AnyHit) return any;
                    else return hit;
                },
                [&](std::size_t i, Result* results, auto& hybrid) {
                    RayPacket p;
                    Ray<T> rays[packet_width];
                    bool made;
                    if constexpr (requires { { ray_at.make_packet(i, spread, p) } -> std::same_as<bool>; }) {
                        // The reader makes the packet from its own arrays.
                        made = ray_at.make_packet(i, spread, p);
                        if (!made)
                            for (std::size_t k = 0; k < packet_width; ++k) rays[k] = ray_at(i + k);
                    } else {
                        for (std::size_t k = 0; k < packet_width; ++k) rays[k] = ray_at(i + k);
                        made = make_packet(rays, spread, p);
                    }
                    // Rays that make no packet still walk together (the hybrid walk) where it takes them.
                    if constexpr (AnyHit) {
                        if (made) occluded_packet(nodes, blocks, p, results);
                        return made || hybrid.occluded(nodes, blocks, rays, hybrid_origin_spread * spread, results);
                    } else {
                        if (made) intersect_packet(nodes, blocks, p, results);
                        return made || hybrid.intersect(nodes, blocks, rays, hybrid_origin_spread * spread, results);
                    }
                },
                packets, write, pool, options, counters, nodes[0].union_box(), mesh.wide.bytes());
        }
    }
    const std::span<const Triangle<T>> tris(mesh.triangles);
    each_ray<T>(
        count, ray_at,
        [&](const Ray<T>& ray, TraversalCounters* c) {
            if constexpr (AnyHit) return occluded(mesh.bvh, tris, ray, c);
            else return intersect(mesh.bvh, tris, ray, c);
        },
        [](std::size_t, auto*, auto&) { return false; }, false, write, pool, options, counters,
        mesh.bvh.nodes.empty() ? Aabb<T>{} : mesh.bvh.nodes[0].bounds(), tree_bytes(mesh.bvh, tris));
}
}  // namespace detail

// The batch form for rays that live in the caller's own arrays: ray_at(i) returns ray i (a Ray<T>), and
// write(i, ray, hit) takes its closest hit, for i in [0, count), spread over the pool, with no gathered copy
// of the rays or the hits and the kernel chosen once per batch. A reader whose rays sit in (n, 3) float
// arrays may also offer `bool make_packet(i, spread, RayPacket&) const` (make_packet_xyz over its arrays),
// which the packet path then uses instead of copying rays [i, i + 8) first. Each ray is checked as it is read (as
// check_rays does, input.hpp): a bad ray is neither traced nor written, and after the batch InputError names
// the first one (the others are all written). write is called concurrently, for different i.
template <class T, class RayAt, class Write>
void intersect_each(const MeshBvh<T>& mesh, std::size_t count, RayAt&& ray_at, Write&& write, ThreadPool* pool,
                    const BatchOptions& options = {}, std::span<TraversalCounters> counters = {}) {
    detail::trace_each<false>(mesh, count, ray_at, write, pool, options, counters);
}

// The same for any hit: write(i, ray, occluded) with occluded a bool.
template <class T, class RayAt, class Write>
void occluded_each(const MeshBvh<T>& mesh, std::size_t count, RayAt&& ray_at, Write&& write, ThreadPool* pool,
                   const BatchOptions& options = {}, std::span<TraversalCounters> counters = {}) {
    detail::trace_each<true>(mesh, count, ray_at, write, pool, options, counters);
}

}  // namespace boxwood
