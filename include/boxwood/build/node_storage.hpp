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
#include <mutex>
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

namespace detail {
// Freed scratch blocks of a huge page or more, kept for the next build (a process-wide cache).
//
// Memory fresh from the kernel is zeroed page by page on first touch; a builder's scratch is a fresh
// allocation each build (glibc maps and unmaps blocks past 32 MB), so every rebuild of a million-triangle
// mesh paid for zeroing ~60 MB it was about to overwrite anyway: 16% of an LBVH build of the dragon in
// clear_page alone (perf, 2 threads). Callers that rebuild every frame reuse their blocks instead. A block
// is reused for a request of at least a quarter of its size (best fit), so a small request does not pin a
// large block; the cache holds at most scratch_cache_limit() bytes (256 MB by default) and frees the
// oldest blocks past it. Thread-safe; set_scratch_cache_limit(0) turns it off and frees what it holds.
class ScratchCache {
public:
    // Never destroyed, so scratch freed while static objects are destroyed at exit still has a home.
    static ScratchCache& instance() {
        static ScratchCache* const cache = new ScratchCache;
        return *cache;
    }

    struct Block {
        void* data;
        std::size_t bytes;
    };

    // A cached block of at least `bytes` (huge-page aligned), or {null, 0}.
    [[nodiscard]] Block take(std::size_t bytes) {
        const std::lock_guard lock(mutex_);
        std::size_t best = blocks_.size();
        for (std::size_t i = 0; i < blocks_.size(); ++i) {
            const std::size_t b = blocks_[i].bytes;
            if (b >= bytes && b / 4 <= bytes && (best == blocks_.size() || b < blocks_[best].bytes)) best = i;
        }
        if (best == blocks_.size()) return {nullptr, 0};
        const Block b = blocks_[best];
        held_ -= b.bytes;
        blocks_.erase(blocks_.begin() + std::ptrdiff_t(best));
        return b;
    }

    // Keeps a block of `bytes` (as allocated by allocate()), or frees it when the cache would go past its limit.
    void give(void* p, std::size_t bytes) {
        std::vector<Block> freed;
        {
            const std::lock_guard lock(mutex_);
            if (bytes > limit_) {
                freed.push_back({p, bytes});
            } else {
                blocks_.push_back({p, bytes});
                held_ += bytes;
                std::size_t drop = 0;  // oldest first
                while (held_ > limit_) held_ -= blocks_[drop++].bytes;
                freed.assign(blocks_.begin(), blocks_.begin() + std::ptrdiff_t(drop));
                blocks_.erase(blocks_.begin(), blocks_.begin() + std::ptrdiff_t(drop));
            }
        }
        for (const Block& b : freed) deallocate(b.data, b.bytes);
    }

    [[nodiscard]] std::size_t limit() {
        const std::lock_guard lock(mutex_);
        return limit_;
    }
    [[nodiscard]] std::size_t held() {
        const std::lock_guard lock(mutex_);
        return held_;
    }
    void set_limit(std::size_t bytes) {
        std::vector<Block> freed;
        {
            const std::lock_guard lock(mutex_);
            limit_ = bytes;
            std::size_t drop = 0;
            while (held_ > limit_) held_ -= blocks_[drop++].bytes;
            freed.assign(blocks_.begin(), blocks_.begin() + std::ptrdiff_t(drop));
            blocks_.erase(blocks_.begin(), blocks_.begin() + std::ptrdiff_t(drop));
        }
        for (const Block& b : freed) deallocate(b.data, b.bytes);
    }

    static constexpr std::size_t huge_page = std::size_t{2} << 20;
    // `bytes` (a multiple of huge_page), aligned to a huge page and advised to use them.
    [[nodiscard]] static void* allocate(std::size_t bytes) {
        void* p = ::operator new(bytes, std::align_val_t{huge_page});
#if defined(__linux__) && defined(MADV_HUGEPAGE)
        (void)madvise(p, bytes, MADV_HUGEPAGE);
#endif
        return p;
    }
    static void deallocate(void* p, std::size_t bytes) { ::operator delete(p, bytes, std::align_val_t{huge_page}); }

