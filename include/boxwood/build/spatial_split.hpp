#pragma once
// Spatial split BVH (SBVH) builder over triangles.
//
// Reference: M. Stich, H. Friedrich, A. Dietrich, "Spatial Splits in Bounding Volume Hierarchies", HPG 2009.
// Top-down like binned SAH, but a node may also be split by a plane that cuts triangles in two: each cut
// triangle then has a reference on both sides, each bounded by the box of the triangle's part on its side
// (section 4.1: the triangle itself is clipped, not its box, so the parts' boxes are tight). Spatial
// candidates are binned too (section 4.2: a reference is "chopped" bin by bin and counted as entering its
// first bin and leaving its last), and they are only tried where the best object split's children overlap
// by more than alpha times the root's area (section 4.4), since only overlap can make them win.
// Straddling references may be "unsplit" (section 4.3): put wholly on one side when that is cheaper than
// duplicating them.
//
// This builder alone sees triangles (it must clip them); its output may list a triangle in prim_ids more
// than once (one entry per reference), every triangle at least once, each leaf's box bounding its
// references' clipped boxes. build_mesh_bvh stores one triangle per reference, so traversal is unchanged:
// a reference tests the whole triangle, and the same triangle hit twice gives the same t, which the
// closest-hit test (t < tmax) keeps only once.
//
// Duplication budget: the caller's limit on extra references (max_growth) is divided top-down between
// the children of every split in proportion to their reference counts, so it is never exceeded and the
// tree does not depend on which thread builds which subtree (Embree's SBVH builder shares its budget
// the same way).
#include <algorithm>
#include <array>
#include <atomic>
#include <bit>
#include <cmath>
#include <cstddef>
#include <cstdint>
#include <limits>
#include <memory>
#include <span>
#include <stdexcept>
#include <vector>

#include "boxwood/build/config.hpp"
#include "boxwood/build/relayout.hpp"
#include "boxwood/build/top_down.hpp"
#include "boxwood/bvh.hpp"
#include "boxwood/parallel/thread_pool.hpp"
#include "boxwood/primitive/triangle.hpp"

namespace boxwood {

// The boxes of the parts of `tri` on either side of the plane x[axis] = pos, within `box` (a bound of the
// part of tri a reference stands for). A side with no such part comes back empty. Edge-plane crossings
// are widened by a few ulps before the intersection with box, so that the two boxes together cover every
// point of tri inside box despite rounding, and neither leaves box.
template <class T>
void split_triangle(const Triangle<T>& tri, const Aabb<T>& box, std::size_t axis, T pos, Aabb<T>& left,
                    Aabb<T>& right) {
    left = right = Aabb<T>{};
    const Vec3<T> v[3] = {tri.p0, tri.p1, tri.p2};
    constexpr T widen = T(4) * std::numeric_limits<T>::epsilon();
    for (int i = 0; i < 3; ++i) {
        const Vec3<T>& a = v[i];
        const Vec3<T>& b = v[(i + 1) % 3];
        const T da = a[axis], db = b[axis];
        if (da <= pos) left.extend(a);
        if (da >= pos) right.extend(a);
        if ((da < pos && db > pos) || (da > pos && db < pos)) {
            const Vec3<T> p = a + (b - a) * ((pos - da) / (db - da));
            const Vec3<T> e = (abs(a) + abs(b)) * widen + Vec3<T>(std::numeric_limits<T>::min());  // (min: denormals are slow)
            Vec3<T> lo = p - e, hi = p + e;
            lo[axis] = hi[axis] = pos;
            for (Aabb<T>* side : {&left, &right}) {
                side->extend(lo);
                side->extend(hi);
            }
        }
    }
    for (Aabb<T>* side : {&left, &right}) {
        side->lo = max(side->lo, box.lo);
        side->hi = min(side->hi, box.hi);
        if (side->is_empty()) *side = Aabb<T>{};
    }
    if (!left.is_empty()) left.hi[axis] = std::min(left.hi[axis], pos);
    if (!right.is_empty()) right.lo[axis] = std::max(right.lo[axis], pos);
}

template <class T>
class SpatialSplitBuilder {
public:
    struct Config {
        std::size_t bin_count = 24;          // object-split bins per axis (binned by reference centre), 2..64
        std::size_t spatial_bin_count = 32;  // spatial-split bins per axis over the node's box, 2..64 (Stich: 32)
        // Spatial splits are tried where the best object split's children overlap by more than alpha times
        // the root's surface area, in [0, 1]: 0 tries them everywhere, 1 practically never (Stich: 1e-5).
        double alpha = 1e-5;
        // References may number at most (1 + max_growth) times the triangles, >= 0 (0.3: 30% more; 0: no
        // duplication, which makes this a binned SAH build over the triangles' boxes).
        double max_growth = 0.3;
        bool unsplit = true;  // reference unsplitting (Stich section 4.3): a cut that does not pay is undone
        std::size_t min_leaf_size = 1;     // nodes with at most this many references are always leaves
        std::size_t max_leaf_size = 8;     // nodes with more references are always split
        SahCost sah{};                     // costs used to pick splits and leaves
        std::size_t task_threshold = 4096; // a child with at least this many references is built as a task
        std::size_t parallel_binning_threshold = 65536;  // nodes this big are binned by several threads
    };
    static constexpr std::size_t max_bin_count = 64;

