// The wide traversal kernel, one body for every instruction set: traverse/wide.hpp includes this file
// once per ISA, inside a namespace that defines `Lanes<N>` (the N-lane vector vocabulary, with finite_ray: see
// wide.hpp), `LeafRay` and `leaf_test`
// and the macro BOXWOOD_WIDE_TARGET (the function attribute that compiles the body for that ISA), in the
// manner of Embree's per-ISA kernels. No include guard: it is meant to be included several times.

// tmax widened by 2 gamma(3) away from zero: where the kernels end the interval in which they test boxes
// (traverse/ray_single.hpp explains why the box test needs the margin).
BOXWOOD_WIDE_TARGET inline float widened_tmax(float tmax) {
    constexpr float widen = 2.0f * gamma_bound<float>(3);
    return tmax * (tmax < 0.0f ? 1.0f - widen : 1.0f + widen);
}

// A ray's broadcasts for the slab test: origin, reciprocal direction, the reciprocal widened for far planes
// (see hit_children), tmin, and whether tmin >= 0.
template <class L>
struct SlabRay {
    using vf = typename L::vf;
    // 1 + 2 gamma(5), rounded: a far distance taken with inv * far_scale carries four roundings.
    static constexpr float far_scale = 1.0f + 2.0f * gamma_bound<float>(5);
    vf org[3], inv[3], inv_far[3], tmin;
    bool forward;
    [[gnu::always_inline]] BOXWOOD_WIDE_TARGET SlabRay(const WideRay& r, float t0)
        : org{L::set1(r.org[0]), L::set1(r.org[1]), L::set1(r.org[2])},
          inv{L::set1(r.inv[0]), L::set1(r.inv[1]), L::set1(r.inv[2])},
          inv_far{L::set1(r.inv[0] * far_scale), L::set1(r.inv[1] * far_scale), L::set1(r.inv[2] * far_scale)},
          tmin(L::set1(t0)), forward(t0 >= 0.0f) {}
};

// Which children's boxes the ray enters within [tmin, box_tmax] (tmax already widened), with their entry
// distances tn. Near distances are math/ray_box.hpp's (same operations, same order, same NaN rules: a NaN
// candidate keeps the accumulator, so tn >= tmin).
//
// A forward ray (tmin >= 0) takes each far distance with the widened reciprocal, which keeps the widening off
// the path from a node's load to its mask (a product and a select shorter: 3-7% more diffuse rays per second).
// Conservative: a box the exact ray enters at tn* <= tf* gives a computed tn <= tn* (1 + gamma(3)) (three
// roundings) and tf >= tf* far_scale (1 - gamma(4)) (four), and far_scale (1 - gamma(4)) > 1 + gamma(3); a far
// distance behind the origin (t < 0) stays negative however it is widened, and such a box is rejected either
// way, since tn >= tmin >= 0. So the test accepts every box ray_box.hpp's test accepts (and at most a few more,
// by a rounding or two, which hold no hit in the interval): the hits are the same.
//
// Other rays get ray_box.hpp's test exactly: each far distance t widened by f(t) = t (1 +- 2 gamma(3)), towards
// +inf on either side of the origin; f (with its rounding) is non-decreasing, so widening the minimum instead
// gives the same bits for one multiply. The branch is the same for a whole ray, and GCC unswitches the loops
// over it.
//
// Always inlined: called, it takes the ray's broadcasts from memory and the kernel spills around the call
// (GCC inlined it for some node types and ISAs and not others: the compressed nodes' kernels called it).
template <class L, class Node>
[[gnu::always_inline]] BOXWOOD_WIDE_TARGET inline unsigned hit_children(const Node& node, const WideRay& r, const SlabRay<L>& s,
                                                 typename L::vf box_tmax, typename L::vf& tn) {
    using vf = typename L::vf;
    vf t0[3], t1[3];
    for (int a = 0; a < 3; ++a) t0[a] = L::mul(L::sub(L::row(node, r.near_row[a], a), s.org[a]), s.inv[a]);
    tn = L::max(t0[2], L::max(t0[1], L::max(t0[0], s.tmin)));
    if (s.forward) {
        for (int a = 0; a < 3; ++a) t1[a] = L::mul(L::sub(L::row(node, r.far_row[a], a), s.org[a]), s.inv_far[a]);
        const vf tf = L::min(t1[2], L::min(t1[1], L::min(t1[0], box_tmax)));
        return L::le(tn, tf) & L::valid(node);
    }
    const vf ahead = L::set1(1.0f + 2.0f * gamma_bound<float>(3));
    const vf behind = L::set1(1.0f - 2.0f * gamma_bound<float>(3));
    for (int a = 0; a < 3; ++a) t1[a] = L::mul(L::sub(L::row(node, r.far_row[a], a), s.org[a]), s.inv[a]);
    const vf t1_min = L::min(t1[2], L::min(t1[1], L::min(t1[0], L::set1(std::numeric_limits<float>::infinity()))));
    const vf tf = L::min(L::mul(t1_min, L::select_negative(t1_min, behind, ahead)), box_tmax);
    return L::le(tn, tf) & L::valid(node);
}

