// The body of the wide nearest traversal (traverse/nearest_wide.hpp), one per instruction set: included
// once per ISA inside a namespace that defines `Point` (the query point in that ISA's registers),
// `child_distances(node, point, d2, limit)` (the eight squared child box distances into d2, and the mask of
// non-empty children within limit), `block_distances(block, point, d4)` (the four squared distances to the
// boxes of a block's triangles), `block_estimates(block, point, d2, slack)` (see nearest_wide.hpp) and the macro BOXWOOD_NEAREST_TARGET. No include guard: it is meant to be
// included several times.

// leaf(block, lane) runs the exact test for one triangle and may lower radius2.
template <class Leaf>
BOXWOOD_NEAREST_TARGET void nearest_wide(const WideNode<8>* nodes, const TriangleBlock* blocks, const float p[3],
                                         float& radius2, Leaf&& leaf) {
    const Point q(p);
    NearestEntry stack[nearest_stack_size];
    std::size_t size = 0;
    std::uint32_t word = 0;  // the root: always an inner node
    for (;;) {
        if (!wide::is_leaf(word)) {
            const WideNode<8>& node = nodes[word];
            alignas(32) float d2[8];
            const unsigned within = child_distances(node, q, d2, radius2 * nearest_widen);
            if (within) {
                if ((within & (within - 1)) == 0) {
                    word = node.child[__builtin_ctz(within)];
                } else {
                    for (unsigned m = within; m; m &= m - 1) {
                        const std::uint32_t c = node.child[__builtin_ctz(m)];
                        __builtin_prefetch(wide::is_leaf(c) ? static_cast<const void*>(blocks + wide::leaf_first(c))
                                                            : static_cast<const void*>(nodes + c));
                    }
                    word = push_children(node, within, d2, stack, size);
                }
                continue;
            }
        } else {
            const std::uint32_t first = wide::leaf_first(word), end = first + wide::leaf_count(word);
            for (std::uint32_t b = first; b < end; ++b) {
                alignas(16) float d4[4];
                block_distances(blocks[b], q, d4);
                unsigned candidates = 0;
                for (unsigned l = 0; l < 4; ++l)
                    candidates |= unsigned(d4[l] <= radius2 * nearest_widen && blocks[b].prim[l] != invalid_id) << l;
                if (!candidates) continue;
                double estimate[4], slack[4];
                block_estimates(blocks[b], q, estimate, slack);
                for (; candidates; candidates &= candidates - 1) {
                    const unsigned l = unsigned(__builtin_ctz(candidates));
                    // The exact test's distance (in double, before it is rounded to float) is at least the
                    // estimate less its slack; a float within the radius rounds from below r2 (1 + 2^-23).
                    // Test unless the estimate is beyond both.
                    const double r2 = double(radius2) * (1.0 + 0x1p-23);
                    if (estimate[l] <= r2 || estimate[l] <= r2 + slack[l] * (2.0 * std::sqrt(r2) + slack[l]))
                        leaf(blocks[b], l);
                }
            }
        }
        for (;;) {
            if (size == 0) return;
            const NearestEntry e = stack[--size];
            if (e.d2 <= radius2 * nearest_widen) {
                word = e.word;
                break;
            }
        }
    }
}
