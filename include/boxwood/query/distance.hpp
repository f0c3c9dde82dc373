#pragma once
// The minimum distance between two meshes, with the closest points and the triangles they lie on.
//
// Branch and bound over node pairs (E. Larsen, S. Gottschalk, M. Lin, D. Manocha, "Fast Proximity Queries
// with Swept Sphere Volumes", 1999, as in PQP): a priority queue of node pairs keyed by a lower bound of the
// distance of any triangle pair below them; the nearest pair is opened first (the larger box, as in
// collide), leaf pairs are settled with the exact triangle_distance, and a pair whose bound exceeds the best
// distance so far is dropped with everything after it in the queue.
//
// Bounds. The first bound of a pair is the distance between a's node box and the box around b's
// transformed node box in a's frame (conservative, so the bound stays a bound). When the meshes are far
// apart relative to a node's size that bound is loose: the distance between facing surfaces is nearly
// flat (d + lateral^2 / 2d), so the boxes' slack across the gap decides how many pairs must be opened (two
// 69k-triangle bunnies one diagonal apart: 9035 node pairs popped, 2534 leaf pairs). So the search also
// bounds pairs in a "view frame": an orthonormal frame whose first axis is the direction between the
// closest points of the best pair so far (found first by a few greedy descents, then turned to each new
// best pair whose direction differs). There a node's box is
//  - the exact box of its vertices (b's placed by `b_to_a`) for nodes small next to the best distance and
//    with few triangles (view_node_*), cached per search task: surface patches near the closest points are
//    nearly perpendicular to the first axis, so these boxes are thin across the gap;
//  - else the box around its own box turned into the view frame, tightened to its children's once the
//    node has been opened (refine), and queued pairs are bounded again when popped.
// Both boxes of a pair are in one orthonormal frame, so their distance bounds the distance of what they
// hold for any invertible affine `b_to_a` (rounding covered by a per-mesh pad); the larger of the two
// bounds is kept. The triangles of a leaf pair are screened the same way before the exact test, and then by
// the distance of each one's vertices to the other's plane (plane_separation_squared), which settles most
// pairs of nearly touching surfaces that their boxes cannot. Where the
// boxes in a's frame overlap (bound 0), or the nodes are large next to the best distance, the view frame
// is skipped: it rarely helps there and costs more than it saves when the meshes touch.
//
// Parallelism: the top of the traversal is expanded into about `task_pairs_per_thread` pairs per thread,
// run nearest first as independent branch-and-bound searches that share the best distance found so far.
// The distance is the same whatever the threads; among pairs at exactly the same distance the smallest
// (prim_a, prim_b) is reported, except when the meshes intersect (distance 0), where the search stops at
// the first intersecting pair found.
#include <algorithm>
#include <array>
#include <atomic>
#include <cmath>
#include <cstddef>
#include <cstdint>
#include <limits>
#include <memory>
#include <mutex>
#include <queue>
#include <utility>
#include <vector>

#include "boxwood/query/collide.hpp"

namespace boxwood {

// point_a lies on a's triangle prim_a, point_b on b's triangle prim_b, both in a's frame;
// distance = |point_a - point_b|. Empty meshes: distance = +inf and invalid ids.
template <class T>
struct MeshDistance {
    T distance = std::numeric_limits<T>::infinity();
    Vec3<T> point_a, point_b;
    std::uint32_t prim_a = invalid_id, prim_b = invalid_id;
};

struct MeshDistanceConfig {
    // Node pairs the top of the search is split into for the pool, per pool thread (default 16; unit:
    // pairs). Ignored without a pool.
    std::size_t task_pairs_per_thread = 16;
    // Where the root boxes do not overlap, the node pairs one thread pops before the pool's tasks start
    // (default 1024): most such searches end sooner (two bunnies or armadillos 0.5-2 diagonals apart: 250-700),
    // and the tasks start only where it did not end, from the best distance it found. 0: the tasks from the
    // start. Ignored without a pool.
    std::size_t solo_pairs = 1024;
};

namespace detail {

template <class T>
[[nodiscard]] inline T box_box_distance_squared(const Aabb<T>& a, const Aabb<T>& b) {
    const Vec3<T> d = max(max(a.lo - b.hi, b.lo - a.hi), Vec3<T>(T(0)));
    return dot(d, d);
}

// Node id -> box, in pages of nodes allocated when first touched; one per search task, so no locks.
template <class T>
class NodeBoxCache {
public:
    enum class State : std::uint8_t { unknown, box, too_big };
    static constexpr unsigned page_shift = 8;
    struct Page {
        // Node k's box as lo.xyz, hi.xyz, left uninitialised (a page is allocated per touch): read only where
        // the state is `box`, or where `refined` is set: a box around the node's points tighter than its
        // turned box (from its children's, see DistanceSearch::refine).
        std::array<T, std::size_t(6) << page_shift> coords;
        std::array<State, std::size_t(1) << page_shift> state{};
        std::array<bool, std::size_t(1) << page_shift> refined{};

