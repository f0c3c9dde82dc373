"""The pool: set_num_threads / get_num_threads / threads(n), resizing while queries run, and queries on one
BVH from many Python threads at once agreeing with sequential ones."""
from __future__ import annotations

import os
import threading

import numpy as np
import pytest

import boxwood
from conftest import GENERATED, random_rays


@pytest.fixture(autouse=True)
def _restore_pool():
    before = boxwood.get_num_threads()
    yield
    boxwood.set_num_threads(before)


def test_set_get_and_context_manager():
    boxwood.set_num_threads(3)
    assert boxwood.get_num_threads() == 3
    with boxwood.threads(1):
        assert boxwood.get_num_threads() == 1
        with boxwood.threads(2):
            assert boxwood.get_num_threads() == 2
        assert boxwood.get_num_threads() == 1
    assert boxwood.get_num_threads() == 3
    boxwood.set_num_threads(None)
    assert boxwood.get_num_threads() == (os.cpu_count() or 1)
    boxwood.set_num_threads(0)
    assert boxwood.get_num_threads() == (os.cpu_count() or 1)
    for bad in (-1, 1.5, "2", True):
        with pytest.raises(ValueError):
            boxwood.set_num_threads(bad)
    with pytest.raises(RuntimeError), boxwood.threads(2):  # restored even when the block raises
        raise RuntimeError
    assert boxwood.get_num_threads() == (os.cpu_count() or 1)


def test_results_do_not_depend_on_the_pool_size():
    V, F = GENERATED["soup"](5000)
    o, d = random_rays(V, 6000, seed=2)
    with boxwood.threads(1):
        bvh1 = boxwood.BVH(V, F)
        one = bvh1.intersect(o, d)
        assert bvh1.stats()["threads"] == 1
    with boxwood.threads(5):  # more threads than cores is allowed
        bvh5 = boxwood.BVH(V, F)
        five = bvh5.intersect(o, d, threads=3)
        assert bvh5.stats()["threads"] == 5
    assert bvh1.stats()["sah_cost"] == bvh5.stats()["sah_cost"]
    assert np.array_equal(one.t, five.t) and np.array_equal(one.prim_id, five.prim_id)


def test_many_python_threads_on_one_bvh_while_the_pool_is_resized():
    V, F = GENERATED["soup"](8000)
    bvh = boxwood.BVH(V, F, dtype=np.float64)
    o, d = random_rays(V, 4000, seed=9)
    expect = bvh.intersect(o, d, threads=1)
    expect_occ = bvh.occluded(o, d, threads=1)
    errors: list[str] = []
    stop = threading.Event()

    def query(i):
        for k in range(6):
            h = bvh.intersect(o, d, threads=None if k % 2 else 2, want_normal=k == 3)
            occ = bvh.occluded(o, d)
            if not (np.array_equal(h.t, expect.t) and np.array_equal(h.prim_id, expect.prim_id)
                    and np.array_equal(occ, expect_occ)):
                errors.append(f"thread {i} pass {k} differs")

    def resize():
        sizes = [1, 4, 2, 3]
        k = 0
        while not stop.is_set():
            boxwood.set_num_threads(sizes[k % len(sizes)])
            k += 1

    workers = [threading.Thread(target=query, args=(i,)) for i in range(6)]
    resizer = threading.Thread(target=resize)
    resizer.start()
    for w in workers:
        w.start()
    for w in workers:
        w.join()
    stop.set()
    resizer.join()
    assert not errors, errors


def test_builds_from_many_threads_at_once():
    V, F = GENERATED["terrain"]()
    expect = boxwood.BVH(V, F, threads=1).stats()["sah_cost"]
    costs = [None] * 4

    def build(i):
        costs[i] = boxwood.BVH(V, F).stats()["sah_cost"]

    ts = [threading.Thread(target=build, args=(i,)) for i in range(4)]
    for t in ts:
        t.start()
    for t in ts:
        t.join()
    assert costs == [expect] * 4
