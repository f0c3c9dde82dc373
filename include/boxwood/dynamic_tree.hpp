#pragma once
// A dynamic AABB tree for broad phase: boxes come, go and move one at a time, and the tree answers box
// queries, ray queries and all overlapping pairs.
//
// References: the dynamic bounding volume tree of Bullet (btDbvt) and Box2D (b2DynamicTree, E. Catto):
// leaves hold boxes fattened by a margin so that small moves cost nothing, and each change is repaired
// locally along the path to the root. Insertion picks the sibling that minimises the total area added to
// the tree, found by branch and bound over the tree with inherited costs (J. Bittner, M. Hapala, V. Havran,
// "Incremental BVH Construction for Ray Tracing", Computers & Graphics 47, 2015, section 3; Box2D v3's
// b2FindBestSibling): making node s the new leaf's sibling costs A(s u L) plus, for every ancestor a of s,
// A(a u L) - A(a); anything strictly below s costs at least that inherited sum plus A(s u L) - A(s) plus
// A(L), which prunes it (measured: this bound, rather than inherited + A(L), made moves ~1.5x faster).
// Best-first by that bound, the search stops when the next bound cannot beat the best cost found.
// Heights are kept logarithmic by Box2D v2's AVL-style rotation at every node on the repaired path whose
// children's heights differ by more than one, repeated until they differ by at most one (see balance()),
// so sorted or nested insertions (which would make a naive tree a list) stay shallow.
//
// Handles are leaf node indices: stable for the leaf's lifetime (rotations and rebuild_optimal move only
// inner nodes) and reused, through a free list, after remove(). Queries are const and may run from several
// threads at once; changes need exclusive access.
#include <algorithm>
#include <cmath>
#include <cstddef>
#include <cstdint>
#include <limits>
#include <span>
#include <stdexcept>
#include <string>
#include <utility>
#include <vector>

#include "boxwood/build/binned_sah.hpp"
#include "boxwood/math/aabb.hpp"
#include "boxwood/math/ray.hpp"
#include "boxwood/math/ray_box.hpp"
#include "boxwood/overlap.hpp"
#include "boxwood/parallel/thread_pool.hpp"

namespace boxwood {

template <class T>
class DynamicTree {
public:
    using Handle = std::uint32_t;

    struct Config {
        // Added to every side of a box when it is (re)inserted, in scene units (finite, >= 0): a move that
        // stays inside the fattened box only updates the leaf's own box.
        T margin = T(0.1);
    };

    explicit DynamicTree(const Config& config = {}) : config_(config) {
        if (!(config.margin >= T(0)) || !std::isfinite(config.margin))
            throw std::invalid_argument("margin must be finite and >= 0");
    }

    // Adds a box and returns its handle. Throws std::invalid_argument for a box that is not finite or has
    // lo > hi.
    Handle insert(const Aabb<T>& box, std::uint64_t user_data = 0) {
        check_box(box);
        const Handle leaf = allocate();
        Node& n = nodes_[leaf];
        n.tight = box;
        n.box = fatten(box);
        n.height = 0;
        n.user = user_data;
        n.child[0] = n.child[1] = none;
        insert_leaf(leaf);
        ++size_;
        return leaf;
    }

    // Removes a box; its handle becomes invalid (and may be returned by a later insert).
    void remove(Handle h) {
        check_handle(h);
        remove_leaf(h);
        release(h);
        --size_;
    }

    // Moves a box. Inside the fattened box only the leaf's box changes (returns false); otherwise the leaf
    // is taken out and inserted again with a new fattened box (returns true).
    bool move(Handle h, const Aabb<T>& box) {
        check_handle(h);
        check_box(box);
        Node& n = nodes_[h];
        n.tight = box;
        if (n.box.contains(box)) return false;
        remove_leaf(h);
        nodes_[h].box = fatten(box);
        insert_leaf(h);
        return true;
    }