        [[nodiscard]] Aabb<T> box(std::size_t k) const {
            const T* c = &coords[6 * k];
            return {{c[0], c[1], c[2]}, {c[3], c[4], c[5]}};
        }
        void set(std::size_t k, const Aabb<T>& b) {
            T* c = &coords[6 * k];
            c[0] = b.lo.x, c[1] = b.lo.y, c[2] = b.lo.z, c[3] = b.hi.x, c[4] = b.hi.y, c[5] = b.hi.z;
        }
    };

    explicit NodeBoxCache(std::size_t nodes) : pages_((nodes >> page_shift) + 1) {}

    [[nodiscard]] Page& page(std::uint32_t node) {
        std::unique_ptr<Page>& p = pages_[node >> page_shift];
        if (!p) p.reset(new Page);  // default-initialised: coords are not written
        return *p;
    }
    void clear() {
        for (auto& p : pages_)
            if (p) p->state.fill(State::unknown), p->refined.fill(false);
    }

private:
    std::vector<std::unique_ptr<Page>> pages_;
};

template <class T>
class DistanceSearch {
public:
    DistanceSearch(const MeshBvh<T>& a, const MeshBvh<T>& b, const Transform<T>& b_to_a)
        : a_(a), b_(b), placed_(b, b_to_a) {
        const std::array<T, 3> pads = rounding_pads(a, b, b_to_a);
        pad_a_ = pads[0], pad_placed_ = pads[1], pad_b_ = pads[2];
    }

    [[nodiscard]] MeshDistance<T> run(const MeshDistanceConfig& config, ThreadPool* pool) {
        if (a_.bvh.empty() || b_.bvh.empty()) return {};
        Task first(a_, b_);
        // Root boxes that overlap: the meshes may touch, and one thread's search (contact_order first) usually
        // reaches an intersecting leaf pair within a few hundred pairs. With a pool that search comes first,
        // within a budget: where it finds a contact the answer is 0 and no task is started (two armadillos
        // touching, 2 threads: 45.6 -> 14 us by this alone); elsewhere it leaves its best distance
        // as the pooled search's first bound. On one thread it is the whole search (see descend).
        const Entry root = entry(0, 0, nullptr);
        if (pool && root.bound == T(0)) {
            if (search(root, first, touch_budget) || best_d2_.load(std::memory_order_relaxed) == T(0)) return result();
        }
        descend(first, pool != nullptr);
        // Apart, most searches are over within a few hundred pairs, and the pooled tasks would each project
        // again the triangles one task has already projected into its view frame (bunny, 1 diagonal apart:
        // 131 us on one thread, 145-224 us on two). So with a pool one thread searches first, within
        // config.solo_pairs; the pool starts only where that did not finish, from the best distance it found.
        if (pool && root.bound > T(0) && config.solo_pairs > 0 && search(root, first, config.solo_pairs)) return result();
        std::vector<Entry> frontier{root};
        const std::size_t target = pool ? pool->size() * config.task_pairs_per_thread : 0;
        while (frontier.size() < target) {
            std::vector<Entry> next;
            bool opened = false;
            for (const Entry& e : frontier) {
                if (is_leaf_pair(e)) next.push_back(e);
                else opened = true, expand(e, nullptr, [&](const Entry& c) { next.push_back(c); });
            }
            frontier = std::move(next);
            if (!opened) break;
        }
        std::sort(frontier.begin(), frontier.end(), [](const Entry& x, const Entry& y) { return Farther{}(y, x); });
        if (!pool) {
            for (const Entry& e : frontier) search(e, first);  // the descents' view boxes stay useful
        } else {
            // One task state per worker, which takes the next pair nearest first: its view boxes carry over.
            std::atomic<std::size_t> next{0};
            parallel_for(pool, 0, std::min(pool->size(), frontier.size()), 1, [&](std::size_t s, std::size_t e) {
                for (std::size_t w = s; w < e; ++w) {
                    Task task(a_, b_);
                    for (std::size_t i; (i = next.fetch_add(1, std::memory_order_relaxed)) < frontier.size();)
                        search(frontier[i], task);
                }
            });
        }
        return result();
    }

private:
    [[nodiscard]] MeshDistance<T> result() const {
        MeshDistance<T> out = best_;
        out.distance = std::sqrt(best_d2_.load());
        return out;
    }