    // Builds over the triangles. The result's prim_ids are indices into tris, possibly repeated (see the
    // header comment). Threads: the pool's, or the caller's alone when pool is null; the result's bytes do
    // not depend on which. Triangles must be finite (input.hpp checks meshes before they get here).
    [[nodiscard]] static BinaryBvh<T> build(std::span<const Triangle<T>> tris, const Config& config,
                                            ThreadPool* pool = nullptr) {
        if (config.bin_count < 2 || config.bin_count > max_bin_count)
            throw std::invalid_argument("bin_count must be in [2, 64]");
        if (config.spatial_bin_count < 2 || config.spatial_bin_count > max_bin_count)
            throw std::invalid_argument("spatial_bin_count must be in [2, 64]");
        if (!(config.alpha >= 0.0 && config.alpha <= 1.0)) throw std::invalid_argument("alpha must be in [0, 1]");
        if (!(config.max_growth >= 0.0 && std::isfinite(config.max_growth)))
            throw std::invalid_argument("max_growth must be finite and >= 0");
        detail::check_top_down(config.min_leaf_size, config.max_leaf_size, config.sah, tris.size());
        const double budget = std::floor(double(tris.size()) * config.max_growth);
        if (double(tris.size()) + budget > double(std::size_t{1} << 31))
            throw std::invalid_argument("max_growth: too many references (limit 2^31)");
        SpatialSplitBuilder builder(tris, config, pool, std::size_t(budget));
        return builder.run();
    }

private:
    struct Ref {
        Aabb<T> box;  // bounds the part of the triangle this reference stands for
        std::uint32_t id;
        [[nodiscard]] Vec3<T> center() const { return box.center(); }
    };
    using Refs = std::vector<Ref>;
    // A node to split. begin/end (0 and the reference count) are what the shared driver sizes tasks by.
    struct Item {
        std::uint32_t node = 0;
        std::size_t begin = 0, end = 0, depth = 0;
        std::size_t budget = 0;  // extra references this subtree may still create
        std::shared_ptr<Refs> refs;
    };
    struct Bin {
        Aabb<T> box;
        std::uint32_t count = 0;  // object bins: references; spatial bins: references entering here
        std::uint32_t exits = 0;  // spatial bins: references leaving here
        void merge(const Bin& o) { box.extend(o.box); count += o.count; exits += o.exits; }
    };
    using AxisBins = std::array<std::array<Bin, max_bin_count>, 3>;
    struct Split {
        enum Kind { none, object, spatial } kind = none;
        std::size_t axis = 0, bin = 0;  // left side: bins [0, bin)
        double cost = std::numeric_limits<double>::infinity();  // A_L N_L + A_R N_R
        Aabb<T> left_box, right_box;
        std::size_t left_count = 0, right_count = 0;  // spatial: the binned estimate
        T pos = 0;                                    // spatial: the plane's coordinate on axis
    };
    // The grid of a binning: bin of coordinate c on each axis.
    struct Grid {
        Vec3<T> origin, scale;
        std::size_t last = 0;
        Grid(const Aabb<T>& over, std::size_t bins) : origin(over.lo), last(bins - 1) {
            const Vec3<T> e = over.extent();
            for (std::size_t a = 0; a < 3; ++a) {
                const T s = e[a] > T(0) ? T(bins) * (T(1) - std::numeric_limits<T>::epsilon()) / e[a] : T(0);
                scale[a] = s <= std::numeric_limits<T>::max() ? s : T(0);  // near-denormal extents: flat
            }
        }
        [[nodiscard]] std::size_t bin(T c, std::size_t a) const {
            const T f = std::max((c - origin[a]) * scale[a], T(0));
            return std::min(static_cast<std::size_t>(static_cast<std::int64_t>(f)), last);
        }
    };

