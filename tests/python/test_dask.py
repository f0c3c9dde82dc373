"""boxwood.dask on a two-process LocalCluster against the single-process call; the BVH is loaded once per
worker however many blocks there are."""
from __future__ import annotations

import numpy as np
import pytest

import boxwood
from conftest import GENERATED, random_rays, required_modules


def _dask():
    return required_modules("dask.array", "distributed")


def test_threaded_scheduler_matches_the_direct_call():
    da, _ = _dask()
    import boxwood.dask as bd

    V, F = GENERATED["soup"](3000)
    bvh = boxwood.BVH(V, F)
    o, d = random_rays(V, 5000, seed=1)
    expect = bvh.intersect(o, d)
    got = bd.intersect(bvh, da.from_array(o, chunks=(700, 3)), da.from_array(d, chunks=(900, 3)))
    import dask

    with dask.config.set(scheduler="threads"):
        t, prim = dask.compute(got["t"], got["prim_id"])
    assert np.array_equal(t, expect.t) and np.array_equal(prim, expect.prim_id) and t.dtype == np.float32
    rays = da.from_array(np.concatenate([o, d], 1), chunks=(1000, 6))
    assert np.array_equal(bd.occluded(bvh, rays).compute(scheduler="sync"), bvh.occluded(o, d))


def test_local_cluster_two_processes_ship_the_bvh_once_per_worker():
    da, distributed = _dask()
    import boxwood.dask as bd

    V, F = GENERATED["terrain"]()
    bvh = boxwood.BVH(V.astype(np.float64), F, quality="high")
    o, d = random_rays(V, 20000, seed=2)
    expect = bvh.intersect(o, d)
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None,
                                  silence_logs=40) as cluster, distributed.Client(cluster) as client:
        got = bd.intersect(bvh, da.from_array(o, chunks=(1000, 3)), da.from_array(d, chunks=(1000, 3)))
        t, prim, u = client.compute([got["t"], got["prim_id"], got["u"]], sync=True)
        occ = bd.occluded(bvh, da.from_array(np.concatenate([o, d], 1), chunks=(2500, 6))).compute()
        loads = client.run(lambda: __import__("boxwood.dask").dask.loads)
    assert np.array_equal(t, expect.t) and np.array_equal(prim, expect.prim_id) and np.array_equal(u, expect.u)
    assert t.dtype == np.float64
    assert np.array_equal(occ, bvh.occluded(o, d))
    # 20 + 8 blocks, two queries, one scatter each: at most one load per worker per query.
    assert len(loads) == 2 and all(1 <= n <= 2 for n in loads.values()), loads
