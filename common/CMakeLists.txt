# What every stage shares: the error type, the counter-based RNG (header-only) and the
# checked file layer (files.cpp).
add_library(cider_common STATIC src/files.cpp)
target_include_directories(cider_common PUBLIC include)
target_link_libraries(cider_common PUBLIC nlohmann_json::nlohmann_json)
set_target_properties(cider_common PROPERTIES POSITION_INDEPENDENT_CODE ON)
