#pragma once
// Treelet restructuring optimisation of a binary BVH.
//
// Reference: T. Karras, T. Aila, "Fast Parallel Construction of High-Quality Bounding Volume
// Hierarchies", HPG 2013, sections 3-4. A treelet is a node and a few of its descendants: starting from
// the node's two children, the treelet leaf with the largest surface area is replaced by its children
// until there are `treelet_leaves` of them (section 3: large nodes are where the SAH is decided). The
// treelet's inner nodes are then rearranged into the topology over those leaves that minimises the SAH,
// found by dynamic programming over the subsets of the leaves (section 4.1: the best tree over a subset S
// costs Ct A(S) plus the best split of S into two, and subsets are solved smallest first). Nodes are
// processed bottom-up, so every treelet sees subtrees that are already optimised; independent subtrees run
// in parallel. After the rounds, the SAH leaf collapse (collapse.hpp; Karras section 4.4 folds it into the
// same pass) decides the leaves.
//
// The treelet's leaves are whole subtrees, whose costs do not depend on the arrangement above them, so the
// dynamic programme minimises only the summed area of the treelet's inner nodes: the SAH for every
// positive traversal cost. A treelet is rewritten only when that area drops, so no round raises the SAH,
// and only when its root's new height plus the root's depth at the start of the round stays within
// max_tree_depth: a node's children were checked against their own depths first, so by induction no leaf
// ends up deeper than the limit (Karras bounds nothing; traversal stacks here are sized by the limit).
#include <algorithm>
#include <atomic>
#include <bit>
#include <cmath>
#include <cstddef>
#include <cstdint>
#include <limits>
#include <stdexcept>
#include <vector>

#include "boxwood/build/collapse.hpp"
#include "boxwood/build/config.hpp"
#include "boxwood/build/relayout.hpp"
#include "boxwood/bvh.hpp"
#include "boxwood/parallel/thread_pool.hpp"

namespace boxwood {

template <class T>
class TreeletOptimizer {
public:
    static constexpr std::size_t max_treelet_leaves = 8;
    struct Config {
        // Leaves per treelet, 3..8 (Karras: 7). The dynamic programme's work grows as 3^treelet_leaves.
        std::size_t treelet_leaves = 7;
        // Rounds over the whole tree, >= 1 (Karras: 3 rounds reach most of the gain).
        std::size_t iterations = 3;
        // Only nodes with at least this many primitives below them root a treelet in the first round, >= 1;
        // the threshold doubles every round (Karras's gamma schedule: later rounds refine the top).
        std::size_t min_subtree_prims = 7;
        CollapseConfig collapse{};  // the SAH leaf collapse after the rounds (its costs are the SAH's)
    };
    struct Stats {
        std::size_t iterations = 0, restructured = 0;  // rounds run, treelets rewritten
    };

    // Returns an optimised copy of `bvh` (any valid tree, e.g. LBVH's with one primitive per leaf) over the
    // same primitives, in the tree contract's layout, with leaves chosen by the SAH leaf collapse. Inner
    // boxes are refitted tight, so the SAH cost never rises. Threads: the pool's, or the caller's alone
    // when pool is null; the result's bytes do not depend on which.
    [[nodiscard]] static BinaryBvh<T> optimize(const BinaryBvh<T>& bvh, const Config& config, ThreadPool* pool = nullptr,
                                               Stats* stats = nullptr) {
        if (config.treelet_leaves < 3 || config.treelet_leaves > max_treelet_leaves)
            throw std::invalid_argument("treelet_leaves must be in [3, 8]");
        if (config.iterations < 1) throw std::invalid_argument("iterations must be >= 1");
        if (config.min_subtree_prims < 1) throw std::invalid_argument("min_subtree_prims must be >= 1");
        if (stats) *stats = {};
        if (bvh.empty()) return collapse_leaves(bvh, config.collapse, pool);  // validates collapse too
        TreeletOptimizer opt(bvh, config, pool);
        opt.run();
        if (stats) *stats = opt.stats_;
        return collapse_leaves(opt.write(), config.collapse, pool);
    }

private:
    static constexpr std::uint32_t none = invalid_id;
    struct Node {
        Aabb<T> box;
        std::uint32_t child[2] = {none, none};
        std::uint32_t first = 0, count = 0;  // a leaf's range of the input's prim_ids; count 0: inner
        std::uint32_t prims = 0, height = 0; // primitives and levels below
        [[nodiscard]] bool is_leaf() const { return count != 0; }
    };

