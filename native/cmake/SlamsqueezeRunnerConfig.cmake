# find_package(SlamsqueezeRunner) for a C++ SLAM system on the slamsqueeze runner contract.
#
#   cmake -S . -B build -DSlamsqueezeRunner_DIR="$(slamsqueeze native --cmake-dir)"
#
#   find_package(SlamsqueezeRunner REQUIRED)
#   target_link_libraries(my_runner PRIVATE slamsqueeze::runner)
#
# The contract is header-only (slamsqueeze_runner.hpp, deadline_iterator.hpp);
# this folder sits beside the headers in a checkout and in the installed wheel,
# so the headers are always the plugin's own. The target carries C++17 and
# -ffp-contract=off: the deadline iterator's arrival times must match the
# Python runner's bit for bit.
get_filename_component(SLAMSQUEEZE_RUNNER_INCLUDE_DIR "${CMAKE_CURRENT_LIST_DIR}/.." ABSOLUTE)
include(CMakeFindDependencyMacro)
find_dependency(nlohmann_json 3)  # Debian/Ubuntu: nlohmann-json3-dev
if(NOT TARGET slamsqueeze::runner)
  add_library(slamsqueeze::runner INTERFACE IMPORTED)
  set_target_properties(slamsqueeze::runner PROPERTIES
    INTERFACE_INCLUDE_DIRECTORIES "${SLAMSQUEEZE_RUNNER_INCLUDE_DIR}"
    INTERFACE_LINK_LIBRARIES nlohmann_json::nlohmann_json
    INTERFACE_COMPILE_FEATURES cxx_std_17
    INTERFACE_COMPILE_OPTIONS "-ffp-contract=off")
endif()
set(SlamsqueezeRunner_FOUND TRUE)
