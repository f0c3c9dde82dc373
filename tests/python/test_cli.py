"""`boxwood bench` and `boxwood render`, and the render module behind the latter."""

from __future__ import annotations

import json

import numpy as np
import pytest
import trimesh
from PIL import Image

import boxwood
from boxwood import cli, render


@pytest.fixture
def bvh_class():
    return boxwood.BVH


@pytest.fixture
def small_mesh(tmp_path):
    path = tmp_path / "sphere.ply"
    trimesh.creation.icosphere(subdivisions=1).export(path)
    return str(path)


def test_bench_prints_the_table(bvh_class, small_mesh, tmp_path, capsys):
    report = tmp_path / "bench.json"
    status = cli.main(["bench", small_mesh, "--width", "64", "--height", "64", "--repeats", "1", "--json", str(report)])
    out = capsys.readouterr().out
    assert status == 0
    assert "sphere.ply" in out and "triangles  80" in out
    for word in ("build", "SAH cost", "nodes", "leaves", "max depth", "bytes", "cpu", "threads"):
        assert word in out
    table = [line for line in out.splitlines() if line.startswith("|")]
    assert len(table) == 2 + 4  # header, rule, camera and diffuse x closest-hit and any-hit
    assert table[2].split("|")[1].strip() == "camera" and "4,096" in table[2]
    rates = [float(line.split("|")[column]) for line in table[2:] for column in (4, 5)]
    assert all(rate > 0 for rate in rates)

    numbers = json.loads(report.read_text())
    assert numbers["triangles"] == 80 and numbers["camera"] == {"width": 64, "height": 64}
    assert set(numbers["build_ms"]) == {"1", "all"} and numbers["build_ms"]["1"] > 0
    camera = numbers["workloads"]["camera"]
    assert camera["rays"] == 4096 and 0 < camera["hits"] < 4096
    assert numbers["workloads"]["diffuse"]["rays"] == camera["hits"]
    assert camera["closest_hit"]["check"] == "ok" and camera["any_hit"]["check"] == "ok"
    assert camera["mean_prims_tested"] > 0 and camera["mean_nodes_visited"] > 0
    assert {"sah_cost", "nodes", "leaves", "max_depth", "bytes"} <= set(numbers["bvh"])


def test_bench_default_scene(bvh_class, capsys):
    assert cli.main(["bench", "--width", "32", "--height", "32", "--repeats", "1"]) == 0
    assert "default scene (generated)" in capsys.readouterr().out


class _WrongOcclusion(boxwood.BVH):
    """A deliberately broken BVH: its any-hit answer is always 'not occluded'."""

    def occluded(self, origins, directions, tmin=0.0, tmax=np.inf, threads=None):
        return np.zeros(len(origins), dtype=bool)


def test_bench_withholds_figures_that_fail_the_check(monkeypatch, small_mesh, capsys):
    monkeypatch.setattr(boxwood, "BVH", _WrongOcclusion, raising=False)
    status = cli.main(["bench", small_mesh, "--width", "32", "--height", "32", "--repeats", "1"])
    captured = capsys.readouterr()
    assert status == 1
    assert "check failed: camera any-hit" in captured.err
    # Diffuse rays leave a convex sphere, so "never occluded" is right for them and only the camera row is withheld.
    camera_any_hit = next(line for line in captured.out.splitlines() if "camera" in line and "any-hit" in line)
    assert camera_any_hit.split("|")[4].strip() == "-" and camera_any_hit.split("|")[5].strip() == "-"


@pytest.mark.parametrize("mode", [m for m in render.MODES if m != "heatmap"])  # heatmap: test_heatmap.py
def test_render_writes_a_png(bvh_class, small_mesh, tmp_path, mode, capsys):
    out = tmp_path / f"{mode}.png"
    status = cli.main(["render", small_mesh, "-o", str(out), "--width", "48", "--height", "32", "--mode", mode])
    assert status == 0 and str(out) in capsys.readouterr().out
    with Image.open(out) as picture:
        assert picture.format == "PNG" and picture.size == (48, 32) and picture.mode == "RGB"
        pixels = np.asarray(picture)
    corner, middle = pixels[0, 0].astype(int), pixels[16, 24].astype(int)
    assert np.abs(corner - middle).sum() > 30, "the sphere stands out from the background"
    assert len(np.unique(pixels.reshape(-1, 3), axis=0)) > 20, "shaded, not flat"


