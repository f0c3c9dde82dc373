#pragma once
// Linear BVH builder: primitives in Morton order, then the binary radix tree over their codes.
//
// Reference: T. Karras, "Maximizing Parallelism in the Construction of BVHs, Octrees, and k-d Trees",
// HPG 2012: the tree is the binary radix tree of the sorted codes (section 3), each inner node splitting
// its range where the highest bit in which the range's first and last codes differ turns from 0 to 1;
// duplicate codes are told apart by augmenting each code with its index in the sorted order (section 4).
//
// The build is one parallel pass per step: centre bounds, codes, radix sort, then one top-down pass that
// finds every node's split and computes boxes on the way back up. Karras finds each inner node's range and
// split independently, searching for both, because a GPU has no top-down pass to tell a node its range;
// here the pass hands whole subtrees to the pool as tasks and each node inherits its range from its
// parent, so only the split search remains (a binary search, a third of Karras's per-node work; the tree
// is the same, which the tests check against the radix tree's definition). The pass needs neither parent
// links nor atomic visit counters.
//
// The SAH leaf collapse (collapse.hpp) can run inside the same pass (build_collapsed): a node's cost is
// known once its children are written, and a node that becomes a leaf drops the descendants just written
// behind it. Each task writes its subtree depth first into its own stretch of a scratch array, and a last
// parallel copy moves the stretches to their places, so the output is in the tree contract's layout
// (siblings adjacent, depth first, as BinnedSahBuilder leaves it) and its bytes do not depend on the
// number of threads.
//
// Depth: a radix tree is as deep as the code has bits, plus the index bits of duplicate runs (63-bit
// codes on degenerate inputs go well past max_tree_depth). Every node is emitted only if its children
// can still be finished within the limit (depth + ceil(log2 primitives) <= max_tree_depth); where a
// radix split would break that, the range is split at its middle instead, which halves it and so always
// fits. Only nodes near the limit are affected.
//
// build leaves one primitive per leaf (for optimizers that want them, like treelet restructuring);
// build_collapsed gives the leaves the SAH chooses.
#include <algorithm>
#include <bit>
#include <cstddef>
#include <cstdint>
#include <memory>
#include <span>
#include <stdexcept>
#include <vector>

#include "boxwood/build/collapse.hpp"
#include "boxwood/build/config.hpp"
#include "boxwood/build/morton.hpp"
#include "boxwood/build/node_storage.hpp"
#include "boxwood/bvh.hpp"
#include "boxwood/parallel/thread_pool.hpp"

namespace boxwood {

template <class T>
class LbvhBuilder {
public:
    struct Config {
        // Code length. b30 (10 bits per axis, the default) is faster to sort; b63 (21 bits per axis) keeps
        // big or strongly clustered scenes (a small object in a large room) from crowding many primitives
        // into one cell, where they are ordered only by input index.
        MortonBits bits = MortonBits::b30;
    };

    // Builds over the primitives' boxes, ordered by the Morton codes of their centres. Threads: the pool's,
    // or the caller's alone when pool is null. The result's prim_ids are indices into boxes; every leaf
    // holds one primitive.
    [[nodiscard]] static BinaryBvh<T> build(std::span<const Aabb<T>> boxes, const Config& config,
                                            ThreadPool* pool = nullptr) {
        return build_collapsed(boxes, config, CollapseConfig{.max_leaf_size = 1}, pool);
    }

    // The same tree with the SAH leaf collapse applied as it is built: the bytes of
    // collapse_leaves(build(boxes, config, pool), collapse), without a second pass over the tree.
    [[nodiscard]] static BinaryBvh<T> build_collapsed(std::span<const Aabb<T>> boxes, const Config& config,
                                                      const CollapseConfig& collapse, ThreadPool* pool = nullptr) {
        if (config.bits != MortonBits::b30 && config.bits != MortonBits::b63)
            throw std::invalid_argument("bits must be MortonBits::b30 or MortonBits::b63");
        if (boxes.size() >= (std::size_t{1} << 31)) throw std::invalid_argument("too many primitives");
        detail::check_collapse_config(collapse);
        return config.bits == MortonBits::b30 ? run<std::uint32_t>(boxes, collapse, pool)
                                              : run<std::uint64_t>(boxes, collapse, pool);
    }

private:
    static constexpr std::uint32_t prefetch_distance = 64;  // leaves

    // The sorted primitives [a, b] under a node `depth` levels below the root.
    struct Sub {
        std::uint32_t a, b, depth;
    };

    struct Part {
        Aabb<T> box;
        double cost;  // SAH cost of the node after collapsing below, unnormalised
    };

    template <class Key>
    struct Tree {
        const Key* codes;
        std::int64_t n;
        const Aabb<T>* boxes;
        const std::uint32_t* ids;