    // Node pairs popped by the pooled search's first, one-thread attempt where the root boxes overlap (see
    // run): two touching bunnies or armadillos took 100-170.
    static constexpr std::size_t touch_budget = 512;
    // Most triangles below a node whose view-frame box is computed (unit: triangle references); larger
    // nodes keep the box bound only. Each triangle is projected at most once per task.
    static constexpr std::uint32_t view_node_triangles = 256;
    // ... and only nodes whose box (largest extent; b's in a's frame) is at most this fraction of the best
    // distance so far: bigger ones gain little over their box bound.
    static constexpr T view_node_scale = T(0.15);
    // Pairs whose nodes are both at most this multiple of the best distance get a view-frame bound at all
    // (from the boxes turned into the view frame where they are not small): where the meshes touch, the
    // best distance soon drops below the nodes' size and the box bound alone is cheaper.
    static constexpr T view_turned_scale = T(1);
    // The frame is turned to the direction of a new best pair when that direction is farther than this
    // from the frame's first axis (cosine).
    static constexpr T view_turn_cos = T(0.995);
    // Greedy descents for a first upper bound and view frame (see descend).
    static constexpr int max_descents = 4;
    // Bounds are shrunk by a few ulps so that rounding never lifts one above the distance it bounds.
    static constexpr T bound_shrink = T(1) - T(8) * std::numeric_limits<T>::epsilon();
    // The view frame's rotation is orthonormal up to rounding, so its distances may be a few ulps long.
    static constexpr T view_shrink = T(1) - T(32) * std::numeric_limits<T>::epsilon();

    struct Entry {
        T bound;  // squared: no triangle pair below is nearer
        std::uint32_t i, j;
        // The order among equal bounds, lower first: the sum of the two boxes' half areas (b's in a's frame),
        // or for a bound of 0, contact_order.
        T size = T(0);
    };
    // Among equal bounds the lower `size` first. Where the meshes touch, many pairs have bound 0 (their boxes
    // overlap) and the search stops at the first intersecting leaf pair, so the order among them decides how
    // many pairs are opened before it: see contact_order.
    struct Farther {
        bool operator()(const Entry& x, const Entry& y) const {
            return x.bound > y.bound || (x.bound == y.bound && x.size > y.size);
        }
    };
    // A search task's own state: its view frame, the view-frame boxes it has computed, scratch space.
    struct Task {
        Task(const MeshBvh<T>& a, const MeshBvh<T>& b) : view_a(a.bvh.nodes.size()), view_b(b.bvh.nodes.size()) {}

        std::array<Vec3<T>, 3> view{};  // rows of the rotation into the view frame (orthonormal)
        Transform<T> view_of_a;         // a's frame to the view frame: the rotation `view`
        Transform<T> view_of_b;         // b's frame to the view frame: view x b_to_a
        bool view_on = false;
        NodeBoxCache<T> view_a, view_b;
        std::vector<Triangle<T>> scratch;
        std::vector<Aabb<T>> view_tri_a, view_tri_b;

