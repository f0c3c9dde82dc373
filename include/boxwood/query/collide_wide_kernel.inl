// The wide collide walk (query/collide_wide.hpp), included once per kernel namespace after its Frame,
// overlap_children and placed_children, with BOXWOOD_COLLIDE_TARGET naming the namespace's target.
// No include guard: meant to be included several times.

// Pushes (in the order first_contact wants, see order_for_contact) the surviving child pairs of p, which is
// not two leaves: of a's node when it is inner and b's is a leaf or smaller, else of b's node; for a node of
// a self-collision against itself, its children's pairs.
template <class Push>
BOXWOOD_COLLIDE_TARGET inline void expand(const WideCollideInputs& in, const Frame& frame, const WideCollidePair& p,
                                          Push&& push) {
    WideCollidePair kids[8];
    int n = 0;
    if (in.self && p.a == p.b) {
        // One inner node of the tree against itself: each child against itself, and each pair of distinct
        // children whose boxes overlap once (pushed as they come: up to 36 pairs).
        const WideNode<8>& node = in.a[p.a];
        const unsigned valid = valid_lanes(node);
        for (unsigned m = valid; m; m &= m - 1) {
            const unsigned k = unsigned(__builtin_ctz(m));
            WideCollidePair c;
            c.a = c.b = node.child[k];
            for (int r = 0; r < 6; ++r) c.box_a[r] = c.box_b[r] = node.bounds[r][k];
            push(c);
            for (unsigned o = overlap_children(node, c.box_a) & ((1u << k) - 1u); o; o &= o - 1) {
                const unsigned j = unsigned(__builtin_ctz(o));
                WideCollidePair d = c;
                d.a = node.child[j];
                for (int r = 0; r < 6; ++r) d.box_a[r] = node.bounds[r][j];
                push(d);
            }
        }
        return;
    }
    if (!wide::is_leaf(p.a) && (wide::is_leaf(p.b) || half_area6(p.box_a) >= half_area6(p.box_b))) {
        const WideNode<8>& node = in.a[p.a];
        for (unsigned m = overlap_children(node, p.box_b); m; m &= m - 1) {
            const unsigned l = unsigned(__builtin_ctz(m));
            WideCollidePair& c = kids[n++];
            c.a = node.child[l];
            c.b = p.b;
            for (int r = 0; r < 6; ++r) c.box_a[r] = node.bounds[r][l];
            std::memcpy(c.box_b, p.box_b, sizeof c.box_b);
        }
    } else {
        const WideNode<8>& node = in.b[p.b];
        alignas(32) float placed[6][8];
        const unsigned mask = in.frame->identity ? overlap_children(node, p.box_a)
                                                 : placed_children(node, frame, p.box_a, placed);
        for (unsigned m = mask; m; m &= m - 1) {
            const unsigned l = unsigned(__builtin_ctz(m));
            WideCollidePair& c = kids[n++];
            c.a = p.a;
            c.b = node.child[l];
            std::memcpy(c.box_a, p.box_a, sizeof c.box_a);
            for (int r = 0; r < 6; ++r) c.box_b[r] = in.frame->identity ? node.bounds[r][l] : placed[r][l];
        }
    }
    if (in.first_only && n > 1) order_for_contact(kids, n);
    for (int k = 0; k < n; ++k) push(kids[k]);
}

// One breadth-first step over `from` into `to` (leaf pairs carried over); false when nothing was opened.
BOXWOOD_COLLIDE_TARGET inline bool expand_frontier(const WideCollideInputs& in, const std::vector<WideCollidePair>& from,
                                                   std::vector<WideCollidePair>& to) {
    const Frame frame(*in.frame);
    bool opened = false;
    for (const WideCollidePair& p : from) {
        if (wide::is_leaf(p.a) && wide::is_leaf(p.b)) {
            to.push_back(p);
            continue;
        }
        opened = true;
        expand(in, frame, p, [&](const WideCollidePair& c) { to.push_back(c); });
    }
    return opened;
}

// The pairs below `start`, depth first, into out; `stack` is scratch.
BOXWOOD_COLLIDE_TARGET inline void walk(const WideCollideInputs& in, const WideCollidePair& start,
                                        std::vector<ContactPair>& out, std::vector<WideCollidePair>& stack) {
    const Frame frame(*in.frame);
    stack.clear();
    stack.push_back(start);
    while (!stack.empty()) {
        if (in.first_only && in.stop->load(std::memory_order_relaxed)) return;
        const WideCollidePair p = stack.back();
        stack.pop_back();
        if (wide::is_leaf(p.a) && wide::is_leaf(p.b)) {
            if (in.leaves->leaf_pair(p, out)) return;
            continue;
        }
        expand(in, frame, p, [&](const WideCollidePair& c) { stack.push_back(c); });
    }
}
