#pragma once
// Wide (N-ary) nodes for SIMD traversal: an uncompressed N-wide node with its children's boxes as
// structure of arrays, and a compressed 8-wide node with child boxes quantized to 8 bits per plane.
//
// Child words (32 bits, both layouts): an inner child is the index of its node; a leaf has bit 31 set,
// (count - 1) in bits 27..30 and its first item in bits 0..26 (items are primitive slots in a WideBvh,
// triangle blocks in a WideMeshBvh); an empty lane is empty_child. Children of one node need not be
// adjacent, so any node order works (the collapse writes them depth first).
#include <algorithm>
#include <cmath>
#include <cstddef>
#include <cstdint>
#include <cstring>
#include <limits>

#include "boxwood/bvh.hpp"
#include "boxwood/math/aabb.hpp"

namespace boxwood {

namespace wide {
inline constexpr std::uint32_t empty_child = 0xFFFFFFFFu;
inline constexpr std::uint32_t leaf_bit = 0x80000000u;
inline constexpr std::uint32_t max_leaf_count = 16;                 // items per leaf word
inline constexpr std::uint32_t max_leaf_first = (1u << 27) - 2;     // the largest first item a leaf word holds

[[nodiscard]] constexpr bool is_leaf(std::uint32_t word) { return (word & leaf_bit) != 0; }
[[nodiscard]] constexpr std::uint32_t leaf_first(std::uint32_t word) { return word & ((1u << 27) - 1); }
[[nodiscard]] constexpr std::uint32_t leaf_count(std::uint32_t word) { return ((word >> 27) & 15u) + 1; }
// Requires 1 <= count <= max_leaf_count and first <= max_leaf_first (so no leaf word equals empty_child).
[[nodiscard]] constexpr std::uint32_t leaf_word(std::uint32_t first, std::uint32_t count) {
    return leaf_bit | ((count - 1) << 27) | first;
}
}  // namespace wide

// N children's boxes, plane by plane: bounds[r][lane] with rows lo.x, lo.y, lo.z, hi.x, hi.y, hi.z, so that
// traversal picks a ray's near and far planes by row (near row of axis a: a + 3 * (dir[a] < 0)).
// An empty lane has lo = +inf, hi = -inf, which every slab test rejects without producing a NaN.
// 224 bytes for N = 8, 112 for N = 4.
template <std::size_t N>
struct alignas(N * 4) WideNode {
    static constexpr std::size_t width = N;
    float bounds[6][N];
    std::uint32_t child[N];

    WideNode() {
        for (std::size_t l = 0; l < N; ++l) clear(l);
    }
    void clear(std::size_t lane) {
        for (std::size_t a = 0; a < 3; ++a) {
            bounds[a][lane] = std::numeric_limits<float>::infinity();
            bounds[a + 3][lane] = -std::numeric_limits<float>::infinity();
        }
        child[lane] = wide::empty_child;
    }
    void set_box(std::size_t lane, const Aabb<float>& b) {
        for (std::size_t a = 0; a < 3; ++a) {
            bounds[a][lane] = b.lo[a];
            bounds[a + 3][lane] = b.hi[a];
        }
    }
    [[nodiscard]] Aabb<float> box(std::size_t lane) const {
        return {{bounds[0][lane], bounds[1][lane], bounds[2][lane]}, {bounds[3][lane], bounds[4][lane], bounds[5][lane]}};
    }
    [[nodiscard]] Aabb<float> union_box() const {
        Aabb<float> b;
        for (std::size_t l = 0; l < N; ++l)
            if (child[l] != wide::empty_child) b.extend(box(l));
        return b;
    }
};

static_assert(sizeof(WideNode<8>) == 224 && sizeof(WideNode<4>) == 112);

// A wide tree over primitive slots, as the collapse produces it: nodes[0] is the root (always an inner
// node, possibly with one leaf lane); leaf words name ranges of prim_ids.
template <std::size_t N>
using WideBvh = Bvh<WideNode<N>>;

// The compressed 8-wide node of Ylitie, Karras and Laine, "Efficient Incoherent Ray Traversal on GPUs
// Through Compressed Wide BVHs" (HPG 2017, section 3.1): child planes as 8-bit integers q on a per-node,
// per-axis grid origin[a] + q * 2^exponent[a]. Decoding, origin + float(q) * 2^e, has an exact product,
// so fused or not it rounds once, and the encoder checks each q with that very expression: lo planes are
// rounded down and hi planes up until the decoded box contains the exact one, so no hit is lost.
// Empty lanes are cleared in `valid` (their decoded box may not be empty). 96 bytes, 43% of WideNode<8>.
struct alignas(32) CompressedWideNode {
    static constexpr std::size_t width = 8;
    float origin[3];
    std::int8_t exponent[3];
    std::uint8_t valid;      // bit l: lane l holds a child
    std::uint8_t q[6][8];    // rows as in WideNode::bounds
    std::uint32_t child[8];