        [[nodiscard]] Vec3<T> to_view(const Vec3<T>& p) const { return {dot(view[0], p), dot(view[1], p), dot(view[2], p)}; }
    };

    // Takes the frame whose first axis is along `d` (b's closest point minus a's), unless the task's frame
    // is close to it already or d is 0.
    void turn(Task& task, const Vec3<T>& d) const {
        const T len = length(d);
        if (!(len > T(0)) || !std::isfinite(len)) return;
        const Vec3<T> u = d * (T(1) / len);
        if (task.view_on && dot(u, task.view[0]) >= view_turn_cos) return;
        // v: u crossed with the axis it is least aligned with; w = u x v.
        const Vec3<T> au = abs(u);
        const Vec3<T> axis = au.x <= au.y && au.x <= au.z ? Vec3<T>{1, 0, 0}
                             : au.y <= au.z             ? Vec3<T>{0, 1, 0}
                                                        : Vec3<T>{0, 0, 1};
        const Vec3<T> v = normalize(cross(u, axis));
        task.view = {u, v, cross(u, v)};
        task.view_of_a.rows = task.view;
        task.view_of_b = task.view_of_a * placed_.transform();
        task.view_on = true;
        task.view_a.clear();
        task.view_b.clear();
    }

    // The box of a triangle in the view frame (a's, or b's already placed in a's frame), widened by `pad`.
    [[nodiscard]] static Aabb<T> view_box_of(const Task& task, const Triangle<T>& t, T pad) {
        Aabb<T> box;
        box.extend(task.to_view(t.p0));
        box.extend(task.to_view(t.p1));
        box.extend(task.to_view(t.p2));
        return widen(box, pad);
    }
    [[nodiscard]] static Aabb<T> widen(const Aabb<T>& box, T pad) { return {box.lo - Vec3<T>(pad), box.hi + Vec3<T>(pad)}; }
    // The box in the view frame of a leaf's vertices, b's placed in a's frame (b's through the composed map
    // view x b_to_a), widened by the rounding allowance.
    // (The extents are kept in locals, in a loop of its own: with Aabb::extend GCC left a call per vertex in
    // view_box's recursion, 17% of the search between meshes a diagonal apart.)
    [[nodiscard]] Aabb<T> leaf_view_box(const Task& task, bool of_b, const BinaryNode<T>& n) const {
        // The coordinates of task.to_view (a's) or of view_of_b.apply_point (b's): the same expressions.
        const std::array<Vec3<T>, 3>& rows = of_b ? task.view_of_b.rows : task.view;
        const Vec3<T> shift = of_b ? task.view_of_b.translation : Vec3<T>(T(0));
        const Triangle<T>* tris = (of_b ? b_.triangles : a_.triangles).data();
        T lo[3], hi[3];
        for (int r = 0; r < 3; ++r) lo[r] = std::numeric_limits<T>::infinity(), hi[r] = -std::numeric_limits<T>::infinity();
        for (std::uint32_t k = n.index; k < n.index + n.prim_count; ++k)
            for (const Vec3<T>* v : {&tris[k].p0, &tris[k].p1, &tris[k].p2})
                for (int r = 0; r < 3; ++r) {
                    const T c = of_b ? dot(rows[r], *v) + shift[r] : dot(rows[r], *v);
                    lo[r] = std::min(lo[r], c);
                    hi[r] = std::max(hi[r], c);
                }
        return widen(Aabb<T>{{lo[0], lo[1], lo[2]}, {hi[0], hi[1], hi[2]}}, of_b ? pad_b_ : pad_a_);
    }
    // Rounding allowances of the view-frame boxes, taken once per mesh (ulps of the scene's size). A view
    // coordinate of a point p of a's frame is a 3-term dot product with a unit vector: off by < 3.1 ulps of
    // |p|_1, bounded by the root box (pad_a_), or for b's placed points by mb = sum_r |M_r| |q| + |t_r|
    // (pad_placed_). b's nodes are projected through the composed map W = view x M, s = view x t, not from
    // the placed points fl(M q + t) the exact test sees: the placement (3 ulps), W and s (3 each) and
    // W q + s (4) are each off by at most their ulps of mb (pad_b_).
    [[nodiscard]] static std::array<T, 3> rounding_pads(const MeshBvh<T>& a, const MeshBvh<T>& b, const Transform<T>& m) {
        if (a.bvh.empty() || b.bvh.empty()) return {};
        const Vec3<T> pa = max(abs(a.bvh.nodes[0].lo), abs(a.bvh.nodes[0].hi));
        const Vec3<T> q = max(abs(b.bvh.nodes[0].lo), abs(b.bvh.nodes[0].hi));
        T mb = T(0);
        for (std::size_t r = 0; r < 3; ++r) mb += dot(abs(m.rows[r]), q) + std::abs(m.translation[r]);
        constexpr T eps = std::numeric_limits<T>::epsilon();
        return {T(4) * eps * (pa.x + pa.y + pa.z), T(4) * eps * mb, T(16) * eps * mb};
    }
    // The box of a node's vertices in the task's view frame (b's placed in a's frame), cached; the empty box
    // when more than `budget` triangles lie below it (counted down as the recursion projects them).
    [[nodiscard]] Aabb<T> view_box(Task& task, bool of_b, std::uint32_t node, std::uint32_t& budget) const {
        using State = typename NodeBoxCache<T>::State;
        auto& page = (of_b ? task.view_b : task.view_a).page(node);
        const std::size_t k = node & ((std::size_t(1) << NodeBoxCache<T>::page_shift) - 1);
        if (page.state[k] == State::box) return page.box(k);
        if (page.state[k] == State::too_big) return {};
        const BinaryNode<T>& n = (of_b ? b_.bvh : a_.bvh).nodes[node];
        Aabb<T> out;
        if (n.is_leaf()) {
            if (n.prim_count <= budget) {
                budget -= n.prim_count;
                out = leaf_view_box(task, of_b, n);
            }
        } else {
            const Aabb<T> left = view_box(task, of_b, n.index, budget);
            if (!left.is_empty()) {
                const Aabb<T> right = view_box(task, of_b, n.index + 1, budget);
                if (!right.is_empty()) out = merge(left, right);
            }
        }
        if (out.is_empty()) {
            page.state[k] = State::too_big;
        } else {
            page.set(k, out);
            page.state[k] = State::box;
        }
        return out;
    }

