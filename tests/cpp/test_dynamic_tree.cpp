// dynamic_tree.hpp: after every insert, remove and move the tree's invariants hold, and pairs(), query()
// and raycast() equal brute force over the live boxes.
#include <gtest/gtest.h>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdint>
#include <cstdio>
#include <limits>
#include <map>
#include <random>
#include <thread>
#include <utility>
#include <vector>

#include "boxwood/dynamic_tree.hpp"

namespace {

using namespace boxwood;

template <class T>
bool overlap(const Aabb<T>& a, const Aabb<T>& b) {  // closed boxes, written out independently of the tree
    for (int k = 0; k < 3; ++k)
        if (a.hi[k] < b.lo[k] || b.hi[k] < a.lo[k]) return false;
    return true;
}

// The live boxes by handle, kept beside the tree: the brute force's input.
template <class T>
struct World {
    DynamicTree<T> tree;
    std::map<std::uint32_t, Aabb<T>> boxes;

    explicit World(typename DynamicTree<T>::Config c = {}) : tree(c) {}

    void insert(const Aabb<T>& b) {
        const auto h = tree.insert(b, boxes.size() * 7 + 1);
        ASSERT_EQ(boxes.count(h), 0u);
        boxes[h] = b;
    }

    std::vector<std::pair<std::uint32_t, std::uint32_t>> brute_pairs() const {
        std::vector<std::pair<std::uint32_t, std::uint32_t>> out;
        for (auto a = boxes.begin(); a != boxes.end(); ++a)
            for (auto b = std::next(a); b != boxes.end(); ++b)
                if (overlap(a->second, b->second)) out.push_back({a->first, b->first});
        return out;  // map order: sorted by (first, second)
    }

