# The trivial system as a user's own C++ project would build it: against the
# installed plugin's runner contract, found with find_package.
#   cmake -S . -B build -DSlamsqueezeRunner_DIR="$(slamsqueeze native --cmake-dir)" && make -C build
cmake_minimum_required(VERSION 3.16)
project(slamsqueeze_trivial_system CXX)
if(NOT CMAKE_BUILD_TYPE)
  set(CMAKE_BUILD_TYPE Release)
endif()
find_package(SlamsqueezeRunner REQUIRED)
add_executable(trivial_system trivial_system.cpp)
target_link_libraries(trivial_system PRIVATE slamsqueeze::runner)
