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
// the same way). The budget is also room: all references live in one array sized for it, each node's
// range followed by its share of free slots, so partitions work in place and allocate nothing but a
// spatial split's copy of its node's references.
//
// Speed: binning a reference that spans several spatial bins walks their planes once, carrying the
// triangle's crossing segment from one plane to the next (Stich chop it with one clipping per bin), and
// small nodes get fewer spatial bins; together ~20x faster than per-bin clipping.
#include <algorithm>
#include <array>
#include <atomic>
#include <bit>
#include <cmath>
#include <cstddef>
#include <cstdint>
#include <limits>
#include <span>
#include <stdexcept>
#include <vector>

#if defined(__SSE2__)
#include <immintrin.h>
#endif

#include "boxwood/build/config.hpp"
#include "boxwood/build/node_storage.hpp"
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

namespace detail {
// Points and box corners as four lanes (x, y, z, and one that is never read): one SIMD min, max or
// multiply-add each for float (the compiler left the plain loops scalar). The binning loops of the
// spatial split builder, its hot path, are written against this.
template <class T>
struct Lanes4 {
    T v[4];
    static Lanes4 of(const Vec3<T>& p) { return {{p.x, p.y, p.z, T(0)}}; }
    static Lanes4 all(T s) { return {{s, s, s, s}}; }
    [[nodiscard]] T operator[](int k) const { return v[k]; }
    friend Lanes4 min(const Lanes4& a, const Lanes4& b) {
        return {{std::min(a.v[0], b.v[0]), std::min(a.v[1], b.v[1]), std::min(a.v[2], b.v[2]), std::min(a.v[3], b.v[3])}};
    }
    friend Lanes4 max(const Lanes4& a, const Lanes4& b) {
        return {{std::max(a.v[0], b.v[0]), std::max(a.v[1], b.v[1]), std::max(a.v[2], b.v[2]), std::max(a.v[3], b.v[3])}};
    }
    static Lanes4 along(const Lanes4& a, const Lanes4& d, T s) {  // a + d s
        return {{a.v[0] + d.v[0] * s, a.v[1] + d.v[1] * s, a.v[2] + d.v[2] * s, a.v[3] + d.v[3] * s}};
    }
    static Lanes4 slope(const Lanes4& a, const Lanes4& b, T inv) {  // (b - a) inv
        return {{(b.v[0] - a.v[0]) * inv, (b.v[1] - a.v[1]) * inv, (b.v[2] - a.v[2]) * inv, (b.v[3] - a.v[3]) * inv}};
    }
    // Whether lo <= hi on x, y and z.
    friend bool ordered(const Lanes4& lo, const Lanes4& hi) { return lo.v[0] <= hi.v[0] && lo.v[1] <= hi.v[1] && lo.v[2] <= hi.v[2]; }
};
#if defined(__SSE2__)
template <>
struct Lanes4<float> {
    __m128 m;
    static Lanes4 of(const Vec3<float>& p) { return {_mm_setr_ps(p.x, p.y, p.z, 0.0f)}; }
    static Lanes4 all(float s) { return {_mm_set1_ps(s)}; }
    [[nodiscard]] float operator[](int k) const {
        alignas(16) float v[4];
        _mm_store_ps(v, m);
        return v[k];
    }
    friend Lanes4 min(const Lanes4& a, const Lanes4& b) { return {_mm_min_ps(a.m, b.m)}; }
    friend Lanes4 max(const Lanes4& a, const Lanes4& b) { return {_mm_max_ps(a.m, b.m)}; }
    static Lanes4 along(const Lanes4& a, const Lanes4& d, float s) { return {_mm_add_ps(a.m, _mm_mul_ps(d.m, _mm_set1_ps(s)))}; }
    static Lanes4 slope(const Lanes4& a, const Lanes4& b, float inv) { return {_mm_mul_ps(_mm_sub_ps(b.m, a.m), _mm_set1_ps(inv))}; }
    friend bool ordered(const Lanes4& lo, const Lanes4& hi) { return (_mm_movemask_ps(_mm_cmple_ps(lo.m, hi.m)) & 7) == 7; }
};
#endif
}  // namespace detail

