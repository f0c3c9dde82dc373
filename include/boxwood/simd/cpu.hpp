#pragma once
// Run-time choice of the instruction set for the SIMD kernels.
//
// The library is header-only and its users compile without -march, so every SIMD kernel is a function
// with __attribute__((target(...))) and the caller picks one at run time. The CPU is asked once (the
// answer is cached in a function-local static, thread-safe in C++11 and later).
#include <cstddef>
#include <cstdint>
#include <stdexcept>
#include <string>
#include <string_view>

#if defined(__x86_64__) || defined(__i386__)
#define BOXWOOD_X86 1
// Target strings of the kernels. AVX-512 kernels also name avx2 and fma so that the AVX2 helpers
// (triangle blocks) inline into them.
#define BOXWOOD_TARGET_AVX2 __attribute__((target("avx2,fma")))
#define BOXWOOD_TARGET_AVX512 __attribute__((target("avx2,fma,avx512f,avx512vl,avx512dq,avx512bw")))
#else
#define BOXWOOD_X86 0
#endif

namespace boxwood {

// Kernel families, in increasing order of width. `best` asks for the widest one the CPU runs.
enum class Isa { best, scalar, avx2, avx512 };

[[nodiscard]] constexpr std::string_view name(Isa isa) {
    switch (isa) {
        case Isa::best: return "best";
        case Isa::scalar: return "scalar";
        case Isa::avx2: return "avx2";
        case Isa::avx512: return "avx512";
    }
    return "?";
}

// Whether this CPU (and OS) runs the kernels of `isa`; `best` and `scalar` always run.
[[nodiscard]] inline bool cpu_supports(Isa isa) {
#if BOXWOOD_X86
    static const bool avx2 = __builtin_cpu_supports("avx2") && __builtin_cpu_supports("fma");
    static const bool avx512 = avx2 && __builtin_cpu_supports("avx512f") && __builtin_cpu_supports("avx512vl") &&
                               __builtin_cpu_supports("avx512dq") && __builtin_cpu_supports("avx512bw");
    switch (isa) {
        case Isa::avx2: return avx2;
        case Isa::avx512: return avx512;
        default: return true;
    }
#else
    return isa == Isa::best || isa == Isa::scalar;
#endif
}

// The kernel family to run for a request: `best` becomes the widest supported one; a forced family the CPU
// lacks throws std::invalid_argument (a test or benchmark asked for something this machine cannot run).
[[nodiscard]] inline Isa resolve(Isa isa) {
    if (isa == Isa::best) {
        static const Isa widest = cpu_supports(Isa::avx512) ? Isa::avx512
                                  : cpu_supports(Isa::avx2) ? Isa::avx2
                                                            : Isa::scalar;
        return widest;
    }
    if (!cpu_supports(isa)) throw std::invalid_argument("isa: this CPU does not support " + std::string(name(isa)));
    return isa;
}

namespace detail {
// A hint to fetch every cache line of [p, p + bytes) (64-byte lines; no effect on the result).
inline void prefetch(const void* p, std::size_t bytes) {
    constexpr std::uintptr_t line = 64;
    const auto first = reinterpret_cast<std::uintptr_t>(p) & ~(line - 1);
    const auto last = (reinterpret_cast<std::uintptr_t>(p) + bytes - 1) & ~(line - 1);
    for (std::uintptr_t a = first; a <= last; a += line) __builtin_prefetch(reinterpret_cast<const void*>(a));
}
}  // namespace detail

}  // namespace boxwood
