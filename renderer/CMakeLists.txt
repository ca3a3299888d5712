add_library(cider_renderer
  src/material.cpp
  src/dielectric.cpp
  src/subsurface.cpp
  src/scene.cpp
  src/camera.cpp
  src/rig.cpp
  src/sensor.cpp
  src/ldr.cpp
  src/integrator.cpp
  src/image_io.cpp
  src/capture.cpp
  src/preflight.cpp
  src/bench_render.cpp
)
# The kernels file alone is built with -ffast-math so exp/log vectorise through libmvec;
# it holds arithmetic only (no NaN tests), see shading_kernels.h. An object library, so a
# test can check the generated code really calls the vector functions.
add_library(cider_shading_kernels OBJECT src/shading_kernels.cpp)
target_compile_options(cider_shading_kernels PRIVATE -ffast-math -fopenmp-simd)
target_link_libraries(cider_shading_kernels PRIVATE cider_common)  # cider/lafortune.h
target_sources(cider_renderer PRIVATE $<TARGET_OBJECTS:cider_shading_kernels>)
cider_public_headers(cider_renderer)
target_link_libraries(cider_renderer
  PUBLIC cider_common embree glm::glm nlohmann_json::nlohmann_json TBB::tbb
  PRIVATE PkgConfig::OIIO PkgConfig::OPENEXR)
# Debian ships tinygltf as a shared library; link it privately (only scene.cpp sees it).
target_link_libraries(cider_renderer PRIVATE TinyGLTF::TinyGLTF)

add_executable(bench_exr bench/bench_exr.cpp)
target_link_libraries(bench_exr PRIVATE cider_renderer benchmark::benchmark)
