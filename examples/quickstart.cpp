#include <boxwood/boxwood.hpp>

#include <array>
#include <cstdio>
#include <vector>

int main() {
    using namespace boxwood;
    // A unit square in the z = 0 plane, as two triangles.
    const std::vector<std::array<float, 3>> vertices{{0, 0, 0}, {1, 0, 0}, {1, 1, 0}, {0, 1, 0}};
    const std::vector<std::array<std::int64_t, 3>> faces{{0, 1, 2}, {0, 2, 3}};
    ThreadPool pool;  // one thread per core, created once and passed to every parallel call
    const auto triangles = make_triangles<float>(  // throws InputError naming the first bad element
        vertices.size(), [&](std::size_t i) { return vertices[i]; },
        faces.size(), [&](std::size_t i) { return faces[i]; }, &pool);
    const MeshBvh<float> mesh = build_mesh_bvh<float>(triangles, {}, &pool);  // binned SAH + its 8-wide form

    const Ray<float> ray{{0.25f, 0.5f, 1.0f}, 0.0f, {0.0f, 0.0f, -1.0f}};
    const Hit<float> hit = intersect(mesh, ray);  // AVX-512, AVX2 or scalar, as the CPU allows
    const ClosestPoint<float> near = closest_point(mesh, Vec3<float>{2.0f, 0.5f, 0.0f});
    std::printf("t = %g, triangle %u, sah cost %.2f, closest distance %g\n", hit.t, hit.prim,
                compute_metrics(mesh.bvh).sah_cost, near.distance);
    return hit.found() && near.distance == 1.0f ? 0 : 1;
}