template <class T>
class SpatialSplitBuilder {
public:
    struct Config {
        std::size_t bin_count = 24;          // object-split bins per axis (binned by reference centre), 2..64
        std::size_t spatial_bin_count = 32;  // spatial-split bins per axis over the node's box, 2..64 (Stich: 32); nodes of fewer references get fewer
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
    // A node to split. Its references are refs_[begin, end); refs_[end, cap) is free room for the
    // duplicates its subtree may create (its share of the budget), split between its children in
    // proportion to their reference counts, so no two subtrees ever write the same slots.
    struct Item {
        std::uint32_t node = 0;
        std::size_t begin = 0, end = 0, cap = 0, depth = 0;
        Aabb<T> centers;  // bounds of the references' box centres (the object binning's domain)
    };
    using P4 = detail::Lanes4<T>;
    // Trivially constructible, so that a node's bins cost only what it clears.
    struct Bin {
        P4 lo, hi;
        std::uint32_t count;  // object bins: references; spatial bins: references entering here
        std::uint32_t exits;  // spatial bins: references leaving here
        void clear() {
            lo = P4::all(std::numeric_limits<T>::infinity());
            hi = P4::all(-std::numeric_limits<T>::infinity());
            count = exits = 0;
        }
        void extend(const P4& l, const P4& h) {
            lo = min(lo, l);
            hi = max(hi, h);
        }
        void merge(const Bin& o) {
            extend(o.lo, o.hi);
            count += o.count;
            exits += o.exits;
        }
        [[nodiscard]] Aabb<T> box() const { return {{lo[0], lo[1], lo[2]}, {hi[0], hi[1], hi[2]}}; }
    };
    struct BinSet {
        Bin bin[3][max_bin_count];
        void clear(std::size_t bins) {
            for (auto& axis : bin)
                for (std::size_t k = 0; k < bins; ++k) axis[k].clear();
        }
        void merge(const BinSet& o, std::size_t bins) {
            for (int a = 0; a < 3; ++a)
                for (std::size_t k = 0; k < bins; ++k) bin[a][k].merge(o.bin[a][k]);
        }
    };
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
    // Children's reference ranges and bounds, as a partition leaves them.
    struct Sides {
        std::size_t left_count = 0, right_count = 0, duplicates = 0;
        Aabb<T> box[2], centers[2];
        bool placed = false;  // the right side already starts past the left's share of the budget
    };

    SpatialSplitBuilder(std::span<const Triangle<T>> tris, const Config& config, ThreadPool* pool, std::size_t budget)
        : tris_(tris), config_(config), pool_(pool), budget_(budget) {}

    static constexpr std::size_t grain = 16384;

    // Bins refs_[item] with bin(ref, set) into out: serially, or for big nodes in chunks on the pool
    // whose sets merge in chunk order (counts add and boxes take min and max, so the result is the same).
    template <class BinRef>
    void bin_refs(const Item& item, std::size_t bins, BinSet& out, BinRef&& bin) const {
        const std::size_t n = item.end - item.begin;
        out.clear(bins);
        if (!pool_ || n < config_.parallel_binning_threshold || n <= grain) {
            for (std::size_t i = item.begin; i < item.end; ++i) bin(refs_[i], out);
            return;
        }
        std::vector<BinSet> partial((n + grain - 1) / grain);
        parallel_for(pool_, item.begin, item.end, grain, [&](std::size_t b, std::size_t e) {
            BinSet& set = partial[(b - item.begin) / grain];
            set.clear(bins);
            for (std::size_t i = b; i < e; ++i) bin(refs_[i], set);
        });
        for (const BinSet& p : partial) out.merge(p, bins);
    }

