// The body of the wide nearest traversal (traverse/nearest_wide.hpp), one per instruction set: included
// once per ISA inside a namespace that defines `Point` (the query point in that ISA's registers),
// `child_distances(node, point, d2, limit)` (the eight squared child box distances into d2, and the mask of
// non-empty children within limit), `block_candidates(block, point, limit)` (the mask of a block's lanes holding a
// triangle whose box lies within squared distance limit), `may_beat(estimate, slack, radius2)` (the lanes whose
// estimate does not rule them out, as may_beat_one), `nearest_child(mask, d2)` (the nearest child in mask), `block_estimates(block, point, d2, slack)` (see nearest_wide.hpp) and the macro BOXWOOD_NEAREST_TARGET; with
// BOXWOOD_NEAREST_PAIRS defined, also pair_candidates, pair_estimates and pair_may_beat (two blocks' eight lanes
// at once). No include guard: it is meant to be included several times.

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
                    word = push_children(node, within, nearest_child(within, d2), d2, stack, size);
                }
                continue;
            }
        } else {
            const std::uint32_t first = wide::leaf_first(word), end = first + wide::leaf_count(word);
            std::uint32_t b = first;
#ifdef BOXWOOD_NEAREST_PAIRS
            // Two blocks at a time where the ISA has pair_candidates, pair_estimates and pair_may_beat (the
            // block forms' masks and estimates for both blocks' eight lanes, lanes 4-7 the second block's):
            // the exact tests run on the same lanes in the same order, each against the radius as it is then.
            for (; b + 1 < end; b += 2) {
                unsigned candidates = pair_candidates(blocks[b], blocks[b + 1], q, radius2 * nearest_widen);
                if (!candidates) continue;
                alignas(64) double estimate[8], slack[8];
                pair_estimates(blocks[b], blocks[b + 1], q, estimate, slack);
                const float radius_then = radius2;
                for (candidates &= pair_may_beat(estimate, slack, radius2); candidates; candidates &= candidates - 1) {
                    const unsigned l = unsigned(__builtin_ctz(candidates));
                    if (radius2 != radius_then && !may_beat_one(estimate[l], slack[l], radius2)) continue;
                    leaf(blocks[b + (l >> 2)], l & 3u);
                }
            }
#endif
            for (; b < end; ++b) {
                // The lanes whose triangle's box lies within the radius, then those whose estimate does not
                // rule them out (may_beat, all four at once); a lane after an exact test that lowered the
                // radius is checked again against the new one.
                unsigned candidates = block_candidates(blocks[b], q, radius2 * nearest_widen);
                if (!candidates) continue;
                alignas(32) double estimate[4], slack[4];
                block_estimates(blocks[b], q, estimate, slack);
                const float radius_then = radius2;
                for (candidates &= may_beat(estimate, slack, radius2); candidates; candidates &= candidates - 1) {
                    const unsigned l = unsigned(__builtin_ctz(candidates));
                    if (radius2 != radius_then && !may_beat_one(estimate[l], slack[l], radius2)) continue;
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
