"""`boxwood render --heatmap`: the picture is the per-ray traversal cost, on a scale its legend states."""

from __future__ import annotations

import matplotlib
import numpy as np
import pytest
import trimesh
from PIL import Image

import boxwood
from boxwood import cli, render
from boxwood.workloads import bounds, camera_rays


@pytest.fixture
def sphere():
    mesh = trimesh.creation.icosphere(subdivisions=3)
    return np.asarray(mesh.vertices, np.float32), np.asarray(mesh.faces, np.int32)


def test_heatmap_pixels_are_the_rays_node_counts(sphere):
    vertices, faces = sphere
    bvh = boxwood.BVH(vertices, faces)
    width, height = 48, 32
    image = render.render(bvh, vertices, faces, width, height, mode="heatmap")
    assert image.dtype == np.uint8 and image.shape[1:] == (width, 3) and image.shape[0] > height

    origins, directions = camera_rays(*bounds(vertices), width, height, 60.0)
    cost = bvh.intersect(origins, directions, stats=True).nodes_visited.reshape(height, width)
    assert cost.max() > 0 and len(np.unique(cost)) > 3  # a sphere in front of the sky: rays differ in cost
    expected = matplotlib.colormaps[render.HEATMAP_CMAP](cost / cost.max())[..., :3]
    assert np.abs(image[:height].astype(int) - (expected * 255 + 0.5).astype(int)).max() <= 1
    # The legend strip below is not the picture: it holds the white background and the bar.
    assert (image[height:] == 255).all(axis=2).mean() > 0.3


def test_heatmap_of_primitives_tested_differs_from_nodes(sphere):
    vertices, faces = sphere
    bvh = boxwood.BVH(vertices, faces)
    nodes = render.render(bvh, vertices, faces, 32, 32, mode="heatmap")
    prims = render.render(bvh, vertices, faces, 32, 32, mode="heatmap", heatmap_cost="prims")
    assert nodes.shape == prims.shape and not np.array_equal(nodes[:32], prims[:32])
    with pytest.raises(ValueError, match="heatmap cost"):
        render.render(bvh, vertices, faces, 8, 8, mode="heatmap", heatmap_cost="bytes")


def test_heatmap_image_rejects_bad_costs():
    with pytest.raises(ValueError, match=r"\(H, W\)"):
        render.heatmap_image(np.zeros(5), "x")
    flat = render.heatmap_image(np.zeros((4, 100), np.uint32), "nothing")  # all-zero costs: no division by zero
    assert flat.shape[1] == 100 and np.isfinite(flat).all()


def test_cli_heatmap_writes_a_png(tmp_path, capsys):
    mesh = tmp_path / "box.ply"
    trimesh.creation.box().export(mesh)
    out = tmp_path / "heat.png"
    status = cli.main(["render", str(mesh), "--heatmap", "-o", str(out), "--width", "40", "--height", "30",
                       "--builder", "lbvh"])
    assert status == 0 and "heatmap" in capsys.readouterr().out
    with Image.open(out) as picture:
        assert picture.size[0] == 40 and picture.size[1] > 30
