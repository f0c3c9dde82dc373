#pragma once
// Traversal of a binary BVH against a region (a box, a sphere, a frustum): a node is culled when its box
// is outside, opened when it crosses, and accepted whole, without further tests, when it is inside.
//
// The region decides through classify(node, state), where `state` is a small value passed from parent to
// children that the classifier may narrow (a frustum drops the planes a parent is already inside of).
#include <array>
#include <cstddef>
#include <cstdint>

#include "boxwood/build/config.hpp"
#include "boxwood/bvh.hpp"

namespace boxwood {

enum class Containment : std::uint8_t { outside, crossing, inside };

// classify(const BinaryNode<T>&, State&) -> Containment; leaf(begin, end, const State&, bool whole) receives a
// leaf's range of leaf-order primitive slots; `whole` says the leaf lies in a subtree accepted as inside.
template <class T, class State, class Classify, class Leaf>
void traverse_region(const BinaryBvh<T>& bvh, const State& root_state, Classify&& classify, Leaf&& leaf) {
    if (bvh.nodes.empty()) return;
    struct Entry {
        std::uint32_t node;
        bool whole;
        State state;
    };
    // Depth-first, one pending sibling per level: depth + 1 entries at most.
    std::array<Entry, max_tree_depth + 1> stack;
    std::size_t size = 0;
    stack[size++] = {0, false, root_state};
    while (size) {
        Entry e = stack[--size];
        const BinaryNode<T>& node = bvh.nodes[e.node];
        if (!e.whole) {
            const Containment c = classify(node, e.state);
            if (c == Containment::outside) continue;
            e.whole = c == Containment::inside;
        }
        if (node.is_leaf()) {
            leaf(node.index, node.index + node.prim_count, e.state, e.whole);
        } else {
            stack[size++] = {node.index + 1, e.whole, e.state};
            stack[size++] = {node.index, e.whole, e.state};
        }
    }
}

}  // namespace boxwood