        // The radix split of [a, b] (a < b): the last index whose augmented code (code, index) shares more
        // than the range's common prefix with a's. Such an index's code differs from a's only below the
        // highest bit in which b's does: (codes[a] ^ codes[i]) < bit_floor(codes[a] ^ codes[b]). Where the
        // range's codes are all equal the index decides, and the last index that shares a's bits above the
        // highest bit of a ^ b is a with the bits below it set. (The search compiles to conditional moves.
        // Counting the passing codes of the last 8 or 16 with vector compares instead of the last steps was
        // 3-4% slower on the dragon.)
        [[nodiscard]] std::uint32_t split(std::uint32_t a, std::uint32_t b) const {
            if (b == a + 1) return a;
            const Key ca = codes[a], differ = ca ^ codes[b];
            if (differ == 0) return a | (std::bit_floor(a ^ b) - 1);
            const Key below = std::bit_floor(differ);
            std::uint32_t s = a;
            for (std::uint32_t t = std::bit_floor(b - a); t >= 1; t /= 2)
                s += s + t < b && (ca ^ codes[s + t]) < below ? t : 0;
            return s;
        }

        // The two children of an inner range, with the depth guard (see the header comment).
        void children(const Sub& s, Sub c[2]) const {
            std::uint32_t gamma = split(s.a, s.b);
            const std::uint32_t larger = std::max(gamma - s.a + 1, s.b - gamma);
            if (s.depth + 1 + std::bit_width(larger - 1) > max_tree_depth) gamma = s.a + (s.b - s.a) / 2;
            c[0] = {s.a, gamma, s.depth + 1};
            c[1] = {gamma + 1, s.b, s.depth + 1};
        }

        // SAH leaf collapse during the build: detail::collapse_choice (collapse.hpp), the decision of
        // collapse_leaves, so the bytes are that pass's. A subtree's primitives are already contiguous in
        // sorted order, so a collapsed leaf just indexes them.
        double ct = 1, ci = 1;
        std::uint32_t max_leaf = 1;

        // Writes the node of range s into `node` and its descendants from region[end] on, in the tree
        // contract's layout (its children's pair first, then the left child's descendants, then the
        // right's). Inner nodes' child indices are relative to region; leaves index the sorted primitives.
        Part place(const Sub& s, BinaryNode<T>& node, BinaryNode<T>* region, std::uint32_t& end) const {
            return s.a == s.b ? leaf(s.a, node) : inner(s, node, region, end);
        }

        // A one-primitive leaf, written where the caller is (not a call of its own: half the nodes are these).
        [[gnu::always_inline]] Part leaf(std::uint32_t a, BinaryNode<T>& node) const {
            // Leaves come in sorted order but their boxes in input order: fetch ahead, or every leaf waits
            // for a cache miss.
            if (a + prefetch_distance < n) __builtin_prefetch(boxes + ids[a + prefetch_distance]);
            const Aabb<T>& box = boxes[ids[a]];
            node.lo = box.lo;
            node.hi = box.hi;
            node.index = a;
            node.prim_count = 1;
            return {box, ci * double(box.half_area())};
        }

        Part inner(const Sub& s, BinaryNode<T>& node, BinaryNode<T>* region, std::uint32_t& end) const {
            Sub c[2];
            children(s, c);
            const std::uint32_t pair = end;
            end += 2;
            const Part l = c[0].a == c[0].b ? leaf(c[0].a, region[pair]) : inner(c[0], region[pair], region, end);
            const Part r = c[1].a == c[1].b ? leaf(c[1].a, region[pair + 1]) : inner(c[1], region[pair + 1], region, end);
            const Aabb<T> box{min(l.box.lo, r.box.lo), max(l.box.hi, r.box.hi)};
            node.lo = box.lo;
            node.hi = box.hi;
            const std::uint32_t count = s.b - s.a + 1;
            const detail::CollapseChoice choice =
                detail::collapse_choice(ct, ci, max_leaf, double(box.half_area()), count, l.cost, r.cost);
            if (choice.leaf) {
                end = pair;  // drop the subtree just written
                node.index = s.a;
                node.prim_count = count;
            } else {
                node.index = pair;
                node.prim_count = 0;
            }
            return {box, choice.cost};
        }
    };

    // A node of the tree's top, expanded serially; child[k] is a top index, or ~f for frontier item f.
    struct TopNode {
        Sub s;
        std::uint32_t child[2];
        Aabb<T> box;
        double cost = 0;
        std::uint32_t out_nodes = 0;  // nodes its subtree has in the output
        bool leaf = false;            // collapsed
    };
    // A subtree emitted by one task into region [2a, 2b + 2) of the scratch (a range of k primitives has
    // at most 2k - 2 descendants).
    struct FrontItem {
        Sub s;
        BinaryNode<T> root;
        Part part;
        std::uint32_t descendants = 0;
        std::uint32_t slot = 0, pair = 0;  // where root and descendants go in the output
    };