    SpatialSplitBuilder(std::span<const Triangle<T>> tris, const Config& config, ThreadPool* pool, std::size_t budget)
        : tris_(tris), config_(config), pool_(pool), budget_(budget) {}

    // Calls body(b, e, chunk) over [0, n) in chunks, in parallel for big n; chunk results merge in order.
    template <class Body>
    std::size_t chunked(std::size_t n, Body&& body) const {
        const std::size_t grain = 16384;
        const std::size_t chunks = (n + grain - 1) / grain;
        if (!pool_ || n < config_.parallel_binning_threshold) {
            body(0, n, 0);
            return 1;
        }
        parallel_for(pool_, 0, n, grain, [&](std::size_t b, std::size_t e) { body(b, e, b / grain); });
        return chunks;
    }

    BinaryBvh<T> run() {
        const std::size_t n = tris_.size();
        if (n == 0) return {};
        auto refs = std::make_shared<Refs>(n);
        Aabb<T> root_box;
        for (std::size_t i = 0; i < n; ++i) {
            (*refs)[i] = {tris_[i].bounds(), std::uint32_t(i)};
            root_box.extend((*refs)[i].box);
        }
        root_area_ = double(root_box.half_area());
        const std::size_t max_refs = n + budget_;
        nodes_.resize(2 * max_refs - 1);
        slots_.resize(max_refs);
        nodes_[0].set_bounds(root_box);
        node_count_.store(1);
        {
            TaskGroup group(pool_);
            auto split_node = [this](const Item& item, Item out[2]) { return split(item, out); };
            detail::build_top_down(Item{0, 0, n, 0, budget_, std::move(refs)}, split_node, config_.task_threshold,
                                   pool_ ? &group : nullptr);
            group.wait();
        }
        return write();
    }

    // The contract's layout (depth first, leaves' references contiguous in order), independent of the
    // order in which tasks allocated nodes and reference slots.
    BinaryBvh<T> write() const {
        const std::size_t m = node_count_.load();
        std::vector<std::uint32_t> prims(m), count(m);
        auto children = [this](std::uint32_t i, std::uint32_t c[2]) {
            if (nodes_[i].is_leaf()) return false;
            c[0] = nodes_[i].index;
            c[1] = nodes_[i].index + 1;
            return true;
        };
        detail::bottom_up(0, children, [&](std::uint32_t i) {
            const BinaryNode<T>& nd = nodes_[i];
            prims[i] = nd.is_leaf() ? nd.prim_count : prims[nd.index] + prims[nd.index + 1];
            count[i] = nd.is_leaf() ? 1 : 1 + count[nd.index] + count[nd.index + 1];
        }, pool_);
        struct Tree {
            const SpatialSplitBuilder& self;
            const std::vector<std::uint32_t>& prims;
            const std::vector<std::uint32_t>& count;
            bool children(std::uint32_t i, std::uint32_t c[2]) const {
                const BinaryNode<T>& nd = self.nodes_[i];
                if (nd.is_leaf()) return false;
                c[0] = nd.index;
                c[1] = nd.index + 1;
                return true;
            }
            Aabb<T> box(std::uint32_t i) const { return self.nodes_[i].bounds(); }
            std::uint32_t node_count(std::uint32_t i) const { return count[i]; }
            std::uint32_t prim_count(std::uint32_t i) const { return prims[i]; }
            void gather(std::uint32_t i, std::uint32_t* out) const {
                const BinaryNode<T>& nd = self.nodes_[i];
                std::copy_n(self.slots_.begin() + std::ptrdiff_t(nd.index), nd.prim_count, out);
            }
        };
        return detail::write_depth_first<T>(Tree{*this, prims, count}, 0, pool_);
    }