    [[nodiscard]] const Aabb<T>& box(Handle h) const { check_handle(h); return nodes_[h].tight; }
    [[nodiscard]] const Aabb<T>& fat_box(Handle h) const { check_handle(h); return nodes_[h].box; }
    [[nodiscard]] std::uint64_t user_data(Handle h) const { check_handle(h); return nodes_[h].user; }
    [[nodiscard]] std::size_t size() const { return size_; }
    [[nodiscard]] bool empty() const { return size_ == 0; }
    // Height of the tree: 0 for a single leaf, -1 when empty.
    [[nodiscard]] int height() const { return root_ == none ? -1 : nodes_[root_].height; }
    [[nodiscard]] const Config& config() const { return config_; }

    // Calls visit(handle) for every box that overlaps `box` (closed boxes: touching counts); visit returns
    // true to go on, false to stop.
    template <class Visit>
    void query(const Aabb<T>& box, Visit&& visit) const {
        if (root_ == none) return;
        std::vector<std::uint32_t> stack{root_};
        while (!stack.empty()) {
            const Node& n = nodes_[stack.back()];
            const std::uint32_t i = stack.back();
            stack.pop_back();
            if (!detail::boxes_overlap(n.box, box)) continue;
            if (n.height == 0) {
                if (detail::boxes_overlap(n.tight, box) && !visit(Handle{i})) return;
                continue;
            }
            stack.push_back(n.child[1]);
            stack.push_back(n.child[0]);
        }
    }

    // Calls hit(handle, t) for every box that `ray` enters within [tmin, tmax] (t: the entry distance,
    // clipped to tmin; the test is ray_box.hpp's conservative one). hit returns the new tmax: ray.tmax to
    // collect everything, t to keep only what is nearer, anything below tmin to stop.
    template <class Hit>
    void raycast(const Ray<T>& ray, Hit&& hit) const {
        constexpr T inf = std::numeric_limits<T>::infinity();
        if (root_ == none) return;
        const RayBoxPrecomputed<T> rb(ray);
        T tmax = ray.tmax;
        std::vector<std::uint32_t> stack{root_};
        while (!stack.empty()) {
            const std::uint32_t i = stack.back();
            stack.pop_back();
            const Node& n = nodes_[i];
            if (intersect_box(rb, n.box, ray.tmin, tmax) == inf) continue;
            if (n.height == 0) {
                const T t = intersect_box(rb, n.tight, ray.tmin, tmax);
                if (t != inf) {
                    tmax = hit(Handle{i}, t);
                    if (!(tmax >= ray.tmin)) return;
                }
                continue;
            }
            stack.push_back(n.child[1]);
            stack.push_back(n.child[0]);
        }
    }

    // Every pair of boxes that overlap (closed boxes), each once as (smaller handle, larger handle), sorted.
    // One traversal of the tree against itself, pruned by the fattened boxes.
    [[nodiscard]] std::vector<std::pair<Handle, Handle>> pairs() const {
        std::vector<std::pair<Handle, Handle>> out;
        if (root_ == none) return out;
        std::vector<std::pair<std::uint32_t, std::uint32_t>> stack{{root_, root_}};
        while (!stack.empty()) {
            const auto [a, b] = stack.back();
            stack.pop_back();
            const Node &na = nodes_[a], &nb = nodes_[b];
            if (a == b) {
                if (na.height == 0) continue;
                const std::uint32_t l = na.child[0], r = na.child[1];
                stack.push_back({l, l});
                stack.push_back({r, r});
                if (detail::boxes_overlap(nodes_[l].box, nodes_[r].box)) stack.push_back({l, r});
                continue;
            }
            if (!detail::boxes_overlap(na.box, nb.box)) continue;
            if (na.height == 0 && nb.height == 0) {
                if (detail::boxes_overlap(na.tight, nb.tight)) out.push_back({std::min(a, b), std::max(a, b)});
                continue;
            }
            // Descend into the inner node, the bigger one when both are inner.
            const bool split_a = nb.height == 0 || (na.height != 0 && na.box.half_area() >= nb.box.half_area());
            const Node& s = split_a ? na : nb;
            const std::uint32_t other = split_a ? b : a;
            stack.push_back({s.child[0], other});
            stack.push_back({s.child[1], other});
        }
        std::sort(out.begin(), out.end());
        return out;
    }

