add_executable(cider main.cpp render.cpp measure.cpp fit.cpp eval.cpp)
target_link_libraries(cider PRIVATE cider_renderer cider_fitter cider_measure cider_eval CLI11::CLI11 TBB::tbb)
# The tool lands at build/cider so scripts and docs can name one path.
set_target_properties(cider PROPERTIES RUNTIME_OUTPUT_DIRECTORY ${CMAKE_BINARY_DIR})
