// Builders' storage: ScratchArray (uninitialised, huge-page aligned when large), the scratch cache behind it, and
// allocate_nodes.
#include <gtest/gtest.h>

#include <atomic>
#include <cstdint>
#include <cstring>
#include <numeric>
#include <thread>
#include <utility>
#include <vector>

#include "boxwood/build/builder.hpp"
#include "boxwood/build/node_storage.hpp"
#include "boxwood/bvh.hpp"
#include "scenes.hpp"

using namespace boxwood;

namespace {

template <class T>
void fill_and_check(ScratchArray<T>& a) {
    for (std::size_t i = 0; i < a.size(); ++i) a[i] = T(i % 1000);
    for (std::size_t i = 0; i < a.size(); ++i) ASSERT_EQ(a[i], T(i % 1000)) << i;
}

}  // namespace

TEST(ScratchArray, HoldsEverySizeAlignedAndWritableToTheEnd) {
    for (std::size_t n : {std::size_t{0}, std::size_t{1}, std::size_t{1000}, (std::size_t{2} << 20) / 4 - 1,
                          (std::size_t{2} << 20) / 4, (std::size_t{5} << 20) / 4 + 3}) {
        ScratchArray<float> a(n);
        ASSERT_NE(a.data(), nullptr) << n;
        EXPECT_EQ(a.size(), n);
        const auto address = reinterpret_cast<std::uintptr_t>(a.data());
        EXPECT_EQ(address % alignof(float), 0u);
        if (n * sizeof(float) >= (std::size_t{2} << 20)) {
            EXPECT_EQ(address % (std::size_t{2} << 20), 0u) << n;
        }
        fill_and_check(a);
    }
}

TEST(ScratchArray, MovesAndSwapsItsStorage) {
    ScratchArray<std::uint32_t> a(3000), b(5);
    std::uint32_t* const pa = a.data();
    std::uint32_t* const pb = b.data();
    fill_and_check(a);
    std::swap(a, b);
    EXPECT_EQ(a.data(), pb);
    EXPECT_EQ(b.data(), pa);
    EXPECT_EQ(b.size(), 3000u);
    EXPECT_EQ(b[2999], 999u);
    ScratchArray<std::uint32_t> c = std::move(b);
    EXPECT_EQ(c.data(), pa);
    EXPECT_EQ(c[1234], 234u);
}

TEST(ScratchArray, HoldsNodes) {
    ScratchArray<BinaryNode<float>> nodes(100000);
    for (std::size_t i = 0; i < nodes.size(); ++i) nodes[i] = BinaryNode<float>{{0, 0, 0}, std::uint32_t(i), {1, 1, 1}, 1};
    for (std::size_t i = 0; i < nodes.size(); i += 977) EXPECT_EQ(nodes[i].index, i);
}

TEST(AllocateNodes, SizesAndZeroesTheArray) {
    std::vector<BinaryNode<float>> nodes;
    allocate_nodes(nodes, 300000);
    ASSERT_EQ(nodes.size(), 300000u);
    for (std::size_t i = 0; i < nodes.size(); i += 1001) {
        EXPECT_EQ(nodes[i].index, 0u);
        EXPECT_EQ(nodes[i].prim_count, 0u);
    }
}

// The scratch cache (detail::ScratchCache): freed huge-page blocks are handed to later requests they fit.
namespace {
constexpr std::size_t mb = std::size_t{1} << 20;

// Restores the cache's limit (and empties it) when a test ends, whatever it set.
struct CacheLimitGuard {
    std::size_t limit = scratch_cache_limit();
    CacheLimitGuard() { set_scratch_cache_limit(0); }
    ~CacheLimitGuard() {
        set_scratch_cache_limit(0);
        set_scratch_cache_limit(limit);
    }
};
}  // namespace

TEST(ScratchCache, AFreedBlockServesTheNextRequestItFits) {
    const CacheLimitGuard guard;
    set_scratch_cache_limit(64 * mb);
    const float* first = nullptr;
    {
        ScratchArray<float> a(3 * mb / sizeof(float));  // 3 MB: rounded up to 4 MB
        first = a.data();
        fill_and_check(a);
        EXPECT_EQ(scratch_cache_bytes(), 0u);
    }
    EXPECT_EQ(scratch_cache_bytes(), 4 * mb);
    {
        ScratchArray<std::uint32_t> b(4 * mb / sizeof(std::uint32_t));  // exactly the block
        EXPECT_EQ(static_cast<const void*>(b.data()), static_cast<const void*>(first));
        EXPECT_EQ(scratch_cache_bytes(), 0u);
        fill_and_check(b);
        ScratchArray<float> c(3 * mb / sizeof(float));  // the block is in use: a fresh one
        EXPECT_NE(static_cast<const void*>(c.data()), static_cast<const void*>(first));
    }
    EXPECT_EQ(scratch_cache_bytes(), 8 * mb);
    set_scratch_cache_limit(0);
    set_scratch_cache_limit(64 * mb);
    { ScratchArray<char> block(16 * mb); }
    EXPECT_EQ(scratch_cache_bytes(), 16 * mb);
    {
        // A request under a quarter of the cached block does not take it; one of a quarter or more does.
        ScratchArray<float> small(2 * mb / sizeof(float));
        EXPECT_EQ(scratch_cache_bytes(), 16 * mb);
        ScratchArray<float> big(6 * mb / sizeof(float));
        EXPECT_EQ(scratch_cache_bytes(), 0u);
        EXPECT_EQ(reinterpret_cast<std::uintptr_t>(big.data()) % (2 * mb), 0u);
        fill_and_check(big);
    }
    EXPECT_EQ(scratch_cache_bytes(), 16 * mb + 2 * mb) << "each block goes back at its own size";
    set_scratch_cache_limit(0);
    EXPECT_EQ(scratch_cache_bytes(), 0u);
    {
        ScratchArray<float> d(3 * mb / sizeof(float));
        fill_and_check(d);
    }
    EXPECT_EQ(scratch_cache_bytes(), 0u) << "a limit of 0 keeps nothing";
}

