#pragma once
// A triangle mesh's wide BVH: wide (or compressed wide) nodes over blocks of four triangles, built from a
// binary mesh BVH by the greedy collapse, with single-ray and batch queries that mirror traverse/batch.hpp.
// Float only: double-precision meshes keep the binary path. A float MeshBvh (mesh_bvh.hpp) carries one of
// these (WideNode<8>) and its ray queries use it.
#include <algorithm>
#include <atomic>
#include <cstddef>
#include <cstdint>
#include <span>
#include <string>
#include <stdexcept>
#include <type_traits>
#include <vector>

#include "boxwood/build/node_storage.hpp"
#include "boxwood/build/wide_collapse.hpp"
#include "boxwood/bvh.hpp"
#include "boxwood/input.hpp"
#include "boxwood/node/wide.hpp"
#include "boxwood/parallel/thread_pool.hpp"
#include "boxwood/primitive/triangle_block.hpp"
#include "boxwood/simd/cpu.hpp"
#include "boxwood/traverse/batch.hpp"
#include "boxwood/traverse/packet.hpp"
#include "boxwood/traverse/wide.hpp"

#if BOXWOOD_X86
#include <immintrin.h>
#endif

namespace boxwood {

// Node: WideNode<8> (the default), WideNode<4> or CompressedWideNode. Leaf words name ranges of `blocks`
// (at most four blocks per leaf); each leaf's triangles fill its blocks in the binary leaf order.
template <class Node = WideNode<8>>
struct WideMeshBvh {
    using node_type = Node;
    std::vector<Node> nodes;
    std::vector<TriangleBlock> blocks;

