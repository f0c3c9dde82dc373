// Build benchmark: every stage of build_mesh_bvh timed on its own, per builder, on 1 and 2 threads (medians
// of interleaved repeats), so a builder's own time can be told from the pipeline's shared steps (triangle
// boxes, leaf-order triangles, the 8-wide form). Each tree is validated (every triangle reachable once,
// child boxes inside parents) before it is timed.
//
//   g++ -std=c++20 -O3 -march=native -Iinclude -DBOXWOOD_SOURCE_DIR='"'$PWD'"' bench/build_bench.cpp -o /tmp/build_bench -lpthread
//   /tmp/build_bench [--reps N] [--builders a,b,...] [scene ...]   (default: dragon, from ../shared/scenes)
//
// Columns: boxes (triangle bounds), build (build_bvh: the builder and the SAH leaf collapse, which LBVH and
// PLOC make as they build and HLBVH as a pass after), order (triangles in leaf order), wide (the 8-wide
// form), total; and build's Mtris/s and the ratio of binned SAH's build to each builder's, the figures
// issue 3's targets name.
#include <algorithm>
#include <chrono>
#include <cstdio>
#include <cstdlib>
#include <map>
#include <sstream>
#include <string>
#include <vector>

#include "../tests/cpp/scenes.hpp"
#include "boxwood/mesh_bvh.hpp"
#include "boxwood/metrics.hpp"

using namespace boxwood;

namespace {

using Clock = std::chrono::steady_clock;

double ms_since(Clock::time_point t0) { return std::chrono::duration<double, std::milli>(Clock::now() - t0).count(); }

double median(std::vector<double> v) {
    std::sort(v.begin(), v.end());
    return v.empty() ? 0.0 : v[v.size() / 2];
}

struct Stages {
    double boxes = 0, build = 0, order = 0, wide = 0;
    [[nodiscard]] double total() const { return boxes + build + order + wide; }
};

// Every primitive reachable exactly once and every child box inside its parent, or exit.
void validate(const BinaryBvh<float>& bvh, std::size_t prims, const char* what) {
    std::vector<int> seen(prims, 0);
    for (std::size_t i = 0; i < bvh.nodes.size(); ++i) {
        const BinaryNode<float>& n = bvh.nodes[i];
        if (n.is_leaf()) {
            for (std::uint32_t k = 0; k < n.prim_count; ++k) ++seen[bvh.prim_ids[n.index + k]];
            continue;
        }
        for (std::uint32_t c = n.index; c < n.index + 2; ++c) {
            const BinaryNode<float>& child = bvh.nodes[c];
            for (std::size_t a = 0; a < 3; ++a) {
                if (child.lo[a] < n.lo[a] || child.hi[a] > n.hi[a]) {
                    std::fprintf(stderr, "%s: node %zu's child %u is outside it\n", what, i, c);
                    std::exit(1);
                }
            }
        }
    }
    for (std::size_t p = 0; p < prims; ++p) {
        if (seen[p] != 1) {
            std::fprintf(stderr, "%s: triangle %zu reached %d times\n", what, p, seen[p]);
            std::exit(1);
        }
    }
}

// One pipeline run, stage by stage, as build_mesh_bvh does it.
Stages run(std::span<const Triangle<float>> tris, const BuildRecipe<float>& recipe, ThreadPool* pool,
           BinaryBvh<float>* keep = nullptr) {
    Stages s;
    auto t0 = Clock::now();
    std::vector<Aabb<float>> boxes(tris.size());
    triangle_bounds<float>(tris, boxes, pool);
    s.boxes = ms_since(t0);
    t0 = Clock::now();
    BinaryBvh<float> bvh = build_bvh<float>(boxes, recipe, pool);
    s.build = ms_since(t0);
    t0 = Clock::now();
    MeshBvh<float> mesh;
    mesh.bvh = std::move(bvh);
    mesh.triangles.resize(mesh.bvh.prim_ids.size());
    parallel_for(pool, 0, mesh.triangles.size(), 1 << 14, [&](std::size_t b, std::size_t e) {
        for (std::size_t i = b; i < e; ++i) mesh.triangles[i] = tris[mesh.bvh.prim_ids[i]];
    });
    s.order = ms_since(t0);
    t0 = Clock::now();
    refresh_wide(mesh, pool);
    s.wide = ms_since(t0);
    if (keep) *keep = std::move(mesh.bvh);
    return s;
}

}  // namespace

