"""bench/python_overhead.py (issue 7's call-overhead target): the C++ batch calls it compiles give bvh.intersect's
hits before anything is timed, a disagreement stops it, and it prints one checked row per workload and thread
count."""
from __future__ import annotations

import sys

import numpy as np
import pytest

from conftest import REPO, load_shared

sys.path.insert(0, str(REPO / "bench"))
import python_overhead  # noqa: E402


def test_python_overhead_rows_are_checked_and_a_disagreement_stops_it(tmp_path):
    V, F = load_shared("spot")  # skips when the shared scenes are absent locally, fails under CI
    lib = python_overhead.compile_library(tmp_path, optimize="-O1")
    rows = python_overhead.measure(lib, "spot", V, F, repeats=1, width=48, height=48)
    assert [(r["workload"], r["threads"]) for r in rows] == [("camera", 1), ("camera", 2), ("diffuse", 1),
                                                               ("diffuse", 2)]
    for r in rows:
        assert r["rays"] > 0
        assert all(r[k] > 0 for k in ("each_mrays", "batch_mrays", "python_mrays", "python_over_each",
                                      "python_over_batch", "python_out_mrays", "python_out_over_batch"))
    shifted = np.asarray(V, np.float32) + np.float32(0.01) * (np.asarray(V).max(0) - np.asarray(V).min(0))
    with pytest.raises(RuntimeError, match="disagree"):
        python_overhead.measure(lib, "spot", V, F, repeats=1, width=48, height=48, cpp_vertices=shifted)
