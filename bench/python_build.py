"""The whole Python build, boxwood.BVH(V, F, builder=...), per builder: median of --repeats after one warm-up.

    .venv/bin/python bench/python_build.py [MESH.ply] [--repeats 5] [--builders lbvh,binned_sah,ploc,hlbvh]

For an A/B of two modules, run it once per module (PYTHONPATH=/other/site before it) and alternate the runs.
"""

from __future__ import annotations

import argparse
import statistics
import time
from pathlib import Path

import boxwood
from boxwood import meshio

DEFAULT_MESH = Path(__file__).resolve().parents[2] / "shared" / "scenes" / "dragon.ply"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("mesh", nargs="?", default=str(DEFAULT_MESH))
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--builders", default="lbvh,binned_sah,ploc,hlbvh")
    args = parser.parse_args()
    vertices, faces = meshio.load_mesh(args.mesh)
    rows = []
    for builder in args.builders.split(","):
        boxwood.BVH(vertices, faces, builder=builder)  # warm-up
        times = []
        for _ in range(args.repeats):
            t0 = time.perf_counter()
            boxwood.BVH(vertices, faces, builder=builder)
            times.append((time.perf_counter() - t0) * 1e3)
        rows.append(f"{builder} {statistics.median(times):.1f} ms")
    print(f"{Path(args.mesh).name}, {boxwood.get_num_threads()} threads, {boxwood.__file__}: " + " | ".join(rows))


if __name__ == "__main__":
    main()
