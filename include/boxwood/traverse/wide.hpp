#pragma once
// Single-ray traversal of wide BVHs (WideNode<8>, WideNode<4>, CompressedWideNode) with leaves of
// triangle blocks: closest hit and any hit, in AVX-512, AVX2 + FMA and portable scalar versions chosen at
// run time.
//
// The algorithm is traverse/ray_single.hpp's, widened as in Wald, Benthin and Boulos, "Getting Rid of
// Packets" (RT 2008) and Embree's BVH8 kernels: one slab test for all children of a node (per-ray near and
// far plane rows chosen by the ray's octant, so no per-child min/max), hit children visited nearest first
// for closest hit (the nearest is taken at once, the others pushed farthest first; any hit takes them in
// lane order, since its first hit ends the search), prefetched when there are several, popped entries
// culled against the current tmax. Boxes are clipped against tmax widened by 2 gamma(3) for the reason given in
// ray_single.hpp, and the leaf test is the block form of the watertight test, so results equal the binary
// path's (the same t, (u, v) and hit/miss; the same prim except between exact ties).
//
// Every kernel is one body (traverse/wide_kernel.inl) compiled per ISA with target attributes, so users
// compile without -march and still get AVX-512 where the CPU has it; `Isa` forces one (tests, benchmarks).
#include <cmath>
#include <cstddef>
#include <cstdint>
#include <limits>
#include <vector>

#include "boxwood/build/config.hpp"
#include "boxwood/math/ray.hpp"
#include "boxwood/math/ray_box.hpp"
#include "boxwood/node/wide.hpp"
#include "boxwood/primitive/triangle_block.hpp"
#include "boxwood/simd/cpu.hpp"

