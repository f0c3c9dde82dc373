find_package(GTest REQUIRED)
include(GoogleTest)

# One test program per header under test (every tests/cpp/test_*.cpp); all share the scene loaders and
# the brute-force oracle.
# The heavy shared templates (every builder, the wide collapse, the ray kernels) are compiled once, here, and
# declared extern in the tests through boxwood/extern_templates.hpp.
add_library(boxwood_test_instances STATIC instances.cpp)
target_link_libraries(boxwood_test_instances PUBLIC boxwood::boxwood boxwood_dev_flags)

file(GLOB BOXWOOD_CPP_TEST_SOURCES CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/test_*.cpp)
foreach(source IN LISTS BOXWOOD_CPP_TEST_SOURCES)
    get_filename_component(name ${source} NAME_WE)
    add_executable(${name} ${source})
    target_link_libraries(${name} PRIVATE boxwood::boxwood boxwood_dev_flags boxwood_test_instances GTest::gtest_main)
    target_compile_definitions(${name} PRIVATE BOXWOOD_SOURCE_DIR="${PROJECT_SOURCE_DIR}")
    gtest_discover_tests(${name} DISCOVERY_TIMEOUT 60 PROPERTIES TIMEOUT 600)
endforeach()

# The library is usable both ways the issue promises: add_subdirectory and an installed find_package.
add_test(NAME consumer_find_package
    COMMAND ${CMAKE_COMMAND} -DSOURCE_DIR=${PROJECT_SOURCE_DIR} -DWORK_DIR=${CMAKE_CURRENT_BINARY_DIR}/consumer
            -DMODE=find_package -P ${CMAKE_CURRENT_SOURCE_DIR}/consumer/check.cmake)
add_test(NAME consumer_add_subdirectory
    COMMAND ${CMAKE_COMMAND} -DSOURCE_DIR=${PROJECT_SOURCE_DIR} -DWORK_DIR=${CMAKE_CURRENT_BINARY_DIR}/consumer
            -DMODE=add_subdirectory -P ${CMAKE_CURRENT_SOURCE_DIR}/consumer/check.cmake)
