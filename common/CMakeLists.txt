# What every stage shares: the error type, the counter-based RNG (header-only), the checked
# file layer (files.cpp), shading frames, the Lafortune family (lafortune.cpp), the
# microfacet family with its Trowbridge-Reitz distribution, and the tag that selects a family
# (reflectance.cpp), the folder lock and format versions (files.cpp, format.cpp), the
# progress line (progress.cpp): one definition each for every stage.
add_library(cider_common STATIC src/data_files.cpp src/isa.cpp src/files.cpp src/format.cpp src/progress.cpp src/lafortune.cpp src/trowbridge_reitz.cpp src/microfacet.cpp src/reflectance.cpp
            src/shard.cpp)
cider_public_headers(cider_common)
target_link_libraries(cider_common PUBLIC glm::glm nlohmann_json::nlohmann_json)
# Where the bundled data is looked for (common/include/cider/data_files.h).
set_source_files_properties(src/data_files.cpp PROPERTIES COMPILE_DEFINITIONS
  "CIDER_SOURCE_DIR=\"${PROJECT_SOURCE_DIR}\";CIDER_BUILD_DIR=\"${PROJECT_BINARY_DIR}\";CIDER_INSTALL_DATADIR=\"${CMAKE_INSTALL_FULL_DATADIR}/cider\";CIDER_INSTALL_BINDIR=\"${CMAKE_INSTALL_FULL_BINDIR}\"")