    void make_leaf(const Item& item) {
        const Refs& refs = *item.refs;
        const auto first = ref_count_.fetch_add(std::uint32_t(refs.size()), std::memory_order_relaxed);
        for (std::size_t k = 0; k < refs.size(); ++k) slots_[first + k] = refs[k].id;
        BinaryNode<T>& node = nodes_[item.node];
        node.index = first;
        node.prim_count = std::uint32_t(refs.size());
    }

    bool split(const Item& item, Item out[2]) {
        const Refs& refs = *item.refs;
        const std::size_t n = refs.size();
        if (n <= config_.min_leaf_size) {
            make_leaf(item);
            return false;
        }
        const Aabb<T> node_box = nodes_[item.node].bounds();
        // Near the depth limit, median splits (which halve the count and so always fit) and no duplication.
        const bool depth_guard = item.depth + std::bit_width(n) + 2 >= max_tree_depth;
        Split best;
        Aabb<T> centers;
        for (const Ref& r : refs) centers.extend(r.center());
        if (!depth_guard) {
            best = object_split(refs, centers);
            const double overlap = best.kind == Split::none
                                       ? std::numeric_limits<double>::infinity()
                                       : double(Aabb<T>{max(best.left_box.lo, best.right_box.lo),
                                                        min(best.left_box.hi, best.right_box.hi)}.half_area());
            if (item.budget > 0 && overlap > config_.alpha * root_area_) {
                const Split s = spatial_split(refs, node_box, item.budget);
                if (s.cost < best.cost) best = s;
            }
        }
        const double area = double(node_box.half_area());
        const double ct = config_.sah.traversal_cost, ci = config_.sah.intersection_cost;
        const double split_cost = best.kind == Split::none ? std::numeric_limits<double>::infinity()
                                  : area > 0                ? ct + ci * best.cost / area
                                                            : ct;
        if (n <= config_.max_leaf_size && ci * double(n) <= split_cost) {
            make_leaf(item);
            return false;
        }

        auto left = std::make_shared<Refs>(), right = std::make_shared<Refs>();
        left->reserve(n / 2 + 1);
        right->reserve(n / 2 + 1);
        std::size_t duplicates = 0;
        bool done = false;
        if (best.kind == Split::spatial)
            done = partition_spatial(refs, best, item.budget, *left, *right, duplicates);
        if (!done && best.kind == Split::spatial) {
            best = object_split(refs, centers);  // the binned estimate was off: no usable cut
            left->clear();
            right->clear();
            duplicates = 0;
        }
        if (!done && best.kind == Split::object) {
            const Grid grid(centers, std::clamp<std::size_t>(n + 1, 2, config_.bin_count));
            for (const Ref& r : refs) (grid.bin(r.center()[best.axis], best.axis) < best.bin ? *left : *right).push_back(r);
            done = !left->empty() && !right->empty();
        }
        if (!done) {
            // No usable split (all centres equal, or the depth guard): median along the widest centre axis.
            left->clear();
            right->clear();
            duplicates = 0;
            const std::size_t axis = largest_axis(centers.extent());
            Refs sorted = refs;
            const auto mid = sorted.begin() + std::ptrdiff_t(n / 2);
            std::nth_element(sorted.begin(), mid, sorted.end(), [axis](const Ref& a, const Ref& b) {
                const T ca = a.center()[axis], cb = b.center()[axis];
                return ca != cb ? ca < cb : a.id < b.id;
            });
            left->assign(sorted.begin(), mid);
            right->assign(mid, sorted.end());
        }

        Aabb<T> left_box, right_box;
        for (const Ref& r : *left) left_box.extend(r.box);
        for (const Ref& r : *right) right_box.extend(r.box);
        const std::uint32_t first = node_count_.fetch_add(2, std::memory_order_relaxed);
        BinaryNode<T>& node = nodes_[item.node];
        node.index = first;
        node.prim_count = 0;
        nodes_[first].set_bounds(left_box);
        nodes_[first + 1].set_bounds(right_box);
        const std::size_t remaining = item.budget - duplicates, nl = left->size(), nr = right->size();
        const std::size_t left_budget = remaining * nl / (nl + nr);
        out[0] = {first, 0, nl, item.depth + 1, left_budget, std::move(left)};
        out[1] = {first + 1, 0, nr, item.depth + 1, remaining - left_budget, std::move(right)};
        return true;
    }

