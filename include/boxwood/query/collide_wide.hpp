#pragma once
// collide (query/collide.hpp) over the 8-wide form of two float meshes (MeshBvh::wide: WideNode<8> over
// blocks of four triangles). The simultaneous traversal is the binary walk's (a node pair whose boxes
// overlap is opened on the side with the larger box, after Gottschalk, Lin, Manocha's OBBTree rule), but an
// opening tests all eight children of that side against the other side's box in one pass, and a tree a
// third as deep has fewer pairs to open. Where b's node is opened, its eight child boxes are carried into
// a's frame together by Arvo's map (centre through M, half extents through |M|; J. Arvo, "Transforming
// Axis-Aligned Bounding Boxes", Graphics Gems 1990), widened as Transform::apply_box widens, so that every
// point of the box as apply_point rounds it lies inside.
//
// The narrow phase is the binary walk's: each triangle of b's leaf placed by Transform::apply_point, pairs
// whose triangle boxes overlap handed to triangles_intersect. It runs outside the SIMD kernels (a function
// compiled for the including unit's target and never inlined into them), so it computes what the binary
// walk computes bit for bit; the culls above it are conservative in both walks, so both return the same
// pairs (tested against each other and against all-pairs brute force in tests/cpp/test_collide.cpp).
//
// Kernels: AVX2 (eight floats per row in a ymm register; AVX-512 machines run it too) and portable scalar,
// chosen at run time (CollideConfig::isa).
#include <algorithm>
#include <array>
#include <atomic>
#include <cmath>
#include <cstddef>
#include <cstdint>
#include <cstring>
#include <limits>
#include <span>
#include <vector>

#include "boxwood/math/transform.hpp"
#include "boxwood/node/wide.hpp"
#include "boxwood/overlap.hpp"  // detail::boxes_overlap
#include "boxwood/parallel/thread_pool.hpp"
#include "boxwood/primitive/triangle_block.hpp"
#include "boxwood/primitive/triangle_triangle.hpp"
#include "boxwood/query/collide_config.hpp"
#include "boxwood/simd/cpu.hpp"
#include "boxwood/wide_mesh_bvh.hpp"

#if BOXWOOD_X86
#include <immintrin.h>
#endif

namespace boxwood {
namespace detail {

// A node pair of the wide walk: child words (an inner node's index, or a leaf's blocks) and their boxes,
// lo x, y, z then hi x, y, z; box_b is b's box in a's frame.
struct WideCollidePair {
    std::uint32_t a, b;
    float box_a[6], box_b[6];
};

// b -> a as the kernels read it.
struct WideCollideFrame {
    Transform<float> x;
    float m[3][3], abs_m[3][3], t[3], abs_t[3];
    bool identity;
    explicit WideCollideFrame(const Transform<float>& b_to_a) : x(b_to_a), identity(b_to_a.is_identity()) {
        for (std::size_t i = 0; i < 3; ++i) {
            for (std::size_t j = 0; j < 3; ++j) m[i][j] = x.rows[i][j], abs_m[i][j] = std::fabs(x.rows[i][j]);
            t[i] = x.translation[i], abs_t[i] = std::fabs(x.translation[i]);
        }
    }
};

// The box (lo, hi) in a's frame: Transform::apply_box, which the kernels compute lane for lane.
inline void place_box(const WideCollideFrame& f, const float lo[3], const float hi[3], float out[6]) {
    const Aabb<float> p = f.x.apply_box({{lo[0], lo[1], lo[2]}, {hi[0], hi[1], hi[2]}});
    for (std::size_t a = 0; a < 3; ++a) out[a] = p.lo[a], out[a + 3] = p.hi[a];
}

[[nodiscard]] inline bool boxes6_overlap(const float* a, const float* b) {
    return a[0] <= b[3] && b[0] <= a[3] && a[1] <= b[4] && b[1] <= a[4] && a[2] <= b[5] && b[2] <= a[5];
}
[[nodiscard]] inline float half_area6(const float* b) {
    const float x = b[3] - b[0], y = b[4] - b[1], z = b[5] - b[2];
    return x * y + y * z + z * x;
}
[[nodiscard]] inline Aabb<float> aabb6(const float* b) { return {{b[0], b[1], b[2]}, {b[3], b[4], b[5]}}; }

// The narrow phase of a leaf pair (see the header comment). Not a kernel: compiled for the caller's target.
//
// Self-collision (a and b the same tree, `self`): pairs of distinct triangles, each reported once as (smaller id,
// larger id), skipping two references to one triangle and adjacent triangles, as self_collide's binary walk:
// sharing a vertex index in `faces` when it is given, else an exactly equal vertex position. Each pair is
// tested with the smaller id's triangle first, the order of the brute force it is checked against.
class WideCollideLeaves {
public:
    WideCollideLeaves(const WideMeshBvh<WideNode<8>>& a, const WideMeshBvh<WideNode<8>>& b, const Transform<float>& m,
                      bool first_only, std::atomic<bool>& stop, bool self = false,
                      std::span<const std::array<std::int64_t, 3>> faces = {})
        : a_(a), b_(b), m_(m), identity_(m.is_identity()), first_only_(first_only), self_(self), faces_(faces),
          stop_(stop) {}

