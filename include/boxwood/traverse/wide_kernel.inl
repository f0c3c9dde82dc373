// The wide traversal kernel, one body for every instruction set: traverse/wide.hpp includes this file
// once per ISA, inside a namespace that defines `Lanes<N>` (the N-lane vector vocabulary), `leaf_test`
// and the macro BOXWOOD_WIDE_TARGET (the function attribute that compiles the body for that ISA), in the
// manner of Embree's per-ISA kernels. No include guard: it is meant to be included several times.

// Slab distances of a node's children, as math/ray_box.hpp computes them for one box (same operations,
// same order, same NaN rules), so the wide traversal is exactly as conservative as the binary one.
template <class L, class Node>
BOXWOOD_WIDE_TARGET inline unsigned hit_children(const Node& node, const WideRay& r, const typename L::vf* org,
                                                 const typename L::vf* inv, typename L::vf tmin,
                                                 typename L::vf box_tmax, typename L::vf& tn) {
    using vf = typename L::vf;
    const vf ahead = L::set1(1.0f + 2.0f * gamma_bound<float>(3));
    const vf behind = L::set1(1.0f - 2.0f * gamma_bound<float>(3));
    vf t0[3], t1[3];
    for (int a = 0; a < 3; ++a) {
        t0[a] = L::mul(L::sub(L::row(node, r.near_row[a]), org[a]), inv[a]);
        t1[a] = L::mul(L::sub(L::row(node, r.far_row[a]), org[a]), inv[a]);
    }
    tn = L::max(t0[2], L::max(t0[1], L::max(t0[0], tmin)));  // a NaN candidate keeps the accumulator
    // ray_box.hpp widens each far distance t by f(t) = t (1 +- 2 gamma(3)) before taking the minimum; f (with
    // its rounding) is non-decreasing, so widening the minimum instead gives the same bits for one multiply.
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

// Whether the ray's origin and direction are finite. Every wide walk turns other rays away (they hit nothing,
// as the binary path's slab test never accepts one): their NaN slab distances would let them into empty
// lanes, whose infinite boxes are otherwise what keeps traversal out of them.
BOXWOOD_WIDE_TARGET inline bool finite_ray(const Ray<float>& ray) {
    return std::isfinite(ray.org.x) && std::isfinite(ray.org.y) && std::isfinite(ray.org.z) &&
           std::isfinite(ray.dir.x) && std::isfinite(ray.dir.y) && std::isfinite(ray.dir.z);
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
    if (!finite_ray(ray)) return false;
    const WideRay r(ray);
    const WatertightRay<float> wr(ray);
    const BlockRay br(wr);
    const float tmin = ray.tmin;
    float tmax = ray.tmax;
    // The box interval ends at tmax widened by 2 gamma(3), as in traverse/ray_single.hpp (see there why).
    constexpr float widen = 2.0f * gamma_bound<float>(3);
    auto box_tmax = [&tmax] { return tmax * (tmax < 0.0f ? 1.0f - widen : 1.0f + widen); };
    const vf org[3] = {L::set1(r.org[0]), L::set1(r.org[1]), L::set1(r.org[2])};
    const vf inv[3] = {L::set1(r.inv[0]), L::set1(r.inv[1]), L::set1(r.inv[2])};
    const vf vtmin = L::set1(tmin);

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
            unsigned mask = hit_children<L>(node, r, org, inv, vtmin, L::set1(box_tmax()), tn);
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
                if (counters) counters->prims_tested += blocks[b].count();
                BlockHits h;
                leaf_test(br, wr, blocks[b], tmin, tmax, h);
                if (!h.mask) continue;
                if constexpr (AnyHit) {
                    return true;
                } else {
                    const unsigned l = h.nearest();
                    tmax = h.t[l];
                    hit.t = h.t[l];
                    hit.u = h.u[l];
                    hit.v = h.v[l];
                    hit.prim = blocks[b].prim[l];
                }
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
    if (!finite_ray(ray)) return;
    const WideRay r(ray);
    const WatertightRay<float> wr(ray);
    const BlockRay br(wr);
    const float tmin = ray.tmin, tmax = ray.tmax;
    constexpr float widen = 2.0f * gamma_bound<float>(3);
    const float box_tmax = tmax * (tmax < 0.0f ? 1.0f - widen : 1.0f + widen);
    const vf org[3] = {L::set1(r.org[0]), L::set1(r.org[1]), L::set1(r.org[2])};
    const vf inv[3] = {L::set1(r.inv[0]), L::set1(r.inv[1]), L::set1(r.inv[2])};
    const vf vtmin = L::set1(tmin), vtmax = L::set1(box_tmax);
    // As in wide_kernel: at most N - 1 pushed per node on a path of max_tree_depth + 1 nodes.
    std::uint32_t stack[(N - 1) * (max_tree_depth + 1) + 1];
    std::size_t size = 0;
    std::uint32_t word = 0;
    for (;;) {
        if (!wide::is_leaf(word)) {
            const Node& node = nodes[word];
            vf tn;
            unsigned mask = hit_children<L>(node, r, org, inv, vtmin, vtmax, tn);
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
                leaf_test(br, wr, blocks[b], tmin, tmax, h);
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
    if (!finite_ray(ray)) return;
    const WideRay r(ray);
    constexpr float widen = 2.0f * gamma_bound<float>(3);
    const vf org[3] = {L::set1(r.org[0]), L::set1(r.org[1]), L::set1(r.org[2])};
    const vf inv[3] = {L::set1(r.inv[0]), L::set1(r.inv[1]), L::set1(r.inv[2])};
    const vf vtmin = L::set1(ray.tmin);
    using Entry = StackEntry;
    Entry stack[(N - 1) * (max_tree_depth + 1) + N];
    std::size_t size = 0;
    std::uint32_t word = 0;
    float box_tmax = ray.tmax * (ray.tmax < 0.0f ? 1.0f - widen : 1.0f + widen);
    for (;;) {
        if (!wide::is_leaf(word)) {
            const Node& node = nodes[word];
            vf tn;
            unsigned mask = hit_children<L>(node, r, org, inv, vtmin, L::set1(box_tmax), tn);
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
            box_tmax = ray.tmax * (ray.tmax < 0.0f ? 1.0f - widen : 1.0f + widen);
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
