"""Quick shaded pictures of a mesh through a BVH, to see at a glance that a build and its traversal are right.

By default the camera is the benchmark protocol's (see `workloads.camera_rays`), so a picture shows exactly what the
camera workload traces; an explicit eye and target show interiors. Two modes:

- "ao": ambient occlusion (the fraction of cosine-weighted rays that escape within a radius) times a headlight
  term, which reads shape well on scans (dragon) and on interiors (Sponza) without any light set-up;
- "normals": the absolute value of the geometric normal as RGB (so winding does not matter), which shows every
  facet; a wrong primitive id shows up as a facet of the wrong colour;
- "heatmap": the traversal cost of each camera ray (BVH nodes visited, or primitives tested) on a colour scale with
  a legend below the picture, so a person can see where a tree is weak: long thin triangles, overlapping boxes,
  rays grazing a surface.
"""

from __future__ import annotations

import os

import numpy as np

from .workloads import (EYE_DIRECTION, EYE_DISTANCE, bounds, camera_rays, cosine_directions, hit_frames,
                        offset_epsilon, pinhole_rays)

__all__ = ["render", "save_png", "MODES"]

MODES = ("ao", "normals", "heatmap")
HEATMAP_COSTS = ("nodes", "prims")  # what a heatmap pixel counts: nodes visited or primitives tested
HEATMAP_CMAP = "inferno"  # perceptually uniform and readable in grey: dark = cheap, bright = expensive
# Occlusion range as a fraction of the box diagonal: long enough to darken creases and corners, short enough that
# a cluttered scene (the default one) is not dark all over.
AO_RADIUS = 0.05
ALBEDO = np.array([0.85, 0.82, 0.76])  # a warm grey, easier on the eye than pure white
SKY_TOP, SKY_BOTTOM = np.array([0.45, 0.55, 0.70]), np.array([0.88, 0.89, 0.91])
HEADLIGHT = 0.7  # share of the AO shade that depends on the angle to the eye; the rest is flat ambient


def render(
    bvh,
    vertices: np.ndarray,
    faces: np.ndarray,
    width: int = 1024,
    height: int = 1024,
    mode: str = "ao",
    samples: int = 8,
    threads: int | None = None,
    seed: int = 0,
    eye=None,
    target=None,
    fov_deg: float = 60.0,
    heatmap_cost: str = "nodes",
) -> np.ndarray:
    """Render the mesh that `bvh` was built over as an (height, width, 3) uint8 RGB image.

    `samples` is the number of occlusion rays per hit pixel in "ao" mode (ignored for "normals"); their directions
    come from np.random.default_rng(seed), so a picture is reproducible. The camera is the protocol's unless `eye`
    is given (then it looks at `target`, by default the box centre, with a `fov_deg` field of view): interiors such
    as Sponza need an eye inside.

    In "heatmap" mode the image is taller than `height`: the picture of per-ray cost (`heatmap_cost`: "nodes" for
    BVH nodes visited, "prims" for primitives tested) is followed by a legend strip.
    """
    if heatmap_cost not in HEATMAP_COSTS:
        raise ValueError(f"unknown heatmap cost {heatmap_cost!r}; expected one of {', '.join(HEATMAP_COSTS)}")
    if mode not in MODES:
        raise ValueError(f"unknown render mode {mode!r}; expected one of {', '.join(MODES)}")
    if samples < 1:
        raise ValueError(f"samples must be at least 1, got {samples}")
    lo, hi = bounds(vertices)
    if eye is None and target is None:
        origins, directions = camera_rays(lo, hi, width, height, fov_deg)
    else:
        centre = (np.asarray(lo, np.float64) + hi) / 2
        if eye is None:
            eye = centre + EYE_DIRECTION * np.linalg.norm(np.asarray(hi, np.float64) - lo) / 2 * EYE_DISTANCE
        origins, directions = pinhole_rays(eye, centre if target is None else target, width, height, fov_deg)
    if mode == "heatmap":
        hits = bvh.intersect(origins, directions, threads=threads, stats=True)
        cost = hits.nodes_visited if heatmap_cost == "nodes" else hits.prims_tested
        label = "BVH nodes visited per ray" if heatmap_cost == "nodes" else "triangles tested per ray"
        return heatmap_image(cost.reshape(height, width), label)
    hits = bvh.intersect(origins, directions, threads=threads)
    index, points, normals = hit_frames(vertices, faces, origins, directions, hits)

    rows = np.linspace(0, 1, height)[:, None, None]
    image = np.broadcast_to((1 - rows) * SKY_TOP + rows * SKY_BOTTOM, (height, width, 3)).reshape(-1, 3).copy()
    # |cos| between the view ray and the normal: a light at the eye, so surfaces seen edge-on go dark.
    headlight = np.abs(np.einsum("ij,ij->i", normals, directions[index]))
    if mode == "normals":
        colour = np.abs(normals) * (0.6 + 0.4 * headlight)[:, None]
    else:
        visible = _ambient_occlusion(bvh, points, normals, lo, hi, samples, threads, seed)
        colour = ALBEDO * (visible * (1 - HEADLIGHT + HEADLIGHT * headlight))[:, None]
    image[index] = colour
    # Written as display values with no gamma curve: a gamma would lift the mid-tones and wash out the occlusion.
    return (np.clip(image, 0, 1) * 255 + 0.5).astype(np.uint8).reshape(height, width, 3)


