#pragma once
// Top-down binned SAH builder.
//
// References: I. Wald, "On fast Construction of SAH-based Bounding Volume Hierarchies", IEEE RT 2007
// (binning centroids into K equal bins per axis and sweeping the bins for the best split);
// MacDonald & Booth 1990 (the surface area heuristic).
//
// The builder sees only primitive boxes (never triangles); it bins them by box centre. Each split's two children are
// built as tasks on the pool once they are big enough; nodes above `parallel_binning_threshold`
// primitives are binned in parallel. Leaves are chosen by the SAH: a node becomes a leaf when it holds
// at most max_leaf_size primitives and testing them all is no dearer than the best split.
#include <algorithm>
#include <array>
#include <atomic>
#include <bit>
#include <cstddef>
#include <cstdint>
#include <limits>
#include <span>
#include <stdexcept>
#include <type_traits>
#include <vector>

#if defined(__SSE2__)
#include <immintrin.h>
#endif

#include "boxwood/build/node_storage.hpp"
#include "boxwood/build/config.hpp"
#include "boxwood/build/layout.hpp"
#include "boxwood/math/ray.hpp"
#include "boxwood/bvh.hpp"
#include "boxwood/build/top_down.hpp"
#include "boxwood/parallel/thread_pool.hpp"

namespace boxwood {

template <class T>
class BinnedSahBuilder {
public:
    struct Config {
        // Bins per axis, 2..max_bin_count. 24 measured best of 16/20/24/28 on the shared meshes (all within
        // 3% of the full sweep SAH; docs/BENCHMARKS.md) at the same build time; the SAH of a greedy
        // top-down build is not monotone in it.
        std::size_t bin_count = 24;
        std::size_t min_leaf_size = 1;     // nodes with at most this many primitives are always leaves
        std::size_t max_leaf_size = 8;     // nodes with more primitives are always split
        SahCost sah{};                     // costs used to pick splits and leaves
        std::size_t task_threshold = 4096; // a child with at least this many primitives is built as a task
        std::size_t parallel_binning_threshold = 65536;  // nodes this big are binned by several threads
    };
    static constexpr std::size_t max_bin_count = 64;

    // Builds over the primitives' boxes, binning by box centre. Threads: the pool's, or the caller's alone
    // when pool is null. The result's prim_ids are indices into boxes. Boxes must be valid (lo <= hi,
    // finite): input.hpp checks meshes before they get here.
    [[nodiscard]] static BinaryBvh<T> build(std::span<const Aabb<T>> boxes, const Config& config,
                                            ThreadPool* pool = nullptr) {
        if (config.bin_count < 2 || config.bin_count > max_bin_count)
            throw std::invalid_argument("bin_count must be in [2, 64]");
        detail::check_top_down(config.min_leaf_size, config.max_leaf_size, config.sah, boxes.size());
        BinnedSahBuilder builder(boxes, config, pool);
        return builder.run();
    }

private:
    // 32 bytes for float: partitioning moves these, so they are kept small.
    // (lo, hi, id, pad: the float binning loop relies on this order.)
    struct Ref {
        Aabb<T> box;
        std::uint32_t id;
        std::uint32_t pad = 0;
        [[nodiscard]] Vec3<T> center() const { return box.center(); }
    };
    // Trivially constructible, so that a node's bins cost only what bin_count initialises.
    // Four lanes per corner so the float path can update a bin with one SSE min and max; lane 3 is
    // padding and never read.
    struct alignas(16) Bin {
        T lo[4], hi[4];
        std::uint32_t count;

