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
// binary depth plus the leaf splits (checked against max_tree_depth), and the result is deterministic: the
// subtrees below a fixed wide depth grow in parallel and are laid out one after another in the order of
// their roots, whatever the number of threads (children always follow their parent).
#include <algorithm>
#include <cstddef>
#include <cstdint>
#include <stdexcept>
#include <vector>

#include "boxwood/build/node_storage.hpp"
#include "boxwood/build/config.hpp"
#include "boxwood/bvh.hpp"
#include "boxwood/node/wide.hpp"
#include "boxwood/parallel/thread_pool.hpp"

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

    // Collapses `bvh`. Threads: the pool's, or the caller's alone when pool is null; the result's bytes do not
    // depend on which. With `slots`, slots[k] is the binary slot (index into bvh.prim_ids) that the result's
    // prim_ids[k] came from: what a caller holding per-slot data (a mesh's leaf-order triangles) reads.
    [[nodiscard]] static WideBvh<N> collapse(const BinaryBvh<float>& bvh, const Config& config = {},
                                             ThreadPool* pool = nullptr, std::vector<std::uint32_t>* slots = nullptr) {
        if (config.max_leaf_size < 1 || config.max_leaf_size > wide::max_leaf_count)
            throw std::invalid_argument("max_leaf_size must be in [1, 16]");
        if (bvh.prim_ids.size() > std::size_t{wide::max_leaf_first})
            throw std::invalid_argument("too many primitives for a wide BVH (limit 2^27 - 2)");
        WideBvh<N> out;
        if (slots) slots->clear();
        if (bvh.empty()) return out;
        const Collapser c{bvh.nodes, primitives_below(bvh.nodes), std::uint32_t(config.max_leaf_size)};

        // The top of the wide tree is grown here, down to subtree_depth; the subtrees below it grow as
        // parallel tasks into parts of their own, which are then appended in order, their indices shifted.
        Part top;
        top.nodes.emplace_back();
        const Item root = c.node_item(0);
        if (!c.openable(root)) {
            top.nodes[0].set_box(0, root.box);
            top.nodes[0].child[0] = c.emit_leaf(root, top.slots);
        } else {
            std::vector<Work> deferred;
            c.grow({root, 0, 0}, top, &deferred);
            std::vector<Part> parts(deferred.size());
            parallel_for(pool, 0, deferred.size(), 1, [&](std::size_t b, std::size_t e) {
                for (std::size_t k = b; k < e; ++k) {
                    parts[k].nodes.emplace_back();
                    c.grow({deferred[k].item, 0, deferred[k].depth}, parts[k], nullptr);
                }
            });
            // Part k's node j >= 1 goes to node_base[k] + j - 1 (its node 0 is the deferred node in the top);
            // its slot s to slot_base[k] + s.
            std::vector<std::uint32_t> node_base(parts.size()), slot_base(parts.size());
            std::size_t nodes = top.nodes.size(), prims = top.slots.size();
            for (std::size_t k = 0; k < parts.size(); ++k) {
                node_base[k] = std::uint32_t(nodes);
                slot_base[k] = std::uint32_t(prims);
                nodes += parts[k].nodes.size() - 1;
                prims += parts[k].slots.size();
            }
            resize_huge(top.nodes, nodes);
            resize_huge(top.slots, prims);
            parallel_for(pool, 0, parts.size(), 1, [&](std::size_t b, std::size_t e) {
                for (std::size_t k = b; k < e; ++k) {
                    const Part& part = parts[k];
                    auto shift = [&](WideNode<N> node) {
                        for (std::uint32_t& w : node.child) {
                            if (w == wide::empty_child) continue;
                            w = wide::is_leaf(w) ? wide::leaf_word(wide::leaf_first(w) + slot_base[k], wide::leaf_count(w))
                                                 : node_base[k] + w - 1;
                        }
                        return node;
                    };
                    top.nodes[deferred[k].node] = shift(part.nodes[0]);
                    for (std::size_t j = 1; j < part.nodes.size(); ++j) top.nodes[node_base[k] + j - 1] = shift(part.nodes[j]);
                    std::copy(part.slots.begin(), part.slots.end(), top.slots.begin() + slot_base[k]);
                }
            });
        }
        out.nodes = std::move(top.nodes);
        resize_huge(out.prim_ids, top.slots.size());
        parallel_for(pool, 0, top.slots.size(), 1 << 14, [&](std::size_t b, std::size_t e) {
            for (std::size_t k = b; k < e; ++k) out.prim_ids[k] = bvh.prim_ids[top.slots[k]];
        });
        if (slots) *slots = std::move(top.slots);
        return out;
    }