def heatmap_image(cost: np.ndarray, label: str, cmap: str = HEATMAP_CMAP) -> np.ndarray:
    """An (H, W) array of per-pixel costs as an RGB uint8 image of the same width with a labelled colour bar below.

    The scale runs linearly from 0 to the largest cost (so pictures of two trees of one mesh compare by their
    legends); the picture keeps one pixel per ray.
    """
    import matplotlib  # deferred: only heatmaps need it

    matplotlib.use("Agg", force=False)
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    cost = np.asarray(cost)
    if cost.ndim != 2 or cost.size == 0:
        raise ValueError(f"expected a non-empty (H, W) cost array, got shape {cost.shape}")
    height, width = cost.shape
    top = max(1.0, float(cost.max()))
    colours = matplotlib.colormaps[cmap](cost / top)[..., :3]
    picture = (colours * 255 + 0.5).astype(np.uint8)

    # The legend is drawn by matplotlib at the picture's width, then stacked under the untouched picture.
    dpi = 100
    strip = max(80, width // 8)
    figure = Figure(figsize=(width / dpi, strip / dpi), dpi=dpi, facecolor="white")
    axes = figure.add_axes((0.05, 0.62, 0.9, 0.2))
    scale = matplotlib.cm.ScalarMappable(norm=matplotlib.colors.Normalize(0, top), cmap=cmap)
    bar = figure.colorbar(scale, cax=axes, orientation="horizontal")
    fontsize = max(6, min(12, width // 80))
    bar.ax.tick_params(labelsize=fontsize)
    mean = float(cost.mean())
    bar.set_label(f"{label} (mean {mean:.1f}, max {int(cost.max())})", fontsize=fontsize)
    canvas = FigureCanvasAgg(figure)
    canvas.draw()
    legend = np.asarray(canvas.buffer_rgba())[..., :3]
    return np.concatenate([picture, legend[:, :width]], axis=0)


def _ambient_occlusion(bvh, points, normals, lo, hi, samples, threads, seed) -> np.ndarray:
    """Fraction of `samples` cosine-weighted rays per point that escape within AO_RADIUS of the diagonal."""
    origins = (points + offset_epsilon(lo, hi) * normals).astype(np.float32)
    radius = AO_RADIUS * float(np.linalg.norm(hi - lo))
    rng = np.random.default_rng(seed)
    escaped = np.zeros(len(points))
    # One batch per sample keeps memory at one ray per pixel instead of `samples` rays per pixel.
    for _ in range(samples):
        directions = cosine_directions(normals, rng).astype(np.float32)
        escaped += ~np.asarray(bvh.occluded(origins, directions, tmax=radius, threads=threads))
    return escaped / samples


def save_png(image: np.ndarray, path: str | os.PathLike) -> None:
    """Write an (height, width, 3) uint8 image as PNG."""
    from PIL import Image  # deferred: only the render command needs Pillow

    image = np.asarray(image)
    if image.ndim != 3 or image.shape[2] != 3 or image.dtype != np.uint8:
        raise ValueError(f"expected an (H, W, 3) uint8 image, got {image.shape} {image.dtype}")
    Image.fromarray(image, "RGB").save(os.fspath(path), format="PNG")