    // Rebuilds every inner node with the binned SAH builder over the leaves' fattened boxes (leaves of one
    // box each); handles are kept. Threads: the pool's, or the caller's alone when pool is null.
    void rebuild_optimal(ThreadPool* pool = nullptr) {
        if (root_ == none) return;
        std::vector<Handle> leaves;
        leaves.reserve(size_);
        for (std::uint32_t i = 0; i < nodes_.size(); ++i) {
            if (nodes_[i].height == 0) leaves.push_back(i);
            else if (nodes_[i].height > 0) release(i);
        }
        std::vector<Aabb<T>> boxes(leaves.size());
        for (std::size_t k = 0; k < leaves.size(); ++k) boxes[k] = nodes_[leaves[k]].box;
        typename BinnedSahBuilder<T>::Config cfg;
        cfg.max_leaf_size = 1;
        const BinaryBvh<T> bvh = BinnedSahBuilder<T>::build(boxes, cfg, pool);
        // Builder node j becomes node id[j]; children come after their parent in the builder's layout, so
        // one forward pass links and one backward pass sets heights.
        std::vector<std::uint32_t> id(bvh.nodes.size());
        for (std::size_t j = 0; j < bvh.nodes.size(); ++j) {
            const BinaryNode<T>& b = bvh.nodes[j];
            id[j] = b.is_leaf() ? leaves[bvh.prim_ids[b.index]] : allocate();
        }
        root_ = id[0];
        nodes_[root_].parent = none;
        for (std::size_t j = 0; j < bvh.nodes.size(); ++j) {
            const BinaryNode<T>& b = bvh.nodes[j];
            if (b.is_leaf()) continue;
            Node& n = nodes_[id[j]];
            n.box = b.bounds();
            for (int s = 0; s < 2; ++s) {
                n.child[s] = id[b.index + std::uint32_t(s)];
                nodes_[n.child[s]].parent = id[j];
            }
        }
        for (std::size_t j = bvh.nodes.size(); j-- > 0;) {
            Node& n = nodes_[id[j]];
            n.height = bvh.nodes[j].is_leaf() ? 0 : 1 + std::max(nodes_[n.child[0]].height, nodes_[n.child[1]].height);
        }
    }

    // The tree's invariants, for tests: parent links, heights, every box containing its children's (and a
    // leaf's fattened box its own box), the leaf count. Returns an empty string, or the first problem.
    [[nodiscard]] std::string check() const {
        auto fail = [](const std::string& what, std::uint32_t i) { return what + " at node " + std::to_string(i); };
        if (root_ == none) return size_ == 0 ? "" : "no root but size " + std::to_string(size_);
        if (nodes_[root_].parent != none) return fail("root has a parent", root_);
        std::size_t leaves = 0, visited = 0;
        std::vector<std::uint32_t> stack{root_};
        while (!stack.empty()) {
            if (++visited > nodes_.size()) return "a node is reached twice";
            const std::uint32_t i = stack.back();
            stack.pop_back();
            const Node& n = nodes_[i];
            if (n.height < 0) return fail("a freed node is in the tree", i);
            if (n.height == 0) {
                if (!n.box.contains(n.tight)) return fail("fattened box does not contain the box", i);
                ++leaves;
                continue;
            }
            for (std::uint32_t c : n.child) {
                if (c >= nodes_.size()) return fail("child out of range", i);
                if (nodes_[c].parent != i) return fail("child's parent link is wrong", i);
                if (!n.box.contains(nodes_[c].box)) return fail("box does not contain a child's", i);
                stack.push_back(c);
            }
            if (n.height != 1 + std::max(nodes_[n.child[0]].height, nodes_[n.child[1]].height))
                return fail("height is wrong", i);
        }
        if (leaves != size_) return "tree has " + std::to_string(leaves) + " leaves, size " + std::to_string(size_);
        return "";
    }

private:
    static constexpr std::uint32_t none = 0xFFFFFFFFu;
    static constexpr std::size_t max_rotations = 4096;  // per balance() call

    struct Node {
        Aabb<T> box;            // inner: union of the children's; leaf: the fattened box
        Aabb<T> tight;          // leaf: the box as last given
        std::uint32_t parent = none;  // free node: next free
        std::uint32_t child[2] = {none, none};
        std::int32_t height = -1;     // 0 leaf, > 0 inner, -1 free
        std::uint64_t user = 0;
    };