// Asks for the cache lines of a child: its node, or a leaf's first two blocks.
template <class Node>
BOXWOOD_WIDE_TARGET inline void prefetch_child(const Node* nodes, const TriangleBlock* blocks, std::uint32_t word) {
    const char* p;
    std::size_t bytes;
    if (wide::is_leaf(word)) {
        p = reinterpret_cast<const char*>(blocks + wide::leaf_first(word));
        bytes = (wide::leaf_count(word) > 1 ? 2 : 1) * sizeof(TriangleBlock);
    } else {
        p = reinterpret_cast<const char*>(nodes + word);
        bytes = sizeof(Node);
    }
    for (std::size_t o = 0; o < bytes; o += 64) __builtin_prefetch(p + o);
}

// The nearest of a leaf test's hits (BlockHits over `blocks[0]`, or BlockPairHits over blocks[0..1]) becomes the
// closest hit, and its t the ray's new tmax.
template <class Hits>
[[gnu::always_inline]] BOXWOOD_WIDE_TARGET inline void take_nearest(const Hits& h, const TriangleBlock* blocks, float& tmax,
                                                                   Hit<float>& hit) {
    const unsigned l = h.nearest();
    tmax = h.t[l];
    hit.t = h.t[l];
    hit.u = h.u[l];
    hit.v = h.v[l];
    hit.prim = blocks[l >> 2].prim[l & 3u];
}

// A traversal stack entry: a child word and the distance at which the ray enters its box.
struct StackEntry {
    std::uint32_t word;
    float t;
};

// The children of `mask` (at least two) ordered by entry distance tn: the nearest is returned to be visited
// next, the others pushed farthest first (insertion sort: at most N entries), so the stack pops them near to
// far. The sort runs in the stack itself: sorting in a local array and copying it over in one wide copy made
// that copy's loads wait for the sort's narrower stores (store-to-load forwarding fails across them).
template <class L, class Node>
BOXWOOD_WIDE_TARGET inline std::uint32_t push_sorted_children(const Node& node, unsigned mask, typename L::vf tn,
                                                              StackEntry* stack, std::size_t& size) {
    constexpr std::size_t N = Node::width;
    alignas(32) float t[N];
    L::store(t, tn);
    StackEntry* hits = stack + size;
    std::size_t k = 0;
    for (; mask; mask &= mask - 1) {
        const unsigned l = unsigned(__builtin_ctz(mask));
        StackEntry e{node.child[l], t[l]};
        std::size_t j = k++;
        for (; j > 0 && hits[j - 1].t < e.t; --j) hits[j] = hits[j - 1];
        hits[j] = e;
    }
    size += k - 1;
    return hits[k - 1].word;
}

