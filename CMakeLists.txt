cmake_minimum_required(VERSION 3.25)
project(boxwood VERSION 0.1.0 LANGUAGES CXX)

include(GNUInstallDirs)  # before CMAKE_INSTALL_INCLUDEDIR is used below
include(CMakePackageConfigHelpers)

# The core: header-only, C++20, the standard library and threads only.
find_package(Threads REQUIRED)
add_library(boxwood INTERFACE)
add_library(boxwood::boxwood ALIAS boxwood)
target_compile_features(boxwood INTERFACE cxx_std_20)
target_link_libraries(boxwood INTERFACE Threads::Threads)
target_include_directories(boxwood INTERFACE
    $<BUILD_INTERFACE:${CMAKE_CURRENT_SOURCE_DIR}/include>
    $<INSTALL_INTERFACE:${CMAKE_INSTALL_INCLUDEDIR}>)

option(BOXWOOD_BUILD_TESTS "Build boxwood's C++ tests" ${PROJECT_IS_TOP_LEVEL})
option(BOXWOOD_BUILD_PYTHON "Build the Python extension (set by scikit-build-core)" OFF)
set(BOXWOOD_SANITIZE "" CACHE STRING "Sanitizers for the tests, e.g. address,undefined or thread")

# Installed package: find_package(boxwood) then link boxwood::boxwood.
if(NOT BOXWOOD_BUILD_PYTHON)
    install(TARGETS boxwood EXPORT boxwoodTargets)
    install(DIRECTORY include/ DESTINATION ${CMAKE_INSTALL_INCLUDEDIR})
    install(EXPORT boxwoodTargets NAMESPACE boxwood:: DESTINATION ${CMAKE_INSTALL_LIBDIR}/cmake/boxwood)
    configure_package_config_file(cmake/boxwoodConfig.cmake.in ${CMAKE_CURRENT_BINARY_DIR}/boxwoodConfig.cmake
        INSTALL_DESTINATION ${CMAKE_INSTALL_LIBDIR}/cmake/boxwood)
    write_basic_package_version_file(${CMAKE_CURRENT_BINARY_DIR}/boxwoodConfigVersion.cmake
        COMPATIBILITY SameMinorVersion ARCH_INDEPENDENT)
    install(FILES ${CMAKE_CURRENT_BINARY_DIR}/boxwoodConfig.cmake ${CMAKE_CURRENT_BINARY_DIR}/boxwoodConfigVersion.cmake
        DESTINATION ${CMAKE_INSTALL_LIBDIR}/cmake/boxwood)
endif()

# Flags for boxwood's own programs (tests), not imposed on users of the library.
add_library(boxwood_dev_flags INTERFACE)
target_compile_options(boxwood_dev_flags INTERFACE -Wall -Wextra -Wpedantic -Wshadow -Wconversion -Wno-sign-conversion)
if(BOXWOOD_SANITIZE)
    target_compile_options(boxwood_dev_flags INTERFACE -fsanitize=${BOXWOOD_SANITIZE} -fno-omit-frame-pointer -fno-sanitize-recover=all)
    target_link_options(boxwood_dev_flags INTERFACE -fsanitize=${BOXWOOD_SANITIZE})
else()
    target_compile_options(boxwood_dev_flags INTERFACE -march=native)
endif()

if(BOXWOOD_BUILD_TESTS)
    enable_testing()
    add_subdirectory(tests/cpp)
endif()
if(BOXWOOD_BUILD_PYTHON)
    add_subdirectory(python)
endif()
