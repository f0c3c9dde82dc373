#pragma once
// Edge adjacency of an indexed triangle mesh: which faces share each undirected edge.
//
// Built from the caller's faces (vertex indices), independent of coordinates and of any BVH; the signed
// distance's pseudonormals (query/signed_distance.hpp) read it, and closed() answers whether a mesh is a
// closed, consistently oriented 2-manifold, the condition under which the sign methods agree.
#include <algorithm>
#include <array>
#include <cstddef>
#include <cstdint>
#include <span>
#include <stdexcept>
#include <string>
#include <vector>

namespace boxwood {

struct MeshTopology {
    std::size_t vertex_count = 0;
    std::vector<std::array<std::uint32_t, 3>> faces;       // the caller's faces, as given
    std::vector<std::array<std::uint32_t, 3>> face_edges;  // face_edges[f][k]: edge of (faces[f][k], faces[f][k+1 mod 3])
    std::vector<std::array<std::uint32_t, 2>> edges;       // edge e joins vertices edges[e][0] < edges[e][1]
    std::vector<std::uint32_t> edge_face_offsets;          // faces of edge e: edge_faces[offsets[e], offsets[e+1])
    std::vector<std::uint32_t> edge_faces;

    [[nodiscard]] std::size_t face_count(std::uint32_t edge) const {
        return edge_face_offsets[edge + 1] - edge_face_offsets[edge];
    }

    // Every edge shared by exactly two faces that traverse it in opposite directions, and no face that
    // repeats a vertex.
    [[nodiscard]] bool closed() const {
        for (const auto& f : faces)
            if (f[0] == f[1] || f[1] == f[2] || f[2] == f[0]) return false;
        for (std::uint32_t e = 0; e < edges.size(); ++e) {
            if (face_count(e) != 2) return false;
            int forward = 0;  // +1 for a face traversing lo -> hi, -1 for hi -> lo
            for (std::uint32_t j = edge_face_offsets[e]; j < edge_face_offsets[e + 1]; ++j) {
                const std::uint32_t f = edge_faces[j];
                for (int k = 0; k < 3; ++k)
                    if (face_edges[f][std::size_t(k)] == e) forward += faces[f][std::size_t(k)] == edges[e][0] ? 1 : -1;
            }
            if (forward != 0) return false;
        }
        return true;
    }
};

// Builds the adjacency of faces over vertex_count vertices. Throws std::invalid_argument naming the first
// face with an index outside [0, vertex_count).
[[nodiscard]] inline MeshTopology build_mesh_topology(std::size_t vertex_count,
                                                      std::span<const std::array<std::int64_t, 3>> faces) {
    MeshTopology t;
    t.vertex_count = vertex_count;
    t.faces.resize(faces.size());
    for (std::size_t f = 0; f < faces.size(); ++f) {
        for (std::size_t k = 0; k < 3; ++k) {
            const std::int64_t v = faces[f][k];
            if (v < 0 || std::uint64_t(v) >= vertex_count)
                throw std::invalid_argument("faces[" + std::to_string(f) + "] refers to a vertex outside [0, " +
                                            std::to_string(vertex_count) + ")");
            t.faces[f][k] = std::uint32_t(v);
        }
    }
    // Sort the 3F directed half-edges by their undirected key; runs of equal keys are one edge.
    struct HalfEdge {
        std::uint64_t key;
        std::uint32_t face, k;
    };
    std::vector<HalfEdge> half(faces.size() * 3);
    for (std::size_t f = 0; f < faces.size(); ++f)
        for (std::uint32_t k = 0; k < 3; ++k) {
            const std::uint32_t a = t.faces[f][k], b = t.faces[f][(k + 1) % 3];
            const std::uint64_t key = (std::uint64_t(std::min(a, b)) << 32) | std::max(a, b);
            half[f * 3 + k] = {key, std::uint32_t(f), k};
        }
    std::sort(half.begin(), half.end(), [](const HalfEdge& x, const HalfEdge& y) {
        return x.key < y.key || (x.key == y.key && x.face < y.face);
    });
    t.face_edges.resize(faces.size());
    t.edge_faces.reserve(half.size());
    for (std::size_t i = 0; i < half.size(); ++i) {
        if (i == 0 || half[i].key != half[i - 1].key) {
            t.edge_face_offsets.push_back(std::uint32_t(t.edge_faces.size()));
            t.edges.push_back({std::uint32_t(half[i].key >> 32), std::uint32_t(half[i].key & 0xFFFFFFFFu)});
        }
        const auto e = std::uint32_t(t.edges.size() - 1);
        t.face_edges[half[i].face][half[i].k] = e;
        // A face that uses one edge twice (a repeated vertex) is listed once.
        if (t.edge_faces.size() == t.edge_face_offsets.back() || t.edge_faces.back() != half[i].face)
            t.edge_faces.push_back(half[i].face);
    }
    t.edge_face_offsets.push_back(std::uint32_t(t.edge_faces.size()));
    return t;
}

}  // namespace boxwood
