#pragma once
// Timing for the C++ benchmark programs: the median of repeated calls.
#include <algorithm>
#include <chrono>
#include <vector>

// The median over `reps` calls of f, in microseconds.
template <class F>
double median_us(F&& f, int reps) {
    std::vector<double> t;
    for (int i = 0; i < reps; ++i) {
        const auto t0 = std::chrono::steady_clock::now();
        f();
        t.push_back(std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count() * 1e6);
    }
    std::sort(t.begin(), t.end());
    return t[t.size() / 2];
}
