"""The Embree side-by-side benchmark (bench/embree, bench/embree_compare.py): it builds, boxwood and Embree agree on
generated meshes and the shared bunny, and its report has every field the docs promise.

Needs Debian's libembree-dev (scripts/setup.sh installs it): skipped when it is absent, failed when absent under CI.
"""
from __future__ import annotations

import glob
import importlib.util
import json
import os
import subprocess
import sys

import numpy as np
import pytest

import boxwood
from conftest import REPO, load_shared, soup, sphere, terrain

FEW = {"repeats": 1, "width": 48, "height": 48}  # a 48 x 48 camera: a few thousand rays, a quick test

WORKLOAD_FIELDS = {"name", "rays", "hits", "agreement", "agreement16", "closest", "any"}
AGREEMENT_FIELDS = {"rays", "agree", "ties", "t_differs", "boxwood_only_hit", "embree_only_hit", "any_hit_differs",
                    "disagree_rate", "any_disagree_rate", "passed"}
RATE_FIELDS = {"boxwood", "embree", "embree16", "ratio", "ratio16"}
BUILDER_NAMES = {"embree_low", "embree_medium", "embree_high", "lbvh", "ploc", "binned_sah", "sweep_sah",
                 "sweep_sah+reinsertion"}
BUILDER_FIELDS = {"name", "source", "build_ms", "convert_ms", "sah_cost", "nodes", "leaves", "max_depth",
                  "mean_leaf_size", "tree_check", "mrays_per_s"}


def _embree_installed() -> bool:
    prefixes = ["/usr/lib/*/cmake/embree-3*", "/usr/lib/cmake/embree-3*", "/usr/local/lib*/cmake/embree-3*"]
    return any(glob.glob(os.path.join(p, "embree-config.cmake")) for p in prefixes)


@pytest.fixture(scope="module")
def driver():
    if not _embree_installed():
        if os.environ.get("CI"):
            pytest.fail("libembree-dev is missing under CI (scripts/setup.sh installs it)")
        pytest.skip("libembree-dev not installed")
    spec = importlib.util.spec_from_file_location("embree_compare", REPO / "bench" / "embree_compare.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.fixture(scope="module")
def program(driver):
    return driver.build_bench(driver.DEFAULT_BUILD_DIR)


def check_report(report: dict, vertices, faces, width: int, height: int):
    assert report["agreement_passed"] is True, report["failures"]
    assert report["failures"] == []
    assert report["triangles"] == len(faces) and report["vertices"] == len(vertices)
    assert set(report["build_ms"]) == {"1", "all"}
    for b in report["build_ms"].values():
        assert b["boxwood"] > 0 and b["embree"] > 0
    names = [w["name"] for w in report["workloads"]]
    assert names[0] == "camera"
    # The camera pass's hit count is boxwood's own, independently of the program: the same rays in Python.
    from boxwood import workloads

    origins, directions = workloads.camera_rays(*workloads.bounds(vertices), width, height)
    hits = boxwood.BVH(vertices, faces).intersect(origins, directions)
    camera = report["workloads"][0]
    assert camera["rays"] == width * height
    assert camera["hits"] == int(np.count_nonzero(hits.prim_id >= 0))
    for w in report["workloads"]:
        assert WORKLOAD_FIELDS <= set(w)
        for key in ("agreement", "agreement16"):
            g = w[key]
            assert AGREEMENT_FIELDS <= set(g) and g["passed"] is True
            assert g["agree"] + g["ties"] + g["t_differs"] + g["boxwood_only_hit"] + g["embree_only_hit"] == w["rays"]
        for query in ("closest", "any"):
            assert set(w[query]) == {"1", "all"}
            for rates in w[query].values():
                assert RATE_FIELDS <= set(rates)
                assert all(rates[k] > 0 for k in ("boxwood", "embree", "embree16"))
    assert [row["quality"] for row in report["embree_scene_builds"]] == ["low", "medium", "high"]
    for row in report["embree_scene_builds"]:
        assert row["build_ms"] > 0 and set(row["mrays_per_s"]) == set(names)
    assert {row["name"] for row in report["builders"]} == BUILDER_NAMES
    for row in report["builders"]:
        assert BUILDER_FIELDS <= set(row) and row["tree_check"] == "ok"
        assert row["sah_cost"] > 0 and 0 < row["max_depth"] <= 64 and row["nodes"] == 2 * row["leaves"] - 1
        assert set(row["mrays_per_s"]) == set(names)


@pytest.mark.parametrize("make", [sphere, terrain, soup], ids=["sphere", "terrain", "soup"])
def test_generated_meshes_agree(driver, program, make):
    vertices, faces = make()
    report, status = driver.run_arrays(program, make.__name__, vertices, faces.astype(np.uint32), **FEW)
    assert status == 0, report["failures"]
    check_report(report, vertices, faces, FEW["width"], FEW["height"])


def test_degenerate_triangles_agree(driver, program):
    """Zero-area triangles (collinear, coincident) beside a real one: neither library reports them."""
    vertices = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [2, 0, 0], [3, 0, 0], [5, 5, 5]], np.float32)
    faces = np.array([[0, 1, 2], [0, 1, 3], [5, 5, 5], [1, 3, 4]], np.uint32)
    report, status = driver.run_arrays(program, "degenerate", vertices, faces, **FEW)
    assert status == 0, report["failures"]
    check_report(report, vertices, faces, FEW["width"], FEW["height"])


def test_shared_bunny_through_the_command_line(driver, program, tmp_path):
    vertices, faces = load_shared("bunny")
    out = tmp_path / "bunny.json"
    done = subprocess.run([sys.executable, str(REPO / "bench" / "embree_compare.py"), "--meshes", "bunny",
                           "--repeats", "1", "--width", "64", "--height", "64", "--json", str(out),
                           "--build-dir", str(driver.DEFAULT_BUILD_DIR)], capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    assert "| bunny | 69451 | camera |" in done.stdout and "| bunny | embree_medium |" in done.stdout
    (report,) = json.loads(out.read_text())
    check_report(report, vertices, faces, 64, 64)


def test_truncated_input_is_rejected(driver, program, tmp_path):
    vertices, faces = sphere(2)
    path = tmp_path / "input.bin"
    driver.write_input(path, vertices, faces, driver.make_workloads(vertices, faces, 8, 8))
    path.write_bytes(path.read_bytes()[:-10])
    done = subprocess.run([str(program), str(path)], capture_output=True, text=True)
    assert done.returncode == 2 and "truncated" in done.stderr