    template <class Key>
    static BinaryBvh<T> run(std::span<const Aabb<T>> boxes, const CollapseConfig& collapse, ThreadPool* pool) {
        const std::size_t n = boxes.size();
        BinaryBvh<T> bvh;
        if (n == 0) return bvh;
        const auto codes = ScratchArray<Key>(n);
        const auto key_scratch = ScratchArray<Key>(n);
        const auto id_scratch = ScratchArray<std::uint32_t>(n);
        resize_huge(bvh.prim_ids, n);
        morton_sort<Key, T>(boxes, {codes.get(), n}, bvh.prim_ids, {key_scratch.get(), n}, {id_scratch.get(), n}, pool);

        Tree<Key> tree{codes.get(), std::int64_t(n), boxes.data(), bvh.prim_ids.data()};
        tree.ct = double(collapse.sah.traversal_cost);
        tree.ci = double(collapse.sah.intersection_cost);
        tree.max_leaf = std::uint32_t(collapse.max_leaf_size);
        // The top of the tree is expanded here, the subtrees below it are emitted in parallel, and then the
        // top is finished bottom-up (in reverse of the order it was expanded in) and everything is copied
        // to its place in the output.
        const std::size_t threads = pool ? pool->size() : 1;
        const std::size_t grain = threads > 1 ? std::max<std::size_t>(n / (threads * 8), 4096) : n;
        std::vector<TopNode> top;
        std::vector<FrontItem> front;
        auto expand = [&](const Sub& s) -> std::uint32_t {
            if (std::size_t(s.b - s.a) + 1 <= grain) {
                front.push_back({s, {}, {}});
                return ~std::uint32_t(front.size() - 1);
            }
            top.push_back({s, {}, {}});
            return std::uint32_t(top.size() - 1);
        };
        expand({0, std::uint32_t(n - 1), 0});
        for (std::size_t t = 0; t < top.size(); ++t) {
            Sub c[2];
            tree.children(top[t].s, c);
            for (int k = 0; k < 2; ++k) top[t].child[k] = expand(c[k]);
        }
        const NodeScratch<BinaryNode<T>> scratch(2 * n);
        parallel_for(pool, 0, front.size(), 1, [&](std::size_t b, std::size_t e) {
            for (std::size_t k = b; k < e; ++k) {
                FrontItem& f = front[k];
                f.part = tree.place(f.s, f.root, scratch.data() + 2 * std::size_t(f.s.a), f.descendants);
            }
        });
        auto part_of = [&](std::uint32_t c) {
            return c < top.size() ? std::pair{top[c].box, top[c].cost} : std::pair{front[~c].part.box, front[~c].part.cost};
        };
        auto out_nodes = [&](std::uint32_t c) {
            if (c < top.size()) return top[c].out_nodes;
            return front[~c].root.is_leaf() ? 1u : 1 + front[~c].descendants;
        };
        for (std::size_t t = top.size(); t-- > 0;) {
            TopNode& node = top[t];
            const auto [lbox, lcost] = part_of(node.child[0]);
            const auto [rbox, rcost] = part_of(node.child[1]);
            node.box = {min(lbox.lo, rbox.lo), max(lbox.hi, rbox.hi)};
            const detail::CollapseChoice choice = detail::collapse_choice(
                tree.ct, tree.ci, tree.max_leaf, double(node.box.half_area()), node.s.b - node.s.a + 1, lcost, rcost);
            node.cost = choice.cost;
            node.leaf = choice.leaf;
            node.out_nodes = node.leaf ? 1 : 1 + out_nodes(node.child[0]) + out_nodes(node.child[1]);
        }

        allocate_nodes(bvh.nodes, out_nodes(top.empty() ? ~0u : 0u));
        BinaryNode<T>* out = bvh.nodes.data();
        // Places the top (pre-order from the root, each node's pair followed by its left child's
        // descendants), then the frontier subtrees that survive, each shifted to its pair.
        std::vector<std::uint32_t> placed;
        struct Item {
            std::uint32_t id, slot, pair;
        };
        std::vector<Item> stack{{top.empty() ? ~0u : 0u, 0, 1}};
        while (!stack.empty()) {
            const Item it = stack.back();
            stack.pop_back();
            if (it.id >= top.size()) {
                FrontItem& f = front[~it.id];
                f.slot = it.slot;
                f.pair = it.pair;
                placed.push_back(~it.id);
                continue;
            }
            const TopNode& node = top[it.id];
            out[it.slot].set_bounds(node.box);
            if (node.leaf) {
                out[it.slot].index = node.s.a;
                out[it.slot].prim_count = node.s.b - node.s.a + 1;
                continue;
            }
            out[it.slot].index = it.pair;
            out[it.slot].prim_count = 0;
            stack.push_back({node.child[1], it.pair + 1, it.pair + 1 + out_nodes(node.child[0])});
            stack.push_back({node.child[0], it.pair, it.pair + 2});
        }
        parallel_for(pool, 0, placed.size(), 1, [&](std::size_t b, std::size_t e) {
            for (std::size_t k = b; k < e; ++k) {
                const FrontItem& f = front[placed[k]];
                auto shift = [&](BinaryNode<T> node) {
                    if (!node.is_leaf()) node.index += f.pair;
                    return node;
                };
                out[f.slot] = shift(f.root);
                const BinaryNode<T>* region = scratch.data() + 2 * std::size_t(f.s.a);
                for (std::uint32_t i = 0; i < f.descendants; ++i) out[f.pair + i] = shift(region[i]);
            }
        });
        return bvh;
    }
};

}  // namespace boxwood
