# The Python extension boxwood._core, built by scikit-build-core (pip install .).
find_package(Python 3.9 REQUIRED COMPONENTS Interpreter Development.Module NumPy)
execute_process(COMMAND "${Python_EXECUTABLE}" -m nanobind --cmake_dir
                OUTPUT_STRIP_TRAILING_WHITESPACE OUTPUT_VARIABLE nanobind_ROOT)
find_package(nanobind CONFIG REQUIRED)

# One source per capability (see src/common.hpp); float and double trees compile in parallel.
nanobind_add_module(_core NB_STATIC src/core.cpp src/threads.cpp src/mesh_bvh_f32.cpp src/mesh_bvh_f64.cpp
                    src/serialize.cpp src/queries_f32.cpp src/queries_f64.cpp src/scene.cpp src/dynamic_tree.cpp)
target_link_libraries(_core PRIVATE boxwood::boxwood)
# NumPy's C API headers (src/core.cpp): a few of its calls cost less than the buffer protocol's round trips.
target_include_directories(_core PRIVATE ${Python_NumPy_INCLUDE_DIRS})
# A source install is tuned for the machine it is built on; portable wheels are a later issue's work.
option(BOXWOOD_NATIVE "Compile the extension for the building machine's CPU (-march=native)" ON)
if(BOXWOOD_NATIVE)
    target_compile_options(_core PRIVATE -march=native)
endif()
target_compile_options(_core PRIVATE -O3)
install(TARGETS _core LIBRARY DESTINATION boxwood)
