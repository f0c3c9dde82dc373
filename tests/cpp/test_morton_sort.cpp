// build/morton.hpp and parallel/radix_sort.hpp: bit spreading against a bit-by-bit reference, the pdep and
// portable paths against each other, quantisation at the grid's edges, and the radix sort against
// std::stable_sort on many sizes, key widths, digit widths and thread counts.
#include <gtest/gtest.h>

#include <algorithm>
#include <cstdint>
#include <limits>
#include <numeric>
#include <random>
#include <stdexcept>
#include <vector>

#include "boxwood/build/morton.hpp"
#include "boxwood/parallel/radix_sort.hpp"
#include "scenes.hpp"

namespace {

using namespace boxwood;

// Bit k of each coordinate goes to bit 3k + 2 (x), 3k + 1 (y), 3k (z), one bit at a time.
std::uint64_t interleave_reference(std::uint64_t x, std::uint64_t y, std::uint64_t z, unsigned bits) {
    std::uint64_t code = 0;
    for (unsigned k = 0; k < bits; ++k) {
        code |= ((x >> k) & 1) << (3 * k + 2);
        code |= ((y >> k) & 1) << (3 * k + 1);
        code |= ((z >> k) & 1) << (3 * k);
    }
    return code;
}

TEST(Morton, SpreadMovesEveryBitToEveryThirdPosition) {
    for (std::uint32_t x = 0; x < 1024; ++x) EXPECT_EQ(morton_spread10(x), interleave_reference(0, 0, x, 10)) << x;
    EXPECT_EQ(morton_spread10(0xFFFFFFFFu), 0x09249249u) << "bits above the tenth are ignored";
    std::mt19937_64 rng(1);
    for (int i = 0; i < 20000; ++i) {
        const std::uint64_t x = rng() & 0x1FFFFF;
        ASSERT_EQ(morton_spread21(x), interleave_reference(0, 0, x, 21)) << x;
    }
    EXPECT_EQ(morton_spread21(0x1FFFFF), 0x1249249249249249ull);
    EXPECT_EQ(morton_spread21(~0ull), 0x1249249249249249ull) << "bits above the 21st are ignored";
}

TEST(Morton, PortableAndPdepPathsAgreeWithTheReference) {
    std::mt19937_64 rng(2);
    for (int i = 0; i < 50000; ++i) {
        const auto x = std::uint32_t(rng() & 1023), y = std::uint32_t(rng() & 1023), z = std::uint32_t(rng() & 1023);
        const std::uint32_t want = std::uint32_t(interleave_reference(x, y, z, 10));
        ASSERT_EQ(morton_encode30_portable(x, y, z), want);
        ASSERT_EQ(morton_encode30(x, y, z), want);
        const std::uint64_t X = rng() & 0x1FFFFF, Y = rng() & 0x1FFFFF, Z = rng() & 0x1FFFFF;
        const std::uint64_t want63 = interleave_reference(X, Y, Z, 21);
        ASSERT_EQ(morton_encode63_portable(X, Y, Z), want63);
        ASSERT_EQ(morton_encode63(X, Y, Z), want63);
    }
    EXPECT_EQ(morton_encode30(1023, 1023, 1023), (1u << 30) - 1);
    EXPECT_EQ(morton_encode63(0x1FFFFF, 0x1FFFFF, 0x1FFFFF), (1ull << 63) - 1);
#if defined(__BMI2__)
    SUCCEED() << "pdep path compiled in";
#endif
}

TEST(Morton, GridMapsTheBoundsOntoAllCellsAndNoFurther) {
    const Aabb<float> bounds{{-1, 2, 10}, {3, 2, 10.5f}};  // y is flat
    for (unsigned bits : {10u, 21u}) {
        const MortonGrid<float> grid(bounds, bits);
        const std::uint32_t last = (1u << bits) - 1;
        EXPECT_EQ(grid.cell(-1.0f, 0), 0u);
        EXPECT_EQ(grid.cell(3.0f, 0), last);
        EXPECT_GE(grid.cell(1.0f, 0), (last + 1) / 2 - 1) << "the middle maps to the middle (cells are a hair wide)";
        EXPECT_LE(grid.cell(1.0f, 0), (last + 1) / 2);
        EXPECT_EQ(grid.cell(10.5f, 2), last);
        EXPECT_EQ(grid.cell(2.0f, 1), 0u) << "a flat axis maps to cell 0";
        EXPECT_EQ(grid.cell(-100.0f, 0), 0u) << "outside is clamped";
        EXPECT_EQ(grid.cell(100.0f, 0), last);
    }
    // Extents so small that cells / extent overflows: the axis is treated as flat, never out of range.
    for (float tiny : {1e-45f, 1e-40f}) {
        const MortonGrid<float> grid({{0, 0, 0}, {tiny, tiny, tiny}}, 21);
        EXPECT_LE(grid.cell(tiny, 0), (1u << 21) - 1);
        EXPECT_LE(grid.cell(tiny * 0.5f, 0), (1u << 21) - 1);
    }
    const MortonGrid<double> dgrid({{0, 0, 0}, {5e-324, 1, 1}}, 21);
    EXPECT_LE(dgrid.cell(5e-324, 0), (1u << 21) - 1);
}

template <class Key>
void check_morton_sort(const std::vector<Aabb<float>>& boxes, ThreadPool* pool) {
    const std::size_t n = boxes.size();
    Aabb<float> centres;
    for (const auto& b : boxes) centres.extend(b.center());
    const MortonGrid<float> grid(centres, morton_axis_bits<Key>);
    std::vector<Key> want_codes(n);
    for (std::size_t i = 0; i < n; ++i) {
        const Vec3<float> c = boxes[i].center();
        want_codes[i] = Key(interleave_reference(grid.cell(c.x, 0), grid.cell(c.y, 1), grid.cell(c.z, 2), morton_axis_bits<Key>));
    }
    std::vector<std::uint32_t> want(n);
    std::iota(want.begin(), want.end(), 0u);
    std::stable_sort(want.begin(), want.end(), [&](std::uint32_t a, std::uint32_t b) { return want_codes[a] < want_codes[b]; });

    std::vector<Key> codes(n), key_scratch(n);
    std::vector<std::uint32_t> ids(n), id_scratch(n);
    morton_sort<Key, float>(boxes, codes, ids, key_scratch, id_scratch, pool);
    ASSERT_EQ(ids, want);
    for (std::size_t k = 0; k < n; ++k) ASSERT_EQ(codes[k], want_codes[ids[k]]);
}

TEST(Morton, MortonSortOrdersByCodeAndKeepsInputOrderOnTies) {
    ThreadPool pool(2);
    for (std::size_t n : {0u, 1u, 2u, 100u, 5000u, 100000u}) {
        const auto tris = test::make_soup(n, std::uint32_t(n) + 1);
        std::vector<Aabb<float>> boxes;
        for (const auto& t : tris) boxes.push_back(t.bounds());
        for (std::size_t k = 0; k + 1 < boxes.size(); k += 3) boxes[k + 1] = boxes[k];  // ties
        check_morton_sort<std::uint32_t>(boxes, nullptr);
        check_morton_sort<std::uint32_t>(boxes, &pool);
        check_morton_sort<std::uint64_t>(boxes, &pool);
    }
}

// ----------------------------------------------------------------------------------------- radix sort

template <class Key>
void check_sort(const std::vector<Key>& input, const RadixSortConfig& config, ThreadPool* pool) {
    const std::size_t n = input.size();
    const unsigned bits = config.key_bits == 0 ? unsigned(sizeof(Key) * 8) : config.key_bits;
    const Key mask = bits == sizeof(Key) * 8 ? ~Key(0) : (Key(1) << bits) - 1;
    std::vector<std::pair<Key, std::uint32_t>> want(n);
    for (std::size_t i = 0; i < n; ++i) want[i] = {input[i], std::uint32_t(i)};
    std::stable_sort(want.begin(), want.end(), [&](const auto& a, const auto& b) { return (a.first & mask) < (b.first & mask); });

    std::vector<Key> keys = input, key_scratch(n + 3);
    std::vector<std::uint32_t> values(n), value_scratch(n);
    std::iota(values.begin(), values.end(), 0u);
    radix_sort_pairs<Key>(keys, values, key_scratch, value_scratch, config, pool);
    for (std::size_t i = 0; i < n; ++i) {
        ASSERT_EQ(values[i], want[i].second) << "n " << n << " bits " << bits << " digit " << config.digit_bits << " at " << i;
        ASSERT_EQ(keys[i], want[i].first) << "keys travel whole, high bits included";
    }
}

template <class Key>
std::vector<Key> random_keys(std::size_t n, std::uint64_t seed, Key range) {
    std::mt19937_64 rng(seed);
    std::vector<Key> keys(n);
    for (auto& k : keys) k = range == 0 ? Key(rng()) : Key(rng() % range);
    return keys;
}

TEST(RadixSort, MatchesStableSortOnEverySizeAndDigitWidth) {
    ThreadPool one(1), two(2), three(3);
    for (std::size_t n : {0u, 1u, 2u, 31u, 32u, 33u, 100u, 1000u, 70000u, 300000u})
        for (unsigned digit : {8u, 11u, 3u, 16u})
            for (ThreadPool* pool : {static_cast<ThreadPool*>(nullptr), &one, &two, &three}) {
                if (n < 70000 && pool != nullptr && pool != &two) continue;  // keep the run short
                if (n == 300000 && digit != 11) continue;
                RadixSortConfig c;
                c.digit_bits = digit;
                c.parallel_threshold = 1000;
                check_sort<std::uint32_t>(random_keys<std::uint32_t>(n, n + digit, 0), c, pool);
                check_sort<std::uint64_t>(random_keys<std::uint64_t>(n, n * 7 + digit, 0), c, pool);
                check_sort<std::uint32_t>(random_keys<std::uint32_t>(n, n + 1, 17), c, pool);  // many duplicates
            }
}

// Inputs past split_threshold are split on their top digit and each bucket sorted where it lies; buckets
// too big for one thread (skewed keys) take the parallel passes. Every path must give the one stable order.
TEST(RadixSort, SplitOnTheTopDigitMatchesStableSortOnSkewedKeys) {
    ThreadPool two(2), three(3);
    for (ThreadPool* pool : {static_cast<ThreadPool*>(nullptr), &two, &three})
        for (std::size_t n : {2000u, 32768u, 100000u, 400000u}) {
            if (n == 400000u && pool != &two) continue;  // keep the run short (it also runs under TSan)
            RadixSortConfig c;
            c.digit_bits = 11;
            c.parallel_threshold = 1000;
            c.split_threshold = 1000;
            // Four in five keys share their top 12 bits: one bucket holds most of them (past 65536 pairs
            // for the two larger sizes, so it takes the parallel passes).
            std::vector<std::uint32_t> skewed = random_keys<std::uint32_t>(n, n, 0);
            for (std::size_t i = 0; i < n; ++i)
                if (i % 5 != 0) skewed[i] = (skewed[i] & 0xFFFFFu) | 0x5A500000u;
            check_sort<std::uint32_t>(skewed, c, pool);
            check_sort<std::uint32_t>(random_keys<std::uint32_t>(n, n + 1, 300), c, pool);  // few distinct keys
            c.key_bits = 30;  // Morton-like: the split digit sits below unsorted high bits
            check_sort<std::uint32_t>(random_keys<std::uint32_t>(n, n + 2, 0), c, pool);
            c.key_bits = 63;
            check_sort<std::uint64_t>(random_keys<std::uint64_t>(n, n + 3, 0), c, pool);
            c.key_bits = 0;
            c.digit_bits = 4;  // narrow digits: a split of 4 bits, many local passes
            check_sort<std::uint64_t>(random_keys<std::uint64_t>(n, n + 4, 0), c, pool);
            c.split_threshold = 0;  // never split
            check_sort<std::uint32_t>(skewed, c, pool);
        }
    // Top bits all equal: the split finds one bucket and sorts the rest as a whole.
    RadixSortConfig c;
    c.split_threshold = 1000;
    c.parallel_threshold = 1000;
    std::vector<std::uint32_t> same_top = random_keys<std::uint32_t>(50000, 9, 1u << 20);
    check_sort<std::uint32_t>(same_top, c, &two);
}

TEST(RadixSort, SortsOnlyByTheLowKeyBits) {
    ThreadPool pool(2);
    for (unsigned bits : {1u, 5u, 30u, 31u})
        for (unsigned digit : {8u, 11u}) {
            RadixSortConfig c;
            c.key_bits = bits;
            c.digit_bits = digit;
            c.parallel_threshold = 1000;
            check_sort<std::uint32_t>(random_keys<std::uint32_t>(50000, bits, 0), c, &pool);
        }
    for (unsigned bits : {33u, 63u}) {
        RadixSortConfig c;
        c.key_bits = bits;
        c.digit_bits = 11;
        c.parallel_threshold = 1000;
        check_sort<std::uint64_t>(random_keys<std::uint64_t>(50000, bits, 0), c, &pool);
    }
}

TEST(RadixSort, ConstantDigitsAndSortedInputs) {
    ThreadPool pool(2);
    RadixSortConfig c;
    c.parallel_threshold = 1000;
    check_sort<std::uint32_t>(std::vector<std::uint32_t>(40000, 0xABCDEF12u), c, &pool);  // every pass trivial
    std::vector<std::uint64_t> ascending(40000), descending(40000), high_only(40000);
    for (std::size_t i = 0; i < ascending.size(); ++i) {
        ascending[i] = i;
        descending[i] = ascending.size() - i;
        high_only[i] = std::uint64_t(i % 7) << 60;  // only the top pass moves anything
    }
    check_sort<std::uint64_t>(ascending, c, &pool);
    check_sort<std::uint64_t>(descending, c, &pool);
    check_sort<std::uint64_t>(high_only, c, &pool);
}

TEST(RadixSort, InvalidArgumentsThrow) {
    std::vector<std::uint32_t> keys(10), values(10), short_scratch(5), scratch(10);
    auto sort = [&](RadixSortConfig c, std::span<std::uint32_t> ks, std::span<std::uint32_t> vs) {
        radix_sort_pairs<std::uint32_t>(keys, values, ks, vs, c);
    };
    RadixSortConfig bad_digit, zero_digit, wide;
    bad_digit.digit_bits = 17;
    zero_digit.digit_bits = 0;
    wide.key_bits = 33;
    EXPECT_THROW(sort(bad_digit, scratch, scratch), std::invalid_argument);
    EXPECT_THROW(sort(zero_digit, scratch, scratch), std::invalid_argument);
    EXPECT_THROW(sort(wide, scratch, scratch), std::invalid_argument);
    EXPECT_THROW(sort({}, short_scratch, scratch), std::invalid_argument);
    EXPECT_THROW(sort({}, scratch, short_scratch), std::invalid_argument);
    std::vector<std::uint32_t> fewer_values(9);
    EXPECT_THROW(radix_sort_pairs<std::uint32_t>(keys, fewer_values, scratch, scratch), std::invalid_argument);
    EXPECT_NO_THROW(sort({}, scratch, std::span<std::uint32_t>(values.data(), 10) /* distinct buffers below */));
}

}  // namespace
