#pragma once
// Collapse of a binary BVH into an N-wide one.
//
// Greedy collapse by surface area, as in Wald, Benthin and Boulos, "Getting Rid of Packets" (RT 2008) and
// Embree's BVH-N builders: a wide node starts from a binary node's two children and repeatedly opens the
// child with the largest surface area (the one a random ray most likely enters, by the SAH's argument)
// until it has N children or only leaves are left.
//
// Leaves are matched to the triangle blocks of primitive/triangle_block.hpp: a whole binary subtree with at
// most max_leaf_size primitives becomes one wide leaf (a block tests four triangles for about the price of
// one, so the binary tree's small leaves, chosen by a scalar cost model, would leave blocks mostly empty),
// and a binary leaf with more is opened like an inner node into halves of its range (each keeping the
// leaf's box). Every primitive ends in exactly one wide leaf (prim_ids lists them in wide leaf order),
// boxes are the binary ones (so each child box lies inside its parent's), the wide depth never exceeds the
// binary depth plus the leaf splits (checked against max_tree_depth), and the result is deterministic (one
// thread: the collapse is a small fraction of the binary build).
#include <algorithm>
#include <cstddef>
#include <cstdint>
#include <stdexcept>
#include <vector>

#include "boxwood/build/config.hpp"
#include "boxwood/bvh.hpp"
#include "boxwood/node/wide.hpp"

namespace boxwood {

template <std::size_t N>
class WideCollapse {
    static_assert(N >= 2 && N <= 8, "wide nodes have 2 to 8 children");

public:
    struct Config {
        // Primitives one wide leaf may hold, 1..16 (default 4: one block of four triangles). Binary subtrees
        // with at most this many primitives become one leaf; binary leaves with more are split.
        std::size_t max_leaf_size = 4;
    };

    [[nodiscard]] static WideBvh<N> collapse(const BinaryBvh<float>& bvh, const Config& config = {}) {
        if (config.max_leaf_size < 1 || config.max_leaf_size > wide::max_leaf_count)
            throw std::invalid_argument("max_leaf_size must be in [1, 16]");
        if (bvh.prim_ids.size() > std::size_t{wide::max_leaf_first})
            throw std::invalid_argument("too many primitives for a wide BVH (limit 2^27 - 2)");
        WideBvh<N> out;
        if (bvh.empty()) return out;
        const auto& nodes = bvh.nodes;
        const std::uint32_t max_leaf = std::uint32_t(config.max_leaf_size);
        out.prim_ids.reserve(bvh.prim_ids.size());

        // Primitives below each binary node (post-order over an explicit stack).
        std::vector<std::uint32_t> below(nodes.size(), 0);
        {
            std::vector<std::pair<std::uint32_t, bool>> st{{0, false}};
            while (!st.empty()) {
                const auto [i, children_done] = st.back();
                st.pop_back();
                const BinaryNode<float>& n = nodes[i];
                if (n.is_leaf()) below[i] = n.prim_count;
                else if (children_done) below[i] = below[n.index] + below[n.index + 1];
                else st.insert(st.end(), {{i, true}, {n.index, false}, {n.index + 1, false}});
            }
        }

        // A lane candidate: a binary node, or (count != 0) a range of one binary leaf's slots with its box.
        struct Item {
            std::uint32_t node;
            std::uint32_t first = 0, count = 0;
            Aabb<float> box;
            float area = 0;
        };
        auto node_item = [&](std::uint32_t i) {
            Item it{i, 0, 0, nodes[i].bounds(), 0};
            if (nodes[i].is_leaf() && nodes[i].prim_count > max_leaf) {
                it.first = nodes[i].index;
                it.count = nodes[i].prim_count;
            }
            it.area = it.box.half_area();
            return it;
        };
        auto openable = [&](const Item& it) { return it.count != 0 ? it.count > max_leaf : below[it.node] > max_leaf; };
        auto open = [&](const Item& it, Item& a, Item& b) {
            if (it.count == 0) {
                a = node_item(nodes[it.node].index);
                b = node_item(nodes[it.node].index + 1);
            } else {
                const std::uint32_t half = it.count / 2;
                a = it;
                b = it;
                a.count = half;
                b.first = it.first + half;
                b.count = it.count - half;
            }
        };
        // Appends the item's primitives to prim_ids and returns its leaf word.
        std::vector<std::uint32_t> walk;
        auto emit_leaf = [&](const Item& it) {
            const auto first = std::uint32_t(out.prim_ids.size());
            if (it.count != 0) {
                out.prim_ids.insert(out.prim_ids.end(), bvh.prim_ids.begin() + it.first,
                                    bvh.prim_ids.begin() + it.first + it.count);
            } else {
                walk.assign(1, it.node);  // at most max_leaf_size entries deep: the subtree has that many leaves
                while (!walk.empty()) {
                    const BinaryNode<float>& n = nodes[walk.back()];
                    walk.pop_back();
                    if (n.is_leaf()) {
                        out.prim_ids.insert(out.prim_ids.end(), bvh.prim_ids.begin() + n.index,
                                            bvh.prim_ids.begin() + n.index + n.prim_count);
                    } else {
                        walk.push_back(n.index + 1);
                        walk.push_back(n.index);
                    }
                }
            }
            return wide::leaf_word(first, std::uint32_t(out.prim_ids.size()) - first);
        };

        struct Work {
            Item item;
            std::uint32_t node;
            std::size_t depth;
        };
        std::vector<Work> stack;
        out.nodes.emplace_back();
        const Item root = node_item(0);
        if (!openable(root)) {
            out.nodes[0].set_box(0, root.box);
            out.nodes[0].child[0] = emit_leaf(root);
            return out;
        }
        stack.push_back({root, 0, 0});
        Item lanes[N];
        while (!stack.empty()) {
            const Work w = stack.back();
            stack.pop_back();
            if (w.depth > max_tree_depth) throw std::invalid_argument("the wide tree would exceed max_tree_depth");
            std::size_t size = 2;
            open(w.item, lanes[0], lanes[1]);
            while (size < N) {
                std::size_t best = N;
                for (std::size_t l = 0; l < size; ++l)
                    if (openable(lanes[l]) && (best == N || lanes[l].area > lanes[best].area)) best = l;
                if (best == N) break;
                // Keep the children in place (left where the parent was, right next to it).
                Item a, b;
                open(lanes[best], a, b);
                for (std::size_t l = size; l > best + 1; --l) lanes[l] = lanes[l - 1];
                lanes[best] = a;
                lanes[best + 1] = b;
                ++size;
            }
            // Leaves now, inner children pushed in reverse so that they are written depth first.
            const std::size_t before = stack.size();
            for (std::size_t l = 0; l < size; ++l) {
                out.nodes[w.node].set_box(l, lanes[l].box);
                if (openable(lanes[l])) {
                    const auto index = std::uint32_t(out.nodes.size());
                    out.nodes.emplace_back();
                    out.nodes[w.node].child[l] = index;
                    stack.push_back({lanes[l], index, w.depth + 1});
                } else {
                    out.nodes[w.node].child[l] = emit_leaf(lanes[l]);
                }
            }
            std::reverse(stack.begin() + std::ptrdiff_t(before), stack.end());
        }
        return out;
    }
};

}  // namespace boxwood
