include(GoogleTest)

function(cider_test name)
  add_executable(${name} ${name}.cpp)
  target_link_libraries(${name} PRIVATE cider_renderer cider_fitter cider_measure GTest::gtest_main TBB::tbb ${ARGN})
  gtest_discover_tests(${name} WORKING_DIRECTORY ${PROJECT_SOURCE_DIR} DISCOVERY_TIMEOUT 60)
endfunction()

cider_test(test_lafortune)
cider_test(test_microfacet)
cider_test(test_render)
# The general path's kernels are internal to the renderer (renderer/src/shading_kernels.h).
cider_test(test_path_kernels)
target_include_directories(test_path_kernels PRIVATE ${PROJECT_SOURCE_DIR}/renderer/src)
cider_test(test_subsurface)
cider_test(test_hdr)
cider_test(test_scene_files)
target_compile_definitions(test_scene_files PRIVATE CIDER_MAKE_SCENES="$<TARGET_FILE:cider_make_scenes>")
add_dependencies(test_scene_files cider_make_scenes)
cider_test(test_capture)
cider_test(test_fit_model)
cider_test(test_optimisers)
cider_test(test_fit_recovery)
cider_test(test_fit_microfacet)
cider_test(test_fit_selection)
cider_test(test_sample_weights)
cider_test(test_shared_lobes)
cider_test(test_multistart)
cider_test(test_resample)

# The kernels' tests again at the x86-64 baseline level, which every CPU runs (the tests above
# run at this CPU's best level; KernelLevels.* compares the levels with each other).
if(NOT CIDER_NATIVE)
  foreach(t test_fit_model test_path_kernels)
    gtest_discover_tests(${t} WORKING_DIRECTORY ${PROJECT_SOURCE_DIR} DISCOVERY_TIMEOUT 60 TEST_PREFIX "x86-64."
                         PROPERTIES ENVIRONMENT CIDER_ISA=x86-64)
  endforeach()
endif()

# The hot loops must stay vectorised. The shading kernels' objects must call libmvec's SIMD
# exp/log (symbols _ZGV...), which GCC emits only for loops it vectorised (at the x86-64
# baseline GCC leaves their masked loops scalar). The fit kernels call SLEEF's deterministic
# vector exp/log of their level's width (the same results on every level).
foreach(level ${CIDER_KERNEL_LEVELS})
  string(REGEX REPLACE "=.*" "" ns ${level})
  if(ns STREQUAL "x86_64")
    set(sleef_width "d2_u10sse2")
  elseif(ns STREQUAL "x86_64_v3")
    set(sleef_width "d4_u10avx$")
  else()
    set(sleef_width "d8_u10avx512fnofma")
  endif()
  if(NOT ns STREQUAL "native")
    add_test(NAME cider_fit_kernels_${ns}_vectorised
             COMMAND sh -c "nm $<TARGET_OBJECTS:cider_fit_kernels_${ns}> | grep -q 'Sleef_cinz_exp${sleef_width}' && nm $<TARGET_OBJECTS:cider_fit_kernels_${ns}> | grep -q 'Sleef_cinz_log${sleef_width}'")
  endif()
  if(NOT ns STREQUAL "x86_64")
    add_test(NAME cider_shading_kernels_${ns}_vectorised
             COMMAND sh -c "nm $<TARGET_OBJECTS:cider_shading_kernels_${ns}> | grep -q '_ZGV.*_exp' && nm $<TARGET_OBJECTS:cider_shading_kernels_${ns}> | grep -q '_ZGV.*_log'")
  endif()
  # The sphere-lamp kernel's azimuth: sin and cos in separate loops (GCC fuses one loop's pair
  # into a sincos it cannot vectorise).
  if(NOT ns STREQUAL "x86_64")
  add_test(NAME cider_shading_kernels_${ns}_sincos_vectorised
           COMMAND sh -c "nm $<TARGET_OBJECTS:cider_shading_kernels_${ns}> | grep -q '_ZGV.*_sinf' && nm $<TARGET_OBJECTS:cider_shading_kernels_${ns}> | grep -q '_ZGV.*_cosf'")
  endif()
  # A level's objects define only functions of their own namespace isa_<level>: an inline
  # function from a header left out of line there (a weak symbol) could be the copy the linker
  # keeps for every caller, and run AVX2 code on a CPU without it.
  foreach(kernels cider_shading_kernels cider_fit_kernels cider_fit_kernels_f32 cider_fit_kernels_peak)
    add_test(NAME ${kernels}_${ns}_defines_only_its_level
             COMMAND sh -c "nm -C --defined-only $<TARGET_OBJECTS:${kernels}_${ns}> | awk '$2 ~ /^[TWVuDRB]$/ && $0 !~ /isa_${ns}::/ && $3 != \"DW.ref.__gxx_personality_v0\" {print; bad=1} END {exit bad}'")
  endforeach()
