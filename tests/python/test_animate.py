"""`boxwood bench --animate` (python/boxwood/animate.py): sequences, strategies, report, and the CLI's checks."""

from __future__ import annotations

import json

import numpy as np
import pytest
import trimesh

import boxwood
from boxwood import animate, cli, workloads

FRAMES = 3


@pytest.fixture(scope="module")
def blob():
    return animate.generated_mesh(seed=3)


@pytest.fixture
def blob_file(tmp_path, blob):
    path = tmp_path / "blob.ply"
    trimesh.Trimesh(*blob, process=False).export(path)
    return str(path)


def _check_report(report: dict, frames: int) -> None:
    assert set(report["sequences"]) == set(animate.SEQUENCES)
    assert report["ray_frames"][0] == 1 and report["ray_frames"][-1] == frames
    for name, entry in report["sequences"].items():
        expected = {animate.SCENE_STRATEGY} if name == "instances" else set(animate.STRATEGIES)
        assert set(entry["strategies"]) == expected, name
        for strategy, data in entry["strategies"].items():
            assert data["check"] == "ok", (name, strategy, data["check"])
            assert [r["frame"] for r in data["frames"]] == list(range(1, frames + 1))
            assert all(r["update_ms"] > 0 and r["total_ms"] > 0 for r in data["frames"]), (name, strategy)
            measured = [r for r in data["frames"] if "mrays_per_s" in r]
            assert [r["frame"] for r in measured] == report["ray_frames"]
            assert all(r["mrays_per_s"] > 0 and r["rays"] > 0 for r in measured)
            summary = data["summary"]
            assert summary["update_ms_max"] >= summary["update_ms_median"] > 0
            assert summary["total_ms_mean"] > summary["update_ms_mean"]  # the ray budget costs something
            assert sum(summary["actions"].values()) == frames
            if name != "instances":
                assert set(summary["actions"]) <= set(animate.ACTIONS)
                if strategy == "policy":  # its full rebuilds by builder: those kept are its "rebuild" frames
                    kept = sum(n for label, n in summary["rebuilds"].items() if not label.endswith("discarded"))
                    assert kept == summary["actions"].get("rebuild", 0)
                assert set(summary["rebuilds"]) <= {"own", "fast", "own discarded", "fast discarded"}
                assert summary["sah_cost_first"] > 0 and summary["sah_cost_last"] > 0
                assert summary["sah_ratio_to_rebuilt_last"] > 0
        if name != "instances":
            strategies = entry["strategies"]
            assert strategies["refit"]["summary"]["actions"] == {"refit": frames}
            assert strategies["rebuild"]["summary"]["actions"] == {"rebuild": frames}
            # The rebuild strategy builds exactly the tree the ratio is taken against.
            assert strategies["rebuild"]["summary"]["sah_ratio_to_rebuilt_last"] == pytest.approx(1.0)
            reports = [r["update_report"] for r in strategies["policy"]["frames"]]
            assert [r["action"] for r in reports] == [r["action"] for r in strategies["policy"]["frames"]]
    verdict = report["target"]
    assert set(verdict["sequences"]) == {"deform", "explode"} and isinstance(verdict["target_met"], bool)
    for row in verdict["sequences"].values():
        best = min(row["refit_total_ms"], row["rebuild_total_ms"])
        assert row["policy_at_most_best_fixed"] == (row["policy_total_ms"] <= best)


def test_cli_animate_writes_every_sequence_and_strategy(blob_file, tmp_path, capsys):
    out = tmp_path / "animate.json"
    status = cli.main(["bench", "--animate", blob_file, "--frames", str(FRAMES), "--ray-every", "2", "--rays", "400",
                       "--width", "48", "--height", "48", "--instances", "12", "--repeats", "1", "--json", str(out)])
    printed = capsys.readouterr().out
    assert status == 0
    for name in animate.SEQUENCES:
        assert f"### {name}: blob.ply" in printed
    assert printed.count("| policy ") == 2 and "TLAS rebuild (set_transform + commit)" in printed
    assert "Target (issue 6" in printed and "as measured" in printed
    report = json.loads(out.read_text())
    assert report["command"].startswith("boxwood bench --animate") and "--frames 3" in report["command"]
    assert report["camera"] == {"width": 48, "height": 48} and report["ray_budget"] == 10**6
    _check_report(report, FRAMES)


def test_module_api(blob):
    meshes = [("a", *blob), ("b", *animate.generated_mesh(seed=4, rings=12, segments=20))]
    sequences = {"deform": animate.Deform("a", *blob), "explode": animate.Explode("a", *blob),
                 "instances": animate.Instances(meshes, 20)}
    ticks = []
    report = animate.benchmark(sequences, frames=4, ray_every=3, rays=300, ray_budget=10**5, repeats=2,
                               camera_size=(40, 40), progress=ticks.append)
    assert ticks == ["deform"] * 4 + ["explode"] * 4 + ["instances"] * 4
    assert report["ray_frames"] == [1, 3, 4]
    _check_report(report, 4)
    text = animate.format_report(report)
    rows = [line.split("|")[1].strip() for line in text.splitlines() if line.startswith("| ")]
    assert rows.count("refit") == 2 and rows.count("policy") == 2 and animate.summary_line(report) in text
    with pytest.raises(ValueError):
        animate.benchmark(sequences, frames=0)


def _rays_at(vertices: np.ndarray, faces: np.ndarray, n: int = 64, seed: int = 5):
    """Rays from outside the box aimed at points well inside random triangles, so that most of them hit and
    none grazes an edge."""
    rng = np.random.default_rng(seed)
    lo, hi = workloads.bounds(vertices)
    origins = (lo + hi) / 2 + rng.standard_normal((n, 3)) * np.linalg.norm(hi - lo)
    weights = rng.dirichlet([4.0, 4.0, 4.0], n)
    targets = np.einsum("kj,kji->ki", weights, vertices.astype(np.float64)[faces[rng.integers(0, len(faces), n)]])
    return origins.astype(np.float32), (targets - origins).astype(np.float32)