int main(int argc, char** argv) {
    int reps = 5;
    std::vector<std::string> scenes, builders{"binned_sah", "lbvh", "ploc", "hlbvh"};
    for (int i = 1; i < argc; ++i) {
        const std::string a = argv[i];
        if (a == "--reps" && i + 1 < argc) {
            reps = std::atoi(argv[++i]);
        } else if (a == "--builders" && i + 1 < argc) {
            builders.clear();
            std::stringstream list(argv[++i]);
            for (std::string b; std::getline(list, b, ',');) builders.push_back(b);
        } else {
            scenes.push_back(a);
        }
    }
    if (scenes.empty()) scenes = {"dragon"};
    std::vector<BuildRecipe<float>> recipes;
    for (const std::string& b : builders) {
        const auto kind = parse_builder(b);
        if (!kind || *kind == BuilderKind::spatial_split) {
            std::fprintf(stderr, "unknown or unsupported builder %s\n", b.c_str());
            return 2;
        }
        BuildRecipe<float> r;
        r.builder = *kind;
        recipes.push_back(r);
    }
    ThreadPool one(1), two(2);
    for (const std::string& name : scenes) {
        const auto mesh = test::load_shared(name);
        if (!mesh) {
            std::fprintf(stderr, "missing scene %s\n", name.c_str());
            return 1;
        }
        const std::vector<Triangle<float>> tris = mesh->triangles();
        std::printf("%s (%zu triangles), medians of %d interleaved runs, ms\n", name.c_str(), tris.size(), reps);
        std::vector<double> sah(recipes.size());
        for (std::size_t k = 0; k < recipes.size(); ++k) {
            BinaryBvh<float> bvh;
            run(tris, recipes[k], &two, &bvh);
            validate(bvh, tris.size(), builders[k].c_str());
            sah[k] = compute_metrics(bvh).sah_cost;
        }
        for (ThreadPool* pool : {&one, &two}) {
            std::vector<std::vector<Stages>> samples(recipes.size());
            for (int r = 0; r < reps; ++r)
                for (std::size_t k = 0; k < recipes.size(); ++k) samples[k].push_back(run(tris, recipes[k], pool));
            std::printf("  %zu thread%s\n  %-12s %8s %8s %8s %8s %8s %9s %10s %8s\n", pool->size(),
                        pool->size() > 1 ? "s" : "", "builder", "boxes", "build", "order", "wide", "total",
                        "Mtris/s*", "binned/x*", "SAH");
            std::vector<Stages> med(recipes.size());
            for (std::size_t k = 0; k < recipes.size(); ++k) {
                auto pick = [&](double Stages::*field) {
                    std::vector<double> v;
                    for (const Stages& s : samples[k]) v.push_back(s.*field);
                    return median(v);
                };
                med[k] = {pick(&Stages::boxes), pick(&Stages::build), pick(&Stages::order), pick(&Stages::wide)};
            }
            for (std::size_t k = 0; k < recipes.size(); ++k) {
                std::printf("  %-12s %8.1f %8.1f %8.1f %8.1f %8.1f %9.2f %10.2f %8.2f\n", builders[k].c_str(),
                            med[k].boxes, med[k].build, med[k].order, med[k].wide, med[k].total(),
                            double(tris.size()) / med[k].build / 1e3, med[0].build / med[k].build, sah[k]);
            }
        }
        std::printf("  * of the build column; binned/x: binned SAH's (the first row's) build over this row's\n");
    }
    return 0;
}
