// The body of the nearest traversal's triangle estimates (traverse/nearest_wide.hpp's block_estimates and
// pair_estimates), one per instruction set: included inside a namespace that defines `Doubles` (the lanes of
// doubles `vd` and lane masks `vm` of that ISA, with the operations used below) and the macro
// BOXWOOD_NEAREST_TARGET. No include guard: it is meant to be included several times.
//
// Estimates of the triangles' exact squared distances (the region logic of primitive/point_triangle.hpp in
// double, a triangle a lane, without its error-free refinements) and a slack per lane bounding how far the exact
// test's answer can lie below the estimate; lanes whose estimate cannot be trusted (thin triangles, where the
// exact test switches to its boundary form, or NaN) get 0, so they are always tested. The exact test decides
// every result: the estimate only skips triangles that provably cannot beat the current radius.
//
// Error: the estimate and the exact test evaluate the same expressions on the same doubles (the float vertices
// and their differences are exact in double), differing only in rounding (fused or not, the exact test's
// recovered product errors, and here the barycentrics through a rounded reciprocal), so they differ by a few
// ulps of the terms involved. The largest terms are the dot products, |ab| |ap|, which divided by denom =
// |ab x ac|^2 give the barycentrics: with L the longest edge, the closest point moves by at most about 2^-50
// (|p| + |a| + L + L kappa), kappa = |ap|^2 L^2 / denom; the slack is 2^-40 times that, a margin of 2^10.
//
// load(k, a): vertex k's coordinate a of every lane; q: the point's coordinates broadcast; magnitude: max |q[a]|.
template <class Load>
[[gnu::always_inline]] BOXWOOD_NEAREST_TARGET inline void triangle_estimates(Load&& load, const typename Doubles::vd* q,
                                                                           typename Doubles::vd magnitude, double* d2,
                                                                           double* slack) {
    using D = Doubles;
    using vd = typename D::vd;
    using vm = typename D::vm;
    auto dot3 = [&](const vd* x, const vd* y) BOXWOOD_NEAREST_TARGET {
        return D::add(D::add(D::mul(x[0], y[0]), D::mul(x[1], y[1])), D::mul(x[2], y[2]));
    };
    const vd zero = D::set1(0.0), one = D::set1(1.0);
    vd A[3], ab[3], ac[3], ap[3], bp[3], cp[3], bc[3];
    for (int a = 0; a < 3; ++a) {
        A[a] = load(0, a);
        const vd B = load(1, a), C = load(2, a);
        ab[a] = D::sub(B, A[a]);
        ac[a] = D::sub(C, A[a]);
        bc[a] = D::sub(C, B);
        ap[a] = D::sub(q[a], A[a]);
        bp[a] = D::sub(q[a], B);
        cp[a] = D::sub(q[a], C);
    }
    const vd d1 = dot3(ab, ap), d2_ = dot3(ac, ap), d3 = dot3(ab, bp), d4 = dot3(ac, bp), d5 = dot3(ab, cp),
             d6 = dot3(ac, cp);
    const vd vc = D::sub(D::mul(d1, d4), D::mul(d3, d2_));
    const vd vb = D::sub(D::mul(d5, d2_), D::mul(d1, d6));
    const vd va = D::sub(D::mul(d3, d6), D::mul(d5, d4));
    // Regions in the exact test's order of priority: A, B, AB, C, AC, BC, then the face.
    const vm in_a = D::both(D::le(d1, zero), D::le(d2_, zero));
    const vm in_b = D::both(D::le(zero, d3), D::le(d4, d3));
    const vd ab_len = D::sub(d1, d3);
    const vm in_ab = D::both(D::both(D::le(vc, zero), D::le(zero, d1)), D::both(D::le(d3, zero), D::gt(ab_len, zero)));
    const vm in_c = D::both(D::le(zero, d6), D::le(d5, d6));
    const vd ac_len = D::sub(d2_, d6);
    const vm in_ac = D::both(D::both(D::le(vb, zero), D::le(zero, d2_)), D::both(D::le(d6, zero), D::gt(ac_len, zero)));
    const vd e1 = D::sub(d4, d3), e2 = D::sub(d5, d6), bc_len = D::add(e1, e2);
    const vm in_bc = D::both(D::both(D::le(va, zero), D::le(zero, e1)), D::both(D::le(zero, e2), D::gt(bc_len, zero)));
    const vd denom = D::add(D::add(va, vb), vc);
    // Two divisions per lane, not six: the face's barycentrics through one reciprocal, and one edge parameter
    // with its numerator and length picked by region (AB over AC over BC, the order below).
    const vd inv = D::div(one, denom);
    vd u = D::mul(vb, inv), v = D::mul(vc, inv);
    const vd edge_num = D::blend(in_ab, D::blend(in_ac, e1, d2_), d1);
    const vd edge_len = D::blend(in_ab, D::blend(in_ac, bc_len, ac_len), ab_len);
    const vd s_edge = D::div(edge_num, edge_len);
    u = D::blend(in_bc, u, D::sub(one, s_edge));
    v = D::blend(in_bc, v, s_edge);
    u = D::blend(in_ac, u, zero);
    v = D::blend(in_ac, v, s_edge);
    u = D::blend(in_c, u, zero);
    v = D::blend(in_c, v, one);
    u = D::blend(in_ab, u, s_edge);
    v = D::blend(in_ab, v, zero);
    u = D::blend(in_b, u, one);
    v = D::blend(in_b, v, zero);
    u = D::blend(in_a, u, zero);
    v = D::blend(in_a, v, zero);
    vd diff[3];
    for (int a = 0; a < 3; ++a) diff[a] = D::sub(q[a], D::add(D::add(A[a], D::mul(ab[a], u)), D::mul(ac[a], v)));
    vd est = dot3(diff, diff);
    // Thin triangles in the face region (where the exact test may take its boundary form) and NaN: test.
    const vd l2 = D::max(dot3(ab, ab), D::max(dot3(ac, ac), dot3(bc, bc)));
    const vm not_face = D::either(D::either(D::either(in_a, in_b), D::either(in_ab, in_c)), D::either(in_ac, in_bc));
    const vm thick = D::gt(denom, D::mul(D::set1(0x1p-30), D::mul(l2, l2)));
    const vm trusted = D::both(D::either(not_face, thick), D::ordered(est));
    est = D::blend(trusted, zero, est);
    // The slack (see above); kappa only where denom > 0 (elsewhere the lane is tested anyway).
    auto amax = [&](const vd* x) BOXWOOD_NEAREST_TARGET { return D::max(D::abs(x[0]), D::max(D::abs(x[1]), D::abs(x[2]))); };
    const vd L = D::sqrt(l2);
    const vd kappa = D::blend(thick, zero, D::mul(D::mul(dot3(ap, ap), l2), inv));
    const vd scale = D::add(D::add(magnitude, amax(A)), D::mul(L, D::add(one, kappa)));
    D::store(d2, est);
    D::store(slack, D::mul(D::set1(0x1p-40), scale));
}