    // Appends the pair's intersecting triangle pairs to out; true to stop (first contact found).
    [[gnu::noinline]] bool leaf_pair(const WideCollidePair& p, std::vector<ContactPair>& out) const {
        if (self_) return self_leaf_pair(p, out);
        constexpr std::size_t most = wide::max_leaf_count * TriangleBlock::lanes;
        Triangle<float> tb[most];
        Aabb<float> boxes_b[most];
        std::uint32_t ids_b[most];
        const Aabb<float> leaf_a = aabb6(p.box_a), leaf_b = aabb6(p.box_b);
        // b's triangles in a's frame, those whose boxes miss a's leaf box dropped (they miss all its triangles').
        const std::size_t n = gather(b_, p.b, !identity_, leaf_a, tb, boxes_b, ids_b);
        if (n == 0) return false;
        const TriangleBlock* blocks_a = a_.blocks.data() + wide::leaf_first(p.a);
        for (std::uint32_t k = 0; k < wide::leaf_count(p.a); ++k)
            for (std::size_t l = 0; l < TriangleBlock::lanes; ++l) {
                const std::uint32_t id = blocks_a[k].prim[l];
                if (id == invalid_id) continue;
                const Triangle<float> ta = blocks_a[k].triangle(l);
                const Aabb<float> box = ta.bounds();
                if (!boxes_overlap(box, leaf_b)) continue;
                for (std::size_t j = 0; j < n; ++j) {
                    if (!boxes_overlap(box, boxes_b[j]) || separated(ta, tb[j]) || !triangles_intersect(ta, tb[j])) continue;
                    out.push_back({id, ids_b[j]});
                    if (first_only_) {
                        stop_.store(true, std::memory_order_relaxed);
                        return true;
                    }
                }
            }
        return false;
    }

private:
    // Whether two triangles (caller ids ia, ib) count as neighbours: see the class comment.
    [[nodiscard]] bool adjacent(std::uint32_t ia, const Triangle<float>& ta, std::uint32_t ib, const Triangle<float>& tb) const {
        if (!faces_.empty()) {
            const auto& fa = faces_[ia];
            const auto& fb = faces_[ib];
            for (std::int64_t x : fa)
                if (x == fb[0] || x == fb[1] || x == fb[2]) return true;
            return false;
        }
        for (const Vec3<float>& x : {ta.p0, ta.p1, ta.p2})
            if (x == tb.p0 || x == tb.p1 || x == tb.p2) return true;
        return false;
    }
    // A leaf word's triangles (placed by m_ when `place`), their boxes and ids, those whose box meets `within`;
    // returns their count.
    std::size_t gather(const WideMeshBvh<WideNode<8>>& tree, std::uint32_t word, bool place, const Aabb<float>& within,
                       Triangle<float>* tris, Aabb<float>* boxes, std::uint32_t* ids) const {
        std::size_t n = 0;
        const TriangleBlock* blocks = tree.blocks.data() + wide::leaf_first(word);
        for (std::uint32_t k = 0; k < wide::leaf_count(word); ++k)
            for (std::size_t l = 0; l < TriangleBlock::lanes; ++l) {
                if (blocks[k].prim[l] == invalid_id) continue;
                Triangle<float> t = blocks[k].triangle(l);
                if (place) t = {m_.apply_point(t.p0), m_.apply_point(t.p1), m_.apply_point(t.p2)};
                const Aabb<float> box = t.bounds();
                if (!boxes_overlap(box, within)) continue;
                tris[n] = t, boxes[n] = box, ids[n] = blocks[k].prim[l];
                ++n;
            }
        return n;
    }
    bool self_leaf_pair(const WideCollidePair& p, std::vector<ContactPair>& out) const {
        constexpr std::size_t most = wide::max_leaf_count * TriangleBlock::lanes;
        Triangle<float> ta[most], tb[most];
        Aabb<float> boxes_a[most], boxes_b[most];
        std::uint32_t ids_a[most], ids_b[most];
        const bool same = p.a == p.b;
        const std::size_t na = gather(a_, p.a, false, aabb6(p.box_b), ta, boxes_a, ids_a);
        const std::size_t nb = same ? na : gather(a_, p.b, false, aabb6(p.box_a), tb, boxes_b, ids_b);
        const Triangle<float>* other = same ? ta : tb;
        const Aabb<float>* other_boxes = same ? boxes_a : boxes_b;
        const std::uint32_t* other_ids = same ? ids_a : ids_b;
        for (std::size_t i = 0; i < na; ++i)
            for (std::size_t j = same ? i + 1 : 0; j < nb; ++j) {
                if (!boxes_overlap(boxes_a[i], other_boxes[j]) || ids_a[i] == other_ids[j]) continue;
                if (adjacent(ids_a[i], ta[i], other_ids[j], other[j]) || separated(ta[i], other[j])) continue;
                // The smaller id's triangle first, as the binary walk and the brute force test them.
                const bool swapped = other_ids[j] < ids_a[i];
                if (!(swapped ? triangles_intersect(other[j], ta[i]) : triangles_intersect(ta[i], other[j]))) continue;
                out.push_back({std::min(ids_a[i], other_ids[j]), std::max(ids_a[i], other_ids[j])});
                if (first_only_) {
                    stop_.store(true, std::memory_order_relaxed);
                    return true;
                }
            }
        return false;
    }

