#!/usr/bin/env bash
# Every test: the C++ suite (Release, then AddressSanitizer + UndefinedBehaviorSanitizer, then
# ThreadSanitizer on the threaded parts) and the Python suite.
source "$(dirname "${BASH_SOURCE[0]}")/setup.sh"
JOBS="${JOBS:-$(nproc)}"

echo "== C++ tests (Release) (at ${SECONDS}s)"
cmake -S . -B build/release -G Ninja -DCMAKE_BUILD_TYPE=Release >/dev/null
cmake --build build/release -j "$JOBS"
ctest --test-dir build/release --output-on-failure -j "$JOBS"

echo "== C++ tests (ASan + UBSan) (at ${SECONDS}s)"
# Sanitizer builds at -O1 with line tables only: a quarter of -O2 -g's compile time on the typed test suites,
# and still fast enough to run.
SAN_FLAGS=(-DCMAKE_BUILD_TYPE=RelWithDebInfo "-DCMAKE_CXX_FLAGS_RELWITHDEBINFO=-O1 -g1")
cmake -S . -B build/asan -G Ninja "${SAN_FLAGS[@]}" -DBOXWOOD_SANITIZE=address,undefined >/dev/null
cmake --build build/asan -j "$JOBS"
ASAN_OPTIONS=detect_leaks=1 UBSAN_OPTIONS=print_stacktrace=1 \
    ctest --test-dir build/asan --output-on-failure -j "$JOBS" -E consumer_

echo "== C++ tests (TSan: the thread pool and every test that runs one structure from several threads) (at ${SECONDS}s)"
cmake -S . -B build/tsan -G Ninja "${SAN_FLAGS[@]}" -DBOXWOOD_SANITIZE=thread >/dev/null
# One target per way threads meet: the pool itself, the parallel builders (binned SAH, LBVH, PLOC) and the
# parallel radix sort (its split into buckets sorted by separate threads) that every other builder's tasks are
# made of, the batch entry points every query shares (closest point), the pooled mesh distance (tasks sharing
# one best distance) and the winding data's parallel build, and each structure that is queried or updated from
# several threads (scene, refit, update policy, dynamic tree, wide traversal, packets, sorted batches, collide's
# pooled walks).
cmake --build build/tsan -j "$JOBS" --target test_thread_pool test_binned_sah test_lbvh test_ploc test_morton_sort \
    test_scene test_refit test_vertex_refit test_dynamic_tree test_update_policy test_wide_traverse test_closest_point test_packet \
    test_ray_order test_mesh_distance test_winding test_collide
TSAN_REGEX="ThreadPool|Parallel|BinnedSah\\.|RadixSort|Scene\\.BatchEqualsSingleAcrossThreads|RefitThreads\\."
TSAN_REGEX+="|VertexRefit\\.EqualsRefitFromTriangles|VertexRefit\\.MapFromThreadsEqualsTheSerialMap|DynamicTreeThreads\\."
TSAN_REGEX+="|UpdatePolicy\\.PartialRebuildBytesDoNotDependOnThreads|Refit\\.CompressedNodesAreQuantizedAgainFromTheMovedBoxes"
TSAN_REGEX+="|WideTraverse\\.BatchesAndConcurrentQueries|BatchesAndThreadsAgree|ThreadCountDoesNotChangeBytes"
TSAN_REGEX+="|PacketTest\\.BatchesGiveTheSameResultsWithPacketsOnAndOff|PacketTest\\.BatchesTakeTheHybridWalkAndAgree"
TSAN_REGEX+="|RayOrder\\.Sort"
TSAN_REGEX+="|MeshDistanceThreads\\.|MeshDistanceTest\\.(SpheresAtOffsetsMatchBruteForce|FarApartTiesPickSmallestPair)"
TSAN_REGEX+="|WindingTest\\.BatchThreadsAndValidation"
TSAN_REGEX+="|CollideThreads\\.|CollideWide\\.EqualsTheBinaryWalkOnSharedMeshes"
TSAN_OPTIONS=halt_on_error=1 ctest --test-dir build/tsan --output-on-failure -j "$JOBS" --no-tests=error -R "$TSAN_REGEX"

echo "== Python tests (at ${SECONDS}s)"
python -m pytest -q tests/python
