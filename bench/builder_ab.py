"""Diffuse rays on trees from different builders, measured A/B: interleaved rounds, medians, one run.

    .venv/bin/python bench/builder_ab.py [--rounds 15] [--meshes sponza_dabrovic,sponza_crytek,sibenik,conference]
        [--recipes binned_sah,spatial_split,binned_sah+reinsertion]

Each recipe is BUILDER or BUILDER+OPTIMIZER, with @greedy or @optimal for the wide form's cut (default: the
builder's, see boxwood.BVH's wide_cut). For every mesh, every tree traces the protocol's diffuse rays
(docs/BENCHMARK_PROTOCOL.md: one cosine-weighted bounce per hit of the 1024x1024 camera) on 1 thread and on
all; the trees take turns within each round, so that the machine's drift falls on all of them alike. Each
tree's hits are checked against the first recipe's before anything is timed (ties on shared edges allowed:
the same t). Prints SAH cost and Mrays/s per recipe and each one's ratio to the first.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time
from pathlib import Path

import numpy as np

import boxwood
from boxwood import meshio, workloads
from boxwood.cli import _tie_tolerant_disagreement  # the check bench --builders makes across builders

SCENES = Path(os.environ.get("BOXWOOD_SCENES", Path(__file__).resolve().parents[2] / "shared" / "scenes"))


def parse_recipe(text: str) -> tuple[str, str | None, str | None]:
    """BUILDER[+OPTIMIZER][@WIDE_CUT] -> (builder, optimizer or None, wide_cut or None)."""
    text, _, cut = text.partition("@")
    builder, _, optimizer = text.partition("+")
    return builder, optimizer or None, cut or None


def measure(vertices: np.ndarray, faces: np.ndarray, recipes: list[str], rounds: int) -> list[dict]:
    lo, hi = workloads.bounds(vertices)
    camera = workloads.camera_rays(lo, hi, 1024, 1024)
    trees = []
    for text in recipes:
        builder, optimizer, cut = parse_recipe(text)
        trees.append(boxwood.BVH(vertices, faces, builder=builder, optimize=optimizer, wide_cut=cut))
    origins, directions, _ = workloads.diffuse_rays(vertices, faces, *camera, trees[0].intersect(*camera))
    reference = trees[0].intersect(origins, directions)
    for text, bvh in zip(recipes, trees):
        problem = _tie_tolerant_disagreement(bvh.intersect(origins, directions), reference)
        if problem:
            raise SystemExit(f"builder_ab: {text}: {problem}")
    times: dict[tuple[int, int | None], list[float]] = {(k, t): [] for k in range(len(trees)) for t in (1, None)}
    for _ in range(rounds):
        for threads in (1, None):
            for k, bvh in enumerate(trees):
                start = time.perf_counter()
                bvh.intersect(origins, directions, threads=threads)
                times[(k, threads)].append(time.perf_counter() - start)
    rows = []
    for k, (text, bvh) in enumerate(zip(recipes, trees)):
        rows.append({"recipe": text, "sah_cost": bvh.stats()["sah_cost"], "rays": len(origins),
                     "mrays_1": len(origins) / statistics.median(times[(k, 1)]) / 1e6,
                     "mrays_all": len(origins) / statistics.median(times[(k, None)]) / 1e6})
    return rows


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--meshes", default="sponza_dabrovic,sponza_crytek,sibenik,conference")
    parser.add_argument("--recipes", default="binned_sah,spatial_split,binned_sah+reinsertion")
    parser.add_argument("--rounds", type=int, default=15)
    args = parser.parse_args(argv)
    recipes = args.recipes.split(",")
    threads = os.cpu_count() or 1
    print(f"| mesh | diffuse rays | recipe | SAH cost | / {recipes[0]} | 1 thread Mrays/s | ratio | "
          f"{threads} threads Mrays/s | ratio |")
    print("|---|--:|---|--:|--:|--:|--:|--:|--:|")
    for name in args.meshes.split(","):
        path = SCENES / f"{name}.ply"
        if not path.exists():
            print(f"builder_ab: missing {path}", file=sys.stderr)
            return 1
        vertices, faces = meshio.load_mesh(path)
        rows = measure(vertices, faces, recipes, args.rounds)
        base = rows[0]
        for r in rows:
            print(f"| {name} | {r['rays']:,} | {r['recipe']} | {r['sah_cost']:.2f} | {r['sah_cost'] / base['sah_cost']:.3f} | "
                  f"{r['mrays_1']:.2f} | {r['mrays_1'] / base['mrays_1']:.2f}x | {r['mrays_all']:.2f} | "
                  f"{r['mrays_all'] / base['mrays_all']:.2f}x |", flush=True)
    print(f"\nmedians of {args.rounds} interleaved rounds; hits checked against {recipes[0]}'s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
