include(GoogleTest)

function(cider_test name)
  add_executable(${name} ${name}.cpp)
  target_link_libraries(${name} PRIVATE cider_renderer GTest::gtest_main TBB::tbb ${ARGN})
  gtest_discover_tests(${name} WORKING_DIRECTORY ${PROJECT_SOURCE_DIR} DISCOVERY_TIMEOUT 60)
endfunction()

cider_test(test_lafortune)
cider_test(test_render)
cider_test(test_scene_files)
target_compile_definitions(test_scene_files PRIVATE CIDER_MAKE_SCENES="$<TARGET_FILE:cider_make_scenes>")
add_dependencies(test_scene_files cider_make_scenes)
cider_test(test_capture)
