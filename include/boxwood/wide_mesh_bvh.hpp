#pragma once
// A triangle mesh's wide BVH: wide (or compressed wide) nodes over blocks of four triangles, built from a
// MeshBvh<float> by the greedy collapse, with single-ray and batch queries that mirror traverse/batch.hpp.
// Float only: double-precision meshes keep the binary path.
#include <cstddef>
#include <cstdint>
#include <span>
#include <stdexcept>
#include <type_traits>
#include <vector>

#include "boxwood/build/wide_collapse.hpp"
#include "boxwood/mesh_bvh.hpp"
#include "boxwood/node/wide.hpp"
#include "boxwood/parallel/thread_pool.hpp"
#include "boxwood/primitive/triangle_block.hpp"
#include "boxwood/traverse/batch.hpp"
#include "boxwood/traverse/wide.hpp"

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

// Collapses mesh.bvh (see build/wide_collapse.hpp) and packs its leaves into triangle blocks.
template <class Node = WideNode<8>>
[[nodiscard]] WideMeshBvh<Node> build_wide_mesh_bvh(const MeshBvh<float>& mesh, const WideCollapseConfig<Node>& config = {},
                                                    ThreadPool* pool = nullptr) {
    constexpr std::size_t N = Node::width;
    WideBvh<N> tree = WideCollapse<N>::collapse(mesh.bvh, config);
    WideMeshBvh<Node> out;
    if (tree.empty()) return out;
    // Leaves in node order get consecutive blocks; a leaf's triangles come from the mesh by caller index.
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
    std::vector<std::uint32_t> slot_of(mesh.bvh.prim_ids.size());
    for (std::size_t slot = 0; slot < slot_of.size(); ++slot) slot_of[mesh.bvh.prim_ids[slot]] = std::uint32_t(slot);
    out.blocks.resize(blocks);
    parallel_for(pool, 0, leaves.size(), 1 << 12, [&](std::size_t b, std::size_t e) {
        Triangle<float> tris[wide::max_leaf_count];
        for (std::size_t i = b; i < e; ++i) {
            const Leaf& leaf = leaves[i];
            const std::span<const std::uint32_t> ids(tree.prim_ids.data() + leaf.first_id, leaf.count);
            for (std::size_t k = 0; k < ids.size(); ++k) tris[k] = mesh.triangles[slot_of[ids[k]]];
            pack_triangle_blocks(std::span<const Triangle<float>>(tris, leaf.count), ids, out.blocks.data() + leaf.first_block);
        }
    });
    if constexpr (std::is_same_v<Node, CompressedWideNode>) {
        out.nodes.resize(tree.nodes.size());
        parallel_for(pool, 0, tree.nodes.size(), 1 << 12, [&](std::size_t b, std::size_t e) {
            for (std::size_t i = b; i < e; ++i) out.nodes[i] = CompressedWideNode::encode(tree.nodes[i]);
        });
    } else {
        out.nodes = std::move(tree.nodes);
    }
    return out;
}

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

// hits[i] = intersect(rays[i]), spread as traverse/batch.hpp's intersect_batch.
template <class Node>
void intersect_batch(const WideMeshBvh<Node>& bvh, std::span<const Ray<float>> rays, std::span<Hit<float>> hits,
                     ThreadPool* pool, const BatchOptions& options = {}, std::span<TraversalCounters> counters = {},
                     Isa isa = Isa::best) {
    if (hits.size() != rays.size() || (!counters.empty() && counters.size() != rays.size()))
        throw std::invalid_argument("intersect_batch: output spans must match the ray count");
    const WideKernel<Node> kernel = wide_kernel<Node, false>(isa);
    parallel_for(pool, 0, rays.size(), options.chunk, [&](std::size_t b, std::size_t e) {
        for (std::size_t i = b; i < e; ++i) {
            TraversalCounters* c = counters.empty() ? nullptr : &counters[i];
            if (c) *c = {};
            hits[i] = {};
            if (!bvh.empty()) kernel(bvh.nodes.data(), bvh.blocks.data(), rays[i], hits[i], c);
        }
    }, options.threads);
}

// result[i] = occluded(rays[i]), spread as traverse/batch.hpp's occluded_batch.
template <class Node>
void occluded_batch(const WideMeshBvh<Node>& bvh, std::span<const Ray<float>> rays, std::span<bool> result,
                    ThreadPool* pool, const BatchOptions& options = {}, std::span<TraversalCounters> counters = {},
                    Isa isa = Isa::best) {
    if (result.size() != rays.size() || (!counters.empty() && counters.size() != rays.size()))
        throw std::invalid_argument("occluded_batch: output spans must match the ray count");
    const WideKernel<Node> kernel = wide_kernel<Node, true>(isa);
    parallel_for(pool, 0, rays.size(), options.chunk, [&](std::size_t b, std::size_t e) {
        for (std::size_t i = b; i < e; ++i) {
            TraversalCounters* c = counters.empty() ? nullptr : &counters[i];
            if (c) *c = {};
            Hit<float> unused;
            result[i] = !bvh.empty() && kernel(bvh.nodes.data(), bvh.blocks.data(), rays[i], unused, c);
        }
    }, options.threads);
}

}  // namespace boxwood