    ScratchCache(const ScratchCache&) = delete;
    ScratchCache& operator=(const ScratchCache&) = delete;

private:
    ScratchCache() = default;
    std::mutex mutex_;
    std::vector<Block> blocks_;
    std::size_t held_ = 0;
    std::size_t limit_ = std::size_t{256} << 20;
};
}  // namespace detail

// The most bytes of freed build scratch the process keeps for later builds (default 256 MB; see
// detail::ScratchCache), and how many it holds now. A limit of 0 frees them all and keeps none.
inline void set_scratch_cache_limit(std::size_t bytes) { detail::ScratchCache::instance().set_limit(bytes); }
[[nodiscard]] inline std::size_t scratch_cache_limit() { return detail::ScratchCache::instance().limit(); }
[[nodiscard]] inline std::size_t scratch_cache_bytes() { return detail::ScratchCache::instance().held(); }

// Uninitialised storage for `count` Ts, for a builder's scratch arrays: no serial pass touches it, so its
// pages are first touched (and zeroed by the kernel) by the threads that write them, and an array of a huge
// page or more is aligned to huge pages and asks for them (a hint; under THP's "madvise" mode, the common
// default, without it every 4 KB page is a fault of its own: on the 2-core VMs these numbers come from, a
// PLOC build of the dragon spent 80 of its 250 ms of CPU time in the kernel, and 8-25 with huge pages).
// Arrays of a huge page or more come from, and go back to, the scratch cache above, so a rebuild reuses
// the pages of the last build. T must be an implicit-lifetime type (an integer, a float, an aggregate such
// as BinaryNode), and every element read must have been written: reused storage holds old values.
template <class T>
class ScratchArray {
    static_assert(std::is_trivially_copyable_v<T> && std::is_trivially_destructible_v<T>,
                  "ScratchArray holds trivially copyable, trivially destructible types");
    static_assert(alignof(T) <= detail::ScratchCache::huge_page);
    static constexpr std::size_t huge_page = detail::ScratchCache::huge_page;

public:
    ScratchArray() = default;
    explicit ScratchArray(std::size_t count) : size_(count) {
        const std::size_t bytes = std::max<std::size_t>(count * sizeof(T), 1);
        if (bytes >= huge_page) {
            const std::size_t rounded = (bytes + huge_page - 1) & ~(huge_page - 1);
            detail::ScratchCache::Block b = detail::ScratchCache::instance().take(rounded);
            if (b.data == nullptr) b = {detail::ScratchCache::allocate(rounded), rounded};
            data_ = {static_cast<T*>(b.data), Free{b.bytes, true}};
        } else {
            data_ = {static_cast<T*>(::operator new(bytes, std::align_val_t{small_align})), Free{bytes, false}};
        }
    }
    [[nodiscard]] T* data() const { return data_.get(); }
    [[nodiscard]] T* get() const { return data_.get(); }
    [[nodiscard]] std::size_t size() const { return size_; }
    T& operator[](std::size_t i) const { return data_.get()[i]; }

private:
    static constexpr std::size_t small_align = std::max(alignof(T), alignof(std::max_align_t));
    struct Free {
        std::size_t bytes = 0;
        bool cached = false;  // a huge-page block, returned to the cache
        void operator()(T* p) const {
            if (cached)
                detail::ScratchCache::instance().give(static_cast<void*>(p), bytes);
            else
                ::operator delete(static_cast<void*>(p), bytes, std::align_val_t{small_align});
        }
    };
    std::unique_ptr<T, Free> data_;
    std::size_t size_ = 0;
};

// A builder's node scratch.
template <class Node>
using NodeScratch = ScratchArray<Node>;

}  // namespace boxwood
