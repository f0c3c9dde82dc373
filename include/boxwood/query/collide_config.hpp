#pragma once
// What collide and self_collide (query/collide.hpp) return and how they are configured.
#include <compare>
#include <cstddef>
#include <cstdint>

#include "boxwood/bvh.hpp"  // invalid_id
#include "boxwood/simd/cpu.hpp"

namespace boxwood {

// One intersecting pair: caller triangle ids in mesh a and mesh b (for self_collide, a < b).
struct ContactPair {
    std::uint32_t a = invalid_id, b = invalid_id;
    constexpr auto operator<=>(const ContactPair&) const = default;
};

enum class CollideStop : std::uint8_t {
    all_pairs,      // every intersecting pair, sorted by (a, b)
    first_contact,  // stop at the first pair found: at most one pair, which one may vary with threads
};
enum class BoxCull : std::uint8_t { oriented, aabb };

struct CollideConfig {
    CollideStop stop = CollideStop::all_pairs;
    // How b's node boxes are tested against a's (see collide.hpp). Default aabb: on two 69k-triangle bunnies,
    // one rotated by 0.5 rad and shifted by 0 / 0.05 / 0.2 of the diagonal, it took 0.74 / 0.73 / 0.59 of the
    // oriented test's time (its 12 extra axes cost more per node pair than the narrow phase they save).
    BoxCull cull = BoxCull::aabb;
    // Node pairs the top of the traversal is split into for the pool, per pool thread (default 16; unit:
    // pairs). Ignored without a pool.
    std::size_t task_pairs_per_thread = 16;
    // collide of two float meshes that both carry the 8-wide form (MeshBvh::wide), and self_collide of one,
    // walk those trees (query/collide_wide.hpp) when the cull is aabb; false keeps the binary trees. The pairs
    // are the same.
    bool wide = true;
    // The wide walk's kernel family (tests and benchmarks force one; best: the widest the CPU runs).
    Isa isa = Isa::best;
};

}  // namespace boxwood
