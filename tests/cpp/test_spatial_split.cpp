// build/spatial_split.hpp: triangle clipping against an exact reference, the reference-aware tree check
// (every triangle reachable, every point of it inside a leaf that references it), the duplication budget,
// degenerate inputs, determinism across thread counts, traversal of the MeshBvh against the oracle, and
// the quality claim (SAH no worse than binned SAH on the architectural meshes).
#include <gtest/gtest.h>

#include <cmath>
#include <cstdint>
#include <random>
#include <sstream>
#include <stdexcept>
#include <string>
#include <vector>

#include "boxwood/build/binned_sah.hpp"
#include "boxwood/build/spatial_split.hpp"
#include "boxwood/mesh_bvh.hpp"
#include "boxwood/metrics.hpp"
#include "boxwood/extern_templates.hpp"
#include "builder_suite.hpp"

namespace {

using namespace boxwood;
using namespace boxwood::test;
using Builder = SpatialSplitBuilder<float>;
using Config = Builder::Config;

// Whether p lies in b, allowing `slack` per axis (for points that were rounded onto a triangle).
template <class T>
bool near_inside(const Aabb<T>& b, const Vec3<T>& p, T slack) {
    for (std::size_t a = 0; a < 3; ++a)
        if (p[a] < b.lo[a] - slack || p[a] > b.hi[a] + slack) return false;
    return true;
}

// The reference-aware check of a spatial split tree over `tris`. Empty when valid, else the first problem:
//  - nodes reached exactly once, in range, depth <= max_tree_depth, leaves of 1..max_leaf_size references
//    tiling prim_ids, every box inside its parent's;
//  - prim_ids in range and every triangle referenced at least once, at most (1 + growth) n references;
//  - each reference's leaf box meets its triangle's box, and every sample point of every triangle (its
//    vertices and points spread over it) lies in the box of some leaf that references the triangle, so a
//    ray that hits the triangle reaches one of its references.
template <class T>
std::string check_references(const BinaryBvh<T>& bvh, const std::vector<Triangle<T>>& tris, std::size_t max_leaf_size,
                             double growth) {
    std::ostringstream err;
    const std::size_t n = tris.size();
    if (n == 0) return bvh.nodes.empty() && bvh.prim_ids.empty() ? "" : "empty input gave a non-empty tree";
    if (bvh.nodes.empty()) return "no nodes";
    if (double(bvh.prim_ids.size()) > std::floor(double(n) * growth) + double(n)) {
        err << bvh.prim_ids.size() << " references exceed the budget for " << n << " triangles";
        return err.str();
    }
    std::vector<std::vector<std::uint32_t>> leaves_of(n);
    std::vector<std::uint8_t> node_seen(bvh.nodes.size(), 0), slot_seen(bvh.prim_ids.size(), 0);
    std::vector<std::pair<std::uint32_t, std::size_t>> stack{{0, 0}};
    node_seen[0] = 1;
    while (!stack.empty()) {
        const auto [i, depth] = stack.back();
        stack.pop_back();
        const BinaryNode<T>& node = bvh.nodes[i];
        if (depth > max_tree_depth) return "too deep";
        if (node.is_leaf()) {
            if (node.prim_count > max_leaf_size || std::size_t(node.index) + node.prim_count > bvh.prim_ids.size()) {
                err << "leaf " << i << " has a bad range";
                return err.str();
            }
            for (std::uint32_t k = node.index; k < node.index + node.prim_count; ++k) {
                const std::uint32_t id = bvh.prim_ids[k];
                if (slot_seen[k]++ || id >= n) {
                    err << "slot " << k << " repeated or id out of range";
                    return err.str();
                }
                const Aabb<T> tb = tris[id].bounds(), nb = node.bounds();
                if (Aabb<T>{max(tb.lo, nb.lo), min(tb.hi, nb.hi)}.is_empty()) {
                    err << "leaf " << i << " box misses triangle " << id;
                    return err.str();
                }
                leaves_of[id].push_back(i);
            }
            continue;
        }
        for (std::uint32_t c : {node.index, node.index + 1}) {
            if (c == 0 || c >= bvh.nodes.size() || node_seen[c]++) {
                err << "child " << c << " of " << i << " out of range or reached twice";
                return err.str();
            }
            if (!node.bounds().contains(bvh.nodes[c].bounds())) {
                err << "node " << i << " does not contain child " << c;
                return err.str();
            }
            stack.push_back({c, depth + 1});
        }
    }
    for (std::size_t i = 0; i < node_seen.size(); ++i)
        if (!node_seen[i]) return "unreachable node";
    for (std::size_t k = 0; k < slot_seen.size(); ++k)
        if (!slot_seen[k]) return "slot in no leaf";
    for (std::size_t id = 0; id < n; ++id) {
        if (leaves_of[id].empty()) {
            err << "triangle " << id << " is not referenced";
            return err.str();
        }
        const Triangle<T>& t = tris[id];
        const T scale = std::max({abs(t.p0).x, abs(t.p0).y, abs(t.p0).z, abs(t.p1).x, abs(t.p1).y, abs(t.p1).z,
                                  abs(t.p2).x, abs(t.p2).y, abs(t.p2).z});
        const T slack = scale * T(8) * std::numeric_limits<T>::epsilon();
        for (int s = 0; s < 15; ++s) {
            // Vertices exactly (no slack), then a spread of barycentric points.
            const int u = s % 5, v = s / 5;
            Vec3<T> p;
            T tol = slack;
            if (s < 3) {
                p = s == 0 ? t.p0 : s == 1 ? t.p1 : t.p2;
                tol = 0;
            } else {
                const T a = T(u) / T(6), b = T(v + 1) / T(5) * (T(1) - a);
                p = t.p0 + (t.p1 - t.p0) * a + (t.p2 - t.p0) * b;
            }
            bool covered = false;
            for (std::uint32_t leaf : leaves_of[id]) covered = covered || near_inside(bvh.nodes[leaf].bounds(), p, tol);
            if (!covered) {
                err << "a point of triangle " << id << " lies in no leaf that references it (sample " << s << ")";
                return err.str();
            }
        }
    }
    return "";
}

BinaryBvh<float> build_checked(const std::vector<Triangle<float>>& tris, const Config& config = {},
                               ThreadPool* pool = nullptr) {
    BinaryBvh<float> bvh = Builder::build(tris, config, pool);
    EXPECT_EQ(check_references(bvh, tris, config.max_leaf_size, config.max_growth), "") << tris.size() << " triangles";
    return bvh;
}

// Long thin overlapping triangles (a "fan" of slivers across a box): object splits cannot separate them,
// spatial splits can.
std::vector<Triangle<float>> slivers(std::size_t n, std::uint32_t seed) {
    std::mt19937 rng(seed);
    std::uniform_real_distribution<float> u(0, 100);
    std::vector<Triangle<float>> tris;
    for (std::size_t i = 0; i < n; ++i) {
        const Vec3<float> a{u(rng), u(rng), u(rng)}, b{u(rng), u(rng), u(rng)};
        tris.push_back({a, b, b + Vec3<float>{0.3f, 0.2f, 0.1f}});
    }
    return tris;
}

// ------------------------------------------------------------------------------------------ clipping

TEST(SplitTriangle, BoxesCoverTheExactlyClippedPolygon) {
    std::mt19937 rng(1);
    std::uniform_real_distribution<float> u(-10, 10);
    for (int trial = 0; trial < 2000; ++trial) {
        const Triangle<float> t{{u(rng), u(rng), u(rng)}, {u(rng), u(rng), u(rng)}, {u(rng), u(rng), u(rng)}};
        const Aabb<float> box = t.bounds();
        const std::size_t axis = std::size_t(trial % 3);
        const float pos = trial % 7 == 0 ? t.p1[axis] : box.lo[axis] + (box.hi[axis] - box.lo[axis]) * float(trial % 11) / 10.0f;
        Aabb<float> l, r;
        split_triangle(t, box, axis, pos, l, r);
        // The clipped polygons' vertices in double: triangle vertices and edge crossings.
        const Vec3<float> v[3] = {t.p0, t.p1, t.p2};
        for (int i = 0; i < 3; ++i) {
            const Vec3<float>& a = v[i];
            const Vec3<float>& b = v[(i + 1) % 3];
            if (a[axis] <= pos) { EXPECT_TRUE(l.contains(a)) << trial; }
            if (a[axis] >= pos) { EXPECT_TRUE(r.contains(a)) << trial; }
            if ((a[axis] < pos) != (b[axis] < pos) && a[axis] != pos && b[axis] != pos) {
                const double s = (double(pos) - a[axis]) / (double(b[axis]) - a[axis]);
                for (std::size_t k = 0; k < 3; ++k) {
                    const double c = k == axis ? double(pos) : double(a[k]) + (double(b[k]) - a[k]) * s;
                    for (const Aabb<float>* side : {&l, &r}) {
                        EXPECT_LE(double(side->lo[k]), c) << trial;
                        EXPECT_GE(double(side->hi[k]), c) << trial;
                    }
                }
            }
        }
        EXPECT_TRUE(l.is_empty() || box.contains(l));
        EXPECT_TRUE(r.is_empty() || box.contains(r));
        if (!l.is_empty()) { EXPECT_LE(l.hi[axis], pos); }
        if (!r.is_empty()) { EXPECT_GE(r.lo[axis], pos); }
    }
}

TEST(SplitTriangle, ASideOutsideTheReferenceBoxIsEmpty) {
    // The triangle crosses x = 1, but the reference stands for its part with y <= 0.1 only, which lies
    // entirely left of x = 1.
    const Triangle<float> t{{0, 0, 0}, {2, 2, 0}, {0, 2, 0}};
    Aabb<float> l, r;
    split_triangle(t, Aabb<float>{{0, 0, 0}, {0.1f, 0.1f, 0}}, 0, 1.0f, l, r);
    EXPECT_FALSE(l.is_empty());
    EXPECT_TRUE(r.is_empty());
}

// ------------------------------------------------------------------------------------------ trees

TEST(SpatialSplit, EmptyOneAndTwoTriangles) {
    EXPECT_TRUE(Builder::build(std::vector<Triangle<float>>{}, {}).empty());
    const std::vector<Triangle<float>> one{tri_at({0, 0, 0}, 1)};
    const auto b1 = build_checked(one);
    ASSERT_EQ(b1.nodes.size(), 1u);
    EXPECT_EQ(b1.prim_ids, std::vector<std::uint32_t>{0});
    build_checked({tri_at({0, 0, 0}, 1), tri_at({0.5f, 0, 0}, 1)});
}

TEST(SpatialSplit, DegenerateInputsGiveValidTrees) {
    for (const auto& [name, tris] : degenerate_sets()) {
        SCOPED_TRACE(name);
        build_checked(tris);
        Config c;
        c.alpha = 0;  // spatial splits tried everywhere
        c.max_growth = 0.5;
        c.max_leaf_size = 2;
        const BinaryBvh<float> bvh = build_checked(tris, c);
        EXPECT_LE(compute_metrics(bvh).max_depth, max_tree_depth);
    }
}

TEST(SpatialSplit, SplitsSliversAndKeepsTheBudget) {
    const auto tris = slivers(2000, 2);
    for (double growth : {0.0, 0.05, 0.3, 1.0}) {
        Config c;
        c.max_growth = growth;
        const BinaryBvh<float> bvh = build_checked(tris, c);
        if (growth == 0.0) {
            EXPECT_EQ(bvh.prim_ids.size(), tris.size());
        } else {
            EXPECT_GT(bvh.prim_ids.size(), tris.size()) << "no spatial split on slivers, growth " << growth;
        }
    }
    // Spatial splits pay on slivers: lower SAH than without duplication, much lower given more budget
    // (these slivers span the scene, so the top splits spend most of a small budget).
    Config none, more;
    none.max_growth = 0;
    more.max_growth = 1.0;
    const double without = compute_metrics(build_checked(tris, none)).sah_cost;
    EXPECT_LT(compute_metrics(build_checked(tris)).sah_cost, without);
    EXPECT_LT(compute_metrics(build_checked(tris, more)).sah_cost, 0.9 * without);
}

TEST(SpatialSplit, UnsplittingNeverRaisesTheReferenceCountMuch) {
    const auto tris = slivers(2000, 3);
    Config on, off;
    off.unsplit = false;
    const auto a = build_checked(tris, on), b = build_checked(tris, off);
    // Both valid; unsplitting undoes cuts that do not pay, so it does not need more references.
    EXPECT_LE(a.prim_ids.size(), b.prim_ids.size() + tris.size() / 20);
}

TEST(SpatialSplit, SameBytesForEveryThreadCount) {
    auto tris = slivers(3000, 4);
    const auto more = make_soup(6000, 5);
    tris.insert(tris.end(), more.begin(), more.end());
    Config c;
    c.task_threshold = 64;
    c.parallel_binning_threshold = 1024;
    c.max_growth = 0.5;
    const BinaryBvh<float> serial = build_checked(tris, c);
    for (std::size_t threads : {2u, 4u}) {
        ThreadPool pool(threads);
        EXPECT_TRUE(same_tree(serial, build_checked(tris, c, &pool))) << threads << " threads";
    }
}

TEST(SpatialSplit, MeshTraversalMatchesTheOracle) {
    std::vector<std::vector<Triangle<float>>> scenes{slivers(1500, 6), make_soup(2000, 7), make_sphere(4).triangles()};
    EXPECT_GT(Builder::build(scenes[0], {}).prim_ids.size(), scenes[0].size());  // the slivers are cut
    ThreadPool pool(2);
    for (const auto& tris : scenes) {
        BuildRecipe<float> recipe;
        recipe.builder = BuilderKind::spatial_split;
        recipe.spatial_split.alpha = 0;
        recipe.spatial_split.max_growth = 1.0;
        const MeshBvh<float> mesh = build_mesh_bvh<float>(tris, recipe, &pool);
        EXPECT_EQ(mesh.triangles.size(), mesh.bvh.prim_ids.size());
        EXPECT_GE(mesh.bvh.prim_ids.size(), tris.size());
        EXPECT_EQ(compare_with_oracle(mesh, tris, 3000, 8), 0);
    }
}

TEST(SpatialSplit, ConcurrentQueriesOnOneMesh) {
    const auto tris = slivers(1000, 9);
    BuildRecipe<float> recipe;
    recipe.builder = BuilderKind::spatial_split;
    const MeshBvh<float> mesh = build_mesh_bvh<float>(tris, recipe);
    std::vector<int> failures(4, 0);
    std::vector<std::thread> threads;
    for (std::uint32_t k = 0; k < 4; ++k)
        threads.emplace_back([&, k] { failures[k] = compare_with_oracle(mesh, tris, 300, 20 + k); });
    for (auto& t : threads) t.join();
    for (int f : failures) EXPECT_EQ(f, 0);
}

TEST(SpatialSplit, RecipeRoutesAndOptimizersAccept) {
    const auto tris = slivers(1500, 10);
    BuildRecipe<float> recipe;
    recipe.builder = BuilderKind::spatial_split;
    const auto boxes = boxes_of(tris);
    EXPECT_THROW((void)build_bvh<float>(boxes, recipe), std::invalid_argument);
    for (OptimizerKind opt : {OptimizerKind::reinsertion, OptimizerKind::treelet}) {
        recipe.optimizer = opt;
        const MeshBvh<float> mesh = build_mesh_bvh<float>(tris, recipe);
        EXPECT_EQ(check_references(mesh.bvh, tris, 8, 0.3), "") << name(opt);
        EXPECT_EQ(compare_with_oracle(mesh, tris, 1000, 11), 0) << name(opt);
    }
}

TEST(SpatialSplit, DoubleWorks) {
    std::vector<Triangle<double>> tris;
    for (const auto& t : slivers(1000, 12))
        tris.push_back({{t.p0.x, t.p0.y, t.p0.z}, {t.p1.x, t.p1.y, t.p1.z}, {t.p2.x, t.p2.y, t.p2.z}});
    const BinaryBvh<double> bvh = SpatialSplitBuilder<double>::build(tris, {});
    EXPECT_EQ(check_references(bvh, tris, 8, 0.3), "");
    EXPECT_GT(bvh.prim_ids.size(), tris.size());
    BuildRecipe<double> recipe;
    recipe.builder = BuilderKind::spatial_split;
    EXPECT_EQ(compare_with_oracle(build_mesh_bvh<double>(tris, recipe), tris, 1000, 13), 0);
}

TEST(SpatialSplit, InvalidConfigThrows) {
    const std::vector<Triangle<float>> tris{tri_at({0, 0, 0}, 1)};
    auto bad = [&](auto edit) {
        Config c;
        edit(c);
        EXPECT_THROW((void)Builder::build(tris, c), std::invalid_argument);
    };
    bad([](Config& c) { c.bin_count = 1; });
    bad([](Config& c) { c.spatial_bin_count = 65; });
    bad([](Config& c) { c.alpha = -1; });
    bad([](Config& c) { c.alpha = 2; });
    bad([](Config& c) { c.max_growth = -0.1; });
    bad([](Config& c) { c.max_growth = std::nan(""); });
    bad([](Config& c) { c.min_leaf_size = 0; });
    bad([](Config& c) { c.max_leaf_size = 0; });
    bad([](Config& c) { c.sah.traversal_cost = -1; });
}

// The claim of the paper on the scenes it was made for: never worse than binned SAH, usually better.
TEST(SpatialSplitOnSharedMeshes, SahNoWorseThanBinnedSahOnArchitecture) {
    ThreadPool pool(2);
    // (not sponza_crytek, 262k triangles: the test must fit the sanitizer builds' time budget)
    for (const char* name : {"sponza_dabrovic", "sibenik", "conference"}) {
        const auto mesh = load_shared(name);
        if (!mesh) GTEST_SKIP() << name << " not present";
        const auto tris = mesh->triangles();
        const BinaryBvh<float> sbvh = Builder::build(tris, {}, &pool);
        EXPECT_EQ(check_references(sbvh, tris, 8, 0.3), "") << name;
        const double sah = compute_metrics(sbvh).sah_cost;
        const double binned = compute_metrics(BinnedSahBuilder<float>::build(boxes_of(tris), {}, &pool)).sah_cost;
        EXPECT_LE(sah, binned) << name;
        std::printf("%-14s SBVH SAH %.2f, binned %.2f, references %.3f x triangles\n", name, sah, binned,
                    double(sbvh.prim_ids.size()) / double(tris.size()));
    }
}

}  // namespace
