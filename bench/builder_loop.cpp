// One builder run again and again on one mesh, as an application that rebuilds every frame would: build_bvh
// (the builder and its SAH leaf collapse, the figure issue 3's build targets name) timed alone, over the
// triangle boxes made once. bench/build_bench.cpp interleaves builders and pipeline stages, so each build
// there starts with the heap and caches the previous stage left; here each starts where the last build of
// the same kind left them.
//
//   g++ -std=c++20 -O3 -march=native -Iinclude -DBOXWOOD_SOURCE_DIR='"'$PWD'"' bench/builder_loop.cpp -o /tmp/builder_loop -lpthread
//   /tmp/builder_loop [--reps N] [--threads T] [--builders a,b,...] [mesh]   (default: lbvh, 2 threads, the dragon)
#include <algorithm>
#include <chrono>
#include <cstdio>
#include <cstdlib>
#include <sstream>
#include <string>
#include <vector>

#include "../tests/cpp/scenes.hpp"
#include "boxwood/mesh_bvh.hpp"

using namespace boxwood;

int main(int argc, char** argv) {
    int reps = 20;
    std::size_t threads = 2;
    std::string builders = "lbvh", mesh_name = "dragon";
    for (int i = 1; i < argc; ++i) {
        const std::string a = argv[i];
        if (a == "--reps" && i + 1 < argc) reps = std::atoi(argv[++i]);
        else if (a == "--threads" && i + 1 < argc) threads = std::size_t(std::atoi(argv[++i]));
        else if (a == "--builders" && i + 1 < argc) builders = argv[++i];
        else mesh_name = a;
    }
    const auto mesh = test::load_shared(mesh_name);
    if (!mesh) {
        std::fprintf(stderr, "no mesh %s under %s\n", mesh_name.c_str(), test::scenes_dir().string().c_str());
        return 1;
    }
    const std::vector<Triangle<float>> tris = mesh->triangles();
    ThreadPool pool(threads);
    std::vector<Aabb<float>> boxes(tris.size());
    triangle_bounds<float>(tris, boxes, &pool);
    std::printf("%s (%zu triangles), %zu threads, %d builds in a row each\n", mesh_name.c_str(), tris.size(), threads, reps);
    std::printf("  %-12s %9s %9s %9s\n", "builder", "min ms", "median ms", "Mtris/s*");
    std::stringstream list(builders);
    for (std::string name; std::getline(list, name, ',');) {
        const auto kind = parse_builder(name);
        if (!kind) {
            std::fprintf(stderr, "unknown builder %s\n", name.c_str());
            return 1;
        }
        BuildRecipe<float> recipe;
        recipe.builder = *kind;
        std::vector<double> ms;
        std::size_t nodes = 0;
        for (int r = 0; r < reps; ++r) {
            const auto t0 = std::chrono::steady_clock::now();
            const BinaryBvh<float> bvh = build_bvh<float>(boxes, recipe, &pool);
            ms.push_back(std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count());
            nodes = bvh.nodes.size();
        }
        if (nodes == 0) return 2;
        std::sort(ms.begin(), ms.end());
        const double median = ms[ms.size() / 2];
        std::printf("  %-12s %9.2f %9.2f %9.2f\n", name.c_str(), ms.front(), median, double(tris.size()) / median / 1000.0);
    }
    std::printf("  * of the median\n");
}