        void clear() {
            for (int a = 0; a < 4; ++a) { lo[a] = std::numeric_limits<T>::infinity(); hi[a] = -lo[a]; }
            count = 0;
        }
        void extend(const Aabb<T>& b) {
            for (int a = 0; a < 3; ++a) { lo[a] = std::min(lo[a], b.lo[a]); hi[a] = std::max(hi[a], b.hi[a]); }
        }
        // The sweep's inner operation: one SSE min and max for float (the compiler left std::min scalar).
        void merge(const Bin& b) {
#if defined(__SSE2__)
            if constexpr (std::is_same_v<T, float>) {
                _mm_store_ps(lo, _mm_min_ps(_mm_load_ps(lo), _mm_load_ps(b.lo)));
                _mm_store_ps(hi, _mm_max_ps(_mm_load_ps(hi), _mm_load_ps(b.hi)));
                count += b.count;
                return;
            }
#endif
            for (int a = 0; a < 3; ++a) { lo[a] = std::min(lo[a], b.lo[a]); hi[a] = std::max(hi[a], b.hi[a]); }
            count += b.count;
        }
        // Half the surface area; 0 when empty (every lane still at +-inf).
        [[nodiscard]] T half_area() const {
            if (count == 0) return T(0);
            const T ex = hi[0] - lo[0], ey = hi[1] - lo[1], ez = hi[2] - lo[2];
            return ex * ey + ey * ez + ez * ex;
        }
        [[nodiscard]] Aabb<T> box() const { return {{lo[0], lo[1], lo[2]}, {hi[0], hi[1], hi[2]}}; }
    };
    struct Bins {
        Bin bin[3][max_bin_count];
        void clear(std::size_t n) {
            for (auto& axis : bin)
                for (std::size_t k = 0; k < n; ++k) axis[k].clear();
        }
    };

    // A node to split: its range of refs and the bounds of their centres (the binning domain).
    struct Item {
        std::uint32_t node;
        std::size_t begin, end, depth;
        Aabb<T> centers;
    };
    struct Split {
        int axis = -1;
        std::size_t bin = 0;  // left side: bins [0, bin)
        T cost = std::numeric_limits<T>::infinity();
        Aabb<T> left_box, right_box;
    };

    BinnedSahBuilder(std::span<const Aabb<T>> boxes, const Config& config, ThreadPool* pool)
        : boxes_(boxes), config_(config), pool_(pool) {}

    BinaryBvh<T> run() {
        const std::size_t n = boxes_.size();
        BinaryBvh<T> bvh;
        if (n == 0) return bvh;
        refs_ = ScratchArray<Ref>(n);
        const std::size_t grain = 16384;
        // Per-chunk bounds, reduced in order so the result does not depend on thread timing.
        std::vector<std::pair<Aabb<T>, Aabb<T>>> partial((n + grain - 1) / grain);
        parallel_for(pool_, 0, n, grain, [&](std::size_t b, std::size_t e) {
            Aabb<T> box, ctr;
            for (std::size_t i = b; i < e; ++i) {
                refs_[i] = {boxes_[i], static_cast<std::uint32_t>(i), 0};
                box.extend(boxes_[i]);
                ctr.extend(refs_[i].center());
            }
            partial[b / grain] = {box, ctr};
        });
        Aabb<T> root_box, root_centers;
        for (const auto& [b, c] : partial) { root_box.extend(b); root_centers.extend(c); }

        // Uninitialised scratch (every node below node_count_ is written before it is read; zeroing 2n nodes
        // took one thread while the others waited); the output is a copy of the used part, in depth-first
        // order.
        nodes_ = ScratchArray<BinaryNode<T>>(2 * n - 1);
        nodes_[0].set_bounds(root_box);
        node_count_.store(1);
        {
            TaskGroup group(pool_);
            auto split_node = [this](const Item& item, Item out[2]) { return split(item, out); };
            detail::build_top_down(Item{0, 0, n, 0, root_centers}, split_node, config_.task_threshold, pool_ ? &group : nullptr);
            group.wait();
        }
        const std::span<const BinaryNode<T>> built(nodes_.data(), node_count_.load());

        resize_huge(bvh.prim_ids, n);
        parallel_for(pool_, 0, n, grain, [&](std::size_t b, std::size_t e) {
            for (std::size_t i = b; i < e; ++i) bvh.prim_ids[i] = refs_[i].id;
        });
        if (pool_) {
            bvh.nodes = depth_first_order(built);
        } else {  // one thread allocates nodes in depth-first order already
            allocate_nodes(bvh.nodes, built.size());
            std::copy(built.begin(), built.end(), bvh.nodes.begin());
        }
        return bvh;
    }

    void make_leaf(const Item& item) {
        BinaryNode<T>& node = nodes_[item.node];
        node.index = static_cast<std::uint32_t>(item.begin);
        node.prim_count = static_cast<std::uint32_t>(item.end - item.begin);
    }