    [[nodiscard]] static float scale(int e) { return std::ldexp(1.0f, e); }
    [[nodiscard]] float decode(std::size_t row, std::size_t lane) const {
        const std::size_t a = row % 3;
        return origin[a] + float(q[row][lane]) * scale(exponent[a]);
    }
    [[nodiscard]] Aabb<float> box(std::size_t lane) const {
        return {{decode(0, lane), decode(1, lane), decode(2, lane)}, {decode(3, lane), decode(4, lane), decode(5, lane)}};
    }
    [[nodiscard]] Aabb<float> union_box() const {
        Aabb<float> b;
        for (std::size_t l = 0; l < width; ++l)
            if (valid >> l & 1u) b.extend(box(l));
        return b;
    }

    // Quantizes `node` (conservatively, see above).
    [[nodiscard]] static CompressedWideNode encode(const WideNode<8>& node) {
        CompressedWideNode c;
        std::memset(&c, 0, sizeof c);
        const Aabb<float> parent = node.union_box();
        for (std::size_t l = 0; l < 8; ++l) {
            c.child[l] = node.child[l];
            if (node.child[l] != wide::empty_child) c.valid = std::uint8_t(c.valid | (1u << l));
        }
        if (c.valid == 0) return c;
        for (std::size_t a = 0; a < 3; ++a) {
            const float lo = parent.lo[a], hi = parent.hi[a];
            c.origin[a] = lo;
            // The smallest exponent whose grid of 255 steps reaches hi (2^-126 at least: products stay exact).
            int e = -126;
            const float extent = hi - lo;
            if (extent > 0) {
                int x;
                (void)std::frexp(extent / 255.0f, &x);  // extent / 255 < 2^x
                e = std::clamp(x, -126, 127);
            }
            c.exponent[a] = std::int8_t(e);
            while (e < 127 && !(lo + 255.0f * scale(e) >= hi)) c.exponent[a] = std::int8_t(++e);
        }
        for (std::size_t l = 0; l < 8; ++l) {
            if (!(c.valid >> l & 1u)) {
                for (std::size_t r = 0; r < 6; ++r) c.q[r][l] = r < 3 ? 255 : 0;
                continue;
            }
            const Aabb<float> b = node.box(l);
            for (std::size_t a = 0; a < 3; ++a) {
                const float s = scale(c.exponent[a]), o = c.origin[a];
                auto dec = [&](int q) { return o + float(q) * s; };
                // The first guesses, in [0, 255] whatever the quotient: a NaN (boxes whose extents overflow to
                // infinity) starts from the outermost step, never from an int conversion of NaN.
                const float gl = std::floor((b.lo[a] - o) / s), gh = std::ceil((b.hi[a] - o) / s);
                int ql = gl > 0.0f ? (gl < 255.0f ? int(gl) : 255) : 0;
                while (ql > 0 && dec(ql) > b.lo[a]) --ql;
                while (ql < 255 && dec(ql + 1) <= b.lo[a]) ++ql;
                int qh = gh < 255.0f ? (gh > 0.0f ? int(gh) : 0) : 255;
                while (qh < 255 && dec(qh) < b.hi[a]) ++qh;
                while (qh > 0 && dec(qh - 1) >= b.hi[a]) --qh;
                c.q[a][l] = std::uint8_t(ql);
                c.q[a + 3][l] = std::uint8_t(qh);
            }
        }
        return c;
    }
};

static_assert(sizeof(CompressedWideNode) == 96);

}  // namespace boxwood