def test_render_function(bvh_class):
    mesh = trimesh.creation.box()
    vertices, faces = mesh.vertices.astype(np.float32), mesh.faces.astype(np.int32)
    bvh = bvh_class(vertices, faces)
    image = render.render(bvh, vertices, faces, 40, 30, mode="ao", samples=4)
    assert image.shape == (30, 40, 3) and image.dtype == np.uint8
    assert np.array_equal(image, render.render(bvh, vertices, faces, 40, 30, mode="ao", samples=4))
    normals = render.render(bvh, vertices, faces, 40, 30, mode="normals")
    # The box's faces are axis-aligned, so a hit pixel has exactly one non-zero channel; the protocol's corner view
    # shows three faces, one per axis. Background pixels have all three channels lit.
    lit = (normals > 0).sum(axis=2)
    assert set(np.unique(lit)) == {1, 3}
    assert set(np.argmax(normals[lit == 1], axis=1)) == {0, 1, 2}
    with pytest.raises(ValueError, match="unknown render mode"):
        render.render(bvh, vertices, faces, 4, 4, mode="phong")


def test_save_png_rejects_bad_images(tmp_path):
    with pytest.raises(ValueError):
        render.save_png(np.zeros((4, 4), dtype=np.uint8), tmp_path / "x.png")
    with pytest.raises(ValueError):
        render.save_png(np.zeros((4, 4, 3), dtype=np.float32), tmp_path / "x.png")


@pytest.mark.parametrize("command", ["bench", "render"])
def test_bad_mesh_path_exits_2_without_traceback(tmp_path, command, capsys):
    missing = tmp_path / "nope.obj"
    argv = [command, str(missing)] + (["-o", str(tmp_path / "x.png")] if command == "render" else [])
    assert cli.main(argv) == 2
    err = capsys.readouterr().err
    assert str(missing) in err and "Traceback" not in err


def test_corrupt_mesh_exits_2(tmp_path, capsys):
    corrupt = tmp_path / "bad.ply"
    corrupt.write_bytes(b"ply\nthis is not a ply header\n")
    assert cli.main(["bench", str(corrupt)]) == 2
    assert str(corrupt) in capsys.readouterr().err


def test_unwritable_output_exits_2(bvh_class, small_mesh, tmp_path, capsys):
    out = tmp_path / "no" / "such" / "dir" / "x.png"
    assert cli.main(["render", small_mesh, "-o", str(out), "--width", "8", "--height", "8"]) == 2
    assert "Traceback" not in capsys.readouterr().err


@pytest.mark.parametrize(
    "argv, status", [([], 2), (["bench", "--width", "0"], 2), (["bench", "--repeats", "x"], 2),
                     (["render"], 2), (["frobnicate"], 2), (["--help"], 0)]
)
def test_usage(argv, status, capsys):
    assert cli.main(argv) == status


def test_render_with_an_explicit_camera_inside_a_box(tmp_path):
    # An open box seen from inside: every pixel hits a wall, so no sky colour may remain.
    box = trimesh.creation.box(extents=(4, 4, 4))
    path = tmp_path / "room.ply"
    box.export(path)
    out = tmp_path / "inside.png"
    status = cli.main(["render", str(path), "-o", str(out), "--width", "40", "--height", "30", "--mode", "normals",
                       "--eye", "0", "0", "0", "--target", "1", "0.2", "0.1", "--fov", "90"])
    assert status == 0
    img = np.asarray(Image.open(out))
    assert img.shape == (30, 40, 3)
    sky = np.asarray(render.render(boxwood.BVH(box.vertices, box.faces), box.vertices, box.faces, 40, 30,
                                   mode="normals", eye=(0, 0, 20), target=(0, 0, 30)))
    assert not np.array_equal(img, sky)  # looking away from the box shows only sky
    assert len(np.unique(sky.reshape(-1, 3), axis=0)) > 1  # (the sky is a gradient)
    # Inside, the walls seen are the +x wall mostly: normals mode colours by |n|, so red dominates.
    assert img[..., 0].mean() > img[..., 2].mean()


def test_render_rejects_a_degenerate_camera(tmp_path, small_mesh, capsys):
    status = cli.main(["render", small_mesh, "-o", str(tmp_path / "x.png"), "--eye", "1", "1", "1",
                       "--target", "1", "1", "1"])
    assert status == 2 and "camera" in capsys.readouterr().err
