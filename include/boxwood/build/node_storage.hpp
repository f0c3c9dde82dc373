#pragma once
// The output node array of a builder, sized once.
//
// A BVH's node array is the biggest allocation of a build (56 MB for a million triangles) and is touched
// first by its value-initialisation; on Linux, with transparent huge pages in "madvise" mode, asking for
// huge pages before that touch replaces ~14,000 page faults by ~30, which was 15% of an LBVH build.
#include <algorithm>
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

namespace detail {
// Asks for transparent huge pages over [data, data + count) where it is large enough to matter (a hint only).
template <class Node>
void advise_huge_pages([[maybe_unused]] const Node* data, [[maybe_unused]] std::size_t count) {
#if defined(__linux__) && defined(MADV_HUGEPAGE)
    constexpr std::size_t huge_page = std::size_t{2} << 20;
    if (count * sizeof(Node) < 2 * huge_page) return;
    const auto begin = (reinterpret_cast<std::uintptr_t>(data) + huge_page - 1) & ~(huge_page - 1);
    const auto end = reinterpret_cast<std::uintptr_t>(data + count) & ~(huge_page - 1);
    if (end > begin) (void)madvise(reinterpret_cast<void*>(begin), end - begin, MADV_HUGEPAGE);
#endif
}
}  // namespace detail

// Resizes `v` to `count` elements (value-initialised), asking for huge pages first where it must grow
// into new storage of several huge pages: for the big arrays of a build (nodes, leaf-order triangles,
// triangle blocks), whose first touch is otherwise a page fault per 4 KB.
template <class T>
void resize_huge(std::vector<T>& v, std::size_t count) {
    if (count > v.capacity()) {
        v.reserve(count);
        detail::advise_huge_pages(v.data(), count);
    }
    v.resize(count);
}

template <class Node>
void allocate_nodes(std::vector<Node>& nodes, std::size_t count) {
    resize_huge(nodes, count);
}

// Uninitialised storage for `count` Ts, for a builder's scratch arrays: no serial pass touches it, so its
// pages are first touched (and zeroed by the kernel) by the threads that write them, and an array of a huge
// page or more is aligned to huge pages and asks for them (a hint; under THP's "madvise" mode, the common
// default, without it every 4 KB page is a fault of its own: on the 2-core VMs these numbers come from, a
// PLOC build of the dragon spent 80 of its 250 ms of CPU time in the kernel, and 8-25 with huge pages).
// T must be an implicit-lifetime type (an integer, a float, an aggregate such as BinaryNode), and every
// element read must have been written.
template <class T>
class ScratchArray {
    static_assert(std::is_trivially_copyable_v<T> && std::is_trivially_destructible_v<T>,
                  "ScratchArray holds trivially copyable, trivially destructible types");
    static constexpr std::size_t huge_page = std::size_t{2} << 20;

public:
    ScratchArray() = default;
    // huge_pages false: ordinary pages (for short-lived arrays, where the first huge pages of a process can
    // cost more to get than they save).
    explicit ScratchArray(std::size_t count, bool huge_pages = true) : size_(count) {
        const std::size_t bytes = std::max<std::size_t>(count * sizeof(T), 1);
        const bool huge = huge_pages && bytes >= huge_page;
        const Free storage{huge ? (bytes + huge_page - 1) & ~(huge_page - 1) : bytes,
                           huge ? std::max(huge_page, alignof(T)) : std::max(alignof(T), alignof(std::max_align_t))};
        data_ = {static_cast<T*>(::operator new(storage.bytes, std::align_val_t{storage.align})), storage};
#if defined(__linux__) && defined(MADV_HUGEPAGE)
        if (huge) (void)madvise(static_cast<void*>(data_.get()), storage.bytes, MADV_HUGEPAGE);
#endif
    }
    [[nodiscard]] T* data() const { return data_.get(); }
    [[nodiscard]] T* get() const { return data_.get(); }
    [[nodiscard]] std::size_t size() const { return size_; }
    T& operator[](std::size_t i) const { return data_.get()[i]; }

private:
    struct Free {
        std::size_t bytes = 0, align = 1;
        void operator()(T* p) const { ::operator delete(static_cast<void*>(p), bytes, std::align_val_t{align}); }
    };
    std::unique_ptr<T, Free> data_;
    std::size_t size_ = 0;
};

// A builder's node scratch.
template <class Node>
using NodeScratch = ScratchArray<Node>;

}  // namespace boxwood
