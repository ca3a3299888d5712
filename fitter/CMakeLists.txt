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
  src/samples_f32.cpp
  src/kernel_dispatch.cpp
)
# The vectorised objective kernels, once per kernel level (kernel_dispatch.cpp picks one); object
# libraries, so tests can inspect the generated code. Explicit vectors, SLEEF's deterministic
# exp / log, no contraction: the same doubles on every level (objective_kernels.h).
pkg_check_modules(SLEEF REQUIRED IMPORTED_TARGET sleef)
cider_kernel_objects(cider_fitter cider_fit_kernels SOURCES src/objective_kernels.cpp
                     OPTIONS -ffp-contract=off -Wno-psabi LINK cider_common PkgConfig::SLEEF)
# The peak-FLOP probe: FMAs contracted (it measures them). A vector operation GCC would split
# or scalarise (vectors wider than the level's registers) is an error here and below;
# -Wno-psabi: the vectors never cross a call (always_inline).
cider_kernel_objects(cider_fitter cider_fit_kernels_peak SOURCES src/peak_flops.cpp
                     OPTIONS -ffp-contract=fast -Werror=vector-operation-performance -Wno-psabi LINK cider_common)
# The float objective, its log2 / exp2 and LM's normal equations without contraction (their
# fused operations written out, simd_f32.h), IEEE order kept (no -ffast-math): every level
# computes the same operations in the same order, so their results are bit-identical.
cider_kernel_objects(cider_fitter cider_fit_kernels_f32 SOURCES src/objective_f32.cpp src/fast_math.cpp src/lm_kernels.cpp
                     OPTIONS -ffp-contract=off -Werror=vector-operation-performance -Wno-psabi LINK cider_common)
cider_public_headers(cider_fitter)
target_link_libraries(cider_fitter PUBLIC cider_common Eigen3::Eigen nlohmann_json::nlohmann_json TBB::tbb PRIVATE PkgConfig::SLEEF)
# Eigen 3.4's AVX-512 reductions trip GCC 12's -Wmaybe-uninitialized (a false positive inside Eigen).
set_source_files_properties(src/lm.cpp PROPERTIES COMPILE_OPTIONS "-Wno-maybe-uninitialized")
# Ceres' header-only TinySolver is the LM peer in `cider bench fit` (benchmark-only dependency).
find_path(CERES_TINY_SOLVER_DIR ceres/tiny_solver.h)
if(CERES_TINY_SOLVER_DIR)
  set_source_files_properties(src/bench_fit.cpp PROPERTIES COMPILE_DEFINITIONS "CIDER_HAVE_TINY_SOLVER=1"
                              COMPILE_OPTIONS "-Wno-maybe-uninitialized")
endif()