    // Splits item's node into two children (returned in out), or makes it a leaf and returns false.
    bool split(const Item& item, Item out[2]) {
        const std::size_t n = item.end - item.begin;
        if (n <= config_.min_leaf_size) {
            make_leaf(item);
            return false;
        }
        // Small nodes get fewer bins: n + 1 bins already allow every split that equal-width bins can
        // tell apart on average, and each bin costs clearing and sweeping.
        const std::size_t bins = std::clamp<std::size_t>(n + 1, 2, config_.bin_count);
        const Vec3<T> extent = item.centers.extent();
        Vec3<T> scale;
        for (int a = 0; a < 3; ++a) {
            scale[a] = extent[a] > T(0) ? T(bins) * (T(1) - std::numeric_limits<T>::epsilon()) / extent[a] : T(0);
            // A centroid extent so small (near-denormal) that bins / extent overflows: treat the axis as flat,
            // since (c - origin) * inf would give bin indices of inf (out of range) and NaN.
            if (!(scale[a] <= std::numeric_limits<T>::max())) scale[a] = T(0);
        }

        // Near the depth limit, fall back to median splits, which halve the count and so always fit.
        const bool depth_guard = item.depth + std::bit_width(n) + 2 >= max_tree_depth;
        const Split best = depth_guard ? Split{} : find_split(item, scale, bins);

        // Costs relative to this node's area: split = Ct + Ci (A_L N_L + A_R N_R) / A, leaf = Ci N.
        const T area = nodes_[item.node].bounds().half_area();
        const T ct = T(config_.sah.traversal_cost), ci = T(config_.sah.intersection_cost);
        const T split_cost = best.axis < 0 ? std::numeric_limits<T>::infinity()
                             : area > T(0) ? ct + ci * best.cost / area
                                           : ct;
        if (n <= config_.max_leaf_size && ci * T(n) <= split_cost) {
            make_leaf(item);
            return false;
        }

        std::size_t mid, i;
        Aabb<T> left_box, right_box, left_centers, right_centers;
        if (best.axis >= 0) {
            const auto axis = static_cast<std::size_t>(best.axis);
            const T origin = item.centers.lo[axis], s = scale[axis];
            const std::size_t last = bins - 1;
            auto goes_left = [&](T c) { return bin_index(c, origin, s, last) < best.bin; };
#if defined(__SSE2__)
            if constexpr (std::is_same_v<T, float>) {
                // Centres and their bounds four lanes at a time; the bin test reads the split axis' lane.
                const __m128 half = _mm_set1_ps(0.5f);
                const __m128 lane3_off = _mm_castsi128_ps(_mm_setr_epi32(-1, -1, -1, 0));
                __m128 l_lo = _mm_set1_ps(std::numeric_limits<float>::infinity()), l_hi = _mm_sub_ps(_mm_setzero_ps(), l_lo);
                __m128 r_lo = l_lo, r_hi = l_hi;
                auto centre = [&](const Ref& r) {  // lane 3: see bin_range
                    return _mm_mul_ps(_mm_add_ps(_mm_loadu_ps(&r.box.lo.x),
                                                 _mm_and_ps(_mm_loadu_ps(&r.box.hi.x), lane3_off)), half);
                };
                auto lane = [axis](__m128 c) {
                    alignas(16) float v[4];
                    _mm_store_ps(v, c);
                    return v[axis];
                };
                i = hoare_partition(item.begin, item.end, centre, [&](__m128 c) { return goes_left(lane(c)); },
                                    [&](__m128 c) { l_lo = _mm_min_ps(l_lo, c); l_hi = _mm_max_ps(l_hi, c); },
                                    [&](__m128 c) { r_lo = _mm_min_ps(r_lo, c); r_hi = _mm_max_ps(r_hi, c); });
                alignas(16) float v[4][4];
                _mm_store_ps(v[0], l_lo); _mm_store_ps(v[1], l_hi); _mm_store_ps(v[2], r_lo); _mm_store_ps(v[3], r_hi);
                left_centers = {{v[0][0], v[0][1], v[0][2]}, {v[1][0], v[1][1], v[1][2]}};
                right_centers = {{v[2][0], v[2][1], v[2][2]}, {v[3][0], v[3][1], v[3][2]}};
            } else
#endif
            {
                i = hoare_partition(item.begin, item.end, [](const Ref& r) { return r.center(); },
                                    [&](const Vec3<T>& c) { return goes_left(c[axis]); },
                                    [&](const Vec3<T>& c) { left_centers.extend(c); },
                                    [&](const Vec3<T>& c) { right_centers.extend(c); });
            }
            mid = i;
            left_box = best.left_box;
            right_box = best.right_box;
        } else {
            // No usable SAH split (all centres equal, or the depth guard): median along the widest axis.
            const std::size_t axis = largest_axis(extent);
            mid = item.begin + n / 2;
            std::nth_element(refs_.data() + item.begin, refs_.data() + mid, refs_.data() + item.end,
                             [axis](const Ref& a, const Ref& b) { return a.center()[axis] < b.center()[axis]; });
            for (std::size_t k = item.begin; k < mid; ++k) { left_box.extend(refs_[k].box); left_centers.extend(refs_[k].center()); }
            for (std::size_t k = mid; k < item.end; ++k) { right_box.extend(refs_[k].box); right_centers.extend(refs_[k].center()); }
        }

        const std::uint32_t first = node_count_.fetch_add(2, std::memory_order_relaxed);
        BinaryNode<T>& node = nodes_[item.node];
        node.index = first;
        node.prim_count = 0;
        nodes_[first].set_bounds(left_box);
        nodes_[first + 1].set_bounds(right_box);
        out[0] = {first, item.begin, mid, item.depth + 1, left_centers};
        out[1] = {first + 1, mid, item.end, item.depth + 1, right_centers};
        return true;
    }

