#pragma once
// Whole-tree passes shared by the optimizers (leaf collapse, reinsertion): a bottom-up visit and the
// final write-out in the tree contract's layout. Both split the tree at a fixed depth into subtrees that
// run as parallel chunks; the results do not depend on the number of threads.
#include <cstddef>
#include <cstdint>
#include <vector>

#include "boxwood/build/node_storage.hpp"
#include "boxwood/bvh.hpp"
#include "boxwood/parallel/thread_pool.hpp"

namespace boxwood::detail {

// Subtrees rooted this deep are the parallel chunks: up to 2^6 of them, enough to balance a few threads
// even when the tree is lopsided, and few enough that the sequential top is negligible.
inline constexpr std::size_t relayout_split_depth = 6;

// Calls visit(node) for every node of the tree below `root`, each after both of its children (post-order).
// children(node, std::uint32_t out[2]) fills out and returns true for an inner node, returns false for a
// leaf. Visits in different subtrees may run concurrently, so visit may write only what belongs to its node.
template <class Children, class Visit>
void bottom_up(std::uint32_t root, Children&& children, Visit&& visit, ThreadPool* pool) {
    struct Entry {
        std::uint32_t node;
        std::size_t depth;
    };
    // The top of the tree, in pre-order, and the subtrees hanging below it.
    std::vector<std::uint32_t> top, frontier;
    std::vector<Entry> stack{{root, 0}};
    const std::size_t split_depth = pool ? relayout_split_depth : ~std::size_t{0};
    while (!stack.empty()) {
        const Entry e = stack.back();
        stack.pop_back();
        std::uint32_t c[2];
        if (e.depth == split_depth && children(e.node, c)) {
            frontier.push_back(e.node);
            continue;
        }
        top.push_back(e.node);
        if (children(e.node, c)) {
            stack.push_back({c[1], e.depth + 1});
            stack.push_back({c[0], e.depth + 1});
        }
    }
    parallel_for(pool, 0, frontier.size(), 1, [&](std::size_t b, std::size_t e) {
        std::vector<std::uint32_t> order, todo;
        for (std::size_t f = b; f < e; ++f) {
            order.clear();
            todo.assign(1, frontier[f]);
            while (!todo.empty()) {
                const std::uint32_t n = todo.back();
                todo.pop_back();
                order.push_back(n);
                std::uint32_t c[2];
                if (children(n, c)) {
                    todo.push_back(c[1]);
                    todo.push_back(c[0]);
                }
            }
            for (std::size_t k = order.size(); k-- > 0;) visit(order[k]);
        }
    });
    for (std::size_t k = top.size(); k-- > 0;) visit(top[k]);
}

// Writes a binary tree in the contract's layout: the root at 0, each inner node's children adjacent, nodes
// numbered depth first (left subtree before right), and each leaf's primitives contiguous, leaves in
// left-to-right order. This is the order a single-threaded top-down build allocates, so the bytes depend
// on the tree alone.
//
// Tree provides, for its node ids:
//   bool children(id, std::uint32_t out[2])  false for what becomes a leaf (which may be a whole subtree);
//   Aabb<T> box(id);
//   std::uint32_t node_count(id)             nodes the subtree of id has in the output (1 for a leaf);
//   std::uint32_t prim_count(id)             primitives below id;
//   void gather(id, std::uint32_t* out)      writes the prim_count(id) primitive ids of a leaf.
template <class T, class Tree>
[[nodiscard]] BinaryBvh<T> write_depth_first(const Tree& tree, std::uint32_t root, ThreadPool* pool) {
    BinaryBvh<T> out;
    allocate_nodes(out.nodes, tree.node_count(root));
    resize_huge(out.prim_ids, tree.prim_count(root));
    // A node to write: its id, its output slot, where its children's pair goes, its first primitive slot.
    // The subtree's other nodes fill [pair, pair + node_count - 1), left child's subtree first.
    struct Item {
        std::uint32_t id, slot, pair, first;
        std::size_t depth;
    };
    std::vector<Item> deferred;
    auto run = [&](Item start, bool defer) {
        std::vector<Item> stack{start};
        while (!stack.empty()) {
            const Item it = stack.back();
            stack.pop_back();
            if (defer && it.depth == relayout_split_depth) {
                deferred.push_back(it);
                continue;
            }
            BinaryNode<T>& node = out.nodes[it.slot];
            node.set_bounds(tree.box(it.id));
            std::uint32_t c[2];
            if (!tree.children(it.id, c)) {
                node.index = it.first;
                node.prim_count = tree.prim_count(it.id);
                tree.gather(it.id, out.prim_ids.data() + it.first);
                continue;
            }
            node.index = it.pair;
            node.prim_count = 0;
            const std::uint32_t left_nodes = tree.node_count(c[0]);
            stack.push_back({c[1], it.pair + 1, it.pair + 1 + left_nodes, it.first + tree.prim_count(c[0]), it.depth + 1});
            stack.push_back({c[0], it.pair, it.pair + 2, it.first, it.depth + 1});
        }
    };
    run({root, 0, 1, 0, 0}, pool != nullptr);
    parallel_for(pool, 0, deferred.size(), 1, [&](std::size_t b, std::size_t e) {
        for (std::size_t k = b; k < e; ++k) run(deferred[k], false);
    });
    return out;
}

}  // namespace boxwood::detail