@pytest.mark.parametrize("kind", ["deform", "explode"])
def test_refit_tree_hits_equal_a_fresh_tree_on_the_moved_mesh(blob, kind):
    sequence = animate.Deform("blob", *blob) if kind == "deform" else animate.Explode("blob", *blob)
    rest, moved = sequence.vertices(0.0), sequence.vertices(1.0)
    assert np.abs(moved - rest).max() > 0.1  # the mesh really moved
    tree = boxwood.BVH(rest, sequence.faces)
    origins, directions = _rays_at(moved, sequence.faces)
    before = tree.intersect(origins, directions)
    tree.refit(moved)
    fresh = boxwood.BVH(moved, sequence.faces)
    hits, expected = tree.intersect(origins, directions), fresh.intersect(origins, directions)
    assert np.count_nonzero(expected.prim_id >= 0) > 40
    np.testing.assert_array_equal(hits.prim_id, expected.prim_id)
    np.testing.assert_allclose(hits.t[expected.hit], expected.t[expected.hit], rtol=1e-5)
    assert not np.array_equal(before.prim_id, expected.prim_id)  # the rest pose's tree would have answered wrong


def test_sequences_move_as_described(blob):
    vertices, faces = blob
    deform = animate.Deform("blob", vertices, faces)
    assert np.array_equal(deform.faces, faces)
    lo, hi = workloads.bounds(vertices)
    assert deform.vertices(0.0).shape == vertices.shape and np.abs(deform.vertices(0.0) - vertices).max() > 0
    # Without the wave it is a pure twist about the long axis (the blob's y): distances from the axis and
    # heights along it are kept, and the ends turn by half a turn relative to each other at the end.
    twist = animate.Deform("blob", vertices, faces, wave_amplitude=0.0)
    np.testing.assert_allclose(twist.vertices(0.0), vertices, atol=1e-5)
    turned = twist.vertices(1.0).astype(np.float64)
    axis = twist._axes[0]
    assert abs(axis[1]) > 0.99

    def along_and_across(v):
        x = v.astype(np.float64) - twist._centre
        h = x @ axis
        return h, np.linalg.norm(x - h[:, None] * axis, axis=1)

    (h0, r0), (h1, r1) = along_and_across(vertices), along_and_across(turned)
    np.testing.assert_allclose(h1, h0, atol=1e-4)
    np.testing.assert_allclose(r1, r0, atol=1e-4)
    assert np.abs(turned - vertices).max() > 0.5

    explode = animate.Explode("blob", vertices, faces)
    assert explode.faces.shape == faces.shape and len(np.unique(explode.faces)) == 3 * len(faces)  # de-indexed
    start, end = explode.vertices(0.0).reshape(-1, 3, 3), explode.vertices(1.0).reshape(-1, 3, 3)
    np.testing.assert_allclose(start, vertices[faces], atol=1e-6)
    shift = end - start
    np.testing.assert_allclose(shift, shift[:, :1].repeat(3, axis=1), atol=1e-4)  # rigid: one translation each
    outwards = np.einsum("ij,ij->i", shift[:, 0], start.mean(axis=1) - (lo + hi) / 2)
    assert (outwards > 0).all()


def test_instances_match_the_flattened_mesh(blob):
    meshes = [("a", *blob), ("b", *animate.generated_mesh(seed=7, rings=10, segments=16))]
    sequence = animate.Instances(meshes, 9)
    transforms = sequence.transforms(0.6)
    linear = transforms[:, :, :3]
    np.testing.assert_allclose(np.einsum("kji,kjl->kil", linear, linear),
                               (sequence._scale ** 2)[:, None, None] * np.eye(3), atol=1e-9)  # similarities
    bvhs = [boxwood.BVH(v, f) for _, v, f in sequence.meshes]
    scene = boxwood.Scene()
    for k, transform in zip(sequence.mesh_of, transforms):
        scene.add(bvhs[k], transform)
    scene.commit()
    parts, offset, flat_faces = [], 0, []
    for k, transform in zip(sequence.mesh_of, transforms):
        _, v, f = sequence.meshes[k]
        parts.append(v.astype(np.float64) @ transform[:, :3].T + transform[:, 3])
        flat_faces.append(f + offset)
        offset += len(v)
    flat = np.concatenate(parts).astype(np.float32)
    origins, directions = _rays_at(flat, np.concatenate(flat_faces), 96)
    hits, expected = scene.intersect(origins, directions), boxwood.BVH(flat, np.concatenate(flat_faces)).intersect(
        origins, directions)
    np.testing.assert_array_equal(hits.hit, expected.hit)
    np.testing.assert_allclose(hits.t[expected.hit], expected.t[expected.hit], rtol=1e-4)


def test_generated_mesh_is_closed():
    vertices, faces = animate.generated_mesh(seed=1)
    assert vertices.dtype == np.float32 and faces.dtype == np.int32
    assert len(faces) == 2 * 48 * 23
    assert trimesh.Trimesh(vertices, faces, process=False).is_watertight


@pytest.mark.parametrize("arguments, words", [
    (["--frames", "0"], "--frames"),
    (["--ray-every", "-1"], "--ray-every"),
    (["--sequences", "deform,nonsense"], "--sequences"),
    (["--builders"], "--builders"),
])
def test_bad_arguments_exit_2_with_a_message(blob_file, capsys, arguments, words):
    assert cli.main(["bench", "--animate", blob_file, *arguments]) == 2
    assert words in capsys.readouterr().err
