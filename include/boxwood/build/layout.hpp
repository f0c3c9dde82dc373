#pragma once
// Node order of a built binary tree.
#include <cstdint>
#include <span>
#include <vector>

#include "boxwood/build/node_storage.hpp"
#include "boxwood/node/binary.hpp"

namespace boxwood {

// Renumbers nodes in the order a single-threaded top-down build allocates them (depth first, left first,
// sibling pairs kept adjacent), so that a parallel build's bytes do not depend on how tasks were scheduled.
// `in` must be a valid tree rooted at in[0] in which every node is reachable.
template <class T>
[[nodiscard]] std::vector<BinaryNode<T>> depth_first_order(std::span<const BinaryNode<T>> in) {
    std::vector<BinaryNode<T>> out;
    allocate_nodes(out, in.size());
    if (in.empty()) return out;
    out[0] = in[0];
    std::vector<std::uint32_t> stack{0};  // indices into out whose children are still to be copied
    std::uint32_t next = 1;
    while (!stack.empty()) {
        const std::uint32_t i = stack.back();
        stack.pop_back();
        BinaryNode<T>& node = out[i];
        if (node.is_leaf()) continue;
        const std::uint32_t old_child = node.index;
        node.index = next;
        out[next] = in[old_child];
        out[next + 1] = in[old_child + 1];
        stack.push_back(next + 1);
        stack.push_back(next);
        next += 2;
    }
    return out;
}

template <class T>
[[nodiscard]] std::vector<BinaryNode<T>> depth_first_order(const std::vector<BinaryNode<T>>& in) {
    return depth_first_order(std::span<const BinaryNode<T>>(in));
}

}  // namespace boxwood
