"""Brute-force NumPy oracles (float64) for the geometry queries: every point or ray against every triangle."""
from __future__ import annotations

import numpy as np


def tris(V, F):
    T = np.asarray(V, np.float64)[np.asarray(F)]
    return T[:, 0], T[:, 1], T[:, 2]


def _segment_point(P, A, B):
    """|P - closest point of segment AB|, broadcast."""
    AB = B - A
    L = np.sum(AB * AB, -1)
    t = np.clip(np.sum((P - A) * AB, -1) / np.where(L > 0, L, 1), 0, 1)
    return np.linalg.norm(P - (A + t[..., None] * AB), axis=-1)


def point_triangle_distance(P, A, B, C):
    """(n, m) distances from points P (n, 3) to triangles (A, B, C) (m, 3 each)."""
    P = np.asarray(P, np.float64)[:, None, :]
    A, B, C = A[None], B[None], C[None]
    N = np.cross(B - A, C - A)
    nn = np.sum(N * N, -1)
    s = np.sum((P - A) * N, -1)
    Q = P - (s / np.where(nn > 0, nn, 1))[..., None] * N
    inside = np.broadcast_to(nn > 0, s.shape).copy()
    for X, Y in ((A, B), (B, C), (C, A)):
        inside &= np.sum(np.cross(Y - X, Q - X) * N, -1) >= 0
    plane = np.where(inside, np.abs(s) / np.sqrt(np.where(nn > 0, nn, 1)), np.inf)
    return np.minimum.reduce([plane, _segment_point(P, A, B), _segment_point(P, B, C), _segment_point(P, C, A)])


def winding_number(P, A, B, C):
    """Exact generalized winding numbers (van Oosterom & Strackee solid angles) of points P."""
    a, b, c = (X[None] - np.asarray(P, np.float64)[:, None] for X in (A, B, C))
    la, lb, lc = (np.linalg.norm(x, axis=-1) for x in (a, b, c))
    det = np.sum(a * np.cross(b, c), -1)
    den = la * lb * lc + np.sum(a * b, -1) * lc + np.sum(a * c, -1) * lb + np.sum(b * c, -1) * la
    return np.sum(2 * np.arctan2(det, den), 1) / (4 * np.pi)


def ray_all_hits(o, d, A, B, C):
    """(t (m,), hit (m,) bool) of one ray against every triangle (Moller-Trumbore, t > 0)."""
    e1, e2 = B - A, C - A
    p = np.cross(d, e2)
    det = np.sum(e1 * p, -1)
    ok = np.abs(det) > 1e-300
    inv = 1 / np.where(ok, det, 1)
    s = o - A
    u = np.sum(s * p, -1) * inv
    q = np.cross(s, e1)
    v = np.sum(d * q, -1) * inv
    t = np.sum(e2 * q, -1) * inv
    return t, ok & (u >= 0) & (v >= 0) & (u + v <= 1) & (t > 0)


def triangle_box_overlap(lo, hi, A, B, C):
    """(m,) whether each triangle meets the closed box [lo, hi]: separating axis test (13 axes)."""
    c, h = (lo + hi) / 2, (hi - lo) / 2
    v = [A - c, B - c, C - c]
    e = [v[1] - v[0], v[2] - v[1], v[0] - v[2]]
    axes = [np.broadcast_to(np.eye(3)[k], A.shape) for k in range(3)] + [np.cross(e[0], e[1])]
    axes += [np.cross(np.eye(3)[k], ek) for k in range(3) for ek in e]
    sep = np.zeros(len(A), bool)
    for ax in axes:
        p = np.stack([np.sum(x * ax, -1) for x in v])
        r = np.sum(h * np.abs(ax), -1)
        sep |= (p.min(0) > r) | (p.max(0) < -r)
    return ~sep