endforeach()
cider_test(test_calibrate)
cider_test(test_eval cider_eval PkgConfig::OIIO)
cider_test(test_budget cider_eval)
cider_test(test_refine cider_eval PkgConfig::OIIO)
# Faults through the real tool (full disk, damage, kills, --force): runs the cider binary.
cider_test(test_reliability)
target_compile_definitions(test_reliability PRIVATE CIDER_EXE="$<TARGET_FILE:cider>")
add_dependencies(test_reliability cider)
# The calibration's corner refinement is internal to cider_measure (OpenCV types).
cider_test(test_grid_lines)
target_include_directories(test_grid_lines SYSTEM PRIVATE ${PROJECT_SOURCE_DIR}/measure/src ${OPENCV_INCLUDE_DIR})
target_link_libraries(test_grid_lines PRIVATE ${OPENCV_core})

# Every cider command the README and docs/ show, on reduced settings (tests/docs_commands.py).
add_test(NAME docs_commands COMMAND python3 ${PROJECT_SOURCE_DIR}/tests/docs_commands.py $<TARGET_FILE:cider>
         WORKING_DIRECTORY ${PROJECT_SOURCE_DIR})
# Its cost makes a parallel ctest start it first (it is the longest test).
set_tests_properties(docs_commands PROPERTIES TIMEOUT 1200 COST 10000)

# A single-node Slurm cluster started for the test: `cider run --slurm` and `cider sweep --slurm`
# through the real sbatch, against the same run and sweep in one process (needs root).
add_test(NAME Slurm.ShardedRunAndSweepEqualOneProcess COMMAND bash ${PROJECT_SOURCE_DIR}/tests/test_slurm.sh $<TARGET_FILE:cider>
         WORKING_DIRECTORY ${PROJECT_SOURCE_DIR})
set_tests_properties(Slurm.ShardedRunAndSweepEqualOneProcess PROPERTIES TIMEOUT 900 COST 5000)

# The installed tree: tool, data, find_package(cider) from an outside project (tests/test_install.sh).
add_test(NAME Install.ToolLibrariesAndDataWorkFromAnyDirectory COMMAND bash ${PROJECT_SOURCE_DIR}/tests/test_install.sh ${PROJECT_BINARY_DIR} ${CIDER_PYTHON})
set_tests_properties(Install.ToolLibrariesAndDataWorkFromAnyDirectory PROPERTIES TIMEOUT 600 COST 3000)

# The Python module (python/tests, pytest) on the built package in build/python.
add_test(NAME Python.pytest COMMAND ${CIDER_PYTHON} -m pytest -q -p no:cacheprovider ${PROJECT_SOURCE_DIR}/python/tests)
set_tests_properties(Python.pytest PROPERTIES TIMEOUT 600 COST 2000
  ENVIRONMENT "PYTHONPATH=${PROJECT_BINARY_DIR}/python;PYTHONDONTWRITEBYTECODE=1;CIDER_EXE=$<TARGET_FILE:cider>")

# report.html in headless Chromium: every image loads, every control works (tests/test_report_html.sh).
add_test(NAME ReportHtml.OpensInChromiumWithEveryImageAndControlWorking
         COMMAND bash ${PROJECT_SOURCE_DIR}/tests/test_report_html.sh $<TARGET_FILE:cider> ${PROJECT_BINARY_DIR}
         WORKING_DIRECTORY ${PROJECT_SOURCE_DIR})
set_tests_properties(ReportHtml.OpensInChromiumWithEveryImageAndControlWorking PROPERTIES TIMEOUT 600 COST 2000)
