#pragma once
// Test support: locating and reading the shared meshes, and generating scenes.
//
// The shared meshes (../shared/scenes, or $BOXWOOD_SCENES) are binary little-endian PLY files with
// exactly one layout: float32 x y z per vertex and uchar-counted int32 triangle lists (see their
// README). This reader accepts that layout only and rejects anything else; it is test code, not a
// general mesh reader (the Python package reads meshes through trimesh).
#include <array>
#include <cmath>
#include <cstdint>
#include <cstdlib>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <map>
#include <optional>
#include <random>
#include <sstream>
#include <stdexcept>
#include <string>
#include <vector>

#include "boxwood/input.hpp"
#include "boxwood/primitive/triangle.hpp"

namespace boxwood::test {

struct IndexedMesh {
    std::vector<std::array<float, 3>> vertices;
    std::vector<std::array<std::int64_t, 3>> faces;

    [[nodiscard]] std::vector<Triangle<float>> triangles() const {
        return make_triangles<float>(
            vertices.size(), [&](std::size_t i) { return vertices[i]; }, faces.size(),
            [&](std::size_t i) { return faces[i]; });
    }
};

// Under a sanitizer (10-30x slower) the brute-force-heavy tests trace fewer rays: sanitized_scale(n) is n in
// an ordinary build and about a quarter of it under ASan or TSan.
#if defined(__SANITIZE_ADDRESS__) || defined(__SANITIZE_THREAD__)
inline constexpr bool sanitized_build = true;
#else
inline constexpr bool sanitized_build = false;
#endif
[[nodiscard]] constexpr std::size_t sanitized_scale(std::size_t n) { return sanitized_build ? (n + 3) / 4 : n; }

inline std::filesystem::path scenes_dir() {
    if (const char* env = std::getenv("BOXWOOD_SCENES")) return env;
    return std::filesystem::path(BOXWOOD_SOURCE_DIR) / ".." / "shared" / "scenes";
}

// The shared mesh `name` (e.g. "bunny"), or nullopt when it is not there. Under CI (CI set) a missing
// mesh is an error that names the file.
inline std::optional<IndexedMesh> load_shared(const std::string& name) {
    const std::filesystem::path path = scenes_dir() / (name + ".ply");
    std::ifstream in(path, std::ios::binary);
    if (!in) {
        if (std::getenv("CI")) throw std::runtime_error("shared mesh missing under CI: " + path.string());
        return std::nullopt;
    }
    std::string line;
    std::size_t nv = 0, nf = 0;
    while (std::getline(in, line) && line != "end_header") {
        std::istringstream words(line);
        std::string w, what;
        words >> w;
        if (w == "format" && line.find("binary_little_endian") == std::string::npos)
            throw std::runtime_error(path.string() + ": not binary little-endian");
        if (w == "element") {
            std::size_t count = 0;
            words >> what >> count;
            (what == "vertex" ? nv : nf) = count;
        }
    }
    IndexedMesh mesh;
    mesh.vertices.resize(nv);
    in.read(reinterpret_cast<char*>(mesh.vertices.data()), std::streamsize(nv * sizeof(mesh.vertices[0])));
    mesh.faces.resize(nf);
    for (auto& f : mesh.faces) {
        std::uint8_t count = 0;
        std::int32_t idx[3];
        in.read(reinterpret_cast<char*>(&count), 1);
        in.read(reinterpret_cast<char*>(idx), sizeof(idx));
        if (count != 3) throw std::runtime_error(path.string() + ": a face is not a triangle");
        f = {idx[0], idx[1], idx[2]};
    }
    if (!in) throw std::runtime_error(path.string() + ": truncated");
    return mesh;
}

// A closed, consistently wound sphere-like mesh: a subdivided octahedron projected to a sphere of
// radius r about c, with every edge shared by exactly two triangles.
inline IndexedMesh make_sphere(int subdivisions, std::array<float, 3> c = {0, 0, 0}, float r = 1.0f) {
    IndexedMesh m;
    const int n = 1 << subdivisions;  // segments per octant edge
    // Build per-octant grids, then weld the vertices that octants share by their integer lattice
    // coordinates on the octahedron |x|+|y|+|z| = n (exact, so welding is exact).
    std::vector<std::array<float, 3>> verts;
    std::vector<std::array<std::int64_t, 3>> faces;
    std::map<std::array<int, 3>, std::int64_t> seen;
    auto vertex = [&](int x, int y, int z) -> std::int64_t {
        const auto [it, inserted] = seen.try_emplace({x, y, z}, std::int64_t(verts.size()));
        if (inserted) {
            const double len = std::sqrt(double(x) * x + double(y) * y + double(z) * z);
            const double s = double(r) / len;
            verts.push_back({float(c[0] + s * x), float(c[1] + s * y), float(c[2] + s * z)});
        }
        return it->second;
    };
    for (int sx : {-1, 1})
        for (int sy : {-1, 1})
            for (int sz : {-1, 1}) {
                // Grid point (i, j) of this octant: x = n - i - j, y = i, z = j (with signs).
                auto at = [&](int i, int j) { return vertex(sx * (n - i - j), sy * i, sz * j); };
                const bool flip = (sx * sy * sz) < 0;
                for (int i = 0; i < n; ++i)
                    for (int j = 0; i + j < n; ++j) {
                        std::array<std::int64_t, 3> t1{at(i, j), at(i + 1, j), at(i, j + 1)};
                        if (flip) std::swap(t1[1], t1[2]);
                        faces.push_back(t1);
                        if (i + j + 1 < n) {
                            std::array<std::int64_t, 3> t2{at(i + 1, j), at(i + 1, j + 1), at(i, j + 1)};
                            if (flip) std::swap(t2[1], t2[2]);
                            faces.push_back(t2);
                        }
                    }
            }
    m.vertices = std::move(verts);
    m.faces = std::move(faces);
    return m;
}

// A triangle soup of n random triangles of varied size in [0, extent]^3, deterministic in seed.
inline std::vector<Triangle<float>> make_soup(std::size_t n, std::uint32_t seed, float extent = 100.0f) {
    std::mt19937 rng(seed);
    std::uniform_real_distribution<float> u(0.0f, 1.0f);
    std::vector<Triangle<float>> tris(n);
    for (auto& t : tris) {
        const Vec3<float> c{u(rng) * extent, u(rng) * extent, u(rng) * extent};
        const float size = std::exp2(u(rng) * 8.0f - 6.0f);  // 1/64 .. 4
        auto jitter = [&] { return Vec3<float>{u(rng) - 0.5f, u(rng) - 0.5f, u(rng) - 0.5f} * size; };
        t = {c + jitter(), c + jitter(), c + jitter()};
    }
    return tris;
}

}  // namespace boxwood::test