    // Hoare partition of refs_[begin, end) by goes_left(centre(ref)), calling on_left / on_right with each
    // reference's centre as it is placed; returns the first index of the right side.
    template <class Centre, class GoesLeft, class OnLeft, class OnRight>
    std::size_t hoare_partition(std::size_t i, std::size_t j, Centre&& centre, GoesLeft&& goes_left, OnLeft&& on_left,
                                OnRight&& on_right) {
        for (;;) {
            for (; i < j; ++i) {
                const auto c = centre(refs_[i]);
                if (!goes_left(c)) break;
                on_left(c);
            }
            for (; i < j; --j) {
                const auto c = centre(refs_[j - 1]);
                if (goes_left(c)) break;
                on_right(c);
            }
            if (i >= j) return i;
            std::swap(refs_[i], refs_[j - 1]);
        }
    }

    Split find_split(const Item& item, const Vec3<T>& scale, std::size_t bins) const {
        const std::size_t n = item.end - item.begin;
        Bins set;
        set.clear(bins);
        if (pool_ && n >= config_.parallel_binning_threshold) {
            const std::size_t grain = 16384;
            std::vector<Bins> partial((n + grain - 1) / grain);
            parallel_for(pool_, item.begin, item.end, grain, [&](std::size_t b, std::size_t e) {
                Bins& local = partial[(b - item.begin) / grain];
                local.clear(bins);
                bin_range(b, e, item.centers.lo, scale, bins, local);
            });
            for (const Bins& p : partial)  // in chunk order: deterministic
                for (int a = 0; a < 3; ++a)
                    for (std::size_t k = 0; k < bins; ++k) set.bin[a][k].merge(p.bin[a][k]);
        } else {
            bin_range(item.begin, item.end, item.centers.lo, scale, bins, set);
        }

        // Sweep each axis: right-to-left suffix areas, then left-to-right, keeping the cheapest split.
        // Costs here are unnormalised: A_L N_L + A_R N_R. Only the winner's boxes are assembled.
        Split best;
        auto consider = [&](int a, std::size_t k, std::uint32_t left_count, T cost) {
            if (left_count != 0 && left_count != n && cost < best.cost) {
                best.axis = a;
                best.bin = k;
                best.cost = cost;
            }
        };
#if defined(__SSE2__)
        if constexpr (std::is_same_v<T, float>) {
            sweep_sse(set, bins, scale, consider);
        } else
#endif
        {
            for (int a = 0; a < 3; ++a) {
                if (scale[a] == T(0)) continue;
                const Bin* axis = set.bin[a];
                T right_cost[max_bin_count];
                Bin acc;
                acc.clear();
                for (std::size_t k = bins - 1; k > 0; --k) {
                    acc.merge(axis[k]);
                    right_cost[k] = acc.half_area() * T(acc.count);
                }
                acc.clear();
                for (std::size_t k = 1; k < bins; ++k) {
                    acc.merge(axis[k - 1]);
                    consider(a, k, acc.count, acc.half_area() * T(acc.count) + right_cost[k]);
                }
            }
        }
        if (best.axis >= 0) {
            Bin left, right;
            left.clear();
            right.clear();
            for (std::size_t k = 0; k < bins; ++k) (k < best.bin ? left : right).merge(set.bin[best.axis][k]);
            best.left_box = left.box();
            best.right_box = right.box();
        }
        return best;
    }

#if defined(__SSE2__)
    // The float sweep, the three axes at once (lane a = axis a): each step merges one bin per axis, then a
    // transpose turns the three accumulated boxes' extents into x, y and z vectors so that one expression
    // gives all three half areas. Candidates are then offered axis by axis in the scalar sweep's order, so
    // ties break the same way.
    template <class Consider>
    static void sweep_sse(const Bins& set, std::size_t bins, const Vec3<T>& scale, Consider&& consider) {
        auto half_areas = [](const __m128 lo[3], const __m128 hi[3]) {
            __m128 ex = _mm_sub_ps(hi[0], lo[0]), ey = _mm_sub_ps(hi[1], lo[1]), ez = _mm_sub_ps(hi[2], lo[2]);
            __m128 unused = _mm_setzero_ps();
            _MM_TRANSPOSE4_PS(ex, ey, ez, unused);  // now ex = (x extent of axis 0's box, of axis 1's, ...)
            return _mm_add_ps(_mm_add_ps(_mm_mul_ps(ex, ey), _mm_mul_ps(ey, ez)), _mm_mul_ps(ez, ex));
        };
        auto counts = [&](std::size_t k) {
            return _mm_setr_epi32(int(set.bin[0][k].count), int(set.bin[1][k].count), int(set.bin[2][k].count), 0);
        };
        const __m128 inf = _mm_set1_ps(std::numeric_limits<float>::infinity()), neg_inf = _mm_sub_ps(_mm_setzero_ps(), inf);
        __m128 lo[3] = {inf, inf, inf}, hi[3] = {neg_inf, neg_inf, neg_inf};
        __m128i count = _mm_setzero_si128();
        __m128 right_cost[max_bin_count];
        for (std::size_t k = bins - 1; k > 0; --k) {
            for (int a = 0; a < 3; ++a) {
                lo[a] = _mm_min_ps(lo[a], _mm_load_ps(set.bin[a][k].lo));
                hi[a] = _mm_max_ps(hi[a], _mm_load_ps(set.bin[a][k].hi));
            }
            count = _mm_add_epi32(count, counts(k));
            right_cost[k] = _mm_mul_ps(half_areas(lo, hi), _mm_cvtepi32_ps(count));
        }
        alignas(16) float cost[max_bin_count][4];
        alignas(16) std::uint32_t left_count[max_bin_count][4];
        for (int a = 0; a < 3; ++a) { lo[a] = inf; hi[a] = neg_inf; }
        count = _mm_setzero_si128();
        for (std::size_t k = 1; k < bins; ++k) {
            for (int a = 0; a < 3; ++a) {
                lo[a] = _mm_min_ps(lo[a], _mm_load_ps(set.bin[a][k - 1].lo));
                hi[a] = _mm_max_ps(hi[a], _mm_load_ps(set.bin[a][k - 1].hi));
            }
            count = _mm_add_epi32(count, counts(k - 1));
            // Empty sides give inf * 0 = NaN here; consider() rejects them by their counts first.
            _mm_store_ps(cost[k], _mm_add_ps(_mm_mul_ps(half_areas(lo, hi), _mm_cvtepi32_ps(count)), right_cost[k]));
            _mm_store_si128(reinterpret_cast<__m128i*>(left_count[k]), count);
        }
        for (int a = 0; a < 3; ++a) {
            if (scale[a] == T(0)) continue;
            for (std::size_t k = 1; k < bins; ++k) consider(a, k, left_count[k][a], cost[k][a]);
        }
    }
#endif