    struct SiblingEntry {
        T bound;      // lower bound of the cost of any sibling in this subtree (see best_sibling)
        T inherited;  // sum over the node's ancestors of the area each would grow by
        T direct;     // A(node u leaf)
        std::uint32_t node;
        bool operator<(const SiblingEntry& o) const { return bound > o.bound; }  // a min-heap by bound
    };

    void check_handle(Handle h) const {
        if (h >= nodes_.size() || nodes_[h].height != 0)
            throw std::invalid_argument("handle " + std::to_string(h) + " is not a box in the tree");
    }
    static void check_box(const Aabb<T>& b) {
        if (!is_finite(b.lo) || !is_finite(b.hi) || b.is_empty())
            throw std::invalid_argument("box must be finite with lo <= hi");
    }
    [[nodiscard]] Aabb<T> fatten(const Aabb<T>& b) const {
        const Vec3<T> m(config_.margin);
        return {b.lo - m, b.hi + m};
    }

    std::uint32_t allocate() {
        if (free_ == none) {
            nodes_.emplace_back();
            return static_cast<std::uint32_t>(nodes_.size() - 1);
        }
        const std::uint32_t i = free_;
        free_ = nodes_[i].parent;
        nodes_[i] = Node{};
        return i;
    }
    void release(std::uint32_t i) {
        nodes_[i].height = -1;
        nodes_[i].parent = free_;
        free_ = i;
    }

    // Branch and bound for the cheapest sibling (see the header comment), best-first by lower bound.
    std::uint32_t best_sibling(const Aabb<T>& box) {
        const T leaf_area = box.half_area();
        std::uint32_t best = root_;
        T best_cost = std::numeric_limits<T>::infinity();
        const T root_direct = merge(nodes_[root_].box, box).half_area();
        heap_.clear();
        heap_.push_back({root_direct + std::min(leaf_area - nodes_[root_].box.half_area(), T(0)), T(0), root_direct, root_});
        while (!heap_.empty()) {
            std::pop_heap(heap_.begin(), heap_.end());
            const SiblingEntry e = heap_.back();
            heap_.pop_back();
            if (e.bound >= best_cost) break;
            const Node& n = nodes_[e.node];
            const T cost = e.direct + e.inherited;
            if (cost < best_cost) {
                best_cost = cost;
                best = e.node;
            }
            if (n.height == 0) continue;
            const T inherited = cost - n.box.half_area();
            if (inherited + leaf_area >= best_cost) continue;
            for (std::uint32_t c : n.child) {
                const T area = nodes_[c].box.half_area(), direct = merge(nodes_[c].box, box).half_area();
                // The child itself costs inherited + direct; anything below it at least
                // inherited + (direct - area) + leaf_area.
                const T bound = inherited + direct + std::min(leaf_area - area, T(0));
                if (bound >= best_cost) continue;
                heap_.push_back({bound, inherited, direct, c});
                std::push_heap(heap_.begin(), heap_.end());
            }
        }
        return best;
    }

    void insert_leaf(std::uint32_t leaf) {
        if (root_ == none) {
            root_ = leaf;
            nodes_[leaf].parent = none;
            return;
        }
        const std::uint32_t sibling = best_sibling(nodes_[leaf].box);
        const std::uint32_t old_parent = nodes_[sibling].parent;
        const std::uint32_t p = allocate();
        Node& np = nodes_[p];
        np.parent = old_parent;
        np.box = merge(nodes_[sibling].box, nodes_[leaf].box);
        np.height = nodes_[sibling].height + 1;
        np.child[0] = sibling;
        np.child[1] = leaf;
        nodes_[sibling].parent = p;
        nodes_[leaf].parent = p;
        if (old_parent == none)
            root_ = p;
        else
            replace_child(old_parent, sibling, p);
        repair_upwards(p);  // from the new parent itself: it may be the unbalanced one (a new root)
    }

