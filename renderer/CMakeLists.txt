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
  src/vertex_batch.cpp
  src/shading_dispatch.cpp
)
# The shading kernels, once per kernel level (shading_dispatch.cpp picks one), with -ffast-math
# so exp/log vectorise through libmvec; arithmetic only (no NaN tests), see shading_kernels.h.
# Object libraries, so tests can check the generated code calls the vector functions.
cider_kernel_objects(cider_renderer cider_shading_kernels SOURCES src/shading_kernels.cpp
                     OPTIONS -ffast-math -fopenmp-simd LINK cider_common glm::glm)
cider_public_headers(cider_renderer)
target_link_libraries(cider_renderer
  PUBLIC cider_common embree glm::glm nlohmann_json::nlohmann_json TBB::tbb
  PRIVATE PkgConfig::OIIO PkgConfig::OPENEXR)
# Debian ships tinygltf as a shared library; link it privately (only scene.cpp sees it).
target_link_libraries(cider_renderer PRIVATE TinyGLTF::TinyGLTF)

add_executable(bench_exr bench/bench_exr.cpp)
target_link_libraries(bench_exr PRIVATE cider_renderer benchmark::benchmark)