    // A node's box in the view frame: the box of its vertices when the node is small (see view_node_*) or
    // that box is known, else the refined box when there is one, else its own box turned into the view
    // frame (the exact extent of that box along each view axis).
    [[nodiscard]] Aabb<T> view_bounds(Task& task, bool of_b, std::uint32_t node, bool small) const {
        using State = typename NodeBoxCache<T>::State;
        auto& page = (of_b ? task.view_b : task.view_a).page(node);
        const std::size_t k = node & ((std::size_t(1) << NodeBoxCache<T>::page_shift) - 1);
        if (page.state[k] == State::box) return page.box(k);
        if (small && page.state[k] == State::unknown) {
            std::uint32_t budget = view_node_triangles;
            if (const Aabb<T> box = view_box(task, of_b, node, budget); !box.is_empty()) return box;
        }
        if (page.refined[k]) return page.box(k);
        const BinaryNode<T>& n = (of_b ? b_.bvh : a_.bvh).nodes[node];
        if (!of_b) return task.view_of_a.apply_box(n.bounds());
        return widen(task.view_of_b.apply_box(n.bounds()), pad_b_);
    }

    // Tightens the view box of an inner node that is not known exactly to what its children's boxes allow
    // (both hold all of its points): after a node is opened, the pairs it is still in bound tighter.
    void refine(Task& task, bool of_b, std::uint32_t node) const {
        using State = typename NodeBoxCache<T>::State;
        auto& page = (of_b ? task.view_b : task.view_a).page(node);
        const std::size_t k = node & ((std::size_t(1) << NodeBoxCache<T>::page_shift) - 1);
        if (page.state[k] == State::box) return;
        const std::uint32_t child = (of_b ? b_.bvh : a_.bvh).nodes[node].index;
        const Aabb<T> mine = view_bounds(task, of_b, node, false);
        const Aabb<T> kids = merge(view_bounds(task, of_b, child, false), view_bounds(task, of_b, child + 1, false));
        page.set(k, {max(mine.lo, kids.lo), min(mine.hi, kids.hi)});
        page.refined[k] = true;
    }