    TreeletOptimizer(const BinaryBvh<T>& in, const Config& config, ThreadPool* pool)
        : in_(in), config_(config), pool_(pool), nodes_(in.nodes.size()) {
        for (std::size_t i = 0; i < in.nodes.size(); ++i) {
            const BinaryNode<T>& n = in.nodes[i];
            Node& w = nodes_[i];
            w.box = n.bounds();
            if (n.is_leaf()) {
                w.first = n.index;
                w.count = w.prims = n.prim_count;
            } else {
                w.child[0] = n.index;
                w.child[1] = n.index + 1;
            }
        }
        visit_all([this](std::uint32_t i) { refit(i); });
    }

    bool children(std::uint32_t i, std::uint32_t c[2]) const {
        if (nodes_[i].is_leaf()) return false;
        c[0] = nodes_[i].child[0];
        c[1] = nodes_[i].child[1];
        return true;
    }
    template <class Visit>
    void visit_all(Visit&& visit) {
        detail::bottom_up(0, [this](std::uint32_t i, std::uint32_t c[2]) { return children(i, c); }, visit, pool_);
    }
    void refit(std::uint32_t i) {
        Node& n = nodes_[i];
        if (n.is_leaf()) return;
        const Node &a = nodes_[n.child[0]], &b = nodes_[n.child[1]];
        n.box = merge(a.box, b.box);
        n.prims = a.prims + b.prims;
        n.height = 1 + std::max(a.height, b.height);
    }

    void run() {
        std::size_t gamma = config_.min_subtree_prims;
        depth_.assign(nodes_.size(), 0);
        for (std::size_t round = 0; round < config_.iterations; ++round) {
            std::vector<std::uint32_t> stack{0};
            while (!stack.empty()) {
                const std::uint32_t i = stack.back();
                stack.pop_back();
                if (nodes_[i].is_leaf()) continue;
                for (std::uint32_t c : nodes_[i].child) {
                    depth_[c] = depth_[i] + 1;
                    stack.push_back(c);
                }
            }
            std::atomic<std::size_t> rewritten{0};
            visit_all([&](std::uint32_t i) {
                refit(i);  // heights below may have changed
                if (!nodes_[i].is_leaf() && nodes_[i].prims >= gamma && restructure(i))
                    rewritten.fetch_add(1, std::memory_order_relaxed);
            });
            ++stats_.iterations;
            stats_.restructured += rewritten.load();
            if (rewritten.load() == 0) break;
            gamma = gamma > std::numeric_limits<std::size_t>::max() / 2 ? gamma : 2 * gamma;
        }
    }