TEST(ScratchCache, KeepsTheNewestBlocksWithinItsLimit) {
    const CacheLimitGuard guard;
    set_scratch_cache_limit(10 * mb);
    const void* newest = nullptr;
    {
        ScratchArray<char> a(4 * mb), b(4 * mb), c(4 * mb);
        newest = c.data();
    }  // destroyed c, b, a: a is the newest block given back
    EXPECT_EQ(scratch_cache_bytes(), 8 * mb);
    {
        ScratchArray<char> x(4 * mb);
        EXPECT_NE(static_cast<const void*>(x.data()), newest) << "c was the oldest given back and went first";
    }
    set_scratch_cache_limit(4 * mb);
    EXPECT_EQ(scratch_cache_bytes(), 4 * mb);
    {
        ScratchArray<char> too_big(6 * mb);
    }
    EXPECT_EQ(scratch_cache_bytes(), 4 * mb) << "a block past the limit is freed, not cached";
}

TEST(ScratchCacheThreads, ConcurrentArraysNeverShareStorage) {
    const CacheLimitGuard guard;
    set_scratch_cache_limit(32 * mb);
    constexpr int threads = 4, rounds = 40;
    std::vector<std::thread> pool;
    std::atomic<int> failures{0};
    for (int t = 0; t < threads; ++t) {
        pool.emplace_back([t, &failures] {
            for (int r = 0; r < rounds; ++r) {
                ScratchArray<std::uint32_t> a((std::size_t(2 + (r + t) % 3) * mb) / sizeof(std::uint32_t));
                const std::uint32_t tag = std::uint32_t(t * 1000 + r);
                for (std::size_t i = 0; i < a.size(); i += 997) a[i] = tag;
                std::this_thread::yield();
                for (std::size_t i = 0; i < a.size(); i += 997)
                    if (a[i] != tag) ++failures;
            }
        });
    }
    for (std::thread& th : pool) th.join();
    EXPECT_EQ(failures.load(), 0);
    EXPECT_LE(scratch_cache_bytes(), 32 * mb);
}

// Builders never read scratch they have not written: each builder that takes scratch arrays (binned SAH,
// LBVH, HLBVH, PLOC) gives the same bytes with the cache off and with it full of blocks poisoned with 0xFF (NaN floats,
// ~0 indices).
TEST(ScratchCache, BuildsDoNotDependOnWhatReusedBlocksHeld) {
    const CacheLimitGuard guard;
    const auto tris = test::make_soup(120000, 7);
    std::vector<Aabb<float>> boxes(tris.size());
    for (std::size_t i = 0; i < tris.size(); ++i) boxes[i] = tris[i].bounds();
    ThreadPool two(2);
    for (ThreadPool* pool : {static_cast<ThreadPool*>(nullptr), &two}) {
        for (const BuilderKind kind : {BuilderKind::binned_sah, BuilderKind::lbvh, BuilderKind::hlbvh, BuilderKind::ploc}) {
            const std::string label = std::string(name(kind)) + (pool ? ", 2 threads" : ", caller's thread");
            BuildRecipe<float> recipe;
            recipe.builder = kind;
            set_scratch_cache_limit(0);
            const BinaryBvh<float> clean = build_bvh<float>(boxes, recipe, pool);
            set_scratch_cache_limit(512 * mb);
            {
                std::vector<ScratchArray<unsigned char>> poison;
                for (std::size_t size : {2, 2, 2, 4, 4, 4, 8, 8, 8, 16, 16, 32}) {
                    poison.emplace_back(size * mb);
                    std::memset(poison.back().data(), 0xFF, poison.back().size());
                }
            }
            const BinaryBvh<float> reused = build_bvh<float>(boxes, recipe, pool);
            ASSERT_EQ(clean.nodes.size(), reused.nodes.size()) << label;
            EXPECT_EQ(std::memcmp(clean.nodes.data(), reused.nodes.data(), clean.nodes.size() * sizeof(clean.nodes[0])), 0)
                << label;
            EXPECT_EQ(clean.prim_ids, reused.prim_ids) << label;
        }
    }
}