    // A node of a (its own box) or of b (its box placed in a's frame), with that box's half area: a node
    // pair's opened side changes, the other side's is made once for both children.
    struct Side {
        std::uint32_t node;
        Aabb<T> box;
        T half_area;
    };
    [[nodiscard]] Side side_a(std::uint32_t i) const {
        const Aabb<T> box = a_.bvh.nodes[i].bounds();
        return {i, box, box.half_area()};
    }
    [[nodiscard]] Side side_b(std::uint32_t j) const {
        const Aabb<T> box = placed_.box(j);
        return {j, box, box.half_area()};
    }
    [[nodiscard]] Entry entry(std::uint32_t i, std::uint32_t j, Task* task) const { return entry(side_a(i), side_b(j), task); }
    [[nodiscard]] Entry entry(const Side& sa, const Side& sb, Task* task) const {
        Entry e{box_box_distance_squared(sa.box, sb.box) * bound_shrink, sa.node, sb.node, sa.half_area + sb.half_area};
        if (e.bound == T(0)) e.size = contact_order(sa.box, sb.box, e.size);
        if (task && task->view_on && e.bound > T(0) && !prune(e.bound))
            e.bound = std::max(e.bound, view_bound(*task, sa.node, sa.box, sb.node, sb.box));
        return e;
    }
    // The order of a pair whose boxes overlap (bound 0): detail::contact_order (collide.hpp). Against the
    // smaller pairs first, by size alone, as before (measured on 84 placements of seven shared meshes against
    // a copy rotated about a random axis, shifted by up to 0.3 of the diagonal, a third of them scaled by 0.5;
    // 81 touch; 1 thread): popped node pairs, geometric mean 195 -> 77, most 171,376 -> 1,843 (the conference
    // room, where the smallest pairs were the flat boxes of its floors and walls); time 20.8 -> 8.5 us, most
    // 24.6 ms -> 0.32 ms. The exponents 1 and 1.5 gave 10.5 and 10.1 us.
    // The squared distance of the nodes' boxes in the view frame, or 0 where the nodes are too big for it.
    [[nodiscard]] T view_bound(Task& task, std::uint32_t i, std::uint32_t j) const {
        return view_bound(task, i, a_.bvh.nodes[i].bounds(), j, placed_.box(j));
    }
    [[nodiscard]] T view_bound(Task& task, std::uint32_t i, const Aabb<T>& box_a, std::uint32_t j, const Aabb<T>& box_b) const {
        const T best = best_d2_.load(std::memory_order_relaxed);
        const Vec3<T> xa = box_a.extent(), xb = box_b.extent();
        const T ma = std::max({xa.x, xa.y, xa.z}), mb = std::max({xb.x, xb.y, xb.z});
        if (std::max(ma, mb) * std::max(ma, mb) > view_turned_scale * view_turned_scale * best) return T(0);
        const T limit = view_node_scale * view_node_scale * best;
        auto small = [&](T m) { return m * m <= limit; };
        const Aabb<T> va = view_bounds(task, false, i, small(ma)), vb = view_bounds(task, true, j, small(mb));
        return box_box_distance_squared(va, vb) * view_shrink;
    }
    [[nodiscard]] bool is_leaf_pair(const Entry& e) const {
        return a_.bvh.nodes[e.i].is_leaf() && b_.bvh.nodes[e.j].is_leaf();
    }
    // Ties with the best are kept (for the deterministic choice among equal distances) unless it is 0.
    [[nodiscard]] bool prune(T bound) const {
        const T best = best_d2_.load(std::memory_order_relaxed);
        return bound > best || (best == T(0) && bound >= best);
    }