namespace boxwood {

namespace detail {
// What the slab test needs of a ray, with the near and far plane rows of its octant.
struct WideRay {
    float org[3], inv[3];
    // Unsigned, so that a row index moved from a vector register into an address needs no sign extension (six
    // instructions a node).
    std::uint32_t near_row[3], far_row[3];
    // RayBoxPrecomputed's values (the same divisions, the octant from the reciprocal's sign), written field by
    // field: built through a RayBoxPrecomputed, GCC stored its octant array with narrow stores and read it
    // back with one wide load, which waits for them (store-to-load forwarding fails): 5% of a camera ray.
    [[gnu::always_inline]] explicit WideRay(const Ray<float>& ray) {
        const float d[3] = {ray.dir.x, ray.dir.y, ray.dir.z};
        org[0] = ray.org.x, org[1] = ray.org.y, org[2] = ray.org.z;
        for (int a = 0; a < 3; ++a) {
            inv[a] = 1.0f / d[a];
            const std::uint32_t back = std::signbit(inv[a]) ? 3 : 0;
            near_row[a] = std::uint32_t(a) + back;
            far_row[a] = std::uint32_t(a) + 3 - back;
        }
    }
};

// ------------------------------------------------------------------------------------ portable scalar
namespace wide_scalar {
#define BOXWOOD_WIDE_TARGET
template <std::size_t N>
struct Lanes {
    struct vf {
        float v[N];
    };
    template <class F>
    static vf map(F&& f) {
        vf r;
        for (std::size_t l = 0; l < N; ++l) r.v[l] = f(l);
        return r;
    }
    static vf set1(float x) { return map([&](std::size_t) { return x; }); }
    // Whether the ray's origin and direction are finite. Every wide walk turns other rays away (they hit
    // nothing, as the binary path's slab test never accepts one): their NaN slab distances would let them into
    // empty lanes, whose infinite boxes are otherwise what keeps traversal out of them.
    static bool finite_ray(const Ray<float>& ray) {
        return std::isfinite(ray.org.x) && std::isfinite(ray.org.y) && std::isfinite(ray.org.z) &&
               std::isfinite(ray.dir.x) && std::isfinite(ray.dir.y) && std::isfinite(ray.dir.z);
    }
    static vf sub(vf a, vf b) { return map([&](std::size_t l) { return a.v[l] - b.v[l]; }); }
    static vf mul(vf a, vf b) { return map([&](std::size_t l) { return a.v[l] * b.v[l]; }); }
    static vf max(vf a, vf b) { return map([&](std::size_t l) { return a.v[l] > b.v[l] ? a.v[l] : b.v[l]; }); }
    static vf min(vf a, vf b) { return map([&](std::size_t l) { return a.v[l] < b.v[l] ? a.v[l] : b.v[l]; }); }
    static vf select_negative(vf x, vf if_neg, vf if_not) {
        return map([&](std::size_t l) { return x.v[l] < 0.0f ? if_neg.v[l] : if_not.v[l]; });
    }
    static unsigned le(vf a, vf b) {
        unsigned m = 0;
        for (std::size_t l = 0; l < N; ++l) m |= unsigned(a.v[l] <= b.v[l]) << l;
        return m;
    }
    static void store(float* p, vf a) {
        for (std::size_t l = 0; l < N; ++l) p[l] = a.v[l];
    }
    // Row r of the node's child boxes (rows as in WideNode::bounds), r on axis a (r % 3 == a).
    static vf row(const WideNode<N>& n, std::uint32_t r, int) { return map([&](std::size_t l) { return n.bounds[r][l]; }); }
    static vf row(const CompressedWideNode& n, std::uint32_t r, int) {
        return map([&](std::size_t l) { return n.decode(std::size_t(r), l); });
    }
    static unsigned valid(const WideNode<N>&) { return (1u << N) - 1; }
    static unsigned valid(const CompressedWideNode& n) { return n.valid; }
};
// What the leaf test needs of a ray (each family its own: here the scalar test's frame).
struct LeafRay {
    WatertightRay<float> wr;
    explicit LeafRay(const Ray<float>& ray) : wr(ray) {}
};
inline void leaf_test(const LeafRay& r, const TriangleBlock& b, float tmin, float tmax, BlockHits& h) {
    h = intersect_block_scalar(r.wr, b, tmin, tmax);
}
#include "boxwood/traverse/wide_kernel.inl"
#undef BOXWOOD_WIDE_TARGET
}  // namespace wide_scalar

#if BOXWOOD_X86
// -------------------------------------------------------------------------------------- AVX2 + FMA
namespace wide_avx2 {
#define BOXWOOD_WIDE_TARGET BOXWOOD_TARGET_AVX2
// The ops both SIMD families share, for 8 lanes (ymm) and 4 lanes (xmm).
template <std::size_t N>
struct Lanes;

// Lanes::finite_ray (see the portable one): the ray's eight floats (org, tmin, dir, tmax) in one load,
// |x| < inf on lanes 0-2 and 4-6 (NaN fails it too). Six scalar compares and branches were 25 instructions of
// a ray's set-up.
BOXWOOD_TARGET_AVX2 inline bool finite_ray_avx2(const Ray<float>& ray) {
    static_assert(sizeof(Ray<float>) == 8 * sizeof(float));
    const __m256 v = _mm256_loadu_ps(reinterpret_cast<const float*>(&ray));
    const __m256 a = _mm256_andnot_ps(_mm256_set1_ps(-0.0f), v);
    const unsigned m = unsigned(_mm256_movemask_ps(_mm256_cmp_ps(a, _mm256_set1_ps(std::numeric_limits<float>::infinity()), _CMP_LT_OQ)));
    return (m & 0x77u) == 0x77u;
}

template <>
struct Lanes<8> {
    using vf = __m256;
    BOXWOOD_TARGET_AVX2 static bool finite_ray(const Ray<float>& ray) { return finite_ray_avx2(ray); }
    BOXWOOD_TARGET_AVX2 static vf set1(float x) { return _mm256_set1_ps(x); }
    BOXWOOD_TARGET_AVX2 static vf sub(vf a, vf b) { return _mm256_sub_ps(a, b); }
    BOXWOOD_TARGET_AVX2 static vf mul(vf a, vf b) { return _mm256_mul_ps(a, b); }
    BOXWOOD_TARGET_AVX2 static vf max(vf a, vf b) { return _mm256_max_ps(a, b); }  // a > b ? a : b
    BOXWOOD_TARGET_AVX2 static vf min(vf a, vf b) { return _mm256_min_ps(a, b); }  // a < b ? a : b
    BOXWOOD_TARGET_AVX2 static vf select_negative(vf x, vf if_neg, vf if_not) {
        return _mm256_blendv_ps(if_not, if_neg, _mm256_cmp_ps(x, _mm256_setzero_ps(), _CMP_LT_OQ));
    }
    BOXWOOD_TARGET_AVX2 static unsigned le(vf a, vf b) {
        return unsigned(_mm256_movemask_ps(_mm256_cmp_ps(a, b, _CMP_LE_OQ)));
    }
    BOXWOOD_TARGET_AVX2 static void store(float* p, vf a) { _mm256_store_ps(p, a); }
    BOXWOOD_TARGET_AVX2 static vf row(const WideNode<8>& n, std::uint32_t r, int) { return _mm256_load_ps(n.bounds[r]); }
    // origin + q * 2^e: the product is exact, so this rounds once like CompressedWideNode::decode. The axis
    // comes from the caller's unrolled loop, so the scale and origin of a node's axis are made once for its
    // near and far rows (from r % 3 they were made again for every row: 6-10% of a compressed node's test).
    BOXWOOD_TARGET_AVX2 static vf row(const CompressedWideNode& n, std::uint32_t r, int a) {
        const __m256 q = _mm256_cvtepi32_ps(_mm256_cvtepu8_epi32(_mm_loadl_epi64(reinterpret_cast<const __m128i*>(n.q[r]))));
        const __m256 s = _mm256_castsi256_ps(_mm256_set1_epi32((n.exponent[a] + 127) << 23));
        return _mm256_fmadd_ps(q, s, _mm256_set1_ps(n.origin[a]));
    }
    static unsigned valid(const WideNode<8>&) { return 0xFFu; }
    static unsigned valid(const CompressedWideNode& n) { return n.valid; }
};

template <>
struct Lanes<4> {
    using vf = __m128;
    BOXWOOD_TARGET_AVX2 static bool finite_ray(const Ray<float>& ray) { return finite_ray_avx2(ray); }
    BOXWOOD_TARGET_AVX2 static vf set1(float x) { return _mm_set1_ps(x); }
    BOXWOOD_TARGET_AVX2 static vf sub(vf a, vf b) { return _mm_sub_ps(a, b); }
    BOXWOOD_TARGET_AVX2 static vf mul(vf a, vf b) { return _mm_mul_ps(a, b); }
    BOXWOOD_TARGET_AVX2 static vf max(vf a, vf b) { return _mm_max_ps(a, b); }
    BOXWOOD_TARGET_AVX2 static vf min(vf a, vf b) { return _mm_min_ps(a, b); }
    BOXWOOD_TARGET_AVX2 static vf select_negative(vf x, vf if_neg, vf if_not) {
        return _mm_blendv_ps(if_not, if_neg, _mm_cmp_ps(x, _mm_setzero_ps(), _CMP_LT_OQ));
    }
    BOXWOOD_TARGET_AVX2 static unsigned le(vf a, vf b) { return unsigned(_mm_movemask_ps(_mm_cmp_ps(a, b, _CMP_LE_OQ))); }
    BOXWOOD_TARGET_AVX2 static void store(float* p, vf a) { _mm_store_ps(p, a); }
    BOXWOOD_TARGET_AVX2 static vf row(const WideNode<4>& n, std::uint32_t r, int) { return _mm_load_ps(n.bounds[r]); }
    static unsigned valid(const WideNode<4>&) { return 0xFu; }
};

using LeafRay = BlockRay;
[[gnu::always_inline]] BOXWOOD_TARGET_AVX2 inline void leaf_test(const BlockRay& br, const TriangleBlock& b,
                                          float tmin, float tmax, BlockHits& h) {
    __m128 t, u, v;
    h.mask = intersect_block_avx2(br, b, tmin, tmax, t, u, v);
    if (h.mask) {
        _mm_storeu_ps(h.t, t);
        _mm_storeu_ps(h.u, u);
        _mm_storeu_ps(h.v, v);
    }
}
#include "boxwood/traverse/wide_kernel.inl"
#undef BOXWOOD_WIDE_TARGET
}  // namespace wide_avx2

// -------------------------------------------------------------------------------------------- AVX-512
// The same vocabulary on the same registers; compares write mask registers directly (no movemask).
namespace wide_avx512 {
#define BOXWOOD_WIDE_TARGET BOXWOOD_TARGET_AVX512
template <std::size_t N>
struct Lanes;
template <>
struct Lanes<8> : wide_avx2::Lanes<8> {
    // A leaf's blocks two at a time (intersect_block_pair_avx512): the kernels test pairs of blocks with this
    // and an odd block left over with leaf_test.
    [[gnu::always_inline]] BOXWOOD_TARGET_AVX512 static void leaf_pair(const BlockRay& br, const TriangleBlock& a,
                                                                      const TriangleBlock& b, float tmin, float tmax,
                                                                      BlockPairHits& h) {
        __m256 t, u, v;
        h.mask = intersect_block_pair_avx512(br, a, b, tmin, tmax, t, u, v);
        if (h.mask) {
            _mm256_storeu_ps(h.t, t);
            _mm256_storeu_ps(h.u, u);
            _mm256_storeu_ps(h.v, v);
        }
    }
    BOXWOOD_TARGET_AVX512 static unsigned le(vf a, vf b) { return unsigned(_mm256_cmp_ps_mask(a, b, _CMP_LE_OQ)); }
    BOXWOOD_TARGET_AVX512 static vf select_negative(vf x, vf if_neg, vf if_not) {
        return _mm256_mask_blend_ps(_mm256_cmp_ps_mask(x, _mm256_setzero_ps(), _CMP_LT_OQ), if_not, if_neg);
    }
};
template <>
struct Lanes<4> : wide_avx2::Lanes<4> {
    BOXWOOD_TARGET_AVX512 static unsigned le(vf a, vf b) { return unsigned(_mm_cmp_ps_mask(a, b, _CMP_LE_OQ)); }
};
using wide_avx2::LeafRay;
using wide_avx2::leaf_test;
#include "boxwood/traverse/wide_kernel.inl"
#undef BOXWOOD_WIDE_TARGET
}  // namespace wide_avx512
#endif
}  // namespace detail

// A wide kernel: closest hit into `hit` (returns false) or any hit (returns whether found), over nodes
// (root nodes[0]) and leaf blocks; hit.prim is the block's caller index.
template <class Node>
using WideKernel = bool (*)(const Node* nodes, const TriangleBlock* blocks, const Ray<float>& ray, Hit<float>& hit,
                            TraversalCounters* counters);

// The kernel for `isa` (resolved: `best` is the widest the CPU runs; a forced ISA it lacks throws).
template <class Node, bool AnyHit>
[[nodiscard]] WideKernel<Node> wide_kernel(Isa isa = Isa::best) {
    using Lanes = detail::wide_scalar::Lanes<Node::width>;
    switch (resolve(isa)) {
#if BOXWOOD_X86
        case Isa::avx512: return &detail::wide_avx512::wide_kernel<detail::wide_avx512::Lanes<Node::width>, Node, AnyHit>;
        case Isa::avx2: return &detail::wide_avx2::wide_kernel<detail::wide_avx2::Lanes<Node::width>, Node, AnyHit>;
#endif
        default: return &detail::wide_scalar::wide_kernel<Lanes, Node, AnyHit>;
    }
}

// Walks a wide tree (root nodes[0], an inner node) along `ray`, nearest child first, calling
// leaf(first, count) for each leaf word it enters (see wide_kernel.inl's wide_visit); leaf may lower ray.tmax
// and returns true to stop.
template <class Node, class Leaf>
void traverse_wide(const Node* nodes, Ray<float>& ray, Leaf&& leaf, Isa isa = Isa::best) {
    switch (resolve(isa)) {
#if BOXWOOD_X86
        case Isa::avx512: return detail::wide_avx512::wide_visit<detail::wide_avx512::Lanes<Node::width>, Node>(nodes, ray, leaf);
        case Isa::avx2: return detail::wide_avx2::wide_visit<detail::wide_avx2::Lanes<Node::width>, Node>(nodes, ray, leaf);
#endif
        default: return detail::wide_scalar::wide_visit<detail::wide_scalar::Lanes<Node::width>, Node>(nodes, ray, leaf);
    }
}

// A wide all-hits kernel (traverse/wide_kernel.inl's wide_all_kernel): every hit of the ray, unordered,
// appended to hits.
template <class Node>
using WideAllKernel = void (*)(const Node* nodes, const TriangleBlock* blocks, const Ray<float>& ray,
                               std::vector<Hit<float>>& hits);

template <class Node>
[[nodiscard]] WideAllKernel<Node> wide_all_kernel(Isa isa = Isa::best) {
    switch (resolve(isa)) {
#if BOXWOOD_X86
        case Isa::avx512: return &detail::wide_avx512::wide_all_kernel<detail::wide_avx512::Lanes<Node::width>, Node>;
        case Isa::avx2: return &detail::wide_avx2::wide_all_kernel<detail::wide_avx2::Lanes<Node::width>, Node>;
#endif
        default: return &detail::wide_scalar::wide_all_kernel<detail::wide_scalar::Lanes<Node::width>, Node>;
    }
}

}  // namespace boxwood