// Closest hit (AnyHit false: fills `hit`, returns false) or any hit (returns whether one was found), over the
// subtree under the child word `root` (0: the whole tree; packet.hpp's hybrid any-hit walk hands rays over at
// inner nodes and leaves).
template <class L, class Node, bool AnyHit>
BOXWOOD_WIDE_TARGET bool wide_kernel_from(const Node* nodes, const TriangleBlock* blocks, const Ray<float>& ray,
                                          Hit<float>& hit, TraversalCounters* counters, std::uint32_t root) {
    using vf = typename L::vf;
    constexpr std::size_t N = Node::width;
    if (!L::finite_ray(ray)) return false;
    const WideRay r(ray);
    const LeafRay lr(ray);
    const float tmin = ray.tmin;
    float tmax = ray.tmax;
    // The box interval ends at tmax widened (see widened_tmax).
    auto box_tmax = [&tmax] { return widened_tmax(tmax); };
    const SlabRay<L> slab(r, tmin);

    using Entry = StackEntry;
    // Each visited inner node pushes at most N - 1 children and the path holds at most max_tree_depth + 1
    // nodes (the collapse checks the depth), so the stack never holds more than (N - 1) (depth + 1) entries;
    // N more leave room for the children push_sorted_children sorts in place above the top.
    Entry stack[(N - 1) * (max_tree_depth + 1) + N];
    std::size_t size = 0;
    std::uint32_t word = root;
    for (;;) {
        if (!wide::is_leaf(word)) {
            const Node& node = nodes[word];
            if (counters) ++counters->nodes_visited;
            vf tn;
            unsigned mask = hit_children<L>(node, r, slab, L::set1(box_tmax()), tn);
            if (mask) {
                if ((mask & (mask - 1)) == 0) {
                    word = node.child[__builtin_ctz(mask)];
                    continue;
                }
                // Several children: the ones not taken now wait on the stack while the nearest is
                // traversed, so fetching them now hides their cache misses (nodes and blocks rarely stay
                // in cache on large meshes).
                for (unsigned m = mask; m; m &= m - 1) prefetch_child<Node>(nodes, blocks, node.child[__builtin_ctz(m)]);
                if constexpr (AnyHit) {
                    // Any hit ends at the first one found, so order buys little: lowest lane next, no sort.
                    word = node.child[__builtin_ctz(mask)];
                    for (mask &= mask - 1; mask; mask &= mask - 1)
                        stack[size++] = Entry{node.child[__builtin_ctz(mask)], -std::numeric_limits<float>::infinity()};
                    continue;
                }
                // Nearest child next, the others pushed farthest first.
                word = push_sorted_children<L>(node, mask, tn, stack, size);
                continue;
            }
        } else {
            if (counters) ++counters->nodes_visited;
            const std::uint32_t first = wide::leaf_first(word), end = first + wide::leaf_count(word);
            for (std::uint32_t b = first; b < end; ++b) {
                if constexpr (requires(BlockPairHits& p) { L::leaf_pair(lr, blocks[b], blocks[b], tmin, tmax, p); }) {
                    if (b + 1 < end) {  // two blocks in one pass: the same hits as one after the other
                        if (counters) counters->prims_tested += blocks[b].count() + blocks[b + 1].count();
                        BlockPairHits h;
                        L::leaf_pair(lr, blocks[b], blocks[b + 1], tmin, tmax, h);
                        if (h.mask) {
                            if constexpr (AnyHit) return true;
                            else take_nearest(h, blocks + b, tmax, hit);
                        }
                        ++b;
                        continue;
                    }
                }
                if (counters) counters->prims_tested += blocks[b].count();
                BlockHits h;
                leaf_test(lr, blocks[b], tmin, tmax, h);
                if (!h.mask) continue;
                if constexpr (AnyHit) return true;
                else take_nearest(h, blocks + b, tmax, hit);
            }
        }
        // Pop the next child that can still hold something nearer than the current tmax.
        for (;;) {
            if (size == 0) return false;
            const Entry e = stack[--size];
            if (e.t <= box_tmax()) {
                word = e.word;
                break;
            }
        }
    }
}

template <class L, class Node, bool AnyHit>
BOXWOOD_WIDE_TARGET bool wide_kernel(const Node* nodes, const TriangleBlock* blocks, const Ray<float>& ray,
                                     Hit<float>& hit, TraversalCounters* counters) {
    return wide_kernel_from<L, Node, AnyHit>(nodes, blocks, ray, hit, counters, 0);
}