    void check(std::mt19937& rng, T extent) const {
        ASSERT_EQ(tree.check(), "");
        ASSERT_EQ(tree.size(), boxes.size());
        for (const auto& [h, b] : boxes) {
            ASSERT_TRUE(tree.box(h).lo == b.lo && tree.box(h).hi == b.hi);
            ASSERT_TRUE(tree.fat_box(h).contains(b));
        }
        ASSERT_EQ(tree.pairs(), brute_pairs());
        std::uniform_real_distribution<T> u(-extent * T(0.1), extent * T(1.1));
        std::normal_distribution<T> g;
        for (int q = 0; q < 20; ++q) {
            Vec3<T> a{u(rng), u(rng), u(rng)};
            const Aabb<T> box{a, a + Vec3<T>{u(rng), u(rng), u(rng)} * T(0.1)};
            std::vector<std::uint32_t> got, want;
            tree.query(box, [&](std::uint32_t h) { got.push_back(h); return true; });
            for (const auto& [h, b] : boxes)
                if (overlap(b, box)) want.push_back(h);
            std::sort(got.begin(), got.end());
            ASSERT_EQ(got, want);

            const Ray<T> ray{{u(rng), u(rng), u(rng)}, T(0), {g(rng), g(rng), g(rng) + T(1e-3)}, T(q % 2 ? 1e30 : 5)};
            got.clear();
            want.clear();
            tree.raycast(ray, [&](std::uint32_t h, T) { got.push_back(h); return ray.tmax; });
            const RayBoxPrecomputed<T> rb(ray);
            for (const auto& [h, b] : boxes)
                if (intersect_box(rb, b, ray.tmin, ray.tmax) != std::numeric_limits<T>::infinity()) want.push_back(h);
            std::sort(got.begin(), got.end());
            ASSERT_EQ(got, want);
        }
    }
};

template <class T>
Aabb<T> random_box(std::mt19937& rng, T extent, T size) {
    std::uniform_real_distribution<T> u(0, 1);
    const Vec3<T> lo{u(rng) * extent, u(rng) * extent, u(rng) * extent};
    return {lo, lo + Vec3<T>{u(rng), u(rng), u(rng)} * size};
}

template <class T>
class DynamicTreeTyped : public ::testing::Test {};
using Scalars = ::testing::Types<float, double>;
TYPED_TEST_SUITE(DynamicTreeTyped, Scalars);

// Thousands of boxes moving every frame, with some leaving and some arriving; checked after every frame.
TYPED_TEST(DynamicTreeTyped, MovingBoxesMatchBruteForce) {
    using T = TypeParam;
    std::mt19937 rng(1);
    const T extent = 100;
    World<T> w({T(0.5)});
    for (int i = 0; i < 2000; ++i) w.insert(random_box<T>(rng, extent, T(3)));
    w.check(rng, extent);
    std::map<std::uint32_t, Vec3<T>> velocity;
    std::normal_distribution<T> g;
    for (const auto& [h, b] : w.boxes) velocity[h] = Vec3<T>{g(rng), g(rng), g(rng)} * T(0.4);
    std::size_t reinserted = 0, moves = 0;
    for (int frame = 0; frame < 25; ++frame) {
        for (auto& [h, b] : w.boxes) {
            Vec3<T>& v = velocity[h];
            b = {b.lo + v, b.hi + v};
            for (int k = 0; k < 3; ++k)  // bounce off the walls
                if (b.lo[k] < 0 || b.hi[k] > extent) v[k] = -v[k];
            reinserted += w.tree.move(h, b);
            ++moves;
        }
        if (frame % 5 == 4) {  // some leave, others arrive (reusing their handles)
            std::vector<std::uint32_t> gone;
            for (const auto& [h, b] : w.boxes)
                if (rng() % 10 == 0) gone.push_back(h);
            for (auto h : gone) {
                w.tree.remove(h);
                w.boxes.erase(h);
            }
            for (std::size_t i = 0; i < gone.size(); ++i) {
                const auto b = random_box<T>(rng, extent, T(3));
                const auto h = w.tree.insert(b);
                w.boxes[h] = b;
                velocity[h] = Vec3<T>{g(rng), g(rng), g(rng)} * T(0.4);
            }
        }
        w.check(rng, extent);
    }
    EXPECT_GT(reinserted, 0u);
    EXPECT_LT(reinserted, moves);  // the margin made some moves free
    EXPECT_LE(w.tree.height(), 2 * int(std::ceil(std::log2(double(w.tree.size())))) + 2);
    // A bulk rebuild keeps handles and boxes.
    w.tree.rebuild_optimal();
    w.check(rng, extent);
    ThreadPool pool(3);
    w.tree.rebuild_optimal(&pool);
    w.check(rng, extent);
    for (int i = 0; i < 100; ++i) {  // and the tree keeps working after it
        const auto h = w.boxes.begin()->first;
        w.tree.remove(h);
        w.boxes.erase(h);
        w.insert(random_box<T>(rng, extent, T(3)));
    }
    w.check(rng, extent);
}

TEST(DynamicTree, SortedInsertionsStayShallow) {
    DynamicTree<float> tree({0.0f});
    const int n = 10000;
    const int bound = 2 * int(std::ceil(std::log2(double(n)))) + 2;
    std::vector<std::uint32_t> handles;
    for (int i = 0; i < n; ++i) handles.push_back(tree.insert({{float(i), 0, 0}, {float(i) + 0.5f, 1, 1}}));
    ASSERT_EQ(tree.check(), "");
    EXPECT_LE(tree.height(), bound);
    std::printf("sorted insertions of %d boxes: height %d (log2 n = %.1f)\n", n, tree.height(), std::log2(double(n)));
    // Removing the first half in order keeps it shallow too.
    for (int i = 0; i < n / 2; ++i) tree.remove(handles[std::size_t(i)]);
    ASSERT_EQ(tree.check(), "");
    EXPECT_LE(tree.height(), bound);
    // Nested boxes, each containing the previous one: insertion cost cannot separate them.
    DynamicTree<float> nested({0.0f});
    for (int i = 1; i <= n; ++i) nested.insert({{-float(i), -float(i), -float(i)}, {float(i), float(i), float(i)}});
    ASSERT_EQ(nested.check(), "");
    EXPECT_LE(nested.height(), bound);
}

TEST(DynamicTree, Degenerate) {
    std::mt19937 rng(3);
    {   // empty
        World<float> w;
        w.check(rng, 10);
        EXPECT_EQ(w.tree.height(), -1);
        EXPECT_TRUE(w.tree.pairs().empty());
        w.tree.rebuild_optimal();
        w.check(rng, 10);
    }
    {   // one box
        World<float> w;
        w.insert({{1, 1, 1}, {2, 2, 2}});
        w.check(rng, 10);
        EXPECT_EQ(w.tree.height(), 0);
        w.tree.rebuild_optimal();
        w.check(rng, 10);
    }
    {   // all boxes equal, and points (zero-size boxes)
        World<float> w;
        for (int i = 0; i < 500; ++i) w.insert({{3, 3, 3}, {4, 4, 4}});
        for (int i = 0; i < 300; ++i) w.insert({{5, 5, 5}, {5, 5, 5}});
        w.check(rng, 10);
        EXPECT_EQ(w.tree.pairs().size(), 500u * 499 / 2 + 300 * 299 / 2);
        EXPECT_LE(w.tree.height(), 2 * 10 + 2);
        w.tree.rebuild_optimal();
        w.check(rng, 10);
    }
    {   // remove everything, then insert again
        World<float> w;
        for (int i = 0; i < 300; ++i) w.insert(random_box<float>(rng, 10, 1));
        for (const auto& [h, b] : w.boxes) w.tree.remove(h);
        w.boxes.clear();
        w.check(rng, 10);
        EXPECT_EQ(w.tree.height(), -1);
        for (int i = 0; i < 300; ++i) w.insert(random_box<float>(rng, 10, 1));
        w.check(rng, 10);
    }
    {   // huge next to tiny
        World<float> w({0.0f});
        for (int i = 0; i < 200; ++i) w.insert(random_box<float>(rng, 1e-3f, 1e-4f));
        for (int i = 0; i < 20; ++i) w.insert({{-1e6f * float(i), -1e6f, -1e6f}, {1e6f, 1e6f * float(i + 1), 1e6f}});
        w.check(rng, 1e-3f);
    }
}

TEST(DynamicTree, InvalidHandlesAndBoxes) {
    DynamicTree<float> tree;
    const auto a = tree.insert({{0, 0, 0}, {1, 1, 1}}, 42);
    const auto b = tree.insert({{2, 0, 0}, {3, 1, 1}}, 43);
    EXPECT_EQ(tree.user_data(a), 42u);
    EXPECT_EQ(tree.user_data(b), 43u);
    const std::uint32_t inner = std::max(a, b) + 1;  // the root: an inner node, not a box
    EXPECT_THROW(tree.remove(inner), std::invalid_argument);
    EXPECT_THROW(tree.move(inner, {{0, 0, 0}, {1, 1, 1}}), std::invalid_argument);
    EXPECT_THROW(tree.remove(12345), std::invalid_argument);
    tree.remove(a);
    EXPECT_THROW(tree.remove(a), std::invalid_argument);
    EXPECT_THROW((void)tree.box(a), std::invalid_argument);
    EXPECT_THROW(tree.move(a, {{0, 0, 0}, {1, 1, 1}}), std::invalid_argument);
    const float nan = std::numeric_limits<float>::quiet_NaN();
    EXPECT_THROW(tree.insert({{0, 0, 0}, {nan, 1, 1}}), std::invalid_argument);
    EXPECT_THROW(tree.insert({{2, 0, 0}, {1, 1, 1}}), std::invalid_argument);
    EXPECT_THROW(tree.move(b, {{0, 0, 0}, {1, std::numeric_limits<float>::infinity(), 1}}), std::invalid_argument);
    EXPECT_THROW(DynamicTree<float>({-1.0f}), std::invalid_argument);
    EXPECT_THROW(DynamicTree<float>({nan}), std::invalid_argument);
    EXPECT_EQ(tree.check(), "");
    EXPECT_EQ(tree.size(), 1u);
}

TEST(DynamicTree, MarginMakesSmallMovesFree) {
    DynamicTree<float> tree({1.0f});
    const auto h = tree.insert({{0, 0, 0}, {1, 1, 1}});
    EXPECT_FALSE(tree.move(h, {{0.5f, 0.5f, 0.5f}, {1.9f, 1.9f, 1.9f}}));
    EXPECT_TRUE(tree.box(h).hi == (Vec3<float>{1.9f, 1.9f, 1.9f}));
    EXPECT_TRUE(tree.move(h, {{5, 5, 5}, {6, 6, 6}}));
    EXPECT_TRUE(tree.fat_box(h).lo == (Vec3<float>{4, 4, 4}));
}

TEST(DynamicTree, RaycastStopsAndClips) {
    DynamicTree<float> tree({0.0f});
    for (int i = 0; i < 50; ++i) tree.insert({{float(2 * i), -1, -1}, {float(2 * i) + 1, 1, 1}});
    const Ray<float> ray{{-1, 0, 0}, 0, {1, 0, 0}, 1e9f};
    // Keep the nearest: return its entry distance as the new tmax.
    float nearest = 1e30f;
    std::uint32_t which = 0;
    tree.raycast(ray, [&](std::uint32_t h, float t) {
        if (t < nearest) { nearest = t; which = h; }
        return t;
    });
    EXPECT_EQ(tree.box(which).lo.x, 0.0f);
    int calls = 0;
    tree.raycast(ray, [&](std::uint32_t, float) { ++calls; return -1.0f; });  // stop at once
    EXPECT_EQ(calls, 1);
}

// Queries from several threads at once on one tree (TSan: DynamicTreeThreads.*).
TEST(DynamicTreeThreads, ConcurrentQueries) {
    std::mt19937 rng(9);
    DynamicTree<float> tree;
    for (int i = 0; i < 3000; ++i) tree.insert(random_box<float>(rng, 100, 4));
    const auto want = tree.pairs();
    std::vector<std::vector<std::pair<std::uint32_t, std::uint32_t>>> got(4);
    std::vector<std::size_t> hits(4, 0);
    std::vector<std::thread> threads;
    for (std::size_t k = 0; k < 4; ++k)
        threads.emplace_back([&, k] {
            got[k] = tree.pairs();
            for (int q = 0; q < 200; ++q)
                tree.query({{float(q), 0, 0}, {float(q) + 1, 100, 100}}, [&](std::uint32_t) { ++hits[k]; return true; });
        });
    for (auto& t : threads) t.join();
    for (std::size_t k = 0; k < 4; ++k) {
        EXPECT_EQ(got[k], want);
        EXPECT_EQ(hits[k], hits[0]);
    }
}

// 10k boxes moving every frame: move() for all, then pairs(); ms per frame, median of frames.
TEST(DynamicTreeBench, TenThousandMovingBoxes) {
#if defined(__SANITIZE_ADDRESS__) || defined(__SANITIZE_THREAD__)
    GTEST_SKIP() << "timing skipped under sanitizers";
#endif
    std::mt19937 rng(4);
    const float extent = 50;  // a box overlaps about one other on average
    DynamicTree<float> tree({0.1f});
    std::vector<std::uint32_t> handles;
    std::vector<Aabb<float>> boxes;
    std::vector<Vec3<float>> velocity;
    std::normal_distribution<float> g;
    for (int i = 0; i < 10000; ++i) {
        boxes.push_back(random_box<float>(rng, extent, 2.0f));
        handles.push_back(tree.insert(boxes.back()));
        velocity.push_back(Vec3<float>{g(rng), g(rng), g(rng)} * 0.05f);
    }
    using clock = std::chrono::steady_clock;
    std::vector<double> move_ms, pair_ms;
    std::size_t pairs = 0;
    for (int frame = 0; frame < 30; ++frame) {
        const auto a = clock::now();
        for (std::size_t i = 0; i < boxes.size(); ++i) {
            boxes[i] = {boxes[i].lo + velocity[i], boxes[i].hi + velocity[i]};
            tree.move(handles[i], boxes[i]);
        }
        const auto b = clock::now();
        pairs = tree.pairs().size();
        const auto c = clock::now();
        move_ms.push_back(std::chrono::duration<double, std::milli>(b - a).count());
        pair_ms.push_back(std::chrono::duration<double, std::milli>(c - b).count());
    }
    ASSERT_EQ(tree.check(), "");
    auto median = [](std::vector<double> v) { std::sort(v.begin(), v.end()); return v[v.size() / 2]; };
    std::printf("10k moving boxes: move %.2f ms + pairs %.2f ms per frame (%zu pairs, height %d)\n", median(move_ms),
                median(pair_ms), pairs, tree.height());
}

}  // namespace
