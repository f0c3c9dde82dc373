"""boxwood.collide and python-fcl's collide on two copies of a shared mesh whose root boxes are apart: the cost of
one call, where there is nothing to find (a loop over placements meets mostly these).

    .venv/bin/python bench/collide_apart.py [MESH] [--calls N]

The placement is bench/query_peers.py's (rotated 0.5 rad about z through the box centre, shifted along x by 1 and
2 box diagonals). Both answers are checked empty first. Microseconds per call, best of 5 runs of N calls, three
rounds: boxwood's call with keywords and with positional arguments (boxwood.collide is the core's own function,
with no Python wrapper), fcl's (a fresh CollisionResult and CollisionRequest per call, as query_peers.py times
it), and fcl's time over boxwood's (keywords).
"""
from __future__ import annotations

import argparse
import os
import timeit
from pathlib import Path

import numpy as np

import boxwood
from boxwood import meshio, workloads
from query_peers import copy_placement, fcl_model  # the same pairs as query_peers.py times

SCENES = Path(os.environ.get("BOXWOOD_SCENES", Path(__file__).resolve().parents[2] / "shared" / "scenes"))


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("mesh", nargs="?", default="bunny")
    p.add_argument("--calls", type=int, default=20000)
    args = p.parse_args()
    import fcl

    V, F = meshio.load_mesh(SCENES / f"{args.mesh}.ply")
    V, F = np.ascontiguousarray(V, np.float32), np.ascontiguousarray(F, np.int32)
    lo, hi = workloads.bounds(V)
    diagonal, centre = float(np.linalg.norm(hi - lo)), (lo + hi) / 2
    bvh = boxwood.BVH(V, F)
    model = fcl_model(fcl, V, F)
    fixed = fcl.CollisionObject(model, fcl.Transform())
    n = args.calls
    for shift in (1.0, 2.0):
        R, t = copy_placement(centre, diagonal, shift)
        T = np.hstack([R, t[:, None]])
        moved = fcl.CollisionObject(model, fcl.Transform(R, t))

        def theirs(moved=moved):
            result = fcl.CollisionResult()
            fcl.collide(fixed, moved, fcl.CollisionRequest(num_max_contacts=10**8, enable_contact=True), result)
            return result

        assert len(boxwood.collide(bvh, bvh, transform=T)) == 0 and not theirs().is_collision
        for _ in range(3):
            ours = min(timeit.repeat(lambda: boxwood.collide(bvh, bvh, transform=T, threads=1), number=n, repeat=5)) / n
            positional = min(timeit.repeat(lambda: boxwood.collide(bvh, bvh, T, False, 1), number=n, repeat=5)) / n
            other = min(timeit.repeat(theirs, number=n, repeat=5)) / n
            print(f"{args.mesh}, {shift:g} diagonals apart: boxwood {ours * 1e6:.2f} us (positional {positional * 1e6:.2f} us), "
                  f"fcl {other * 1e6:.2f} us, fcl / boxwood {other / ours:.2f}")


if __name__ == "__main__":
    main()
