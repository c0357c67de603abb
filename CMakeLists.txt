cmake_minimum_required(VERSION 3.18)
project(groundslam VERSION 0.1.0 LANGUAGES CXX)

# Release unless the user chose otherwise (never forced over -DCMAKE_BUILD_TYPE).
if(NOT CMAKE_BUILD_TYPE AND NOT CMAKE_CONFIGURATION_TYPES)
  set(CMAKE_BUILD_TYPE Release CACHE STRING "Build type" FORCE)
endif()

find_program(CCACHE_PROGRAM ccache)
if(CCACHE_PROGRAM AND NOT CMAKE_CXX_COMPILER_LAUNCHER)
  set(CMAKE_CXX_COMPILER_LAUNCHER "${CCACHE_PROGRAM}")
endif()

set(CMAKE_CXX_STANDARD 17)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
set(CMAKE_CXX_EXTENSIONS OFF)
set(CMAKE_RUNTIME_OUTPUT_DIRECTORY ${CMAKE_BINARY_DIR}/bin)
set(CMAKE_POSITION_INDEPENDENT_CODE ON)

option(GROUNDSLAM_BUILD_TESTS "Build the unit and end-to-end tests" ON)
option(GROUNDSLAM_BUILD_BENCH "Build the benchmarks" ON)
option(GROUNDSLAM_SANITIZE "Build everything with AddressSanitizer and UBSan (make sanitize)" OFF)
option(GROUNDSLAM_FUZZ "Also build the libFuzzer targets of tests/fuzz (clang; implies GROUNDSLAM_SANITIZE)" OFF)

if(GROUNDSLAM_FUZZ)
  if(NOT CMAKE_CXX_COMPILER_ID MATCHES "Clang")
    message(FATAL_ERROR "GROUNDSLAM_FUZZ needs clang (libFuzzer): configure with -DCMAKE_CXX_COMPILER=clang++")
  endif()
  set(GROUNDSLAM_SANITIZE ON)
  add_compile_options(-fsanitize=fuzzer-no-link)
endif()
if(GROUNDSLAM_SANITIZE)
  add_compile_options(-fsanitize=address,undefined -fno-sanitize-recover=undefined -fno-omit-frame-pointer -g1)
  add_link_options(-fsanitize=address,undefined)
  # Eigen switches to its own aligned allocator under ASan (it cannot know
  # ASan's malloc aligns), while Debian's Ceres, built without ASan, uses
  # malloc/free for the same Eigen objects: memory allocated on one side
  # is freed on the other. glibc's and ASan's malloc both align to 16 bytes,
  # Eigen's alignment here (SSE2), so Eigen is told so and both sides agree.
  add_compile_definitions(EIGEN_MALLOC_ALREADY_ALIGNED=1)
endif()

find_package(Eigen3 3.3 REQUIRED NO_MODULE)
find_package(yaml-cpp REQUIRED)
find_package(nlohmann_json 3 REQUIRED)
find_package(CLI11 REQUIRED)
find_package(OpenMP REQUIRED)
find_package(PkgConfig REQUIRED)
pkg_check_modules(XXHASH REQUIRED IMPORTED_TARGET libxxhash)

# Warnings per target, not globally.
function(groundslam_warnings target)
  target_compile_options(${target} PRIVATE -Wall -Wextra -Wpedantic -Wno-unused-parameter)
endfunction()

# groundslam_stage(NAME SOURCES... [LIBS ...]): the thin main of build/bin/groundslam-NAME.
function(groundslam_stage name)
  cmake_parse_arguments(ARG "" "" "SOURCES;LIBS" ${ARGN})
  add_executable(groundslam-${name} ${ARG_SOURCES})
  target_link_libraries(groundslam-${name} PRIVATE ${ARG_LIBS})
  groundslam_warnings(groundslam-${name})
endfunction()

if(GROUNDSLAM_BUILD_TESTS)
  enable_testing()
  find_package(GTest REQUIRED)
  include(GoogleTest)
endif()

# groundslam_test(NAME SOURCES... LIBS ... [LABELS ...]): a GoogleTest binary registered with ctest.
function(groundslam_test name)
  if(NOT GROUNDSLAM_BUILD_TESTS)
    return()
  endif()
  cmake_parse_arguments(ARG "" "" "SOURCES;LIBS;LABELS" ${ARGN})
  add_executable(${name} ${ARG_SOURCES})
  target_link_libraries(${name} PRIVATE ${ARG_LIBS} groundslam_testing GTest::gtest GTest::gtest_main)
  set_target_properties(${name} PROPERTIES RUNTIME_OUTPUT_DIRECTORY ${CMAKE_BINARY_DIR}/tests)
  groundslam_warnings(${name})
  set(labels)
  if(ARG_LABELS)
    set(labels LABELS "${ARG_LABELS}")
  endif()
  gtest_discover_tests(${name} WORKING_DIRECTORY ${CMAKE_SOURCE_DIR}
    PROPERTIES ${labels} ENVIRONMENT "GROUNDSLAM_BIN=${CMAKE_BINARY_DIR}/bin;GROUNDSLAM_SOURCE=${CMAKE_SOURCE_DIR}"
    DISCOVERY_TIMEOUT 60)
endfunction()

add_subdirectory(pipeline)
add_subdirectory(io)
add_subdirectory(stages)
if(GROUNDSLAM_BUILD_TESTS)
  add_subdirectory(tests)
endif()
if(GROUNDSLAM_FUZZ)
  add_subdirectory(tests/fuzz)
endif()