    void remove_leaf(std::uint32_t leaf) {
        if (leaf == root_) {
            root_ = none;
            return;
        }
        const std::uint32_t p = nodes_[leaf].parent, g = nodes_[p].parent;
        const std::uint32_t sibling = nodes_[p].child[0] == leaf ? nodes_[p].child[1] : nodes_[p].child[0];
        nodes_[sibling].parent = g;
        if (g == none)
            root_ = sibling;
        else
            replace_child(g, p, sibling);
        release(p);
        repair_upwards(g);
    }

    void replace_child(std::uint32_t parent, std::uint32_t old_child, std::uint32_t new_child) {
        Node& n = nodes_[parent];
        n.child[n.child[0] == old_child ? 0 : 1] = new_child;
    }

    // Balances, refits and re-heights every node from i up to the root.
    void repair_upwards(std::uint32_t i) {
        while (i != none) {
            refit_node(i);  // a child changed: the balance test needs the new heights
            i = balance(i);
            i = nodes_[i].parent;
        }
    }

    [[nodiscard]] bool unbalanced(std::uint32_t a) const {
        const Node& n = nodes_[a];
        if (n.height < 2) return false;
        const int diff = nodes_[n.child[1]].height - nodes_[n.child[0]].height;
        return diff < -1 || diff > 1;
    }

    // Restores |height(left) - height(right)| <= 1 in the subtree at a, whose children are balanced, and
    // returns the node now at a's place. One rotation (rotate below) fixes a difference of two, as in an
    // AVL tree; but a cost-driven insertion may hang a leaf beside a tall subtree, so the difference can be
    // larger. Then the rotation is repeated, each time first re-balancing the node it moved down (whose
    // subtree is smaller): an explicit stack of the nodes still to settle, deepest last.
    std::uint32_t balance(std::uint32_t a) {
        std::vector<std::uint32_t>& stack = balance_stack_;
        stack.assign(1, a);
        std::uint32_t top = a;
        // A fuse, never reached in the tests: rotations only ever improve the shape, so stopping early
        // leaves a valid (if less balanced) tree.
        std::size_t rotations = 0;
        while (!stack.empty()) {
            const std::uint32_t x = stack.back();
            if (!unbalanced(x) || rotations > max_rotations) {
                stack.pop_back();
                if (stack.empty()) top = x;
                else refit_node(stack.back());  // its child x may have changed
                continue;
            }
            const std::uint32_t c = rotate(x);
            ++rotations;
            stack.back() = c;
            stack.push_back(x);
        }
        return top;
    }

    void refit_node(std::uint32_t i) {
        Node& n = nodes_[i];
        const Node &l = nodes_[n.child[0]], &r = nodes_[n.child[1]];
        n.height = 1 + std::max(l.height, r.height);
        n.box = merge(l.box, r.box);
    }

    // Box2D v2's rotation (b2DynamicTree::Balance): the taller child c of a takes a's place; c's taller
    // child stays with c, its shorter one replaces c under a. Returns c, whose children are now a and the
    // kept one.
    std::uint32_t rotate(std::uint32_t a) {
        Node& na = nodes_[a];
        const int diff = nodes_[na.child[1]].height - nodes_[na.child[0]].height;
        const int s = diff > 0 ? 1 : 0;  // side of the taller child
        const std::uint32_t c = na.child[s];
        Node& nc = nodes_[c];
        const std::uint32_t f = nc.child[0], g = nc.child[1];
        const bool f_taller = nodes_[f].height > nodes_[g].height;
        const std::uint32_t keep = f_taller ? f : g, give = f_taller ? g : f;
        nc.parent = na.parent;
        if (nc.parent == none)
            root_ = c;
        else
            replace_child(nc.parent, a, c);
        nc.child[0] = a;
        nc.child[1] = keep;
        na.parent = c;
        na.child[s] = give;
        nodes_[give].parent = a;
        refit_node(a);
        refit_node(c);
        return c;
    }

    Config config_;
    std::vector<Node> nodes_;
    std::uint32_t root_ = none;
    std::uint32_t free_ = none;
    std::size_t size_ = 0;
    std::vector<std::uint32_t> balance_stack_;  // balance()'s scratch
    std::vector<SiblingEntry> heap_;  // best_sibling's scratch, kept to avoid an allocation per insert
};

}  // namespace boxwood