// Every hit of the ray in (tmin, tmax), appended to `hits` unordered: the traversal of wide_kernel without
// the interval shrinking, so every leaf the ray's interval crosses is visited and every triangle the block
// test hits is reported (a triangle a spatial-split tree lists in several leaves, once per leaf). The block
// test is the closest-hit kernel's, so each hit's t, u, v are the bits the binary path's watertight test
// gives, and the set of hits is the same.
template <class L, class Node>
BOXWOOD_WIDE_TARGET void wide_all_kernel(const Node* nodes, const TriangleBlock* blocks, const Ray<float>& ray,
                                         std::vector<Hit<float>>& hits) {
    using vf = typename L::vf;
    constexpr std::size_t N = Node::width;
    if (!L::finite_ray(ray)) return;
    const WideRay r(ray);
    const LeafRay lr(ray);
    const float tmin = ray.tmin, tmax = ray.tmax;
    const float box_tmax = widened_tmax(tmax);
    const SlabRay<L> slab(r, tmin);
    const vf vtmax = L::set1(box_tmax);
    // As in wide_kernel: at most N - 1 pushed per node on a path of max_tree_depth + 1 nodes.
    std::uint32_t stack[(N - 1) * (max_tree_depth + 1) + 1];
    std::size_t size = 0;
    std::uint32_t word = 0;
    for (;;) {
        if (!wide::is_leaf(word)) {
            const Node& node = nodes[word];
            vf tn;
            unsigned mask = hit_children<L>(node, r, slab, vtmax, tn);
            if (mask) {
                word = node.child[__builtin_ctz(mask)];
                for (mask &= mask - 1; mask; mask &= mask - 1) {
                    const std::uint32_t c = node.child[__builtin_ctz(mask)];
                    prefetch_child<Node>(nodes, blocks, c);
                    stack[size++] = c;
                }
                continue;
            }
        } else {
            const std::uint32_t first = wide::leaf_first(word), end = first + wide::leaf_count(word);
            for (std::uint32_t b = first; b < end; ++b) {
                BlockHits h;
                leaf_test(lr, blocks[b], tmin, tmax, h);
                for (unsigned m = h.mask; m; m &= m - 1) {
                    const unsigned l = unsigned(__builtin_ctz(m));
                    hits.push_back(Hit<float>{h.t[l], blocks[b].prim[l], h.u[l], h.v[l]});
                }
            }
        }
        if (size == 0) return;
        word = stack[--size];
    }
}

// The wide traversal with the leaves left to the caller, for trees whose leaves are not triangle blocks (a
// Scene's TLAS over instances): nearest child first, the others pushed farthest first, each child entered
// only while its box starts before ray.tmax (widened as in wide_kernel), which leaf(first, count) may lower
// after each leaf; a leaf returning true ends the walk. The box tests are wide_kernel's.
template <class L, class Node, class Leaf>
BOXWOOD_WIDE_TARGET void wide_visit(const Node* nodes, Ray<float>& ray, Leaf& leaf) {
    using vf = typename L::vf;
    constexpr std::size_t N = Node::width;
    if (!L::finite_ray(ray)) return;
    const WideRay r(ray);
    const SlabRay<L> slab(r, ray.tmin);
    using Entry = StackEntry;
    Entry stack[(N - 1) * (max_tree_depth + 1) + N];
    std::size_t size = 0;
    std::uint32_t word = 0;
    float box_tmax = widened_tmax(ray.tmax);
    for (;;) {
        if (!wide::is_leaf(word)) {
            const Node& node = nodes[word];
            vf tn;
            unsigned mask = hit_children<L>(node, r, slab, L::set1(box_tmax), tn);
            if (mask) {
                if ((mask & (mask - 1)) == 0) {
                    word = node.child[__builtin_ctz(mask)];
                    continue;
                }
                word = push_sorted_children<L>(node, mask, tn, stack, size);
                continue;
            }
        } else {
            if (leaf(wide::leaf_first(word), wide::leaf_count(word))) return;
            box_tmax = widened_tmax(ray.tmax);
        }
        for (;;) {
            if (size == 0) return;
            const Entry e = stack[--size];
            if (e.t <= box_tmax) {
                word = e.word;
                break;
            }
        }
    }
}
