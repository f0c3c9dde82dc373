#pragma once
// Parallel LSD radix sort of (key, value) pairs: stable, by the low key_bits of an unsigned key.
//
// Reference: the classic least-significant-digit radix sort (Knuth, TAOCP vol. 3, 5.2.5), parallelised
// as in N. Satish, M. Harris, M. Garland, "Designing Efficient Sorting Algorithms for Manycore GPUs",
// IPDPS 2009: each pass counts digits per chunk of the input, an exclusive prefix sum over
// (digit, chunk) gives every chunk its own output offsets, and the chunks scatter independently. Chunks
// are contiguous and scattered in order, so each pass is stable and the result is the one stable order:
// it does not depend on the number of threads.
#include <algorithm>
#include <bit>
#include <cstddef>
#include <cstdint>
#include <memory>
#include <span>
#include <stdexcept>
#include <type_traits>
#include <utility>
#include <vector>

#include "boxwood/parallel/thread_pool.hpp"

namespace boxwood {

struct RadixSortConfig {
    unsigned key_bits = 0;    // the low bits of the key that order it (higher bits are ignored); 0: all of them
    unsigned digit_bits = 8;  // bits sorted per pass, 1..16: 8 (256 buckets) or 11 (2048 buckets, fewer passes)
    std::size_t parallel_threshold = std::size_t{1} << 16;  // fewer pairs than this are sorted by one thread
    // Inputs of at least this many pairs are first split on their top digit, and each part is then sorted
    // where it lies, in cache (see radix_sort_pairs); 0: never.
    std::size_t split_threshold = std::size_t{1} << 15;
};

namespace detail {

// Pairs sorted by insertion, by (key & mask): a histogram costs more than the whole sort for this few.
template <class Key>
void insertion_sort_pairs(Key* keys, std::uint32_t* values, std::size_t n, Key mask) {
    for (std::size_t i = 1; i < n; ++i) {
        const Key k = keys[i];
        const std::uint32_t v = values[i];
        std::size_t j = i;
        for (; j > 0 && (keys[j - 1] & mask) > (k & mask); --j) {
            keys[j] = keys[j - 1];
            values[j] = values[j - 1];
        }
        keys[j] = k;
        values[j] = v;
    }
}

// Per-chunk digit counts of one pass, turned into each (digit, chunk)'s first output slot: an exclusive
// prefix sum in digit-major order, so chunks scatter in input order and the pass is stable. Returns false
// when one digit holds every key (the pass would move nothing).
template <class Key>
bool digit_offsets(const Key* keys, std::size_t n, unsigned shift, unsigned bits, std::size_t chunks,
                   std::uint32_t* counts, std::size_t stride, ThreadPool* pool) {
    const Key mask = (Key(1) << bits) - 1;
    const std::size_t buckets = std::size_t{1} << bits;
    parallel_for(pool, 0, chunks, 1, [&](std::size_t cb, std::size_t ce) {
        for (std::size_t c = cb; c < ce; ++c) {
            std::uint32_t* h = counts + c * stride;
            std::fill(h, h + buckets, 0u);
            for (std::size_t i = c * n / chunks, e = (c + 1) * n / chunks; i < e; ++i) ++h[(keys[i] >> shift) & mask];
        }
    });
    bool moves = true;
    std::uint32_t sum = 0;
    for (std::size_t d = 0; d < buckets; ++d) {
        const std::uint32_t before = sum;
        for (std::size_t c = 0; c < chunks; ++c) {
            const std::uint32_t k = counts[c * stride + d];
            counts[c * stride + d] = sum;
            sum += k;
        }
        if (sum - before == n) moves = false;
    }
    return moves;
}

// Pairs [b, e) moved to the slots `offset` gives their digit (k >> shift) & mask, each slot advanced as used.
template <class Key>
void scatter_range(const Key* src_k, const std::uint32_t* src_v, Key* dst_k, std::uint32_t* dst_v, std::size_t b,
                   std::size_t e, unsigned shift, Key mask, std::uint32_t* offset) {
    for (std::size_t i = b; i < e; ++i) {
        const Key k = src_k[i];
        const std::uint32_t at = offset[(k >> shift) & mask]++;
        dst_k[at] = k;
        dst_v[at] = src_v[i];
    }
}

// The scatter of one pass: each chunk moves its pairs to the slots digit_offsets gave it.
template <class Key>
void scatter_pairs(const Key* src_k, const std::uint32_t* src_v, Key* dst_k, std::uint32_t* dst_v, std::size_t n,
                   unsigned shift, unsigned bits, std::size_t chunks, std::uint32_t* counts, std::size_t stride,
                   ThreadPool* pool) {
    const Key mask = (Key(1) << bits) - 1;
    parallel_for(pool, 0, chunks, 1, [&](std::size_t cb, std::size_t ce) {
        for (std::size_t c = cb; c < ce; ++c)
            scatter_range(src_k, src_v, dst_k, dst_v, c * n / chunks, (c + 1) * n / chunks, shift, mask,
                          counts + c * stride);
    });
}

// lsd_sort's passes on one thread (a bucket of the split below, or an input too small for the pool): the
// counts of every digit in one read of the keys, kept on the stack (no allocation), then one scatter per
// digit that moves anything. Bits [lo, hi) in digits of digit_bits; passes * 2^digit_bits at most
// cached_counts. Stable, so the order is that of any other digits. Returns whether the result is in the
// scratch.
inline constexpr std::size_t cached_counts = 6 << 11;
template <class Key>
bool cached_lsd_sort(Key* keys, std::uint32_t* values, Key* key_scratch, std::uint32_t* value_scratch, std::size_t n,
                     unsigned lo, unsigned hi, unsigned digit_bits) {
    const unsigned passes = (hi - lo + digit_bits - 1) / digit_bits;
    const std::size_t buckets = std::size_t{1} << digit_bits;
    std::uint32_t counts[cached_counts];
    std::fill(counts, counts + passes * buckets, 0u);
    Key masks[sizeof(Key) * 8];  // the last digit may be narrower, and bits from hi on are not the key's
    for (unsigned p = 0; p < passes; ++p) masks[p] = (Key(1) << std::min(digit_bits, hi - lo - p * digit_bits)) - 1;
    for (std::size_t i = 0; i < n; ++i) {
        const Key k = keys[i] >> lo;
        for (unsigned p = 0; p < passes; ++p) ++counts[p * buckets + ((k >> (p * digit_bits)) & masks[p])];
    }
    Key* src_k = keys;
    std::uint32_t* src_v = values;
    Key* dst_k = key_scratch;
    std::uint32_t* dst_v = value_scratch;
    for (unsigned p = 0; p < passes; ++p) {
        const unsigned shift = lo + p * digit_bits;
        const Key m = masks[p];
        std::uint32_t* c = counts + p * buckets;
        std::uint32_t sum = 0;
        bool moves = true;
        for (std::size_t d = 0; d <= std::size_t(m); ++d) {
            const std::uint32_t k = c[d];
            if (k == n) moves = false;
            c[d] = sum;
            sum += k;
        }
        if (!moves) continue;
        scatter_range(src_k, src_v, dst_k, dst_v, 0, n, shift, m, c);
        std::swap(src_k, dst_k);
        std::swap(src_v, dst_v);
    }
    return src_k != keys;
}

// Digits for cached_lsd_sort of n pairs on `bits` bits: no wider than `widest` nor than about n buckets
// (clearing and summing 2048 counts per pass costs more than sorting a few hundred pairs), and within its
// counts; 0 where no width fits.
[[nodiscard]] inline unsigned cached_digit_bits(std::size_t n, unsigned bits, unsigned widest) {
    unsigned d = std::min({widest, 11u, std::max(4u, unsigned(std::bit_width(n)) - 1)});
    for (; d >= 1; --d)
        if (((bits + d - 1) / d) * (std::size_t{1} << d) <= cached_counts) return d;
    return 0;
}

// LSD passes over bits [lo, hi) of the n pairs at keys/values (the bits above hi equal, or ignored), digits
// of at most digit_bits, in `chunks` chunks on the pool; one chunk (one thread) takes cached_lsd_sort, its
// digits narrowed to the input. The result ends at keys/values, or, without `settle`, wherever the last
// moving pass left it: returns whether that is the scratch.
template <class Key>
bool lsd_sort(Key* keys, std::uint32_t* values, Key* key_scratch, std::uint32_t* value_scratch, std::size_t n,
              unsigned lo, unsigned hi, unsigned digit_bits, std::size_t chunks, ThreadPool* pool, bool settle = true) {
    if (n <= 32) {
        const Key mask = hi >= sizeof(Key) * 8 ? ~Key(0) : (Key(1) << hi) - 1;
        insertion_sort_pairs(keys, values, n, mask);
        return false;
    }
    bool in_scratch = false;
    if (const unsigned d = chunks == 1 ? cached_digit_bits(n, hi - lo, digit_bits) : 0; d != 0) {
        in_scratch = cached_lsd_sort(keys, values, key_scratch, value_scratch, n, lo, hi, d);
    } else {
        const std::size_t stride = std::size_t{1} << digit_bits;
        const auto counts = std::make_unique_for_overwrite<std::uint32_t[]>(chunks * stride);
        Key* src_k = keys;
        std::uint32_t* src_v = values;
        Key* dst_k = key_scratch;
        std::uint32_t* dst_v = value_scratch;
        for (unsigned shift = lo; shift < hi; shift += digit_bits) {
            const unsigned bits = std::min(digit_bits, hi - shift);
            if (!digit_offsets(src_k, n, shift, bits, chunks, counts.get(), stride, pool)) continue;
            scatter_pairs(src_k, src_v, dst_k, dst_v, n, shift, bits, chunks, counts.get(), stride, pool);
            std::swap(src_k, dst_k);
            std::swap(src_v, dst_v);
        }
        in_scratch = src_k != keys;
    }
    if (!settle) return in_scratch;
    if (in_scratch) {  // an odd number of moving passes left the result in the scratch
        parallel_for(pool, 0, n, 1 << 16, [&](std::size_t b, std::size_t e) {
            std::copy(key_scratch + b, key_scratch + e, keys + b);
            std::copy(value_scratch + b, value_scratch + e, values + b);
        }, chunks == 1 ? 1 : 0);
    }
    return false;
}


}  // namespace detail

// Sorts keys[i] (and values[i] with it) by (key & low key_bits mask), stably. The scratch spans, at least
// as long as keys, are overwritten. Key is uint32 or uint64; at most 2^32 - 1 pairs. Threads: the pool's
// for inputs of parallel_threshold pairs or more, else the caller's.
//
// Inputs of split_threshold pairs or more, whose keys are longer than a digit, are split first (most
// significant digit first): one parallel pass on the top digit moves them into the scratch, each bucket
// about 4096 pairs on average, and each bucket is then sorted on its remaining bits by LSD passes where it
// lies, by one thread, in cache, with the same stretch of the input as its scratch. The whole input then
// crosses memory once rather than once per digit; a bucket too big for that (skewed keys) is sorted by the
// parallel LSD passes instead. Both are stable, so the result is the same one stable order either way.
template <class Key>
void radix_sort_pairs(std::span<Key> keys, std::span<std::uint32_t> values, std::span<Key> key_scratch,
                      std::span<std::uint32_t> value_scratch, const RadixSortConfig& config = {},
                      ThreadPool* pool = nullptr) {
    static_assert(std::is_same_v<Key, std::uint32_t> || std::is_same_v<Key, std::uint64_t>,
                  "radix_sort_pairs sorts uint32 or uint64 keys");
    constexpr unsigned max_key_bits = sizeof(Key) * 8;
    const unsigned key_bits = config.key_bits == 0 ? max_key_bits : config.key_bits;
    if (key_bits > max_key_bits) throw std::invalid_argument("radix sort: key_bits exceeds the key's width");
    if (config.digit_bits < 1 || config.digit_bits > 16) throw std::invalid_argument("radix sort: digit_bits must be in [1, 16]");
    const std::size_t n = keys.size();
    if (values.size() != n || key_scratch.size() < n || value_scratch.size() < n)
        throw std::invalid_argument("radix sort: values must match keys, and scratch must be as long");
    if (n > 0xFFFFFFFFu) throw std::invalid_argument("radix sort: at most 2^32 - 1 pairs");
    if (n < 2) return;

    // A few chunks per thread, so that one slow thread (the cores are shared) delays a pass by less.
    const std::size_t threads = pool && n >= config.parallel_threshold ? pool->size() : 1;
    const std::size_t chunks = threads == 1 ? 1 : std::min(threads * 4, std::max<std::size_t>(1, n / 16384));
    Key* const k = keys.data();
    std::uint32_t* const v = values.data();
    Key* const ks = key_scratch.data();
    std::uint32_t* const vs = value_scratch.data();
    const unsigned digit = config.digit_bits;
    // The split: the top `top` bits, about 4096 pairs a bucket (none for fewer than 8192 pairs).
    constexpr std::size_t bucket_target = 4096;
    const unsigned top = key_bits <= digit ? 0 : std::min({digit, key_bits - 1, unsigned(std::bit_width(n / bucket_target))});
    if (config.split_threshold == 0 || n < config.split_threshold || top == 0) {
        detail::lsd_sort(k, v, ks, vs, n, 0, key_bits, digit, chunks, pool);
        return;
    }
    const unsigned low = key_bits - top;
    const std::size_t buckets = std::size_t{1} << top;
    const auto counts = std::make_unique_for_overwrite<std::uint32_t[]>(chunks * buckets);
    if (!detail::digit_offsets(k, n, low, top, chunks, counts.get(), buckets, pool)) {
        detail::lsd_sort(k, v, ks, vs, n, 0, low, digit, chunks, pool);  // the top bits are all equal
        return;
    }
    // Bucket d starts where chunk 0's slot for d does.
    std::vector<std::uint32_t> start(buckets + 1);
    for (std::size_t d = 0; d < buckets; ++d) start[d] = counts[d];
    start[buckets] = std::uint32_t(n);
    detail::scatter_pairs(k, v, ks, vs, n, low, top, chunks, counts.get(), buckets, pool);

    // Each bucket sorted in the scratch, with its stretch of the input as scratch, then moved back unless
    // its last pass already left it there. Its digits: as few passes as digit_bits allows, each as narrow
    // as that count allows.
    const unsigned passes = (low + digit - 1) / digit, local_digit = (low + passes - 1) / passes;
    const std::size_t big = std::max<std::size_t>(std::size_t{1} << 16, n / (4 * threads));
    auto sort_bucket = [&](std::size_t d, std::size_t bucket_chunks, ThreadPool* on) {
        const std::size_t b = start[d], m = start[d + 1] - b;
        if (m == 0) return;
        if (detail::lsd_sort(ks + b, vs + b, k + b, v + b, m, 0, low, local_digit, bucket_chunks, on, false)) return;
        parallel_for(on, 0, m, 1 << 16, [&](std::size_t i, std::size_t e) {
            std::copy(ks + b + i, ks + b + e, k + b + i);
            std::copy(vs + b + i, vs + b + e, v + b + i);
        });
    };
    parallel_for(pool, 0, buckets, 1, [&](std::size_t db, std::size_t de) {
        for (std::size_t d = db; d < de; ++d)
            if (start[d + 1] - start[d] < big) sort_bucket(d, 1, nullptr);
    }, threads);
    for (std::size_t d = 0; d < buckets; ++d)
        if (start[d + 1] - start[d] >= big) sort_bucket(d, chunks, threads == 1 ? nullptr : pool);
}

}  // namespace boxwood