    // The cheapest binned object split by reference centre (Wald 2007), or none.
    Split object_split(const Refs& refs, const Aabb<T>& centers) const {
        const std::size_t n = refs.size();
        const std::size_t bins = std::clamp<std::size_t>(n + 1, 2, config_.bin_count);
        const Grid grid(centers, bins);
        std::vector<AxisBins> partial((n + 16383) / 16384);
        const std::size_t chunks = chunked(n, [&](std::size_t b, std::size_t e, std::size_t c) {
            AxisBins& set = partial[c];
            for (std::size_t i = b; i < e; ++i) {
                const Vec3<T> ctr = refs[i].center();
                for (std::size_t a = 0; a < 3; ++a) {
                    Bin& bin = set[a][grid.bin(ctr[a], a)];
                    bin.box.extend(refs[i].box);
                    ++bin.count;
                }
            }
        });
        for (std::size_t c = 1; c < chunks; ++c)  // in chunk order: deterministic
            for (std::size_t a = 0; a < 3; ++a)
                for (std::size_t k = 0; k < bins; ++k) partial[0][a][k].merge(partial[c][a][k]);
        Split best;
        sweep(partial[0], bins, grid.scale, n, 0, Split::object, best);
        return best;
    }

    // Best A_L N_L + A_R N_R over the bins of each non-flat axis. Object bins: N_L and N_R are counts on
    // either side. Spatial bins: N_L counts references entering left of the plane, N_R those leaving right
    // of it, and the split may duplicate at most max_duplicates of them.
    static void sweep(const AxisBins& set, std::size_t bins, const Vec3<T>& scale, std::size_t n,
                      std::size_t max_duplicates, typename Split::Kind kind, Split& best) {
        for (std::size_t a = 0; a < 3; ++a) {
            if (scale[a] == T(0)) continue;
            const auto& axis = set[a];
            std::array<double, max_bin_count> right_cost{};
            std::array<std::size_t, max_bin_count> right_count{};
            Aabb<T> acc;
            std::size_t count = 0;
            for (std::size_t k = bins - 1; k > 0; --k) {
                acc.extend(axis[k].box);
                count += kind == Split::object ? axis[k].count : axis[k].exits;
                right_cost[k] = double(acc.half_area()) * double(count);
                right_count[k] = count;
            }
            acc = {};
            count = 0;
            for (std::size_t k = 1; k < bins; ++k) {
                acc.extend(axis[k - 1].box);
                count += axis[k - 1].count;
                const std::size_t nr = right_count[k];
                if (count == 0 || nr == 0 || (kind == Split::object && count == n)) continue;
                if (kind == Split::spatial && count + nr > n + max_duplicates) continue;
                const double cost = double(acc.half_area()) * double(count) + right_cost[k];
                if (cost < best.cost) {
                    best.kind = kind;
                    best.axis = a;
                    best.bin = k;
                    best.cost = cost;
                    best.left_count = count;
                    best.right_count = nr;
                }
            }
        }
        if (best.kind != kind) return;
        best.left_box = best.right_box = {};
        for (std::size_t k = 0; k < bins; ++k) (k < best.bin ? best.left_box : best.right_box).extend(set[best.axis][k].box);
    }

    // The plane between spatial bins k - 1 and k.
    static T plane(const Aabb<T>& box, std::size_t axis, std::size_t k, std::size_t bins) {
        if (k >= bins) return box.hi[axis];
        return box.lo[axis] + (box.hi[axis] - box.lo[axis]) * (T(k) / T(bins));
    }

