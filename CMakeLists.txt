cmake_minimum_required(VERSION 3.20)
project(cider VERSION 0.1.0 LANGUAGES CXX)

set(CMAKE_CXX_STANDARD 20)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
set(CMAKE_CXX_EXTENSIONS OFF)
set(CMAKE_EXPORT_COMPILE_COMMANDS ON)
if(NOT CMAKE_BUILD_TYPE)
  set(CMAKE_BUILD_TYPE Release)
endif()
# -O3 with the host's vector units: the objective and the shading loops are hot paths.
set(CMAKE_CXX_FLAGS_RELEASE "-O3 -DNDEBUG")
option(CIDER_NATIVE "Optimise for the build machine's CPU (-march=native)" ON)
add_compile_options(-Wall -Wextra)
if(CIDER_NATIVE)
  add_compile_options(-march=native)
endif()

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

include(cmake/install.cmake)

enable_testing()
add_subdirectory(tests)