    // Forms the treelet of `root` and rewrites it optimally; true when it changed.
    bool restructure(std::uint32_t root) {
        const std::size_t max_leaves = config_.treelet_leaves;
        std::uint32_t leaves[max_treelet_leaves], inner[max_treelet_leaves];
        std::size_t nl = 2, ni = 1;
        leaves[0] = nodes_[root].child[0];
        leaves[1] = nodes_[root].child[1];
        inner[0] = root;
        while (nl < max_leaves) {
            std::size_t pick = max_leaves;
            T area = -1;
            for (std::size_t k = 0; k < nl; ++k) {
                const Node& n = nodes_[leaves[k]];
                if (!n.is_leaf() && n.box.half_area() > area) {
                    area = n.box.half_area();
                    pick = k;
                }
            }
            if (pick == max_leaves) break;
            const Node& n = nodes_[leaves[pick]];
            inner[ni++] = leaves[pick];
            leaves[pick] = n.child[0];
            leaves[nl++] = n.child[1];
        }
        if (nl < 3) return false;

        // Dynamic programme over the subsets of the leaves (bit k: leaves[k]).
        const std::uint32_t full = (1u << nl) - 1;
        Aabb<T> box[1u << max_treelet_leaves];
        double cost[1u << max_treelet_leaves];
        std::uint32_t part[1u << max_treelet_leaves];
        std::uint32_t height[1u << max_treelet_leaves];
        box[0] = {};
        for (std::uint32_t s = 1; s <= full; ++s) {
            const int low = std::countr_zero(s);
            box[s] = merge(box[s & (s - 1)], nodes_[leaves[low]].box);
            if (std::has_single_bit(s)) {
                cost[s] = 0;
                height[s] = nodes_[leaves[low]].height;
                continue;
            }
            // Splits of s into p and s ^ p, p holding s's lowest leaf so that each is tried once.
            const std::uint32_t lowbit = s & (~s + 1), rest = s ^ lowbit;
            double best = std::numeric_limits<double>::infinity();
            std::uint32_t best_p = 0;
            for (std::uint32_t q = (rest - 1) & rest;; q = (q - 1) & rest) {  // q: proper subsets of rest
                const std::uint32_t p = q | lowbit;
                const double c = cost[p] + cost[s ^ p];
                if (c < best) {
                    best = c;
                    best_p = p;
                }
                if (q == 0) break;
            }
            cost[s] = double(box[s].half_area()) + best;
            part[s] = best_p;
            height[s] = 1 + std::max(height[best_p], height[s ^ best_p]);
        }
        double old_cost = 0;
        for (std::size_t k = 0; k < ni; ++k) old_cost += double(nodes_[inner[k]].box.half_area());
        // Rounding noise is not progress, and a taller subtree could break the depth limit.
        const std::size_t height_limit = std::max<std::size_t>(
            nodes_[root].height, max_tree_depth > depth_[root] ? max_tree_depth - depth_[root] : 0);
        if (!(cost[full] < old_cost * (1 - 1e-9)) || height[full] > height_limit) return false;

        // Rebuild: the treelet's inner nodes take the optimal topology's places, root first.
        struct Pending {
            std::uint32_t node, set;
        };
        Pending stack[max_treelet_leaves];
        Pending order[max_treelet_leaves];
        std::size_t size = 0, done = 0, next_inner = 1;
        stack[size++] = {root, full};
        while (size != 0) {
            const Pending pe = stack[--size];
            order[done++] = pe;
            const std::uint32_t sides[2] = {part[pe.set], pe.set ^ part[pe.set]};
            for (int c = 0; c < 2; ++c) {
                const std::uint32_t s = sides[c];
                std::uint32_t id;
                if (std::has_single_bit(s)) {
                    id = leaves[std::countr_zero(s)];
                } else {
                    id = inner[next_inner++];
                    stack[size++] = {id, s};
                }
                nodes_[pe.node].child[c] = id;
            }
        }
        for (std::size_t k = done; k-- > 0;) refit(order[k].node);
        return true;
    }

    BinaryBvh<T> write() {
        const std::size_t m = nodes_.size();
        std::vector<std::uint32_t> count(m);
        visit_all([&](std::uint32_t i) {
            const Node& n = nodes_[i];
            count[i] = n.is_leaf() ? 1 : 1 + count[n.child[0]] + count[n.child[1]];
        });
        struct Tree {
            const TreeletOptimizer& self;
            const std::vector<std::uint32_t>& count;
            bool children(std::uint32_t i, std::uint32_t c[2]) const { return self.children(i, c); }
            Aabb<T> box(std::uint32_t i) const { return self.nodes_[i].box; }
            std::uint32_t node_count(std::uint32_t i) const { return count[i]; }
            std::uint32_t prim_count(std::uint32_t i) const { return self.nodes_[i].prims; }
            void gather(std::uint32_t i, std::uint32_t* out) const {
                const Node& n = self.nodes_[i];
                std::copy_n(self.in_.prim_ids.begin() + std::ptrdiff_t(n.first), n.count, out);
            }
        };
        return detail::write_depth_first<T>(Tree{*this, count}, 0, pool_);
    }

    const BinaryBvh<T>& in_;
    Config config_;
    ThreadPool* pool_;
    std::vector<Node> nodes_;
    std::vector<std::uint32_t> depth_;  // per node: its depth at the start of the current round
    Stats stats_;
};

}  // namespace boxwood