    [[nodiscard]] bool empty() const { return nodes.empty(); }
    [[nodiscard]] std::size_t bytes() const { return nodes.size() * sizeof(Node) + blocks.size() * sizeof(TriangleBlock); }
};

template <class Node>
using WideCollapseConfig = typename WideCollapse<Node::width>::Config;

// Collapses `bvh` (see build/wide_collapse.hpp) and packs its leaves into triangle blocks; `triangles` are
// in bvh's leaf order (triangles[i] is the caller's bvh.prim_ids[i]), as MeshBvh stores them.
template <class Node = WideNode<8>>
[[nodiscard]] WideMeshBvh<Node> build_wide_mesh_bvh(const BinaryBvh<float>& bvh, std::span<const Triangle<float>> triangles,
                                                    const WideCollapseConfig<Node>& config = {},
                                                    ThreadPool* pool = nullptr) {
    constexpr std::size_t N = Node::width;
    if (triangles.size() != bvh.prim_ids.size())
        throw std::invalid_argument("build_wide_mesh_bvh: need one triangle per primitive slot of the tree");
    std::vector<std::uint32_t> slots;  // the binary slot (index into triangles) of each of tree's prim_ids
    WideBvh<N> tree = WideCollapse<N>::collapse(bvh, config, pool, &slots);
    WideMeshBvh<Node> out;
    if (tree.empty()) return out;
    // Leaves in node order get consecutive blocks.
    struct Leaf {
        std::uint32_t first_id, count, first_block;
    };
    std::vector<Leaf> leaves;
    std::uint32_t blocks = 0;
    for (WideNode<N>& node : tree.nodes)
        for (std::size_t l = 0; l < N; ++l) {
            const std::uint32_t w = node.child[l];
            if (w == wide::empty_child || !wide::is_leaf(w)) continue;
            const std::uint32_t count = wide::leaf_count(w), nb = (count + 3) / 4;
            leaves.push_back({wide::leaf_first(w), count, blocks});
            node.child[l] = wide::leaf_word(blocks, nb);
            blocks += nb;
        }
    resize_huge(out.blocks, blocks);
    parallel_for(pool, 0, leaves.size(), 1 << 12, [&](std::size_t b, std::size_t e) {
        Triangle<float> tris[wide::max_leaf_count];
        for (std::size_t i = b; i < e; ++i) {
            const Leaf& leaf = leaves[i];
            const std::span<const std::uint32_t> ids(tree.prim_ids.data() + leaf.first_id, leaf.count);
            for (std::size_t k = 0; k < ids.size(); ++k) tris[k] = triangles[slots[leaf.first_id + k]];
            pack_triangle_blocks(std::span<const Triangle<float>>(tris, leaf.count), ids, out.blocks.data() + leaf.first_block);
        }
    });
    if constexpr (std::is_same_v<Node, CompressedWideNode>) {
        resize_huge(out.nodes, tree.nodes.size());
        parallel_for(pool, 0, tree.nodes.size(), 1 << 12, [&](std::size_t b, std::size_t e) {
            for (std::size_t i = b; i < e; ++i) out.nodes[i] = CompressedWideNode::encode(tree.nodes[i]);
        });
    } else {
        out.nodes = std::move(tree.nodes);
    }
    return out;
}

namespace detail {
// Where refit_wide_with reads each block lane's moved triangle: lanes(k, lane, id) for lane `lane` of block k,
// which holds triangle id; lanes.ahead(k) is called before block k is filled (a place for prefetch hints).
//
// By id from triangles in the caller's order, scattered: fetching a few blocks ahead halves the pass on the
// 0.9M-triangle dragon.
struct CallerOrderLanes {
    const Triangle<float>* tris;
    const TriangleBlock* blocks;
    std::size_t block_count;
    static constexpr std::size_t ahead_blocks = 8;
    [[gnu::always_inline]] void ahead(std::size_t k) const {
        if (k + ahead_blocks < block_count)
            for (std::uint32_t id : blocks[k + ahead_blocks].prim)
                if (id != invalid_id) prefetch(&tris[id], sizeof(Triangle<float>));
    }
    [[gnu::always_inline]] const Triangle<float>& operator()(std::size_t, std::size_t, std::uint32_t id) const {
        return tris[id];
    }
};

// From the binary tree's leaf-order triangles (MeshBvh::triangles, already moved): a wide leaf packs a run of
// consecutive binary slots, so block k's lane l is slot block_slots[k] + l, read nearly in order. A lane whose
// slot does not hold its id (block_slots out of date: a tree changed without refresh_wide) is read by id from
// the caller's triangles instead, so the result never depends on block_slots.
struct LeafOrderLanes {
    const Triangle<float>* leaf_tris;
    const std::uint32_t* slot_ids;  // the binary tree's prim_ids
    std::size_t slot_count;
    const std::uint32_t* block_slots;
    const Triangle<float>* tris;
    [[gnu::always_inline]] void ahead(std::size_t) const {}
    [[gnu::always_inline]] const Triangle<float>& operator()(std::size_t k, std::size_t lane, std::uint32_t id) const {
        const std::size_t slot = std::size_t(block_slots[k]) + lane;
        return slot < slot_count && slot_ids[slot] == id ? leaf_tris[slot] : tris[id];
    }
};

// node.union_box() without a branch per lane: an empty lane's +inf/-inf planes drop out of the minimum and
// maximum by themselves, so each plane is a reduction over all lanes (the same box; where +0 and -0 meet,
// either sign).
template <std::size_t N>
[[nodiscard]] inline Aabb<float> slot_union(const WideNode<N>& node) {
#if BOXWOOD_X86
    if constexpr (N == 8) {
        float out[6];
        for (std::size_t r = 0; r < 6; ++r) {
            const __m128 a = _mm_load_ps(node.bounds[r]), b = _mm_load_ps(node.bounds[r] + 4);
            __m128 m = r < 3 ? _mm_min_ps(a, b) : _mm_max_ps(a, b);
            const __m128 h = _mm_movehl_ps(m, m);
            m = r < 3 ? _mm_min_ps(m, h) : _mm_max_ps(m, h);
            const __m128 q = _mm_shuffle_ps(m, m, _MM_SHUFFLE(1, 1, 1, 1));
            out[r] = _mm_cvtss_f32(r < 3 ? _mm_min_ss(m, q) : _mm_max_ss(m, q));
        }
        return {{out[0], out[1], out[2]}, {out[3], out[4], out[5]}};
    }
#endif
    return node.union_box();
}

// The inner slots of a refit: each is set to the union of its child's slots, children before parents. With
// `ordered` (every inner child follows its parent in the array, the collapse's order) a sweep from the last
// node to the first; otherwise a reverse pre-order walk.
template <std::size_t N>
void refit_wide_inner(WideMeshBvh<WideNode<N>>& bvh, bool ordered) {
    WideNode<N>* nodes = bvh.nodes.data();
    auto inner_slots = [nodes](std::uint32_t n) {
        for (std::size_t l = 0; l < N; ++l) {
            const std::uint32_t w = nodes[n].child[l];
            if (w != wide::empty_child && !wide::is_leaf(w)) nodes[n].set_box(l, slot_union(nodes[w]));
        }
    };
    if (ordered) {
        for (std::size_t i = bvh.nodes.size(); i-- > 0;) inner_slots(std::uint32_t(i));
        return;
    }
    std::vector<std::uint32_t> order;
    order.reserve(bvh.nodes.size());
    std::vector<std::uint32_t> stack{0};
    while (!stack.empty()) {
        const std::uint32_t n = stack.back();
        stack.pop_back();
        order.push_back(n);
        for (std::size_t l = 0; l < N; ++l) {
            const std::uint32_t w = nodes[n].child[l];
            if (w != wide::empty_child && !wide::is_leaf(w)) stack.push_back(w);
        }
    }
    for (auto it = order.rbegin(); it != order.rend(); ++it) inner_slots(*it);
}

// Throws std::invalid_argument unless every id the blocks hold (padding aside) is below `count`.
inline void check_block_ids(const std::vector<TriangleBlock>& blocks, std::size_t count, ThreadPool* pool) {
    auto bad_id = [count](std::uint32_t id) { return id != invalid_id && id >= count; };
    const std::size_t k = first_bad(blocks.size(), [&](std::size_t b) {
        return std::any_of(std::begin(blocks[b].prim), std::end(blocks[b].prim), bad_id);
    }, pool);
    if (k == InputError::npos) return;
    const std::uint32_t id = *std::find_if(std::begin(blocks[k].prim), std::end(blocks[k].prim), bad_id);
    throw std::invalid_argument("refit_wide: the tree holds triangle " + std::to_string(id) + " (block " +
                                std::to_string(k) + ") but only " + std::to_string(count) + " triangles were given");
}

// refit_wide (below) with the lanes read through `lanes`.
template <std::size_t N, class Lanes>
void refit_wide_with(WideMeshBvh<WideNode<N>>& bvh, const Lanes& lanes, ThreadPool* pool) {
    if (bvh.empty()) return;
    WideNode<N>* nodes = bvh.nodes.data();
    TriangleBlock* blocks = bvh.blocks.data();
    std::atomic<bool> ordered{true};
    parallel_for(pool, 0, bvh.nodes.size(), 1 << 8, [&](std::size_t b, std::size_t e) {
        for (std::size_t i = b; i < e; ++i) {
            WideNode<N>& node = nodes[i];
            for (std::size_t l = 0; l < N; ++l) {
                const std::uint32_t w = node.child[l];
                if (w == wide::empty_child) continue;
                if (!wide::is_leaf(w)) {
                    if (w <= i) ordered.store(false, std::memory_order_relaxed);
                    continue;
                }
                Aabb<float> box;
                for (std::uint32_t k = wide::leaf_first(w), end = k + wide::leaf_count(w); k < end; ++k) {
                    lanes.ahead(k);
                    TriangleBlock& block = blocks[k];
                    for (std::size_t lane = 0; lane < TriangleBlock::lanes; ++lane) {
                        const std::uint32_t id = block.prim[lane];
                        // Points only: the ids stay, and lanes.ahead may read other blocks' ids from other threads.
                        if (id != invalid_id) {
                            const Triangle<float>& tri = lanes(k, lane, id);
                            block.set_points(lane, tri);
                            box.extend(tri.bounds());
                        } else {
                            const Vec3<float> p = lanes(k, 0, block.prim[0]).p0;  // padding point
                            block.set_points(lane, {p, p, p});
                        }
                    }
                }
                node.set_box(l, box);
            }
        }
    });
    refit_wide_inner(bvh, ordered);
}
}  // namespace detail

// Refit: the same tree over moved triangles (caller order: tris[id] is triangle id). Every block's lanes are
// reloaded from `tris` by the ids they hold and every child box is recomputed. Two passes: the leaf slots of
// all nodes in parallel (each leaf's blocks are filled and its box taken from the same triangles, so every
// block is touched once), then the inner slots children before parents: a sweep from the last node to the
// first where every child follows its parent (the collapse's order), a reverse pre-order walk otherwise.
// Throws std::invalid_argument, changing nothing, when a block holds an id outside tris.
template <std::size_t N>
void refit_wide(WideMeshBvh<WideNode<N>>& bvh, std::span<const Triangle<float>> tris, ThreadPool* pool = nullptr) {
    detail::check_block_ids(bvh.blocks, tris.size(), pool);
    detail::refit_wide_with(bvh, detail::CallerOrderLanes{tris.data(), bvh.blocks.data(), bvh.blocks.size()}, pool);
}

// The compressed form's refit, re-quantized: the exact boxes of the moved tree are computed as for WideNode<8>
// (in a scratch array of uncompressed nodes with the same children), then every node is encoded again from
// them (CompressedWideNode::encode, rounded outward), so the result is bit for bit the compression of the
// refitted uncompressed tree. Decoded boxes are never unioned: the quantization error does not build up
// from the leaves to the root. Throws as refit_wide above.
inline void refit_wide(WideMeshBvh<CompressedWideNode>& bvh, std::span<const Triangle<float>> tris,
                       ThreadPool* pool = nullptr) {
    detail::check_block_ids(bvh.blocks, tris.size(), pool);
    if (bvh.empty()) return;
    WideMeshBvh<WideNode<8>> exact;
    exact.nodes.resize(bvh.nodes.size());
    parallel_for(pool, 0, bvh.nodes.size(), 1 << 12, [&](std::size_t b, std::size_t e) {
        for (std::size_t i = b; i < e; ++i)
            std::copy(std::begin(bvh.nodes[i].child), std::end(bvh.nodes[i].child), std::begin(exact.nodes[i].child));
    });
    exact.blocks = std::move(bvh.blocks);
    detail::refit_wide_with(exact, detail::CallerOrderLanes{tris.data(), exact.blocks.data(), exact.blocks.size()}, pool);
    bvh.blocks = std::move(exact.blocks);
    parallel_for(pool, 0, bvh.nodes.size(), 1 << 12, [&](std::size_t b, std::size_t e) {
        for (std::size_t i = b; i < e; ++i) bvh.nodes[i] = CompressedWideNode::encode(exact.nodes[i]);
    });
}

namespace detail {
// The origin spread a batch allows its packets (packet.hpp), or -1 when it traces every ray alone: packets
// off, counters asked for, a node type other than WideNode<8>, an empty tree, a forced ISA below AVX2 or a
// CPU without it.
template <class Node>
[[nodiscard]] float batch_packet_spread(const WideMeshBvh<Node>& bvh, const BatchOptions& options,
                                        std::span<const TraversalCounters> counters, Isa isa) {
    if constexpr (std::is_same_v<Node, WideNode<8>>) {
        if (options.packets && counters.empty() && !bvh.empty() && packets_supported() && resolve(isa) != Isa::scalar)
            return packet_origin_spread(bvh.nodes[0]);
    }
    return -1.0f;
}
}  // namespace detail

// Closest hit; isa forces a kernel family (default: the widest the CPU runs).
template <class Node>
[[nodiscard]] Hit<float> intersect(const WideMeshBvh<Node>& bvh, const Ray<float>& ray,
                                   TraversalCounters* counters = nullptr, Isa isa = Isa::best) {
    Hit<float> hit;
    if (!bvh.empty()) wide_kernel<Node, false>(isa)(bvh.nodes.data(), bvh.blocks.data(), ray, hit, counters);
    return hit;
}

// Whether anything lies on the ray within (tmin, tmax).
template <class Node>
[[nodiscard]] bool occluded(const WideMeshBvh<Node>& bvh, const Ray<float>& ray, TraversalCounters* counters = nullptr,
                            Isa isa = Isa::best) {
    Hit<float> unused;
    return !bvh.empty() && wide_kernel<Node, true>(isa)(bvh.nodes.data(), bvh.blocks.data(), ray, unused, counters);
}

namespace detail {
// intersect_batch (AnyHit false: out[i] the closest hit) and occluded_batch (true: out[i] whether anything is
// hit), one loop: rays in sorted order where options.order calls for it; else chunks over the pool, each taking
// eight rays at a time as one packet or one hybrid walk where they make one (WideNode<8>, packet.hpp: the batch's
// probe first, then the chunk's own HybridChoice), the rest alone. `what` names the caller in its error.
template <bool AnyHit, class Node, class Result>
void trace_wide_batch(const WideMeshBvh<Node>& bvh, std::span<const Ray<float>> rays, std::span<Result> out,
                      ThreadPool* pool, const BatchOptions& options, std::span<TraversalCounters> counters, Isa isa,
                      const char* what) {
    if (out.size() != rays.size() || (!counters.empty() && counters.size() != rays.size()))
        throw std::invalid_argument(std::string(what) + ": output spans must match the ray count");
    if (!bvh.empty() && batch_in_ray_order<float>(rays, out, counters, bvh.nodes[0].union_box(), bvh.bytes(), pool, options,
                                                  [&](auto r, auto o_, auto c, const BatchOptions& o) {
                                                      trace_wide_batch<AnyHit>(bvh, r, o_, pool, o, c, isa, what);
                                                  }))
        return;
    const WideKernel<Node> kernel = wide_kernel<Node, AnyHit>(isa);
    const float spread = batch_packet_spread(bvh, options, counters, isa);
    auto single = [&](std::size_t i) {
        TraversalCounters* c = counters.empty() ? nullptr : &counters[i];
        if (c) *c = {};
        Hit<float> hit;
        const bool any = !bvh.empty() && kernel(bvh.nodes.data(), bvh.blocks.data(), rays[i], hit, c);
        if constexpr (AnyHit) out[i] = any;
        else out[i] = hit;
    };
    // Rays [i, i + 8) as one packet or one hybrid walk into o[0..8) (`hybrid`: the chunk's HybridChoice, or the
    // batch's HybridProbe), or false.
    [[maybe_unused]] auto together = [&](std::size_t i, Result* o, auto& hybrid) {
        if constexpr (std::is_same_v<Node, WideNode<8>>) {
            const WideNode<8>* nodes = bvh.nodes.data();
            const TriangleBlock* blocks = bvh.blocks.data();
            if (RayPacket p; make_packet(&rays[i], spread, p)) {
                if constexpr (AnyHit) occluded_packet(nodes, blocks, p, o);
                else intersect_packet(nodes, blocks, p, o);
                return true;
            }
            if constexpr (AnyHit) return hybrid.occluded(nodes, blocks, &rays[i], hybrid_origin_spread * spread, o);
            else return hybrid.intersect(nodes, blocks, &rays[i], hybrid_origin_spread * spread, o);
        }
        return false;
    };
    const bool walk = spread < 0.0f || hybrid_worth_trying<Result>(rays.size(), isa, together);
    parallel_for(pool, 0, rays.size(), options.chunk_for(rays.size(), spread >= 0.0f), [&](std::size_t b, std::size_t e) {
        [[maybe_unused]] HybridChoice hybrid(isa, walk);  // per chunk (packet.hpp)
        for_each_group(b, e, spread >= 0.0f, [&](std::size_t i) {
            if (together(i, &out[i], hybrid)) return true;
            for (std::size_t k = i; k < i + packet_width; ++k) single(k);
            return false;
        }, single);
    }, options.threads);
}
}  // namespace detail

// hits[i] = intersect(rays[i]), spread as traverse/batch.hpp's intersect_batch.
template <class Node>
void intersect_batch(const WideMeshBvh<Node>& bvh, std::span<const Ray<float>> rays, std::span<Hit<float>> hits,
                     ThreadPool* pool, const BatchOptions& options = {}, std::span<TraversalCounters> counters = {},
                     Isa isa = Isa::best) {
    detail::trace_wide_batch<false>(bvh, rays, hits, pool, options, counters, isa, "intersect_batch");
}

// result[i] = occluded(rays[i]), spread as traverse/batch.hpp's occluded_batch.
template <class Node>
void occluded_batch(const WideMeshBvh<Node>& bvh, std::span<const Ray<float>> rays, std::span<bool> result,
                    ThreadPool* pool, const BatchOptions& options = {}, std::span<TraversalCounters> counters = {},
                    Isa isa = Isa::best) {
    detail::trace_wide_batch<true>(bvh, rays, result, pool, options, counters, isa, "occluded_batch");
}

}  // namespace boxwood