    // The cheapest binned spatial split of the node's box, or none (Stich section 4.2).
    Split spatial_split(const Refs& refs, const Aabb<T>& box, std::size_t budget) const {
        const std::size_t n = refs.size(), bins = config_.spatial_bin_count;
        const Grid grid(box, bins);
        std::vector<AxisBins> partial((n + 16383) / 16384);
        const std::size_t chunks = chunked(n, [&](std::size_t b, std::size_t e, std::size_t c) {
            AxisBins& set = partial[c];
            for (std::size_t i = b; i < e; ++i) {
                const Ref& r = refs[i];
                for (std::size_t a = 0; a < 3; ++a) {
                    if (grid.scale[a] == T(0)) continue;
                    const std::size_t b0 = grid.bin(r.box.lo[a], a), b1 = grid.bin(r.box.hi[a], a);
                    Aabb<T> rest = r.box;
                    std::size_t k = b0;
                    for (; k < b1; ++k) {  // chop the triangle bin by bin
                        Aabb<T> l, rr;
                        split_triangle(tris_[r.id], rest, a, plane(box, a, k + 1, bins), l, rr);
                        set[a][k].box.extend(l);
                        if (rr.is_empty()) break;
                        rest = rr;
                    }
                    if (k == b1) set[a][b1].box.extend(rest);
                    ++set[a][b0].count;
                    ++set[a][std::min(k, b1)].exits;
                }
            }
        });
        for (std::size_t c = 1; c < chunks; ++c)
            for (std::size_t a = 0; a < 3; ++a)
                for (std::size_t k = 0; k < bins; ++k) partial[0][a][k].merge(partial[c][a][k]);
        Split best;
        sweep(partial[0], bins, grid.scale, n, budget, Split::spatial, best);
        if (best.kind == Split::spatial) best.pos = plane(box, best.axis, best.bin, bins);
        return best;
    }

    // Distributes the references by the spatial split's plane, cutting or (Stich section 4.3) unsplitting
    // the straddling ones; never duplicates more than `budget`. False when a side ends up empty.
    bool partition_spatial(const Refs& refs, const Split& s, std::size_t budget, Refs& left, Refs& right,
                           std::size_t& duplicates) const {
        const std::size_t a = s.axis;
        const T pos = s.pos;
        // Unsplitting weighs a straddler against the binned children (their boxes and counts as they grow).
        Aabb<T> lbox = s.left_box, rbox = s.right_box;
        double nl = double(s.left_count), nr = double(s.right_count);
        for (const Ref& r : refs) {
            if (r.box.hi[a] <= pos) {
                left.push_back(r);
                continue;
            }
            if (r.box.lo[a] >= pos) {
                right.push_back(r);
                continue;
            }
            Aabb<T> l, rr;
            split_triangle(tris_[r.id], r.box, a, pos, l, rr);
            if (rr.is_empty() || l.is_empty()) {  // the triangle's part in r.box lies on one side only
                (rr.is_empty() ? left : right).push_back({rr.is_empty() ? l : rr, r.id});
                continue;
            }
            const double whole_left = double(merge(lbox, r.box).half_area()) * nl + double(rbox.half_area()) * (nr - 1);
            const double whole_right = double(lbox.half_area()) * (nl - 1) + double(merge(rbox, r.box).half_area()) * nr;
            const double both = double(lbox.half_area()) * nl + double(rbox.half_area()) * nr;
            const bool can_duplicate = duplicates < budget;
            if (!can_duplicate || (config_.unsplit && std::min(whole_left, whole_right) < both)) {
                if (whole_left <= whole_right) {
                    left.push_back(r);
                    lbox.extend(r.box);
                    nr -= 1;
                } else {
                    right.push_back(r);
                    rbox.extend(r.box);
                    nl -= 1;
                }
                continue;
            }
            left.push_back({l, r.id});
            right.push_back({rr, r.id});
            ++duplicates;
        }
        return !left.empty() && !right.empty();
    }

    std::span<const Triangle<T>> tris_;
    Config config_;
    ThreadPool* pool_;
    std::size_t budget_;
    double root_area_ = 0;
    std::vector<BinaryNode<T>> nodes_;
    std::vector<std::uint32_t> slots_;  // leaves' references, in the order leaves were made
    std::atomic<std::uint32_t> node_count_{0}, ref_count_{0};
};

}  // namespace boxwood
