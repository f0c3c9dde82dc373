"""Shared fixtures: generated meshes, and the shared real meshes when present."""
from __future__ import annotations

import importlib
import os
from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[2]
SCENES = Path(os.environ.get("BOXWOOD_SCENES", REPO.parent / "shared" / "scenes"))


def shared_mesh_names() -> list[str]:
    manifest = SCENES / "MANIFEST.tsv"
    if not manifest.exists():
        if os.environ.get("CI"):
            raise FileNotFoundError(f"shared scenes missing under CI: {manifest}")
        return []
    rows = manifest.read_text().splitlines()[1:]
    return [r.split("\t")[0] for r in rows if r.strip()]


def required_modules(*names: str):
    """The named modules, imported (one, or a tuple of several). A missing one fails under CI, where
    scripts/requirements.txt installs them all, and skips the test elsewhere."""
    try:
        modules = tuple(importlib.import_module(n) for n in names)
    except ImportError as error:
        if os.environ.get("CI"):
            pytest.fail(f"{', '.join(names)} must import under CI: {error}")
        pytest.skip(f"{', '.join(names)} not importable: {error}")
    return modules[0] if len(modules) == 1 else modules


def load_shared(name: str):
    """(V float32, F int32) of a shared mesh; skips when absent locally, fails naming it under CI."""
    import trimesh

    path = SCENES / f"{name}.ply"
    if not path.exists():
        if os.environ.get("CI"):
            pytest.fail(f"shared mesh missing under CI: {path}")
        pytest.skip(f"shared mesh not present: {path}")
    m = trimesh.load(path, process=False, force="mesh")
    return np.asarray(m.vertices, np.float32), np.asarray(m.faces, np.int32)


def closed_shared_mesh_names() -> list[str]:
    manifest = SCENES / "MANIFEST.tsv"
    if not manifest.exists():
        return ["armadillo", "spot", "lucy", "turbineblade"] if os.environ.get("CI") else []
    out = []
    for row in manifest.read_text().splitlines()[1:]:
        cols = row.split("\t")
        if len(cols) > 4 and cols[4].strip().startswith("yes"):
            out.append(cols[0])
    return out


def sphere(subdivisions=4):
    import trimesh

    m = trimesh.creation.icosphere(subdivisions=subdivisions)
    return np.asarray(m.vertices, np.float32), np.asarray(m.faces, np.int32)


def soup(n=3000, seed=0):
    rng = np.random.default_rng(seed)
    c = rng.uniform(0, 10, (n, 1, 3))
    size = np.exp2(rng.uniform(-5, 1, (n, 1, 1)))
    tri = (c + rng.uniform(-0.5, 0.5, (n, 3, 3)) * size).astype(np.float32)
    return tri.reshape(-1, 3), np.arange(3 * n, dtype=np.int32).reshape(-1, 3)


def terrain(res=60, seed=0):
    rng = np.random.default_rng(seed)
    x, z = np.meshgrid(np.linspace(-5, 5, res), np.linspace(-5, 5, res))
    y = 0.5 * np.sin(x) * np.cos(z) + 0.1 * rng.standard_normal(x.shape)
    V = np.stack([x, y, z], -1).reshape(-1, 3).astype(np.float32)
    i = np.arange(res - 1)
    a = (i[:, None] * res + i[None, :]).ravel()
    F = np.concatenate([np.stack([a, a + res, a + 1], 1), np.stack([a + 1, a + res, a + res + 1], 1)])
    return V, F.astype(np.int32)


GENERATED = {"sphere": sphere, "soup": soup, "terrain": terrain}


def oracle(V, F, origins, directions, tmin=0.0, tmax=np.inf):
    """Brute force in float64 (Möller–Trumbore): every ray against every triangle.

    Returns (t, prim, margin): margin is the smallest barycentric of the hit (how far inside the triangle,
    near 0 at an edge) so that comparisons can excuse only genuinely grazing hits.
    """
    V = V.astype(np.float64)
    p0, p1, p2 = V[F[:, 0]], V[F[:, 1]], V[F[:, 2]]
    e1, e2 = p1 - p0, p2 - p0
    n = len(origins)
    t_out = np.full(n, np.inf)
    prim_out = np.full(n, -1)
    margin = np.zeros(n)
    tmin = np.broadcast_to(np.asarray(tmin, np.float64), (n,))
    tmax = np.broadcast_to(np.asarray(tmax, np.float64), (n,))
    for i in range(n):
        o = origins[i].astype(np.float64)
        d = directions[i].astype(np.float64)
        p = np.cross(d, e2)
        det = np.einsum("ij,ij->i", e1, p)
        with np.errstate(divide="ignore", invalid="ignore"):
            inv = 1.0 / det
            s = o - p0
            u = np.einsum("ij,ij->i", s, p) * inv
            q = np.cross(s, e1)
            v = (q @ d) * inv
            t = np.einsum("ij,ij->i", e2, q) * inv
            ok = (det != 0) & (u >= 0) & (v >= 0) & (u + v <= 1) & (t > tmin[i]) & (t < tmax[i])
        if ok.any():
            k = np.flatnonzero(ok)[np.argmin(t[ok])]
            t_out[i], prim_out[i] = t[k], k
            margin[i] = min(u[k], v[k], 1 - u[k] - v[k])
    return t_out, prim_out, margin


def random_rays(V, n, seed=1, inside=False):
    rng = np.random.default_rng(seed)
    lo, hi = V.min(0), V.max(0)
    c, ext = (lo + hi) / 2, (hi - lo)
    if inside:
        o = rng.uniform(lo, hi, (n, 3))
    else:
        o = c + rng.standard_normal((n, 3)) * ext
    target = V[rng.integers(0, len(V), n)] + rng.normal(0, 0.01, (n, 3)) * ext
    d = target - o
    d[: n // 4] = rng.standard_normal((n // 4, 3))  # a quarter in arbitrary directions
    return o.astype(np.float32), d.astype(np.float32)


def pytest_configure(config):
    config.addinivalue_line("markers", "slow: long-running (builds a wheel); run under CI or with BOXWOOD_SLOW=1")


def pytest_collection_modifyitems(config, items):
    if os.environ.get("CI") or os.environ.get("BOXWOOD_SLOW"):
        return
    skip = pytest.mark.skip(reason="slow: runs under CI, or set BOXWOOD_SLOW=1")
    for item in items:
        if "slow" in item.keywords:
            item.add_marker(skip)
