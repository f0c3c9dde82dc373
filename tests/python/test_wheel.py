"""A portable wheel: `pip wheel .` without -march=native, auditwheel repair to a manylinux tag, installed into a
fresh venv (numpy from pip's cache) where an example runs. Slow: run under CI (or BOXWOOD_SLOW=1).

The CMake build directory is kept between runs (BOXWOOD_WHEEL_BUILD_DIR, default build/wheel) so ninja only
rebuilds what changed."""
from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[2]

EXAMPLE = """
import numpy as np, boxwood, pickle
V = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0]], np.float32)
F = np.array([[0, 1, 2]], np.int32)
bvh = boxwood.BVH(V, F)
h = bvh.intersect(np.float32([[0.2, 0.2, -1], [2, 2, -1]]), np.float32([[0, 0, 1], [0, 0, 1]]))
assert h.prim_id.tolist() == [0, -1] and abs(h.t[0] - 1) < 1e-6, h
assert pickle.loads(pickle.dumps(bvh)).intersect(np.float32([[0.2, 0.2, -1]]), np.float32([[0, 0, 1]])).t[0] == h.t[0]
print("ok", boxwood.__file__)
"""


def _run(cmd, **kw):
    result = subprocess.run(cmd, capture_output=True, text=True, **kw)
    assert result.returncode == 0, f"{' '.join(map(str, cmd))} failed:\n{result.stdout[-4000:]}\n{result.stderr[-4000:]}"
    return result.stdout


@pytest.mark.slow
def test_repaired_wheel_installs_into_a_fresh_venv_and_runs(tmp_path):
    build_dir = Path(os.environ.get("BOXWOOD_WHEEL_BUILD_DIR", REPO / "build" / "wheel"))
    dist = tmp_path / "dist"
    _run([sys.executable, "-m", "pip", "wheel", str(REPO), "-w", str(dist), "--no-deps", "--no-build-isolation", "-q",
          "-Ccmake.define.BOXWOOD_NATIVE=OFF", f"-Cbuild-dir={build_dir}"])
    (wheel,) = dist.glob("boxwood-*.whl")
    repaired = tmp_path / "repaired"
    # auditwheel runs patchelf (a PyPI package too) from PATH: the running interpreter's bin first.
    env = {**os.environ, "PATH": f"{Path(sys.executable).parent}{os.pathsep}{os.environ.get('PATH', '')}"}
    _run([sys.executable, "-m", "auditwheel", "repair", str(wheel), "-w", str(repaired)], env=env)
    (fixed,) = repaired.glob("boxwood-*.whl")
    assert "manylinux" in fixed.name, fixed.name
    clean = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "PYTHONHOME", "VIRTUAL_ENV")}
    venv = tmp_path / "venv"
    _run([sys.executable, "-m", "venv", str(venv)])
    py = venv / "bin" / "python"
    _run([str(py), "-m", "pip", "install", "-q", "--no-deps", str(fixed)], env=clean)
    _run([str(py), "-m", "pip", "install", "-q", f"numpy=={np.__version__}"], env=clean)  # from pip's cache
    out = _run([str(py), "-c", EXAMPLE], cwd=tmp_path, env=clean)  # away from the source tree
    assert out.startswith("ok") and str(venv) in out
