# embree_bench: boxwood next to Embree 3 on the same mesh and rays (docs/embree.md).
# A standalone project, so that Embree stays optional for the library: configure this folder, not the root.
#   cmake -S bench/embree -B /tmp/embree-bench -G Ninja -DCMAKE_BUILD_TYPE=Release && cmake --build /tmp/embree-bench
cmake_minimum_required(VERSION 3.25)
project(boxwood_embree_bench LANGUAGES CXX)

if(NOT CMAKE_BUILD_TYPE AND NOT CMAKE_CONFIGURATION_TYPES)
    set(CMAKE_BUILD_TYPE Release CACHE STRING "Build type" FORCE)
endif()

find_package(embree 3 REQUIRED)  # Debian: libembree-dev (bench/setup_embree.sh)

# boxwood itself, and its development flags (warnings, -march=native, BOXWOOD_SANITIZE).
set(BOXWOOD_ROOT ${CMAKE_CURRENT_SOURCE_DIR}/../..)
add_subdirectory(${BOXWOOD_ROOT} boxwood)

add_executable(embree_bench embree_bench.cpp)
target_link_libraries(embree_bench PRIVATE boxwood::boxwood boxwood_dev_flags embree)
# tests/cpp/tree_check.hpp: the tree invariants the Embree-built trees are checked against.
target_include_directories(embree_bench PRIVATE ${BOXWOOD_ROOT}/tests/cpp)
