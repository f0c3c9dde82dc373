#pragma once
// SAH leaf collapse: replaces subtrees by single leaves where the SAH says testing their primitives is no
// dearer than traversing them.
//
// Builders that stop at one primitive per leaf (LBVH, PLOC) leave the leaf-size decision to this pass, as
// in Karras & Aila, "Fast Parallel Construction of High-Quality Bounding Volume Hierarchies" (HPG 2013,
// section 4: "we collapse subtrees into leaves ... using the SAH") and Meister & Bittner, "Parallel
// Locally-Ordered Clustering for Bounding Volume Hierarchy Construction" (TVCG 2018). Bottom-up, each node
// n keeps the cheaper of its subtree's cost and
//   C_leaf(n) = intersection_cost * N(n) * A(n)       (N(n) <= max_leaf_size),
// where the subtree's cost is traversal_cost * A(n) plus its children's (already collapsed) costs. This
// is the optimal cut of the given tree under the SAH, so the result never costs more than the input.
// (LbvhBuilder and PlocBuilder::build_collapsed make the same decisions, through collapse_choice, while
// they build; this pass takes any tree.)
#include <cmath>
#include <cstddef>
#include <cstdint>
#include <stdexcept>
#include <vector>

#include "boxwood/build/config.hpp"
#include "boxwood/build/relayout.hpp"
#include "boxwood/bvh.hpp"
#include "boxwood/parallel/thread_pool.hpp"

namespace boxwood {

struct CollapseConfig {
    std::size_t max_leaf_size = 8;  // primitives a collapsed leaf may hold, >= 1; input leaves above it are kept
    SahCost sah{};                  // costs the collapse compares (non-negative, finite)
};

// Returns `bvh` with every subtree collapsed into one leaf where the SAH prefers it, in the tree contract's
// layout (depth first, siblings adjacent). Any valid tree is accepted; a collapsed subtree's primitives are
// gathered from its leaves (they need not be contiguous in the input). Boxes are kept: a collapsed leaf
// has its subtree root's box. Threads: the pool's, or the caller's alone when pool is null; the result's
// bytes do not depend on which.
namespace detail {
// The collapse's decision at one node, given its box's half area, its primitives and its children's costs
// (after collapsing below): whether it becomes a leaf, and its cost. Unnormalised and in double, so that the
// comparison is not decided by float rounding; the builders that collapse as they build call this too, which
// is what makes their bytes this pass's.
struct CollapseChoice {
    double cost;
    bool leaf;
};
[[nodiscard]] inline CollapseChoice collapse_choice(double ct, double ci, std::size_t max_leaf, double area,
                                                    std::size_t prims, double left_cost, double right_cost) {
    const double split = ct * area + left_cost + right_cost;
    const double leaf = ci * area * double(prims);
    if (prims <= max_leaf && leaf <= split) return {leaf, true};
    return {split, false};
}

inline void check_collapse_config(const CollapseConfig& config) {
    if (config.max_leaf_size < 1 || config.max_leaf_size > std::size_t{0xFFFFFFFFu})
        throw std::invalid_argument("max_leaf_size must be in [1, 2^32)");
    const float ct = config.sah.traversal_cost, ci = config.sah.intersection_cost;
    if (!(ct >= 0.0f && ci >= 0.0f && std::isfinite(ct) && std::isfinite(ci)))
        throw std::invalid_argument("SAH costs must be finite and non-negative");
}
}  // namespace detail

template <class T>
[[nodiscard]] BinaryBvh<T> collapse_leaves(const BinaryBvh<T>& bvh, const CollapseConfig& config,
                                           ThreadPool* pool = nullptr) {
    detail::check_collapse_config(config);
    const float ct = config.sah.traversal_cost, ci = config.sah.intersection_cost;
    if (bvh.empty()) return {};

    const std::vector<BinaryNode<T>>& nodes = bvh.nodes;
    const std::size_t m = nodes.size();
    // Per input node: primitives below it, its cost after collapsing below (unnormalised, double so that
    // the comparison is not decided by float rounding), its output node count, and whether it collapses.
    std::vector<std::uint32_t> prims(m), out_nodes(m);
    std::vector<double> cost(m);
    std::vector<std::uint8_t> collapsed(m, 0);
    auto input_children = [&](std::uint32_t i, std::uint32_t c[2]) {
        if (nodes[i].is_leaf()) return false;
        c[0] = nodes[i].index;
        c[1] = nodes[i].index + 1;
        return true;
    };
    detail::bottom_up(0, input_children, [&](std::uint32_t i) {
        const BinaryNode<T>& n = nodes[i];
        const double area = double(n.bounds().half_area());
        if (n.is_leaf()) {
            prims[i] = n.prim_count;
            cost[i] = double(ci) * area * double(n.prim_count);
            out_nodes[i] = 1;
            return;
        }
        const std::uint32_t l = n.index, r = n.index + 1;
        prims[i] = prims[l] + prims[r];
        const detail::CollapseChoice choice =
            detail::collapse_choice(ct, ci, config.max_leaf_size, area, prims[i], cost[l], cost[r]);
        collapsed[i] = choice.leaf;
        cost[i] = choice.cost;
        out_nodes[i] = choice.leaf ? 1 : 1 + out_nodes[l] + out_nodes[r];
    }, pool);

    struct Tree {
        const std::vector<BinaryNode<T>>& nodes;
        const std::vector<std::uint32_t>& prims;
        const std::vector<std::uint32_t>& out_nodes;
        const std::vector<std::uint8_t>& collapsed;
        const std::vector<std::uint32_t>& prim_ids;

        bool children(std::uint32_t i, std::uint32_t c[2]) const {
            if (nodes[i].is_leaf() || collapsed[i]) return false;
            c[0] = nodes[i].index;
            c[1] = nodes[i].index + 1;
            return true;
        }
        Aabb<T> box(std::uint32_t i) const { return nodes[i].bounds(); }
        std::uint32_t node_count(std::uint32_t i) const { return out_nodes[i]; }
        std::uint32_t prim_count(std::uint32_t i) const { return prims[i]; }
        // The subtree's leaves left to right. A subtree of L leaves is at most L - 1 levels high, so this
        // walk's stack never holds more than prim_count(i) entries.
        void gather(std::uint32_t i, std::uint32_t* out) const {
            if (nodes[i].is_leaf()) {
                for (std::uint32_t k = 0; k < nodes[i].prim_count; ++k) out[k] = prim_ids[nodes[i].index + k];
                return;
            }
            std::uint32_t small[64];
            std::vector<std::uint32_t> large(prims[i] > 64 ? prims[i] : 0);
            std::uint32_t* stack = prims[i] > 64 ? large.data() : small;
            std::size_t size = 0;
            stack[size++] = i;
            while (size != 0) {
                const BinaryNode<T>& n = nodes[stack[--size]];
                if (n.is_leaf()) {
                    for (std::uint32_t k = 0; k < n.prim_count; ++k) *out++ = prim_ids[n.index + k];
                    continue;
                }
                stack[size++] = n.index + 1;
                stack[size++] = n.index;
            }
        }
    };
    return detail::write_depth_first<T>(Tree{nodes, prims, out_nodes, collapsed, bvh.prim_ids}, 0, pool);
}

}  // namespace boxwood
