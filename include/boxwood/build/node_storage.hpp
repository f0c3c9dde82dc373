#pragma once
// The output node array of a builder, sized once.
//
// A BVH's node array is the biggest allocation of a build (56 MB for a million triangles) and is touched
// first by its value-initialisation; on Linux, with transparent huge pages in "madvise" mode, asking for
// huge pages before that touch replaces ~14,000 page faults by ~30, which was 15% of an LBVH build.
#include <cstddef>
#include <cstdint>
#include <memory>
#include <new>
#include <type_traits>
#include <vector>

#if defined(__linux__)
#include <sys/mman.h>
#endif

namespace boxwood {

// Resizes `nodes` (expected empty) to `count` value-initialised nodes.
namespace detail {
// Asks for transparent huge pages over [data, data + count) where it is large enough to matter (a hint only).
template <class Node>
void advise_huge_pages([[maybe_unused]] const Node* data, [[maybe_unused]] std::size_t count) {
#if defined(__linux__) && defined(MADV_HUGEPAGE)
    constexpr std::size_t huge_page = std::size_t{2} << 20;
    if (count * sizeof(Node) < 4 * huge_page) return;
    const auto begin = (reinterpret_cast<std::uintptr_t>(data) + huge_page - 1) & ~(huge_page - 1);
    const auto end = reinterpret_cast<std::uintptr_t>(data + count) & ~(huge_page - 1);
    if (end > begin) (void)madvise(reinterpret_cast<void*>(begin), end - begin, MADV_HUGEPAGE);
#endif
}
}  // namespace detail

template <class Node>
void allocate_nodes(std::vector<Node>& nodes, std::size_t count) {
    nodes.reserve(count);
    detail::advise_huge_pages(nodes.data(), count);
    nodes.resize(count);
}

// Storage for `count` nodes that is not initialised, for a builder's scratch: no serial pass touches it, so
// its pages are first touched (and zeroed by the kernel) by the threads that write the nodes. Node must be
// an implicit-lifetime type (an aggregate such as BinaryNode), and every node read must have been written.
template <class Node>
class NodeScratch {
    static_assert(std::is_trivially_copyable_v<Node> && std::is_trivially_destructible_v<Node> && std::is_aggregate_v<Node>,
                  "NodeScratch holds trivially copyable aggregates");

public:
    explicit NodeScratch(std::size_t count)
        : data_(static_cast<Node*>(::operator new(count * sizeof(Node), std::align_val_t{alignof(Node)}))) {
        detail::advise_huge_pages(data_.get(), count);
    }
    [[nodiscard]] Node* data() const { return data_.get(); }

private:
    struct Free {
        void operator()(Node* p) const { ::operator delete(p, std::align_val_t{alignof(Node)}); }
    };
    std::unique_ptr<Node, Free> data_;
};

}  // namespace boxwood
