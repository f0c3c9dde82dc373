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
#include <array>
#include <cmath>
#include <cstddef>
#include <cstdint>
#include <limits>
#include <stdexcept>
#include <vector>

#include "boxwood/build/node_storage.hpp"
#include "boxwood/build/relayout.hpp"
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
        // The cut of the binary tree into wide nodes: false, the greedy one above; true, the one of least
        // cost under a wide SAH (below, `Optimal`), where the binary tree allows it (its leaves hold at most
        // max_leaf_size primitives and its children follow their parents; otherwise the greedy one).
        bool optimal = false;
        // The optimal cut's costs per unit of surface area: entering a wide node (testing its child boxes)
        // and testing a leaf.
        float node_cost = 1.0f, leaf_cost = 1.0f;
    };

    // Collapses `bvh`. Threads: the pool's, or the caller's alone when pool is null; the result's bytes do not
    // depend on which. With `slots`, slots[k] is the binary slot (index into bvh.prim_ids) that the result's
    // prim_ids[k] came from: what a caller holding per-slot data (a mesh's leaf-order triangles) reads.
    [[nodiscard]] static WideBvh<N> collapse(const BinaryBvh<float>& bvh, const Config& config = {},
                                             ThreadPool* pool = nullptr, std::vector<std::uint32_t>* slots = nullptr) {
        if (config.max_leaf_size < 1 || config.max_leaf_size > wide::max_leaf_count)
            throw std::invalid_argument("max_leaf_size must be in [1, 16]");
        if (!(config.node_cost >= 0.0f && config.leaf_cost >= 0.0f && std::isfinite(config.node_cost) &&
              std::isfinite(config.leaf_cost)))
            throw std::invalid_argument("node_cost and leaf_cost must be finite and non-negative");
        if (bvh.prim_ids.size() > std::size_t{wide::max_leaf_first})
            throw std::invalid_argument("too many primitives for a wide BVH (limit 2^27 - 2)");
        WideBvh<N> out;
        if (slots) slots->clear();
        if (bvh.empty()) return out;
        Collapser c{bvh.nodes, primitives_below(bvh.nodes), std::uint32_t(config.max_leaf_size), {}};
        if (config.optimal) c.plan = Optimal::plan(bvh.nodes, c.below, c.max_leaf, config.node_cost, config.leaf_cost, pool);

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

    // The cut of least cost, by dynamic programming over the binary tree, after Ylitie, Karras and Laine,
    // "Efficient Incoherent Ray Traversal on GPUs Through Compressed Wide BVHs" (HPG 2017, section 4.1), with
    // leaves limited to whole subtrees of at most max_leaf primitives. With A(n) the half area of binary node
    // n's box, cn and cl the costs of entering a wide node and of testing a leaf:
    //   L(n)    = min(cl A(n) if n has at most max_leaf primitives, W(n))       n as one child lane
    //   W(n)    = cn A(n) + min_j D(left, j) + D(right, N - j)                  n as a wide node
    //   D(n, k) = min(L(n), min_j D(left, j) + D(right, k - j))                 n's subtree in at most k lanes
    // (a binary leaf: D(n, k) = L(n) = cl A(n)). The wide tree's cost is W(root); the greedy cut is one of the
    // cuts it minimises over. The pass keeps only D, branch-free; the choices that rebuild the cut (how many
    // lanes go left, whether a lane is a leaf) are found again from the children's D for the nodes the cut
    // reaches, a small part of them.
    struct Optimal {
        std::vector<std::array<float, N>> d;  // d[n][k - 1] = D(n, k)
        float cn = 1, cl = 1;
        std::uint32_t max_leaf = 0;

        [[nodiscard]] bool empty() const { return d.empty(); }

        // An empty plan where the tree does not allow one (a leaf above max_leaf, a child before its parent).
        // Children before parents, subtrees in parallel (relayout.hpp's bottom_up, as the leaf collapse).
        [[nodiscard]] static Optimal plan(const std::vector<BinaryNode<float>>& nodes, const std::vector<std::uint32_t>& below,
                                          std::uint32_t max_leaf, float cn, float cl, ThreadPool* pool = nullptr) {
            const std::size_t m = nodes.size();
            for (std::size_t i = 0; i < m; ++i) {
                const BinaryNode<float>& n = nodes[i];
                if (n.is_leaf() ? n.prim_count > max_leaf : n.index <= i) return {};
            }
            Optimal o;
            o.cn = cn, o.cl = cl, o.max_leaf = max_leaf;
            resize_huge(o.d, m);
            detail::bottom_up(
                0,
                [&](std::uint32_t i, std::uint32_t c[2]) {
                    if (nodes[i].is_leaf()) return false;
                    c[0] = nodes[i].index, c[1] = nodes[i].index + 1;
                    return true;
                },
                [&](std::uint32_t i) { o.solve(nodes[i], i, below[i]); }, pool);
            return o;
        }

        // D(i, 1..N) from i's children's.
        void solve(const BinaryNode<float>& n, std::uint32_t i, std::uint32_t prims) {
            if (n.is_leaf()) {
                d[i].fill(cl * n.bounds().half_area());
                return;
            }
            const std::array<float, N> split = splits(n);
            const float lane = std::min(as_leaf(n, prims), as_wide(n, split));
            d[i][0] = lane;
            for (std::size_t k = 1; k < N; ++k) d[i][k] = std::min(lane, split[k]);
        }

        // split[k - 1] = min_j D(left, j) + D(right, k - j) for inner node n, k = 2..N (split[0] unused).
        [[nodiscard]] std::array<float, N> splits(const BinaryNode<float>& n) const {
            const std::array<float, N>&dl = d[n.index], &dr = d[n.index + 1];
            std::array<float, N> out;
            out.fill(std::numeric_limits<float>::infinity());
            for (std::size_t k = 2; k <= N; ++k)
                for (std::size_t j = 1; j < k; ++j) out[k - 1] = std::min(out[k - 1], dl[j - 1] + dr[k - j - 1]);
            return out;
        }
        [[nodiscard]] float as_leaf(const BinaryNode<float>& n, std::uint32_t prims) const {
            return prims <= max_leaf ? cl * n.bounds().half_area() : std::numeric_limits<float>::infinity();
        }
        [[nodiscard]] float as_wide(const BinaryNode<float>& n, const std::array<float, N>& split) const {
            return cn * n.bounds().half_area() + split[N - 1];
        }
        // How many of k lanes (k >= 2) go to inner node n's left child: the j of least cost, the first of equals
        // (1 where every cost is NaN).
        [[nodiscard]] std::uint32_t lanes_left(const BinaryNode<float>& n, std::size_t k) const {
            const std::array<float, N>&dl = d[n.index], &dr = d[n.index + 1];
            std::uint32_t best = 1;
            float cost = dl[0] + dr[k - 2];
            for (std::size_t j = 2; j < k; ++j)
                if (const float c = dl[j - 1] + dr[k - j - 1]; c < cost) cost = c, best = std::uint32_t(j);
            return best;
        }
    };

    struct Collapser {
        const std::vector<BinaryNode<float>>& nodes;
        std::vector<std::uint32_t> below;
        std::uint32_t max_leaf;
        Optimal plan;  // empty: the greedy cut

        // Appends the lanes of binary node i's subtree cut into at most k lanes, left to right: i itself where
        // that costs no more than any split (a lane is then never a split of equal cost), else its children's.
        void planned_lanes(std::uint32_t i, std::uint32_t k, Item* lanes, std::size_t& size) const {
            const BinaryNode<float>& n = nodes[i];
            if (k == 1 || n.is_leaf() || plan.d[i][k - 1] >= plan.d[i][0]) {
                lanes[size++] = node_item(i);
                return;
            }
            const std::uint32_t j = plan.lanes_left(n, k);
            planned_lanes(n.index, j, lanes, size);
            planned_lanes(n.index + 1, k - j, lanes, size);
        }
        // Whether a lane is a wide node (else a leaf): the greedy cut's rule, or the plan's cheaper choice. A
        // subtree too large for one leaf is always a wide node, whatever the costs say (areas that overflow to
        // infinity make them all equal, or NaN).
        [[nodiscard]] bool inner_lane(const Item& it) const {
            if (openable(it) || plan.empty()) return openable(it);
            const BinaryNode<float>& n = nodes[it.node];
            return !n.is_leaf() && plan.as_wide(n, plan.splits(n)) < plan.as_leaf(n, below[it.node]);
        }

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
                if (!plan.empty()) {
                    size = 0;
                    const std::uint32_t j = plan.lanes_left(nodes[w.item.node], N);
                    planned_lanes(nodes[w.item.node].index, j, lanes, size);
                    planned_lanes(nodes[w.item.node].index + 1, std::uint32_t(N) - j, lanes, size);
                } else {
                    open(w.item, lanes[0], lanes[1]);
                }
                while (plan.empty() && size < N) {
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
                    if (inner_lane(lanes[l])) {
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
