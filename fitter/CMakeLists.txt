add_library(cider_fitter
  src/run.cpp
  src/jde.cpp
  src/case_base.cpp
  src/lm.cpp
  src/texel.cpp
  src/model.cpp
  src/model_selection.cpp
  src/microfacet_model.cpp
  src/lafortune_model.cpp
  src/families.cpp
  src/synthetic.cpp
  src/sample_weights.cpp
  src/shared_lobes.cpp
  src/grid_starts.cpp
  src/samples_file.cpp
  src/surface.cpp
  src/synthetic_file.cpp
  src/bench_fit.cpp
  src/peak_flops.cpp
)
# The vectorised objective kernels, an object library so a test can inspect the generated code.
add_library(cider_fit_kernels OBJECT src/objective_kernels.cpp)
target_sources(cider_fitter PRIVATE $<TARGET_OBJECTS:cider_fit_kernels>)
# The single-precision objective (simd_f32.h): FMAs contracted, IEEE order kept (no -ffast-math).
add_library(cider_fit_kernels_f32 OBJECT src/objective_f32.cpp src/fast_math.cpp)
target_include_directories(cider_fit_kernels_f32 PRIVATE include $<TARGET_PROPERTY:cider_common,INTERFACE_INCLUDE_DIRECTORIES>)
target_compile_options(cider_fit_kernels_f32 PRIVATE -ffp-contract=fast)
target_sources(cider_fitter PRIVATE $<TARGET_OBJECTS:cider_fit_kernels_f32>)
cider_public_headers(cider_fitter)
target_link_libraries(cider_fitter PUBLIC cider_common Eigen3::Eigen nlohmann_json::nlohmann_json TBB::tbb)
# The objective kernels alone use -ffast-math so exp/log vectorise (libmvec); see the header.
target_compile_options(cider_fit_kernels PRIVATE -ffast-math -fopenmp-simd)
# Eigen 3.4's AVX-512 reductions trip GCC 12's -Wmaybe-uninitialized (a false positive inside Eigen).
set_source_files_properties(src/lm.cpp PROPERTIES COMPILE_OPTIONS "-Wno-maybe-uninitialized")
# The peak-FLOP probe must contract a*b+c into FMAs (ISO C++ mode turns contraction off).
set_source_files_properties(src/peak_flops.cpp PROPERTIES COMPILE_OPTIONS "-ffp-contract=fast")
# Ceres' header-only TinySolver is the LM peer in `cider bench fit` (benchmark-only dependency).
find_path(CERES_TINY_SOLVER_DIR ceres/tiny_solver.h)
if(CERES_TINY_SOLVER_DIR)
  set_source_files_properties(src/bench_fit.cpp PROPERTIES COMPILE_DEFINITIONS "CIDER_HAVE_TINY_SOLVER=1"
                              COMPILE_OPTIONS "-Wno-maybe-uninitialized")
endif()
