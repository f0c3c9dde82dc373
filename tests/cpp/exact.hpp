#pragma once
// Test support: exact rational arithmetic for references on integer grids, where floating-point clipping
// would lose touching points (a clipped vertex computed by division lands a rounding error off the next
// plane). Numerator and denominator are 128-bit, enough for small grids and a few clipping steps.
#include <utility>

namespace boxwood::test {

__extension__ typedef __int128 Wide;

struct Rational {
    Wide n = 0, d = 1;  // d > 0, reduced

    Rational() = default;
    Rational(Wide num, Wide den = 1) : n(num), d(den) {
        if (d < 0) n = -n, d = -d;
        Wide a = n < 0 ? -n : n, b = d;
        while (b) a %= b, std::swap(a, b);
        if (a > 1) n /= a, d /= a;
    }
    friend Rational operator+(const Rational& x, const Rational& y) { return {x.n * y.d + y.n * x.d, x.d * y.d}; }
    friend Rational operator-(const Rational& x, const Rational& y) { return {x.n * y.d - y.n * x.d, x.d * y.d}; }
    friend Rational operator*(const Rational& x, const Rational& y) { return {x.n * y.n, x.d * y.d}; }
    friend Rational operator/(const Rational& x, const Rational& y) { return {x.n * y.d, x.d * y.n}; }
    [[nodiscard]] int sign() const { return (n > 0) - (n < 0); }
};

}  // namespace boxwood::test
