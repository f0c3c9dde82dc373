// collide's walks side by side, one thread: the binary trees' walk (CollideConfig::wide = false) and the
// 8-wide walk (query/collide_wide.hpp, its scalar and its best kernel), all pairs and first contact, on a shared
// mesh against a copy of itself placed as bench/query_peers.py places it (rotated 0.5 rad about z through the
// box centre, shifted along x by a fraction of the box diagonal). Every walk's pairs are checked against the
// binary walk's first; then the median of --reps calls each, in microseconds, and mesh_distance's beside them.
//
//   g++ -std=c++20 -O3 -march=native -Iinclude -DBOXWOOD_SOURCE_DIR='"'$PWD'"' bench/collide_walks.cpp -o /tmp/collide_walks -lpthread
//   /tmp/collide_walks [--reps N] [--shifts a,b,...] [scene ...]   (default: 21 reps, shifts 0,0.05,0.2,0.5,0.6,1,
//   bunny armadillo lucy)
#include <algorithm>
#include <array>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <sstream>
#include <string>
#include <vector>

#include "../tests/cpp/scenes.hpp"
#include "timing.hpp"
#include "boxwood/mesh_bvh.hpp"
#include "boxwood/query/collide.hpp"
#include "boxwood/query/distance.hpp"

using namespace boxwood;

namespace {

// bench/query_peers.py's copy_placement, in double then rounded.
Transform<float> placement(const Aabb<float>& box, double shift) {
    const Vec3<float> c = box.center();
    const double diagonal = length(box.hi - box.lo), cs = std::cos(0.5), sn = std::sin(0.5);
    const double R[3][3] = {{cs, -sn, 0}, {sn, cs, 0}, {0, 0, 1}};
    std::array<float, 12> rows{};
    for (int r = 0; r < 3; ++r) {
        const double t = c[r] - (R[r][0] * c.x + R[r][1] * c.y + R[r][2] * c.z) + (r == 0 ? shift * diagonal : 0.0);
        for (int k = 0; k < 3; ++k) rows[4 * r + k] = float(R[r][k]);
        rows[4 * r + 3] = float(t);
    }
    return Transform<float>::from_rows(rows);
}

}  // namespace

int main(int argc, char** argv) {
    int reps = 21;
    std::vector<double> shifts{0, 0.05, 0.2, 0.5, 0.6, 1};
    std::vector<std::string> scenes;
    for (int i = 1; i < argc; ++i) {
        const std::string arg = argv[i];
        if (arg == "--reps" && i + 1 < argc) {
            reps = std::atoi(argv[++i]);
        } else if (arg == "--shifts" && i + 1 < argc) {
            shifts.clear();
            std::stringstream list(argv[++i]);
            for (std::string s; std::getline(list, s, ',');) shifts.push_back(std::atof(s.c_str()));
        } else {
            scenes.push_back(arg);
        }
    }
    if (scenes.empty()) scenes = {"bunny", "armadillo", "lucy"};
    std::printf("| mesh | shift | pairs | binary | wide (scalar) | wide | binary / wide | first contact: binary | wide | mesh_distance |\n");
    std::printf("|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|\n");
    for (const std::string& name : scenes) {
        const auto mesh = test::load_shared(name);
        if (!mesh) {
            std::fprintf(stderr, "%s: not found\n", name.c_str());
            return 1;
        }
        const MeshBvh<float> m = build_mesh_bvh<float>(mesh->triangles());
        for (double shift : shifts) {
            const Transform<float> place = placement(m.bvh.nodes[0].bounds(), shift);
            const CollideConfig binary{.wide = false}, scalar{.wide = true, .isa = Isa::scalar}, best{.wide = true};
            CollideConfig binary_first = binary, best_first = best;
            binary_first.stop = best_first.stop = CollideStop::first_contact;
            const auto want = collide(m, m, place, binary);
            if (collide(m, m, place, scalar) != want || collide(m, m, place, best) != want ||
                collide(m, m, place, best_first).size() != std::min<std::size_t>(1, want.size())) {
                std::fprintf(stderr, "%s shift %g: the walks disagree\n", name.c_str(), shift);
                return 1;
            }
            const double tb = median_us([&] { (void)collide(m, m, place, binary); }, reps);
            const double ts = median_us([&] { (void)collide(m, m, place, scalar); }, reps);
            const double tw = median_us([&] { (void)collide(m, m, place, best); }, reps);
            const double fb = median_us([&] { (void)collide(m, m, place, binary_first); }, reps);
            const double fw = median_us([&] { (void)collide(m, m, place, best_first); }, reps);
            const double td = median_us([&] { (void)mesh_distance(m, m, place); }, reps);
            std::printf("| %s | %g | %zu | %.2f | %.2f | %.2f | %.2f | %.2f | %.2f | %.2f |\n", name.c_str(), shift,
                        want.size(), tb, ts, tw, tb / tw, fb, fw, td);
        }
    }
}
