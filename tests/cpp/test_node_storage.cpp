// Builders' storage: ScratchArray (uninitialised, huge-page aligned when large) and allocate_nodes.
#include <gtest/gtest.h>

#include <cstdint>
#include <numeric>
#include <utility>
#include <vector>

#include "boxwood/build/node_storage.hpp"
#include "boxwood/bvh.hpp"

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