    BinaryBvh<T> run() {
        const std::size_t n = tris_.size();
        if (n == 0) return {};
        const std::size_t max_refs = n + budget_;
        refs_.resize(max_refs);
        std::vector<std::pair<Aabb<T>, Aabb<T>>> partial((n + grain - 1) / grain);
        parallel_for(pool_, 0, n, grain, [&](std::size_t b, std::size_t e) {
            Aabb<T> box, ctr;
            for (std::size_t i = b; i < e; ++i) {
                refs_[i] = {tris_[i].bounds(), std::uint32_t(i)};
                box.extend(refs_[i].box);
                ctr.extend(refs_[i].center());
            }
            partial[b / grain] = {box, ctr};
        });
        Aabb<T> root_box, root_centers;
        for (const auto& [b, c] : partial) {
            root_box.extend(b);
            root_centers.extend(c);
        }
        root_area_ = double(root_box.half_area());
        allocate_nodes(nodes_, 2 * max_refs - 1);
        nodes_[0].set_bounds(root_box);
        node_count_.store(1);
        {
            TaskGroup group(pool_);
            auto split_node = [this](const Item& item, Item out[2]) { return split(item, out); };
            detail::build_top_down(Item{0, 0, n, max_refs, 0, root_centers}, split_node, config_.task_threshold,
                                   pool_ ? &group : nullptr);
            group.wait();
        }
        return write();
    }