    template <class Push>
    void expand(const Entry& e, Task* task, Push&& push) const {
        const BinaryNode<T>& na = a_.bvh.nodes[e.i];
        const BinaryNode<T>& nb = b_.bvh.nodes[e.j];
        const bool open_a = placed_.open_first(na, nb);
        const Side kept = open_a ? side_b(e.j) : side_a(e.i);
        for (std::uint32_t k = 0; k < 2; ++k) {
            const Entry c = open_a ? entry(side_a(na.index + k), kept, task) : entry(kept, side_b(nb.index + k), task);
            if (!prune(c.bound)) push(c);
        }
        if (task && task->view_on && e.bound > T(0)) refine(*task, !open_a, open_a ? e.i : e.j);
    }

    void leaf_pair(const Entry& e, Task& task) {
        const BinaryNode<T>& na = a_.bvh.nodes[e.i];
        const BinaryNode<T>& nb = b_.bvh.nodes[e.j];
        const std::span<const Triangle<T>> tbs = placed_.leaf_triangles(nb, task.scratch);
        const bool view = task.view_on;
        if (view) {
            task.view_tri_a.resize(na.prim_count);
            task.view_tri_b.resize(nb.prim_count);
            for (std::uint32_t i = 0; i < na.prim_count; ++i) task.view_tri_a[i] = view_box_of(task, a_.triangles[na.index + i], pad_a_);
            for (std::uint32_t j = 0; j < nb.prim_count; ++j) task.view_tri_b[j] = view_box_of(task, tbs[j], pad_placed_);
        }
        Vec3<T> turn_to{};
        for (std::uint32_t i = na.index; i < na.index + na.prim_count; ++i) {
            const Triangle<T>& ta = a_.triangles[i];
            const Aabb<T> box_a = ta.bounds();
            for (std::uint32_t j = nb.index; j < nb.index + nb.prim_count; ++j) {
                const Triangle<T>& tb = tbs[j - nb.index];
                if (prune(box_box_distance_squared(box_a, tb.bounds()) * bound_shrink)) continue;
                if (view && prune(box_box_distance_squared(task.view_tri_a[i - na.index], task.view_tri_b[j - nb.index]) *
                                  view_shrink))
                    continue;
                if (prune(plane_separation_squared(ta, tb))) continue;
                const TriangleDistance<T> d = triangle_distance(ta, tb);
                if (offer(d, a_.bvh.prim_ids[i], b_.bvh.prim_ids[j])) turn_to = d.point_b - d.point_a;
            }
        }
        // After the loop: the triangle boxes above are in the frame they were computed in.
        if (turn_to != Vec3<T>{}) turn(task, turn_to);
    }

    // Keeps the nearer of the best and (d, ida, idb); equal distances go to the smaller id pair. True when
    // (d, ida, idb) became the best.
    bool offer(const TriangleDistance<T>& d, std::uint32_t ida, std::uint32_t idb) {
        if (d.distance_squared > best_d2_.load(std::memory_order_relaxed)) return false;
        std::lock_guard lock(mutex_);
        const T best = best_d2_.load(std::memory_order_relaxed);
        if (d.distance_squared < best || (d.distance_squared == best && std::pair{ida, idb} < std::pair{best_.prim_a, best_.prim_b})) {
            best_.point_a = d.point_a;
            best_.point_b = d.point_b;
            best_.prim_a = ida;
            best_.prim_b = idb;
            best_d2_.store(d.distance_squared, std::memory_order_relaxed);
            return true;
        }
        return false;
    }

