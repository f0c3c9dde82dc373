"""BVH files: save/load, to_bytes/from_bytes, pickling; loaded trees trace exactly like the original; damaged
files raise ValueError naming the field."""
from __future__ import annotations

import mmap
import pickle
import struct

import numpy as np
import pytest

import boxwood
from conftest import GENERATED, load_shared, random_rays, shared_mesh_names


def _same(a, b, o, d):
    ha, hb = a.intersect(o, d, want_normal=True), b.intersect(o, d, want_normal=True)
    for k in ("t", "prim_id", "u", "v"):
        assert np.array_equal(getattr(ha, k), getattr(hb, k)), k
    np.testing.assert_array_equal(ha.normal, hb.normal)
    assert np.array_equal(a.occluded(o, d), b.occluded(o, d))


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
@pytest.mark.parametrize("builder", ["binned_sah", "ploc"])
def test_every_route_round_trips_exactly(tmp_path, dtype, builder):
    V, F = GENERATED["soup"](3000)
    bvh = boxwood.BVH(V.astype(dtype), F, builder, max_leaf_size=4)
    o, d = random_rays(V, 2000, seed=1)
    path = tmp_path / "soup.bvh"
    bvh.save(path)
    data = bvh.to_bytes()
    assert path.read_bytes() == data and data[:8] == b"BXWDBVH\0"
    with open(path, "rb") as f, mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_READ) as m:
        from_mmap = boxwood.BVH.from_bytes(m)
    routes = [boxwood.load(path), boxwood.load(str(path)), boxwood.BVH.from_bytes(data),
              boxwood.BVH.from_bytes(bytearray(data)), boxwood.BVH.from_bytes(np.frombuffer(data, np.uint8)),
              from_mmap, pickle.loads(pickle.dumps(bvh))]
    before = bvh.stats()
    for back in routes:
        assert back.dtype == dtype and len(back) == len(bvh)
        _same(bvh, back, o, d)
        s = back.stats()
        for key in ("builder", "optimizer", "sah_cost", "nodes", "max_leaf_size", "build_ms", "bytes", "dtype"):
            assert s[key] == before[key], key
        assert back.to_bytes() == data  # saving a loaded tree gives the same file


@pytest.mark.parametrize("name", shared_mesh_names()[:2])
def test_shared_mesh_round_trip(tmp_path, name):
    V, F = load_shared(name)
    bvh = boxwood.BVH(V, F, quality="high")
    bvh.save(tmp_path / "m.bvh")
    back = boxwood.load(tmp_path / "m.bvh")
    o, d = random_rays(V, 3000, seed=2)
    _same(bvh, back, o, d)
    assert back.stats()["optimizer"] == "reinsertion"


def test_damaged_files_raise_value_error_naming_the_field(tmp_path):
    V, F = GENERATED["sphere"](2)
    data = bytearray(boxwood.BVH(V, F).to_bytes())
    with pytest.raises(ValueError, match="magic"):
        boxwood.BVH.from_bytes(b"not a bvh file at all")
    with pytest.raises(ValueError, match="magic"):
        boxwood.BVH.from_bytes(b"")
    for cut in (4, 10, 30, 60, 100, 127):
        with pytest.raises(ValueError, match="truncated"):
            boxwood.BVH.from_bytes(data[:cut])
    with pytest.raises(ValueError, match="file_bytes"):
        boxwood.BVH.from_bytes(data[:-1])
    rng = np.random.default_rng(0)
    for at in rng.integers(128, len(data), 50):
        bad = bytearray(data)
        bad[at] ^= 0x10
        with pytest.raises(ValueError, match="checksum|invalid|truncated"):
            boxwood.BVH.from_bytes(bad)
    newer = bytearray(data)
    newer[8:12] = struct.pack("<I", 3)
    with pytest.raises(ValueError, match="version.*newer"):
        boxwood.BVH.from_bytes(newer)
    (tmp_path / "bad.bvh").write_bytes(bytes(data[:200]))
    with pytest.raises(ValueError, match="truncated"):
        boxwood.load(tmp_path / "bad.bvh")
    with pytest.raises(OSError):
        boxwood.load(tmp_path / "missing.bvh")
    with pytest.raises(OSError):
        boxwood.BVH(V, F).save(tmp_path / "no" / "such" / "dir.bvh")
    with pytest.raises(TypeError):
        boxwood.BVH.from_bytes("a str is not bytes")


def test_a_file_whose_metadata_is_not_ours_still_loads():
    """A file saved by C++ (save_mesh_bvh with its own metadata) loads; its recipe is reported unknown."""
    V, F = GENERATED["sphere"](2)
    bvh = boxwood.BVH(V, F)
    data = bvh._impl.to_bytes("written by some C++ program")
    back = boxwood.BVH.from_bytes(data)
    assert back.stats()["builder"] == "unknown"
    o, d = random_rays(V, 200, seed=3)
    _same(bvh, back, o, d)
