cmake_minimum_required(VERSION 3.20)
project(cider VERSION 0.1.0 LANGUAGES CXX)

set(CMAKE_CXX_STANDARD 20)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
set(CMAKE_CXX_EXTENSIONS OFF)
set(CMAKE_EXPORT_COMPILE_COMMANDS ON)
if(NOT CMAKE_BUILD_TYPE)
  set(CMAKE_BUILD_TYPE Release)
endif()
set(CMAKE_CXX_FLAGS_RELEASE "-O3 -DNDEBUG")
# Position-independent code everywhere, so the static stage libraries also link into the Python
# module; without semantic interposition, inlining is what it is in an executable.
set(CMAKE_POSITION_INDEPENDENT_CODE ON)
add_compile_options(-fno-semantic-interposition)
# Portable by default: the code runs on any x86-64, and the hot kernels are compiled once per
# x86-64 level and chosen at run time (cider/isa.h). CIDER_NATIVE builds all of it for this CPU.
option(CIDER_NATIVE "Optimise everything for the build machine's CPU (-march=native; the binary runs only there)" OFF)
add_compile_options(-Wall -Wextra)
if(CIDER_NATIVE)
  add_compile_options(-march=native)
  add_compile_definitions(CIDER_KERNELS_NATIVE)
  set(CIDER_KERNEL_LEVELS "native=native")
else()
  set(CIDER_KERNEL_LEVELS "x86_64=x86-64" "x86_64_v3=x86-64-v3" "x86_64_v4=x86-64-v4")
endif()

# cider_kernel_objects(PARENT FAMILY SOURCES ... [OPTIONS ...] [LINK ...]): the sources compiled
# once per kernel level as object libraries FAMILY_<level> (code in namespace isa_<level>),
# linked into PARENT; LINK gives them include paths only.
function(cider_kernel_objects parent family)
  cmake_parse_arguments(K "" "" "SOURCES;OPTIONS;LINK" ${ARGN})
  foreach(level ${CIDER_KERNEL_LEVELS})
    string(REPLACE "=" ";" pair ${level})
    list(GET pair 0 ns)
    list(GET pair 1 march)
    set(t ${family}_${ns})
    add_library(${t} OBJECT ${K_SOURCES})
    target_compile_options(${t} PRIVATE -march=${march} ${K_OPTIONS})
    target_compile_definitions(${t} PRIVATE CIDER_ISA_NAMESPACE=isa_${ns})
    target_include_directories(${t} PRIVATE ${CMAKE_CURRENT_SOURCE_DIR}/include ${CMAKE_CURRENT_SOURCE_DIR}/src)
    foreach(dep ${K_LINK})
      target_include_directories(${t} SYSTEM PRIVATE $<TARGET_PROPERTY:${dep},INTERFACE_INCLUDE_DIRECTORIES>)
    endforeach()
    target_sources(${parent} PRIVATE $<TARGET_OBJECTS:${t}>)
  endforeach()
endfunction()

find_package(embree 3 REQUIRED)
find_package(TBB REQUIRED)
# Debian's OpenImageIO CMake package references command-line tools it does not install;
# its pkg-config file is complete, so use that.
find_package(PkgConfig REQUIRED)
pkg_check_modules(OIIO REQUIRED IMPORTED_TARGET OpenImageIO)
pkg_check_modules(OPENEXR REQUIRED IMPORTED_TARGET OpenEXR)
find_package(TinyGLTF REQUIRED)
find_package(nlohmann_json REQUIRED)
find_package(glm REQUIRED)
find_package(CLI11 REQUIRED)
find_package(GTest REQUIRED)
find_package(benchmark REQUIRED)
find_package(Eigen3 3.4 REQUIRED NO_MODULE)

add_compile_definitions(CIDER_VERSION="${PROJECT_VERSION}")
include(GNUInstallDirs)

# A stage library's public headers: include/ in the build tree, PREFIX/include when installed.
function(cider_public_headers target)
  target_include_directories(${target} PUBLIC $<BUILD_INTERFACE:${CMAKE_CURRENT_SOURCE_DIR}/include>
                                              $<INSTALL_INTERFACE:${CMAKE_INSTALL_INCLUDEDIR}>)
  install(DIRECTORY include/ DESTINATION ${CMAKE_INSTALL_INCLUDEDIR})
endfunction()

add_subdirectory(common)
add_subdirectory(renderer)
add_subdirectory(fitter)
add_subdirectory(measure)
add_subdirectory(eval)
add_subdirectory(scenes)
add_subdirectory(cli)
add_subdirectory(python)

include(cmake/install.cmake)

enable_testing()
add_subdirectory(tests)
