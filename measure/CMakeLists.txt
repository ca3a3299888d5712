# Measurement stages (paper, section 3.3): resampling captures onto the mesh (and, later,
# calibration). They need the renderer's scene and Embree, and write the fitter's samples file.
add_library(cider_measure src/resample.cpp src/creases.cpp src/calibrate.cpp src/grid_lines.cpp src/hdr.cpp)
cider_public_headers(cider_measure)
target_link_libraries(cider_measure PUBLIC cider_renderer cider_fitter)
# OpenCV (core, imgproc, calib3d) for calibration. Debian's per-module -dev packages ship
# no CMake or pkg-config file, so the libraries are found directly.
find_path(OPENCV_INCLUDE_DIR opencv2/calib3d.hpp PATH_SUFFIXES opencv4 REQUIRED)
foreach(mod core imgproc calib3d)
  find_library(OPENCV_${mod} opencv_${mod} REQUIRED)
endforeach()
target_include_directories(cider_measure SYSTEM PRIVATE ${OPENCV_INCLUDE_DIR})
target_link_libraries(cider_measure PRIVATE ${OPENCV_core} ${OPENCV_imgproc} ${OPENCV_calib3d})
