"""bench/scene_bench.py (issue 6's scene target): on a small scene of shared meshes it checks the scene's hits
against per-instance tracing and prints its table."""
from __future__ import annotations

import subprocess
import sys

from conftest import REPO, load_shared


def test_scene_bench_runs_checked(tmp_path):
    load_shared("spot")  # skips when the shared scenes are absent locally, fails under CI
    load_shared("teapot")
    out = tmp_path / "scene.md"
    run = subprocess.run(
        [sys.executable, str(REPO / "bench" / "scene_bench.py"), "--instances", "12", "--meshes", "spot,teapot",
         "--width", "48", "--repeats", "1", "--markdown", str(out)],
        capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stderr
    text = out.read_text()
    assert "12 instances" in text and "checked against per-instance tracing" in text
    rows = [line for line in text.splitlines() if line.startswith("| ") and line[2].isdigit()]
    assert len(rows) == 2  # 1 thread and all threads
    for row in rows:
        cells = [c.strip() for c in row.strip("|").split("|")]
        assert all(float(c) > 0 for c in cells[1:])