    // A first upper bound: down the nearer child pair to one leaf pair, settled exactly.
    // Repeated while it improves (at most max_descents times): each descent after the first is guided by the
    // view frame of the best pair so far, and the frame then turns to the pair it finds. The search's
    // pruning depends on how close that frame is to the final pair's direction (on two bunnies 0.8 diagonal
    // apart: 1246 node pairs popped from the first descent's frame, 429 from the final pair's).
    // Skipped on one thread when the root boxes overlap: the meshes may touch, and the search's order among
    // overlapping pairs (then smaller pairs first; now contact_order) reaches an intersecting leaf pair with no
    // bound to start from, while the descents' leaf pairs set a view frame that every later pair pays for. On a 0.5 rad rotated copy
    // shifted by 0 / 0.05 of the diagonal: armadillo 25.8 -> 16.0 / 23.2 -> 16.9 us, bunny 25.0 -> 14.9 /
    // 26.7 -> 19.5 us; b scaled by 0.5 or 0.3 inside a: 1.3-2.6x faster where they touch, the same where
    // they do not, but for one near miss (bunny, scale 0.5, shift 0.5: 426 -> 615 us). Not with a pool: its
    // tasks would start from no bound at all (bunny, shift 0.5, 2 threads: 0.034 -> 0.76 ms).
    void descend(Task& task, bool pooled) {
        if (!pooled && entry(0, 0, nullptr).bound == T(0)) return;
        for (int round = 0; round < max_descents; ++round) {
            const T before = best_d2_.load(std::memory_order_relaxed);
            if (before == T(0)) return;
            Entry e = entry(0, 0, &task);
            while (!is_leaf_pair(e)) {
                Entry nearest{std::numeric_limits<T>::infinity(), 0, 0};
                expand(e, &task, [&](const Entry& c) { nearest = c.bound < nearest.bound ? c : nearest; });
                if (nearest.bound == std::numeric_limits<T>::infinity()) return;
                e = nearest;
            }
            leaf_pair(e, task);
            if (!(best_d2_.load(std::memory_order_relaxed) < before)) return;
        }
    }

    // The branch and bound from `start`, popping at most `budget` node pairs. Returns whether it finished (the
    // queue emptied or pruned) rather than running out of budget.
    bool search(const Entry& start, Task& task, std::size_t budget = std::numeric_limits<std::size_t>::max()) {
        if (prune(start.bound)) return true;
        if (!task.view_on) {
            Vec3<T> d;
            {
                std::lock_guard lock(mutex_);
                d = best_.point_b - best_.point_a;
            }
            turn(task, d);
        }
        std::priority_queue<Entry, std::vector<Entry>, Farther> queue;
        queue.push(start);
        for (; !queue.empty(); --budget) {
            if (budget == 0) return false;
            const Entry e = queue.top();
            queue.pop();
            if (prune(e.bound)) return true;  // the queue is ordered: nothing after it is nearer
            if (is_leaf_pair(e)) {
                leaf_pair(e, task);
                continue;
            }
            // Its nodes' view boxes may have been refined since it was queued: bound it again.
            if (task.view_on && e.bound > T(0)) {
                const T bound = view_bound(task, e.i, e.j);
                if (prune(bound)) continue;
                if (!queue.empty() && bound > queue.top().bound) {
                    queue.push({bound, e.i, e.j, e.size});
                    continue;
                }
            }
            expand(e, &task, [&](const Entry& c) { queue.push(c); });
        }
        return true;
    }

    const MeshBvh<T>& a_;
    const MeshBvh<T>& b_;
    PlacedMesh<T> placed_;
    T pad_a_, pad_placed_, pad_b_;  // added to every side of view-frame boxes (see rounding_pads)
    std::atomic<T> best_d2_{std::numeric_limits<T>::infinity()};
    MeshDistance<T> best_;  // guarded by mutex_
    std::mutex mutex_;
};

}  // namespace detail

// Minimum distance between mesh a and mesh b placed in a's frame by `b_to_a` (any invertible affine map;
// throws std::invalid_argument for a singular or non-finite one). 0 with a common point when they
// intersect. Closest points are reported in a's frame.
template <class T>
[[nodiscard]] MeshDistance<T> mesh_distance(const MeshBvh<T>& a, const MeshBvh<T>& b,
                                            const Transform<T>& b_to_a = Transform<T>::identity(),
                                            const MeshDistanceConfig& config = {}, ThreadPool* pool = nullptr) {
    detail::check_placement(b_to_a, "mesh_distance");
    return detail::DistanceSearch<T>(a, b, b_to_a).run(config, pool);
}

}  // namespace boxwood
