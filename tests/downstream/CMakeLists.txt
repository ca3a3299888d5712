# A project outside cider's tree that finds an installed cider (tests/test_install.sh).
cmake_minimum_required(VERSION 3.20)
project(cider_downstream LANGUAGES CXX)
set(CMAKE_CXX_STANDARD 20)
find_package(cider 0.1 REQUIRED)
add_executable(downstream main.cpp)
target_link_libraries(downstream PRIVATE cider::fitter)
