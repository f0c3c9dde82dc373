"""bench/small_calls.py: boxwood beside Open3D on batches of a few rays and points, checked to agree before
anything is timed; a disagreement stops it."""
from __future__ import annotations

import sys

import numpy as np
import pytest

from conftest import REPO, required_modules, sphere

sys.path.insert(0, str(REPO / "bench"))
import small_calls  # noqa: E402


def test_rows_are_checked_and_a_disagreement_stops_it():
    required_modules("open3d")
    V, F = sphere(3)
    V = V.astype(np.float32)
    rows = small_calls.measure(V, F, [1, 5], repeats=1)
    assert [(r["n"], r["query"]) for r in rows] == [(n, q) for n in (1, 5) for q in
                                                   ("intersect", "occluded", "closest_point", "signed_distance", "contains")]
    assert all(r["boxwood_us"] > 0 and r["open3d_us"] > 0 and r["ratio"] > 0 for r in rows)
    with pytest.raises(RuntimeError, match="disagree"):
        small_calls.measure(V, F, [64], repeats=1, peer_vertices=V * np.float32(1.05))
