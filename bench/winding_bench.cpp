// Winding numbers and signed distance on the protocol's *points* workload (uniform in the bounding box enlarged
// 1.2x about its centre; drawn here from std::mt19937_64(2), the same distribution as workloads.py, not the same
// points): winding_number_batch, closest_point_batch and signed_distance_batch with the winding sign, 1 thread,
// median of --reps; also the time and size of build_winding_data. The wide kernel's winding numbers are
// checked against the exact sum (beta = inf) on a sample first.
//
//   g++ -std=c++20 -O3 -march=native -Iinclude -DBOXWOOD_SOURCE_DIR='"'$PWD'"' bench/winding_bench.cpp -o /tmp/winding_bench -lpthread
//   /tmp/winding_bench [--points N] [--reps N] [scene ...]   (default: bunny armadillo dragon, ../shared/scenes)
#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <random>
#include <string>
#include <vector>

#include "../tests/cpp/scenes.hpp"
#include "boxwood/mesh_bvh.hpp"
#include "boxwood/query/signed_distance.hpp"

using namespace boxwood;

namespace {

template <class F>
double median_seconds(F&& f, int reps) {
    std::vector<double> t;
    for (int i = 0; i < reps; ++i) {
        const auto t0 = std::chrono::steady_clock::now();
        f();
        t.push_back(std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count());
    }
    std::sort(t.begin(), t.end());
    return t[t.size() / 2];
}

}  // namespace

int main(int argc, char** argv) {
    std::size_t count = 131072;
    int reps = 5;
    std::vector<std::string> names;
    for (int i = 1; i < argc; ++i) {
        const std::string a = argv[i];
        if (a == "--points" && i + 1 < argc) count = std::strtoull(argv[++i], nullptr, 10);
        else if (a == "--reps" && i + 1 < argc) reps = std::max(1, std::atoi(argv[++i]));
        else names.push_back(a);
    }
    if (names.empty()) names = {"bunny", "armadillo", "dragon"};
    std::printf("| mesh | tris | points | winding data ms / MB | winding M/s | closest point M/s | signed distance (winding) M/s |\n");
    std::printf("|---|---:|---:|---|---:|---:|---:|\n");
    for (const std::string& name : names) {
        const auto mesh = test::load_shared(name);
        if (!mesh) {
            std::printf("%s: missing\n", name.c_str());
            continue;
        }
        const auto tris = mesh->triangles();
        const MeshBvh<float> m = build_mesh_bvh<float>(tris);
        WindingData<float> data;
        const double build = median_seconds([&] { data = build_winding_data(m); }, 3);
        Aabb<float> box;
        for (const auto& t : tris) box.extend(t.bounds());
        const Vec3<float> c = (box.lo + box.hi) * 0.5f, h = (box.hi - box.lo) * 0.6f;
        std::mt19937_64 rng(2);
        std::uniform_real_distribution<float> u(-1, 1);
        std::vector<Vec3<float>> points(count);
        for (auto& p : points) p = {c.x + h.x * u(rng), c.y + h.y * u(rng), c.z + h.z * u(rng)};
        // Check: beta 2 against the exact sum where the exact value is clearly inside or outside (the sign).
        const WindingConfig<float> exact{std::numeric_limits<float>::infinity()};
        std::size_t wrong = 0, checked = 0;
        for (std::size_t i = 0; i < points.size(); i += points.size() / 200 + 1) {
            const float e = winding_number(m, data, points[i], exact), w = winding_number(m, data, points[i]);
            if (std::abs(std::abs(e) - 0.5f) < 0.1f) continue;
            ++checked;
            wrong += (std::abs(e) >= 0.5f) != (std::abs(w) >= 0.5f);
        }
        if (wrong) std::printf("CHECK FAILED %s: %zu of %zu signs differ from the exact sum\n", name.c_str(), wrong, checked);
        std::vector<float> w(count), sd(count);
        std::vector<ClosestPoint<float>> cp(count);
        SignSources<float> sources;
        sources.winding = &data;
        const std::span<const Vec3<float>> pts(points);
        const double tw = median_seconds([&] { winding_number_batch(m, data, pts, std::span<float>(w), nullptr); }, reps);
        const double tc = median_seconds([&] { closest_point_batch(m, pts, std::span<ClosestPoint<float>>(cp), nullptr); }, reps);
        const double ts = median_seconds([&] { signed_distance_batch(m, pts, std::span<float>(sd), nullptr, {}, {}, sources); }, reps);
        std::printf("| %s | %zu | %zu | %.1f / %.1f | %.3f | %.3f | %.3f |\n", name.c_str(), tris.size(), count, build * 1e3,
                    data.bytes() / 1e6, count / tw / 1e6, count / tc / 1e6, count / ts / 1e6);
    }
}