    const WideMeshBvh<WideNode<8>>& a_;
    const WideMeshBvh<WideNode<8>>& b_;
    Transform<float> m_;
    bool identity_, first_only_, self_;
    std::span<const std::array<std::int64_t, 3>> faces_;
    std::atomic<bool>& stop_;
};

// What a kernel's walk reads.
struct WideCollideInputs {
    const WideNode<8>* a;
    const WideNode<8>* b;
    const WideCollideFrame* frame;
    const WideCollideLeaves* leaves;
    bool first_only;
    const std::atomic<bool>* stop;
    bool self;  // a and b are one tree (identity frame): a pair of one node stands for its pairs of distinct children
};

// first_contact's order among a pair's surviving children (pushed in this order, so the last is opened
// first): the binary walk's, the overlap of the two boxes against the sum of their half areas, larger
// last; pairs of zero size (points) last of all.
inline void order_for_contact(WideCollidePair* kids, int n) {
    float score[8];
    for (int k = 0; k < n; ++k) {
        const float size = half_area6(kids[k].box_a) + half_area6(kids[k].box_b);
        float o[6];
        for (int r = 0; r < 3; ++r) o[r] = std::max(kids[k].box_a[r], kids[k].box_b[r]);
        for (int r = 3; r < 6; ++r) o[r] = std::min(kids[k].box_a[r], kids[k].box_b[r]);
        const float overlap = std::max(half_area6(o), 0.0f);
        score[k] = size > 0.0f ? overlap / size : std::numeric_limits<float>::infinity();
        if (!(score[k] == score[k])) score[k] = 0.0f;
    }
    for (int k = 1; k < n; ++k)
        for (int j = k; j > 0 && score[j - 1] > score[j]; --j) {
            std::swap(score[j - 1], score[j]);
            std::swap(kids[j - 1], kids[j]);
        }
}

// ------------------------------------------------------------------------------------ portable scalar
namespace collide_wide_scalar {
#define BOXWOOD_COLLIDE_TARGET
struct Frame {
    const WideCollideFrame& f;
    explicit Frame(const WideCollideFrame& x) : f(x) {}
};
inline unsigned valid_lanes(const WideNode<8>& node) {
    unsigned m = 0;
    for (unsigned l = 0; l < 8; ++l) m |= unsigned(node.child[l] != wide::empty_child) << l;
    return m;
}
// Lanes of node whose child box overlaps box.
inline unsigned overlap_children(const WideNode<8>& node, const float* box) {
    unsigned m = 0;
    for (unsigned l = 0; l < 8; ++l) {
        const float c[6] = {node.bounds[0][l], node.bounds[1][l], node.bounds[2][l],
                            node.bounds[3][l], node.bounds[4][l], node.bounds[5][l]};
        m |= unsigned(boxes6_overlap(c, box)) << l;
    }
    return m & valid_lanes(node);
}
// The child boxes of b's node in a's frame (out[row][lane]) and the lanes where they overlap box.
inline unsigned placed_children(const WideNode<8>& node, const Frame& frame, const float* box, float out[6][8]) {
    unsigned m = 0;
    for (unsigned l = 0; l < 8; ++l) {
        const float lo[3] = {node.bounds[0][l], node.bounds[1][l], node.bounds[2][l]};
        const float hi[3] = {node.bounds[3][l], node.bounds[4][l], node.bounds[5][l]};
        float placed[6];
        place_box(frame.f, lo, hi, placed);
        for (int r = 0; r < 6; ++r) out[r][l] = placed[r];
        m |= unsigned(boxes6_overlap(placed, box)) << l;
    }
    return m & valid_lanes(node);
}
#include "boxwood/query/collide_wide_kernel.inl"
#undef BOXWOOD_COLLIDE_TARGET
}  // namespace collide_wide_scalar

#if BOXWOOD_X86
// ------------------------------------------------------------------------------------------------- AVX2
namespace collide_wide_avx2 {
#define BOXWOOD_COLLIDE_TARGET BOXWOOD_TARGET_AVX2
struct Frame {
    __m256 m[3][3], abs_m[3][3], t[3], abs_t[3];
    BOXWOOD_TARGET_AVX2 explicit Frame(const WideCollideFrame& f) {
        for (int i = 0; i < 3; ++i) {
            for (int j = 0; j < 3; ++j) m[i][j] = _mm256_set1_ps(f.m[i][j]), abs_m[i][j] = _mm256_set1_ps(f.abs_m[i][j]);
            t[i] = _mm256_set1_ps(f.t[i]), abs_t[i] = _mm256_set1_ps(f.abs_t[i]);
        }
    }
};
BOXWOOD_TARGET_AVX2 inline unsigned valid_lanes(const WideNode<8>& node) {
    const __m256i child = _mm256_load_si256(reinterpret_cast<const __m256i*>(node.child));
    const __m256i empty = _mm256_cmpeq_epi32(child, _mm256_set1_epi32(int(wide::empty_child)));
    return ~unsigned(_mm256_movemask_ps(_mm256_castsi256_ps(empty))) & 0xFFu;
}
// Lanes whose box (rows lo[a], hi[a]) overlaps box.
BOXWOOD_TARGET_AVX2 inline unsigned overlap_rows(const __m256* lo, const __m256* hi, const float* box) {
    __m256 in = _mm256_castsi256_ps(_mm256_set1_epi32(-1));
    for (int a = 0; a < 3; ++a) {
        in = _mm256_and_ps(in, _mm256_cmp_ps(lo[a], _mm256_set1_ps(box[a + 3]), _CMP_LE_OQ));
        in = _mm256_and_ps(in, _mm256_cmp_ps(_mm256_set1_ps(box[a]), hi[a], _CMP_LE_OQ));
    }
    return unsigned(_mm256_movemask_ps(in));
}
BOXWOOD_TARGET_AVX2 inline unsigned overlap_children(const WideNode<8>& node, const float* box) {
    __m256 lo[3], hi[3];
    for (int a = 0; a < 3; ++a) lo[a] = _mm256_load_ps(node.bounds[a]), hi[a] = _mm256_load_ps(node.bounds[a + 3]);
    return overlap_rows(lo, hi, box) & valid_lanes(node);
}
BOXWOOD_TARGET_AVX2 inline __m256 abs8(__m256 x) {
    return _mm256_and_ps(x, _mm256_castsi256_ps(_mm256_set1_epi32(0x7FFFFFFF)));
}
// place_box (Transform::apply_box) lane for lane, fused where it rounds twice: within the same widening.
BOXWOOD_TARGET_AVX2 inline unsigned placed_children(const WideNode<8>& node, const Frame& f, const float* box, float out[6][8]) {
    const __m256 half = _mm256_set1_ps(0.5f), pad = _mm256_set1_ps(8.0f * std::numeric_limits<float>::epsilon());
    __m256 c[3], h[3], ac[3];
    for (int a = 0; a < 3; ++a) {
        const __m256 lo = _mm256_load_ps(node.bounds[a]), hi = _mm256_load_ps(node.bounds[a + 3]);
        c[a] = _mm256_mul_ps(_mm256_add_ps(lo, hi), half);
        h[a] = _mm256_mul_ps(_mm256_sub_ps(hi, lo), half);
        ac[a] = abs8(c[a]);
    }
    __m256 plo[3], phi[3];
    for (int i = 0; i < 3; ++i) {
        const __m256 ci = _mm256_fmadd_ps(f.m[i][2], c[2], _mm256_fmadd_ps(f.m[i][1], c[1], _mm256_fmadd_ps(f.m[i][0], c[0], f.t[i])));
        const __m256 ri = _mm256_fmadd_ps(f.abs_m[i][2], h[2], _mm256_fmadd_ps(f.abs_m[i][1], h[1], _mm256_mul_ps(f.abs_m[i][0], h[0])));
        const __m256 size = _mm256_add_ps(
            _mm256_fmadd_ps(f.abs_m[i][2], ac[2], _mm256_fmadd_ps(f.abs_m[i][1], ac[1], _mm256_fmadd_ps(f.abs_m[i][0], ac[0], f.abs_t[i]))), ri);
        const __m256 widen = _mm256_fmadd_ps(size, pad, ri);
        plo[i] = _mm256_sub_ps(ci, widen);
        phi[i] = _mm256_add_ps(ci, widen);
        _mm256_store_ps(out[i], plo[i]);
        _mm256_store_ps(out[i + 3], phi[i]);
    }
    return overlap_rows(plo, phi, box) & valid_lanes(node);
}
#include "boxwood/query/collide_wide_kernel.inl"
#undef BOXWOOD_COLLIDE_TARGET
}  // namespace collide_wide_avx2
#endif

// The pairs of collide(a, b, b_to_a, config) from the two meshes' wide forms, whose roots' boxes are root_a
// and root_b (the binary trees' root boxes: at hand, where the wide roots' would take two unions); with `self`
// (a and b one tree, b_to_a the identity), those of self_collide(a, faces, config).
[[nodiscard]] inline std::vector<ContactPair> collide_wide(const WideMeshBvh<WideNode<8>>& a,
                                                           const WideMeshBvh<WideNode<8>>& b, const Aabb<float>& root_a,
                                                           const Aabb<float>& root_b, const Transform<float>& b_to_a,
                                                           const CollideConfig& config, ThreadPool* pool, bool self = false,
                                                           std::span<const std::array<std::int64_t, 3>> faces = {}) {
    std::vector<ContactPair> out;
    if (a.empty() || b.empty()) return out;
    const bool first_only = config.stop == CollideStop::first_contact;
    std::atomic<bool> stop{false};
    const WideCollideFrame frame(b_to_a);
    const WideCollideLeaves leaves(a, b, b_to_a, first_only, stop, self, faces);
    const WideCollideInputs in{a.nodes.data(), b.nodes.data(), &frame, &leaves, first_only, &stop, self};
    WideCollidePair root{0, 0, {}, {}};
    const Aabb<float>&ra = root_a, &rb = root_b;
    for (std::size_t k = 0; k < 3; ++k) root.box_a[k] = ra.lo[k], root.box_a[k + 3] = ra.hi[k];
    if (frame.identity) {
        for (std::size_t k = 0; k < 3; ++k) root.box_b[k] = rb.lo[k], root.box_b[k + 3] = rb.hi[k];
    } else {
        const float lo[3] = {rb.lo.x, rb.lo.y, rb.lo.z}, hi[3] = {rb.hi.x, rb.hi.y, rb.hi.z};
        place_box(frame, lo, hi, root.box_b);
    }
    if (!boxes6_overlap(root.box_a, root.box_b)) return out;

    const Isa isa = resolve(config.isa);
    auto expand = [&](const std::vector<WideCollidePair>& from, std::vector<WideCollidePair>& to) {
#if BOXWOOD_X86
        if (isa != Isa::scalar) return collide_wide_avx2::expand_frontier(in, from, to);
#endif
        return collide_wide_scalar::expand_frontier(in, from, to);
    };
    auto walk = [&](const WideCollidePair& start, std::vector<ContactPair>& found, std::vector<WideCollidePair>& stack) {
#if BOXWOOD_X86
        if (isa != Isa::scalar) return collide_wide_avx2::walk(in, start, found, stack);
#endif
        collide_wide_scalar::walk(in, start, found, stack);
    };
    (void)isa;

    // The top of the walk expanded breadth first into tasks for the pool (leaf pairs stay as they are).
    std::vector<WideCollidePair> frontier{root};
    const std::size_t target = pool ? pool->size() * config.task_pairs_per_thread : 0;
    while (frontier.size() < target) {
        std::vector<WideCollidePair> next;
        if (!expand(frontier, next)) break;
        frontier = std::move(next);
    }
    std::vector<std::vector<ContactPair>> found(frontier.size());
    parallel_for(pool, 0, frontier.size(), 1, [&](std::size_t s, std::size_t e) {
        std::vector<WideCollidePair> stack;
        for (std::size_t i = s; i < e; ++i) walk(frontier[i], found[i], stack);
    });
    for (const auto& f : found) out.insert(out.end(), f.begin(), f.end());
    if (first_only) {
        if (out.size() > 1) out.resize(1);
    } else {
        // A tree with spatial splits lists a triangle once per reference: report each pair once.
        std::sort(out.begin(), out.end());
        out.erase(std::unique(out.begin(), out.end()), out.end());
    }
    return out;
}

}  // namespace detail
}  // namespace boxwood