    // The contract's layout (depth first, leaves' references contiguous in order), independent of the
    // order in which tasks allocated nodes.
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
                for (std::uint32_t k = 0; k < nd.prim_count; ++k) out[k] = self.refs_[nd.index + k].id;
            }
        };
        return detail::write_depth_first<T>(Tree{*this, prims, count}, 0, pool_);
    }

    void make_leaf(const Item& item) {
        BinaryNode<T>& node = nodes_[item.node];
        node.index = std::uint32_t(item.begin);
        node.prim_count = std::uint32_t(item.end - item.begin);
    }

    bool split(const Item& item, Item out[2]) {
        const std::size_t n = item.end - item.begin, budget = item.cap - item.end;
        if (n <= config_.min_leaf_size) {
            make_leaf(item);
            return false;
        }
        const Aabb<T> node_box = nodes_[item.node].bounds();
        // Near the depth limit, median splits (which halve the count and so always fit) and no duplication.
        const bool depth_guard = item.depth + std::bit_width(n) + 2 >= max_tree_depth;
        const std::size_t object_bins = std::clamp<std::size_t>(n + 1, 2, config_.bin_count);
        const Grid grid(item.centers, object_bins);
        Split object, best;
        if (!depth_guard) {
            best = object = object_split(item, grid, object_bins);
            const double overlap = object.kind == Split::none
                                       ? std::numeric_limits<double>::infinity()
                                       : double(Aabb<T>{max(object.left_box.lo, object.right_box.lo),
                                                        min(object.left_box.hi, object.right_box.hi)}.half_area());
            if (budget > 0 && overlap > config_.alpha * root_area_) {
                const Split s = spatial_split(item, node_box, budget);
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

        Sides sides;
        bool done = best.kind == Split::spatial && partition_spatial(item, best, sides);
        if (!done && object.kind == Split::object) done = partition_object(item, object, grid, sides);
        if (!done) partition_median(item, sides);

        // The right child's references move up past the left child's share of the remaining budget.
        const std::size_t nl = sides.left_count, nr = sides.right_count;
        const std::size_t remaining = budget - sides.duplicates;
        const std::size_t left_budget = remaining * nl / (nl + nr);
        const std::size_t right_begin = item.begin + nl + left_budget;
        if (left_budget > 0 && !sides.placed)
            std::copy_backward(refs_.begin() + std::ptrdiff_t(item.begin + nl),
                               refs_.begin() + std::ptrdiff_t(item.begin + nl + nr),
                               refs_.begin() + std::ptrdiff_t(right_begin + nr));
        const std::uint32_t first = node_count_.fetch_add(2, std::memory_order_relaxed);
        BinaryNode<T>& node = nodes_[item.node];
        node.index = first;
        node.prim_count = 0;
        nodes_[first].set_bounds(sides.box[0]);
        nodes_[first + 1].set_bounds(sides.box[1]);
        out[0] = {first, item.begin, item.begin + nl, right_begin, item.depth + 1, sides.centers[0]};
        out[1] = {first + 1, right_begin, right_begin + nr, item.cap, item.depth + 1, sides.centers[1]};
        return true;
    }

    // The cheapest binned object split by reference centre (Wald 2007), or none.
    Split object_split(const Item& item, const Grid& grid, std::size_t bins) const {
        BinSet set;
        bin_refs(item, bins, set, [&grid](const Ref& r, BinSet& s) {
            const Vec3<T> c = r.center();
            const P4 lo = P4::of(r.box.lo), hi = P4::of(r.box.hi);
            for (std::size_t a = 0; a < 3; ++a) {
                Bin& bin = s.bin[a][grid.bin(c[a], a)];
                bin.extend(lo, hi);
                ++bin.count;
            }
        });
        Split best;
        sweep(set, bins, grid.scale, item.end - item.begin, 0, Split::object, best);
        return best;
    }

    // Best A_L N_L + A_R N_R over the bins of each non-flat axis. Object bins: N_L and N_R are counts on
    // either side. Spatial bins: N_L counts references entering left of the plane, N_R those leaving right
    // of it, and the split may duplicate at most max_duplicates of them.
    static void sweep(const BinSet& set, std::size_t bins, const Vec3<T>& scale, std::size_t n,
                      std::size_t max_duplicates, typename Split::Kind kind, Split& best) {
        for (std::size_t a = 0; a < 3; ++a) {
            if (scale[a] == T(0)) continue;
            const auto& axis = set.bin[a];
            std::array<double, max_bin_count> right_cost;
            std::array<std::size_t, max_bin_count> right_count;
            Aabb<T> acc;
            std::size_t count = 0;
            for (std::size_t k = bins - 1; k > 0; --k) {
                acc.extend(axis[k].box());
                count += kind == Split::object ? axis[k].count : axis[k].exits;
                right_cost[k] = double(acc.half_area()) * double(count);
                right_count[k] = count;
            }
            acc = {};
            count = 0;
            for (std::size_t k = 1; k < bins; ++k) {
                acc.extend(axis[k - 1].box());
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
        for (std::size_t k = 0; k < bins; ++k)
            (k < best.bin ? best.left_box : best.right_box).extend(set.bin[best.axis][k].box());
    }

    // The plane between spatial bins k - 1 and k.
    static T plane(const Aabb<T>& box, std::size_t axis, std::size_t k, std::size_t bins) {
        if (k >= bins) return box.hi[axis];
        return box.lo[axis] + (box.hi[axis] - box.lo[axis]) * (T(k) / T(bins));
    }

    // The cheapest binned spatial split of the node's box, or none (Stich section 4.2).
    Split spatial_split(const Item& item, const Aabb<T>& box, std::size_t budget) const {
        // A small node gets one bin per reference (at least 4): its references span most of its box, so each
        // costs about one clipping step per bin, and finer planes than that rarely find a cheaper cut (on
        // the shared architectural meshes: the same SAH within 0.1%, a third less build time).
        const std::size_t bins = std::clamp<std::size_t>(item.end - item.begin, std::min<std::size_t>(4, config_.spatial_bin_count),
                                                         config_.spatial_bin_count);
        const Grid grid(box, bins);
        std::array<std::array<T, max_bin_count + 1>, 3> planes;
        for (std::size_t a = 0; a < 3; ++a)
            for (std::size_t k = 0; k <= bins; ++k) planes[a][k] = plane(box, a, k, bins);
        BinSet set;
        bin_refs(item, bins, set, [&](const Ref& r, BinSet& s) {
            for (std::size_t a = 0; a < 3; ++a)
                if (grid.scale[a] != T(0)) chop(r, a, grid.bin(r.box.lo[a], a), grid.bin(r.box.hi[a], a), planes[a].data(), s.bin[a]);
        });
        Split best;
        sweep(set, bins, grid.scale, item.end - item.begin, budget, Split::spatial, best);
        if (best.kind == Split::spatial) best.pos = plane(box, best.axis, best.bin, bins);
        return best;
    }

    // Adds reference r, spanning bins [b0, b1] of axis a, to those bins (Stich section 4.2's chopping),
    // in one walk over the planes between them: the triangle's part in bin k is bounded by its crossing
    // segments with planes k and k + 1 and its vertices between them, clipped to r's box. (These boxes
    // only estimate costs; partitioning clips exactly, with split_triangle.)
    void chop(const Ref& r, std::size_t a, std::size_t b0, std::size_t b1, const T* planes, Bin* bins) const {
        ++bins[b0].count;
        const P4 rlo = P4::of(r.box.lo), rhi = P4::of(r.box.hi);
        if (b0 == b1) {
            bins[b0].extend(rlo, rhi);
            ++bins[b0].exits;
            return;
        }
        const Triangle<T>& t = tris_[r.id];
        Vec3<T> v[3] = {t.p0, t.p1, t.p2};  // sorted along a
        if (v[1][a] < v[0][a]) std::swap(v[0], v[1]);
        if (v[2][a] < v[1][a]) std::swap(v[1], v[2]);
        if (v[1][a] < v[0][a]) std::swap(v[0], v[1]);
        const T x0 = v[0][a], x1 = v[1][a], x2 = v[2][a];  // x0 < x2: r's box, inside tri's, spans two bins
        const P4 p[3] = {P4::of(v[0]), P4::of(v[1]), P4::of(v[2])};
        // Edge points as functions of the plane's coordinate: the long edge 0-2 always crosses, the other
        // crossing is on 0-1 left of vertex 1 and on 1-2 right of it.
        const P4 d02 = P4::slope(p[0], p[2], T(1) / (x2 - x0));
        const P4 d01 = x1 > x0 ? P4::slope(p[0], p[1], T(1) / (x1 - x0)) : P4::all(0);
        const P4 d12 = x2 > x1 ? P4::slope(p[1], p[2], T(1) / (x2 - x1)) : P4::all(0);
        // The triangle's part in the current bin, before clipping to r's box.
        P4 lo = P4::all(std::numeric_limits<T>::infinity()), hi = P4::all(-std::numeric_limits<T>::infinity());
        std::size_t next = 0, last = b0;
        for (std::size_t k = b0; k <= b1; ++k) {
            const T x = planes[k + 1];
            const bool inner = k < b1;
            for (; next < 3 && (!inner || v[next][a] <= x); ++next) {
                lo = min(lo, p[next]);
                hi = max(hi, p[next]);
            }
            if (next == 0) continue;  // (rounding put the plane left of the triangle)
            const bool crosses = inner && next < 3;
            P4 c0, c1;
            if (crosses) {
                c0 = P4::along(p[0], d02, x - x0);
                c1 = next == 1 ? P4::along(p[0], d01, x - x0) : P4::along(p[1], d12, x - x1);
                lo = min(lo, min(c0, c1));
                hi = max(hi, max(c0, c1));
            }
            const P4 clo = max(lo, rlo), chi = min(hi, rhi);
            if (ordered(clo, chi)) {
                bins[k].extend(clo, chi);
                last = k;
            }
            if (!crosses) break;
            lo = min(c0, c1);
            hi = max(c0, c1);
        }
        ++bins[last].exits;
    }

    // Partitions item's references in place by the object split, left side first. Child boxes are the
    // bins' (each reference lands in the bin the binning put it in).
    bool partition_object(const Item& item, const Split& s, const Grid& grid, Sides& out) {
        const std::size_t a = s.axis;
        auto goes_left = [&](const Ref& r) { return grid.bin(r.center()[a], a) < s.bin; };
        std::size_t i = item.begin, j = item.end;
        Aabb<T> lc, rc;
        for (;;) {
            for (; i < j && goes_left(refs_[i]); ++i) lc.extend(refs_[i].center());
            for (; i < j && !goes_left(refs_[j - 1]); --j) rc.extend(refs_[j - 1].center());
            if (i >= j) break;
            std::swap(refs_[i], refs_[j - 1]);
        }
        if (i == item.begin || i == item.end) return false;
        out = {i - item.begin, item.end - i, 0, {s.left_box, s.right_box}, {lc, rc}};
        return true;
    }

    // Halves the references at the median centre along the widest axis: for when no split applies (all
    // centres equal, or the depth guard).
    void partition_median(const Item& item, Sides& out) {
        const std::size_t axis = largest_axis(item.centers.extent());
        const auto begin = refs_.begin() + std::ptrdiff_t(item.begin), end = refs_.begin() + std::ptrdiff_t(item.end);
        const auto mid = begin + std::ptrdiff_t((item.end - item.begin) / 2);
        std::nth_element(begin, mid, end, [axis](const Ref& x, const Ref& y) {
            const T cx = x.center()[axis], cy = y.center()[axis];
            return cx != cy ? cx < cy : x.id < y.id;
        });
        out = {std::size_t(mid - begin), std::size_t(end - mid), 0, {}, {}};
        for (auto it = begin; it != end; ++it) {
            const int side = it < mid ? 0 : 1;
            out.box[side].extend(it->box);
            out.centers[side].extend(it->center());
        }
    }

    // Distributes the references by the spatial split's plane, cutting or (Stich section 4.3) unsplitting
    // the straddling ones; never duplicates more than the item's budget. Leaves the left side at
    // item.begin and the right side past the left's share of the remaining budget (as split expects).
    // False, with the references as they were, when a side ends up empty.
    bool partition_spatial(const Item& item, const Split& s, Sides& out) {
        const std::size_t a = s.axis, budget = item.cap - item.end;
        const T pos = s.pos;
        const std::vector<Ref> src(refs_.begin() + std::ptrdiff_t(item.begin), refs_.begin() + std::ptrdiff_t(item.end));
        std::vector<Ref> right;
        right.reserve(s.right_count + 16);
        std::size_t nl = 0, duplicates = 0;
        Aabb<T> box[2], centers[2];
        auto put = [&](int side, const Ref& r) {
            box[side].extend(r.box);
            centers[side].extend(r.center());
            if (side == 0) refs_[item.begin + nl++] = r;
            else right.push_back(r);
        };
        // Unsplitting weighs a straddler against the binned children (their boxes and counts as they grow).
        Aabb<T> lbox = s.left_box, rbox = s.right_box;
        double cl = double(s.left_count), cr = double(s.right_count);
        for (const Ref& r : src) {
            if (r.box.hi[a] <= pos) {
                put(0, r);
                continue;
            }
            if (r.box.lo[a] >= pos) {
                put(1, r);
                continue;
            }
            Aabb<T> l, rr;
            split_triangle(tris_[r.id], r.box, a, pos, l, rr);
            if (rr.is_empty() || l.is_empty()) {  // the triangle's part in r.box lies on one side only
                put(rr.is_empty() ? 0 : 1, {rr.is_empty() ? l : rr, r.id});
                continue;
            }
            const double whole_left = double(merge(lbox, r.box).half_area()) * cl + double(rbox.half_area()) * (cr - 1);
            const double whole_right = double(lbox.half_area()) * (cl - 1) + double(merge(rbox, r.box).half_area()) * cr;
            const double both = double(lbox.half_area()) * cl + double(rbox.half_area()) * cr;
            if (duplicates >= budget || (config_.unsplit && std::min(whole_left, whole_right) < both)) {
                if (whole_left <= whole_right) {
                    put(0, r);
                    lbox.extend(r.box);
                    cr -= 1;
                } else {
                    put(1, r);
                    rbox.extend(r.box);
                    cl -= 1;
                }
                continue;
            }
            put(0, {l, r.id});
            put(1, {rr, r.id});
            ++duplicates;
        }
        if (nl == 0 || right.empty()) {
            std::copy(src.begin(), src.end(), refs_.begin() + std::ptrdiff_t(item.begin));
            return false;
        }
        const std::size_t nr = right.size(), remaining = budget - duplicates;
        const std::size_t right_begin = item.begin + nl + remaining * nl / (nl + nr);
        std::copy(right.begin(), right.end(), refs_.begin() + std::ptrdiff_t(right_begin));
        out = {nl, nr, duplicates, {box[0], box[1]}, {centers[0], centers[1]}, true};
        return true;
    }

    std::span<const Triangle<T>> tris_;
    Config config_;
    ThreadPool* pool_;
    std::size_t budget_;
    double root_area_ = 0;
    std::vector<BinaryNode<T>> nodes_;
    std::vector<Ref> refs_;  // every node's references in its range; leaves keep theirs in place
    std::atomic<std::uint32_t> node_count_{0};
};

}  // namespace boxwood
