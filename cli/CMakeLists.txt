# The command line as a library (cider/cli.h), for the tool and the Python module.
add_library(cider_cli STATIC cli.cpp render.cpp measure.cpp fit.cpp eval.cpp)
target_include_directories(cider_cli PUBLIC include)
target_link_libraries(cider_cli PUBLIC cider_renderer cider_fitter cider_measure cider_eval PRIVATE CLI11::CLI11 TBB::tbb)
add_executable(cider main.cpp)
target_link_libraries(cider PRIVATE cider_cli)
# The tool lands at build/cider so scripts and docs can name one path.
set_target_properties(cider PROPERTIES RUNTIME_OUTPUT_DIRECTORY ${CMAKE_BINARY_DIR})
