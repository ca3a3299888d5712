# `cmake --install build --prefix PREFIX`: the tool, the stage libraries with their headers and
# a package config (find_package(cider) -> cider::common, cider::renderer, cider::fitter,
# cider::measure, cider::eval), and the data the tool reads (docs/install.md).
include(CMakePackageConfigHelpers)

set(CIDER_STAGE_LIBRARIES cider_common cider_renderer cider_fitter cider_measure cider_eval)
foreach(lib ${CIDER_STAGE_LIBRARIES})
  string(REPLACE "cider_" "" name ${lib})
  set_target_properties(${lib} PROPERTIES EXPORT_NAME ${name})
endforeach()
install(TARGETS cider RUNTIME DESTINATION ${CMAKE_INSTALL_BINDIR})
install(TARGETS ${CIDER_STAGE_LIBRARIES} EXPORT ciderTargets ARCHIVE DESTINATION ${CMAKE_INSTALL_LIBDIR})

set(CIDER_CMAKE_DIR ${CMAKE_INSTALL_LIBDIR}/cmake/cider)
install(EXPORT ciderTargets NAMESPACE cider:: DESTINATION ${CIDER_CMAKE_DIR})
configure_package_config_file(${PROJECT_SOURCE_DIR}/cmake/ciderConfig.cmake.in ${PROJECT_BINARY_DIR}/ciderConfig.cmake
                              INSTALL_DESTINATION ${CIDER_CMAKE_DIR})
write_basic_package_version_file(${PROJECT_BINARY_DIR}/ciderConfigVersion.cmake COMPATIBILITY SameMinorVersion)
install(FILES ${PROJECT_BINARY_DIR}/ciderConfig.cmake ${PROJECT_BINARY_DIR}/ciderConfigVersion.cmake
        DESTINATION ${CIDER_CMAKE_DIR})

# The data folder (PREFIX/share/cider) has the source tree's layout, so the sweep files'
# relative paths hold in both.
set(CIDER_DATA_DEST ${CMAKE_INSTALL_DATADIR}/cider)
install(DIRECTORY ${PROJECT_SOURCE_DIR}/scenes/ DESTINATION ${CIDER_DATA_DEST}/scenes
        FILES_MATCHING PATTERN "*.gltf" PATTERN "*.bin" PATTERN "*.png" PATTERN "*.json")
install(FILES ${PROJECT_SOURCE_DIR}/eval/plots.py ${PROJECT_SOURCE_DIR}/eval/report_html.py DESTINATION ${CIDER_DATA_DEST}/eval)
