// Loading a saved BVH against building it (issue 7: load >= 10x faster than build, on the dragon).
//
//   g++ -O2 -march=native -std=c++20 -Iinclude -pthread -DBOXWOOD_SOURCE_DIR='"'$PWD'"' bench/load_bench.cpp -o /tmp/load_bench
//   /tmp/load_bench [mesh.ply] [--threads N] [--out file.bvh (kept)]   (default ../shared/scenes/dragon.ply, 2 threads)
//
// build: build_mesh_bvh<float> with the default recipe (binned SAH, then the 8-wide form, as MeshBvh and the
// Python package build it) on a pool of N threads, median of 3. save: save_mesh_bvh, once. load: load_mesh_bvh
// of that file (memory-mapped; the page cache is warm from the save), median of 5, one thread (loading takes no
// pool); "first load" is the process's first, timed apart (it gets no memory back from an earlier load). The
// loaded tree is checked to have the built wide form byte for byte and to trace exactly like the built one
// (100k rays between random points of the mesh's box) before the repeated loads are timed.
#include <algorithm>
#include <chrono>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <filesystem>
#include <random>
#include <string>
#include <vector>

#include "../tests/cpp/scenes.hpp"
#include "boxwood/io/serialize.hpp"
#include "boxwood/mesh_bvh.hpp"

using namespace boxwood;
using Clock = std::chrono::steady_clock;

static double ms_since(Clock::time_point t0) { return std::chrono::duration<double, std::milli>(Clock::now() - t0).count(); }

static double median(std::vector<double> v) {
    std::sort(v.begin(), v.end());
    return v[v.size() / 2];
}

// Rays from random points of the box towards random points of it: hits and misses, every part of the tree.
static std::vector<Ray<float>> probe_rays(const std::vector<Triangle<float>>& tris, std::size_t n) {
    Aabb<float> box;
    for (const Triangle<float>& t : tris) box.extend(t.bounds());
    std::mt19937 rng(5);
    auto point = [&] {
        Vec3<float> p;
        for (std::size_t a = 0; a < 3; ++a)
            p[a] = std::uniform_real_distribution<float>(box.lo[a], box.hi[a])(rng);
        return p;
    };
    std::vector<Ray<float>> rays(n);
    for (Ray<float>& r : rays) {
        r.org = point();
        r.dir = point() - r.org;
    }
    return rays;
}

int main(int argc, char** argv) {
    std::filesystem::path mesh_path = std::filesystem::path(BOXWOOD_SOURCE_DIR) / ".." / "shared" / "scenes" / "dragon.ply";
    std::filesystem::path out = std::filesystem::temp_directory_path() / ("boxwood_load_bench_" + std::to_string(::getpid()) + ".bvh");
    std::size_t threads = 2;
    bool keep = false;  // --out: the file stays
    for (int i = 1; i < argc; ++i) {
        const std::string a = argv[i];
        if (a == "--threads" && i + 1 < argc) threads = std::size_t(std::atoi(argv[++i]));
        else if (a == "--out" && i + 1 < argc) out = argv[++i], keep = true;
        else mesh_path = a;
    }
    // scenes.hpp reads a shared mesh by name from a folder.
    ::setenv("BOXWOOD_SCENES", mesh_path.parent_path().c_str(), 1);
    const auto mesh = test::load_shared(mesh_path.stem().string());
    if (!mesh) {
        std::fprintf(stderr, "cannot read %s\n", mesh_path.c_str());
        return 1;
    }
    const std::vector<Triangle<float>> tris = mesh->triangles();
    ThreadPool pool(threads);

    std::vector<double> build_ms;
    MeshBvh<float> built;
    for (int rep = 0; rep < 3; ++rep) {
        const auto t0 = Clock::now();
        MeshBvh<float> m = build_mesh_bvh<float>(tris, {}, &pool);
        build_ms.push_back(ms_since(t0));
        built = std::move(m);
    }

    const auto t_save = Clock::now();
    save_mesh_bvh(out, built, "load_bench");
    const double save_ms = ms_since(t_save);
    const std::uintmax_t file_bytes = std::filesystem::file_size(out);

    // Correct first: the loaded tree has the same wide form and traces the same hits.
    double first_load_ms = 0;  // the process's first load: none of its memory is reused from an earlier one
    {
        const auto t0 = Clock::now();
        const LoadedMeshBvh<float> back = load_mesh_bvh<float>(out);
        first_load_ms = ms_since(t0);
        const bool same_wide =
            back.mesh.wide.nodes.size() == built.wide.nodes.size() && back.mesh.wide.blocks.size() == built.wide.blocks.size() &&
            std::memcmp(back.mesh.wide.nodes.data(), built.wide.nodes.data(), built.wide.nodes.size() * sizeof(WideNode<8>)) == 0 &&
            std::memcmp(back.mesh.wide.blocks.data(), built.wide.blocks.data(), built.wide.blocks.size() * sizeof(TriangleBlock)) == 0;
        const std::vector<Ray<float>> rays = probe_rays(tris, 100000);
        std::vector<Hit<float>> a(rays.size()), b(rays.size());
        intersect_batch<float>(built, rays, a, &pool);
        intersect_batch<float>(back.mesh, rays, b, &pool);
        std::size_t differ = 0, hits = 0;
        for (std::size_t i = 0; i < rays.size(); ++i) {
            differ += std::memcmp(&a[i].t, &b[i].t, sizeof(float)) != 0 || a[i].prim != b[i].prim;
            hits += a[i].found();
        }
        std::printf("check: wide form %s, %zu of %zu rays hit, %zu differ\n", same_wide ? "byte-equal" : "DIFFERS", hits,
                    rays.size(), differ);
        if (!same_wide || differ != 0 || hits == 0) return 1;
    }

    std::vector<double> load_ms;
    for (int rep = 0; rep < 5; ++rep) {
        const auto t0 = Clock::now();
        const LoadedMeshBvh<float> back = load_mesh_bvh<float>(out);
        load_ms.push_back(ms_since(t0));
        if (back.mesh.wide.empty()) return 1;
    }
    if (!keep) std::filesystem::remove(out);

    const double b = median(build_ms), l = median(load_ms);
    std::printf("| mesh | triangles | threads | build ms (median of 3) | save ms | file MB | first load ms | load ms (median of 5) | build / load |\n");
    std::printf("|---|---|---|---|---|---|---|---|---|\n");
    std::printf("| %s | %zu | %zu | %.1f | %.1f | %.1f | %.1f | %.1f | %.1fx |\n", mesh_path.filename().c_str(), tris.size(),
                threads, b, save_ms, double(file_bytes) / 1e6, first_load_ms, l, b / l);
    std::printf("load runs:");
    for (double x : load_ms) std::printf(" %.1f", x);
    std::printf("\n");
    return 0;
}
