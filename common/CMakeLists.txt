# Header-only pieces every stage shares: the error type and the counter-based RNG.
add_library(cider_common INTERFACE)
target_include_directories(cider_common INTERFACE include)
