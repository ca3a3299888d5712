# Measurement stages (paper, section 3.3): resampling captures onto the mesh (and, later,
# calibration). They need the renderer's scene and Embree, and write the fitter's samples file.
add_library(cider_measure src/resample.cpp)
target_include_directories(cider_measure PUBLIC include)
target_link_libraries(cider_measure PUBLIC cider_renderer cider_fitter)