private:
    // Wide nodes this deep (root 0) are the roots of the parallel subtrees: up to N^2 of them, enough to
    // balance a few threads; fixed, so that the layout does not depend on the number of threads.
    static constexpr std::size_t subtree_depth = 2;

    // Primitives below each binary node: one backward sweep where every inner node's children come after
    // it (the tree contract's layout, which every builder writes), else a post-order walk.
    [[nodiscard]] static std::vector<std::uint32_t> primitives_below(const std::vector<BinaryNode<float>>& nodes) {
        std::vector<std::uint32_t> below(nodes.size(), 0);
        bool forward = true;
        for (std::size_t i = nodes.size(); i-- > 0 && forward;) {
            const BinaryNode<float>& n = nodes[i];
            if (n.is_leaf()) below[i] = n.prim_count;
            else if (n.index > i) below[i] = below[n.index] + below[n.index + 1];
            else forward = false;
        }
        if (forward) return below;
        std::vector<std::pair<std::uint32_t, bool>> st{{0, false}};
        while (!st.empty()) {
            const auto [i, children_done] = st.back();
            st.pop_back();
            const BinaryNode<float>& n = nodes[i];
            if (n.is_leaf()) below[i] = n.prim_count;
            else if (children_done) below[i] = below[n.index] + below[n.index + 1];
            else st.insert(st.end(), {{i, true}, {n.index, false}, {n.index + 1, false}});
        }
        return below;
    }

    // A lane candidate: a binary node, or (count != 0) a range of one binary leaf's slots with its box.
    struct Item {
        std::uint32_t node;
        std::uint32_t first = 0, count = 0;
        Aabb<float> box;
        float area = 0;
    };
    // A wide node to fill (an index into its part's nodes) from a binary item, `depth` levels below the root.
    struct Work {
        Item item;
        std::uint32_t node;
        std::size_t depth;
    };
    // Wide nodes, and for each primitive of its leaves (in leaf order) its binary slot.
    struct Part {
        std::vector<WideNode<N>> nodes;
        std::vector<std::uint32_t> slots;
    };

    struct Collapser {
        const std::vector<BinaryNode<float>>& nodes;
        std::vector<std::uint32_t> below;
        std::uint32_t max_leaf;

        [[nodiscard]] Item node_item(std::uint32_t i) const {
            Item it{i, 0, 0, nodes[i].bounds(), 0};
            if (nodes[i].is_leaf() && nodes[i].prim_count > max_leaf) {
                it.first = nodes[i].index;
                it.count = nodes[i].prim_count;
            }
            it.area = it.box.half_area();
            return it;
        }
        [[nodiscard]] bool openable(const Item& it) const { return it.count != 0 ? it.count > max_leaf : below[it.node] > max_leaf; }
        void open(const Item& it, Item& a, Item& b) const {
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
        }
        // Appends the item's primitives' slots and returns its leaf word.
        std::uint32_t emit_leaf(const Item& it, std::vector<std::uint32_t>& slots) const {
            const auto first = std::uint32_t(slots.size());
            auto append = [&](std::uint32_t from, std::uint32_t count) {
                for (std::uint32_t k = 0; k < count; ++k) slots.push_back(from + k);
            };
            if (it.count != 0) {
                append(it.first, it.count);
            } else {
                std::uint32_t walk[wide::max_leaf_count];  // the subtree has at most max_leaf leaves
                std::size_t size = 0;
                walk[size++] = it.node;
                while (size != 0) {
                    const BinaryNode<float>& n = nodes[walk[--size]];
                    if (n.is_leaf()) {
                        append(n.index, n.prim_count);
                    } else {
                        walk[size++] = n.index + 1;
                        walk[size++] = n.index;
                    }
                }
            }
            return wide::leaf_word(first, std::uint32_t(slots.size()) - first);
        }

        // Fills part.nodes[start.node] and the subtree below it, depth first. With `deferred`, a node at
        // subtree_depth is allocated but left for a task, and listed there instead.
        void grow(const Work& start, Part& part, std::vector<Work>* deferred) const {
            std::vector<Work> stack{start};
            part.slots.reserve(part.slots.size() + (start.item.count != 0 ? start.item.count : below[start.item.node]));
            Item lanes[N];
            while (!stack.empty()) {
                const Work w = stack.back();
                stack.pop_back();
                if (w.depth > max_tree_depth) throw std::invalid_argument("the wide tree would exceed max_tree_depth");
                if (deferred && w.depth == subtree_depth) {
                    deferred->push_back(w);
                    continue;
                }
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
                    part.nodes[w.node].set_box(l, lanes[l].box);
                    if (openable(lanes[l])) {
                        const auto index = std::uint32_t(part.nodes.size());
                        part.nodes.emplace_back();
                        part.nodes[w.node].child[l] = index;
                        stack.push_back({lanes[l], index, w.depth + 1});
                    } else {
                        part.nodes[w.node].child[l] = emit_leaf(lanes[l], part.slots);
                    }
                }
                std::reverse(stack.begin() + std::ptrdiff_t(before), stack.end());
            }
        }
    };
};

}  // namespace boxwood