def clip_survives(tri, planes):
    """Whether anything of triangle tri (3, 3) is left inside all planes (n.p + d >= 0): Sutherland-Hodgman."""
    poly = [np.asarray(x, np.float64) for x in tri]
    for pl in planes:
        n, dd = np.asarray(pl[:3], np.float64), float(pl[3])
        out = []
        for i in range(len(poly)):
            p, q = poly[i], poly[(i + 1) % len(poly)]
            fp, fq = n @ p + dd, n @ q + dd
            if fp >= 0:
                out.append(p)
            if (fp >= 0) != (fq >= 0):
                out.append(p + (q - p) * (fp / (fp - fq)))
        poly = out
        if not poly:
            return False
    return True


def segments_hit_triangles(P0, P1, A, B, C):
    """Whether segment P0P1 crosses triangle ABC (all broadcast), Moller-Trumbore with t in [0, 1]."""
    d = P1 - P0
    e1, e2 = B - A, C - A
    p = np.cross(d, e2)
    det = np.sum(e1 * p, -1)
    ok = np.abs(det) > 1e-300
    inv = 1 / np.where(ok, det, 1)
    s = P0 - A
    u = np.sum(s * p, -1) * inv
    q = np.cross(s, e1)
    v = np.sum(d * q, -1) * inv
    t = np.sum(e2 * q, -1) * inv
    return ok & (u >= 0) & (v >= 0) & (u + v <= 1) & (t >= 0) & (t <= 1)


def colliding_pairs(Ta, Tb):
    """Sorted (K, 2) pairs (i, j) of intersecting triangles of Ta and Tb ((m, 3, 3) arrays), generic position."""
    A1, B1, C1 = (Ta[:, k][:, None] for k in range(3))
    A2, B2, C2 = (Tb[:, k][None] for k in range(3))
    hit = np.zeros((len(Ta), len(Tb)), bool)
    for P, Q in ((A1, B1), (B1, C1), (C1, A1)):
        hit |= segments_hit_triangles(P, Q, A2, B2, C2)
    for P, Q in ((A2, B2), (B2, C2), (C2, A2)):
        hit |= segments_hit_triangles(P, Q, A1, B1, C1)
    return np.argwhere(hit)


def _segment_segment(P1, Q1, P2, Q2):
    """Distances between segments (Ericson 5.1.9), broadcast; segments of positive length."""
    d1, d2, r = Q1 - P1, Q2 - P2, P1 - P2
    a, e, f = np.sum(d1 * d1, -1), np.sum(d2 * d2, -1), np.sum(d2 * r, -1)
    c, b = np.sum(d1 * r, -1), np.sum(d1 * d2, -1)
    den = a * e - b * b
    s = np.where(den > 1e-300, np.clip((b * f - c * e) / np.where(den > 1e-300, den, 1), 0, 1), 0)
    t = (b * s + f) / e
    s = np.where(t < 0, np.clip(-c / a, 0, 1), np.where(t > 1, np.clip((b - c) / a, 0, 1), s))
    t = np.clip(t, 0, 1)
    return np.linalg.norm(P1 + d1 * s[..., None] - (P2 + d2 * t[..., None]), axis=-1)


def mesh_distance(Ta, Tb):
    """Minimum distance between two non-intersecting triangle sets (vertex-face and edge-edge pairs)."""
    best = np.inf
    for X, Y in ((Ta, Tb), (Tb, Ta)):
        best = min(best, point_triangle_distance(X.reshape(-1, 3), Y[:, 0], Y[:, 1], Y[:, 2]).min())
    for i in range(3):
        for j in range(3):
            best = min(best, _segment_segment(Ta[:, i][:, None], Ta[:, (i + 1) % 3][:, None],
                                              Tb[:, j][None], Tb[:, (j + 1) % 3][None]).min())
    return best


def rigid(seed, shift):
    """A random rotation (3, 3) and the (3, 4) [R | shift] matrix."""
    q, _ = np.linalg.qr(np.random.default_rng(seed).normal(size=(3, 3)))
    if np.linalg.det(q) < 0:
        q[:, 0] = -q[:, 0]
    return q, np.hstack([q, np.asarray(shift, np.float64)[:, None]])
