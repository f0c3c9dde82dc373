#pragma once
// Test support: the generated and shared scenes are float; typed tests run them in float and double.
// Also a build recipe whose trees reference many triangles more than once, for queries that must report
// each triangle once.
#include <vector>

#include "boxwood/build/builder.hpp"
#include "boxwood/primitive/triangle.hpp"

namespace boxwood::test {

template <class T>
[[nodiscard]] std::vector<Triangle<T>> as_scalar(const std::vector<Triangle<float>>& in) {
    auto c = [](const Vec3<float>& p) { return Vec3<T>{T(p.x), T(p.y), T(p.z)}; };
    std::vector<Triangle<T>> out;
    out.reserve(in.size());
    for (const auto& t : in) out.push_back({c(t.p0), c(t.p1), c(t.p2)});
    return out;
}

// Spatial splits tried everywhere and never undone: many duplicated references.
template <class T>
[[nodiscard]] BuildRecipe<T> duplicating_recipe() {
    BuildRecipe<T> r;
    r.builder = BuilderKind::spatial_split;
    r.spatial_split.alpha = 0;
    r.spatial_split.unsplit = false;
    return r;
}

}  // namespace boxwood::test