    void bin_range(std::size_t b, std::size_t e, const Vec3<T>& origin, const Vec3<T>& scale, std::size_t bins,
                   Bins& out) const {
        const std::size_t last = bins - 1;
#if defined(__SSE2__)
        if constexpr (std::is_same_v<T, float>) {
            // Same arithmetic as bin_index (so partitioning agrees), four lanes at once. Consecutive
            // references often land in the same bin, and each update is a load-min-store on it; two
            // bin sets, alternating, halve that chain through memory (Embree bins two at a time too).
            const __m128 o = _mm_setr_ps(origin.x, origin.y, origin.z, 0.0f);
            const __m128 sc = _mm_setr_ps(scale.x, scale.y, scale.z, 0.0f);
            const __m128 zero = _mm_setzero_ps(), half = _mm_set1_ps(0.5f);
            const __m128i top = _mm_set1_epi32(static_cast<int>(last));
            const __m128 lane3_off = _mm_castsi128_ps(_mm_setr_epi32(-1, -1, -1, 0));
            // The second set pays for itself only over enough references to amortise clearing and merging it.
            const bool two_sets = e - b >= 64;
            Bins second;
            if (two_sets) second.clear(bins);
            Bins& other = two_sets ? second : out;
            auto add = [&](const Ref& r, Bins& set) {
                // Ref is {lo.xyz, hi.xyz, id, pad}: lane 3 of the lo load is hi.x and of the hi load the
                // id's bits, which are cleared so that no denormal pattern reaches the arithmetic.
                const __m128 lo = _mm_loadu_ps(&r.box.lo.x);
                const __m128 hi = _mm_and_ps(_mm_loadu_ps(&r.box.hi.x), lane3_off);
                const __m128 c = _mm_mul_ps(_mm_add_ps(lo, hi), half);
                const __m128 f = _mm_max_ps(_mm_mul_ps(_mm_sub_ps(c, o), sc), zero);
                const __m128i k = _mm_min_epi16(_mm_cvttps_epi32(f), top);  // indices and `last` are < 2^15
                alignas(16) std::int32_t idx[4];
                _mm_store_si128(reinterpret_cast<__m128i*>(idx), k);
                for (int a = 0; a < 3; ++a) {
                    Bin& bin = set.bin[a][idx[a]];
                    _mm_store_ps(bin.lo, _mm_min_ps(_mm_load_ps(bin.lo), lo));
                    _mm_store_ps(bin.hi, _mm_max_ps(_mm_load_ps(bin.hi), hi));
                    ++bin.count;
                }
            };
            std::size_t i = b;
            for (; i + 1 < e; i += 2) {
                add(refs_[i], out);
                add(refs_[i + 1], other);
            }
            if (i < e) add(refs_[i], out);
            if (two_sets)
                for (int a = 0; a < 3; ++a)
                    for (std::size_t k = 0; k < bins; ++k) out.bin[a][k].merge(second.bin[a][k]);
            return;
        }
#endif
        for (std::size_t i = b; i < e; ++i) {
            const Ref& r = refs_[i];
            const Vec3<T> c = r.center();
            for (int a = 0; a < 3; ++a) {
                Bin& bin = out.bin[a][bin_index(c[a], origin[a], scale[a], last)];
                bin.extend(r.box);
                ++bin.count;
            }
        }
    }

    // Truncation toward zero of a value in [0, bins): the same as the float path's cvttps (so binning and
    // partitioning agree), and a signed conversion is one instruction where size_t's is not.
    static std::size_t bin_index(T c, T origin, T scale, std::size_t last) {
        const T f = std::max((c - origin) * scale, T(0));
        return std::min(static_cast<std::size_t>(static_cast<std::int32_t>(f)), last);
    }

    std::span<const Aabb<T>> boxes_;
    Config config_;
    ThreadPool* pool_;
    ScratchArray<Ref> refs_;
    ScratchArray<BinaryNode<T>> nodes_;
    std::atomic<std::uint32_t> node_count_{0};
};

}  // namespace boxwood
