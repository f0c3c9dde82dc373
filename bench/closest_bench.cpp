// Closest-point benchmark: the binary traversal against the 8-wide one (AVX2 and scalar kernels), each query
// alone in input order, and closest_point_batch (the points in Morton order, each search bounded by the
// previous answer) over both layouts, on the protocol's *points* workload (docs/BENCHMARK_PROTOCOL.md: uniform in the bounding box enlarged 1.2x about its
// centre; drawn here from std::mt19937_64(2), the same distribution as workloads.py, not the same points),
// 1 and 2 threads, median of --reps interleaved runs. Every kernel's distances are checked against the binary
// path (and a sample against brute force) before anything is timed.
//
//   g++ -std=c++20 -O3 -march=native -Iinclude -DBOXWOOD_SOURCE_DIR='"'$PWD'"' bench/closest_bench.cpp -o /tmp/closest_bench -lpthread
//   /tmp/closest_bench [--points N] [--reps N] [--only KERNEL] [scene ...]   (default: bunny armadillo dragon, ../shared/scenes)
#include <algorithm>
#include <chrono>
#include <cstdio>
#include <cstdlib>
#include <functional>
#include <random>
#include <string>
#include <vector>

#include "../tests/cpp/scenes.hpp"
#include "boxwood/mesh_bvh.hpp"
#include "boxwood/query/closest_point.hpp"

using namespace boxwood;
using boxwood::test::load_shared;

namespace {

double seconds(const std::function<void()>& f) {
    const auto t0 = std::chrono::steady_clock::now();
    f();
    return std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
}

double median(std::vector<double> v) {
    std::sort(v.begin(), v.end());
    return v[v.size() / 2];
}

}  // namespace

int main(int argc, char** argv) {
    std::size_t count = 1u << 20, reps = 3;
    std::string only;  // --only NAME: run that kernel --reps times on one thread, untimed (for perf)
    std::vector<std::string> names;
    for (int i = 1; i < argc; ++i) {
        const std::string a = argv[i];
        if (a == "--points" && i + 1 < argc) count = std::strtoull(argv[++i], nullptr, 10);
        else if (a == "--reps" && i + 1 < argc) reps = std::strtoull(argv[++i], nullptr, 10);
        else if (a == "--only" && i + 1 < argc) only = argv[++i];
        else names.push_back(a);
    }
    if (names.empty()) names = {"bunny", "armadillo", "dragon"};
    ThreadPool pool(2);
    std::printf("| mesh | tris | points | kernel | 1 thread M/s | 2 threads M/s | x binary (1 thr) |\n|---|---:|---:|---|---:|---:|---:|\n");
    for (const std::string& name : names) {
        const auto indexed = load_shared(name);
        if (!indexed) {
            std::fprintf(stderr, "missing scene %s\n", name.c_str());
            return 1;
        }
        const std::vector<Triangle<float>> tris = indexed->triangles();
        const MeshBvh<float> wide = build_mesh_bvh<float>(std::span<const Triangle<float>>(tris), {}, &pool);
        MeshBvh<float> binary = wide;
        binary.wide = {};
        Aabb<float> box;
        for (const auto& t : tris) box.extend(t.bounds());
        const Vec3<float> c = (box.lo + box.hi) * 0.5f, h = (box.hi - box.lo) * 0.6f;
        std::mt19937_64 rng(2);
        std::uniform_real_distribution<float> u(-1.0f, 1.0f);
        std::vector<Vec3<float>> points(count);
        for (auto& p : points) p = {c.x + h.x * u(rng), c.y + h.y * u(rng), c.z + h.z * u(rng)};

        std::vector<ClosestPoint<float>> ref(count), got(count);
        closest_point_batch(binary, std::span<const Vec3<float>>(points), std::span<ClosestPoint<float>>(ref), &pool);
        // A sample against brute force.
        for (std::size_t i = 0; i < count; i += count / 64 + 1) {
            float best = std::numeric_limits<float>::infinity();
            for (const auto& t : tris) best = std::min(best, closest_point_on_triangle(points[i], t).distance_squared);
            if (std::sqrt(best) != ref[i].distance) {
                std::fprintf(stderr, "%s: binary disagrees with brute force at point %zu\n", name.c_str(), i);
                return 1;
            }
        }
        struct Variant {
            const char* name;
            std::function<void(std::size_t threads)> run;
        };
        auto wide_kernel = [&](Isa isa) {
            return [&, isa](std::size_t threads) {
                parallel_for(&pool, 0, count, 256, [&](std::size_t b, std::size_t e) {
                    for (std::size_t i = b; i < e; ++i) {
                        float r2 = std::numeric_limits<float>::infinity();
                        PointTriangleResult<float> best{};
                        std::uint32_t prim = invalid_id;
                        traverse_nearest_wide(wide.wide.nodes.data(), wide.wide.blocks.data(), points[i], r2,
                                              [&](const TriangleBlock& blk, unsigned l) {
                                                  const auto r = closest_point_on_triangle(points[i], blk.triangle(l));
                                                  if (r.distance_squared < r2 || prim == invalid_id) {
                                                      r2 = r.distance_squared;
                                                      best = r;
                                                      prim = blk.prim[l];
                                                  }
                                              }, isa);
                        got[i].distance = std::sqrt(best.distance_squared);
                        got[i].prim = prim;
                    }
                }, threads);
            };
        };
        // The batch entry point: Morton order and each search bounded by the previous answer.
        auto batch = [&](const MeshBvh<float>& mesh) {
            return [&](std::size_t threads) {
                closest_point_batch(mesh, std::span<const Vec3<float>>(points), std::span<ClosestPoint<float>>(got), &pool,
                                    BatchOptions{.threads = threads});
            };
        };
        std::vector<Variant> variants = {
            {"binary", [&](std::size_t threads) {
                 parallel_for(&pool, 0, count, 256, [&](std::size_t b, std::size_t e) {
                     for (std::size_t i = b; i < e; ++i) got[i] = closest_point(binary, points[i]);
                 }, threads);
             }},
            {"wide8 scalar", wide_kernel(Isa::scalar)},
            {"wide8 avx2", wide_kernel(Isa::avx2)},
            {"binary batch", batch(binary)},
            {"wide8 batch", batch(wide)},
        };
        for (auto& v : variants) {
            if (!only.empty() && v.name != only) continue;
            v.run(2);
            for (std::size_t i = 0; i < count; ++i)
                if (got[i].distance != ref[i].distance) {
                    std::fprintf(stderr, "%s: %s disagrees at point %zu (%g vs %g)\n", name.c_str(), v.name, i,
                                 double(got[i].distance), double(ref[i].distance));
                    return 1;
                }
        }
        if (!only.empty()) {
            for (auto& v : variants)
                if (v.name == only)
                    for (std::size_t r = 0; r < reps; ++r) v.run(1);
            continue;
        }
        std::vector<std::vector<double>> t1(variants.size()), t2(variants.size());
        for (std::size_t r = 0; r < reps; ++r)
            for (std::size_t v = 0; v < variants.size(); ++v) {
                t1[v].push_back(seconds([&] { variants[v].run(1); }));
                t2[v].push_back(seconds([&] { variants[v].run(2); }));
            }
        const double base = median(t1[0]);
        for (std::size_t v = 0; v < variants.size(); ++v)
            std::printf("| %s | %zu | %zu | %s | %.3f | %.3f | %.2f |\n", name.c_str(), tris.size(), count, variants[v].name,
                        count / median(t1[v]) * 1e-6, count / median(t2[v]) * 1e-6, base / median(t1[v]));
    }
}
