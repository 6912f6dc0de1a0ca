# The OKVIS2 runner: okvis2_runner.cpp on native/slamsqueeze_runner.hpp, linked
# against the OKVIS2 that `slamsqueeze build okvis2` installed
# (CMAKE_PREFIX_PATH=<cache>/build/okvis2-<key>/install; the build passes it).
cmake_minimum_required(VERSION 3.16)
project(okvis2_runner CXX)
set(CMAKE_CXX_STANDARD 17)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
if(NOT CMAKE_BUILD_TYPE)
  set(CMAKE_BUILD_TYPE Release)
endif()
if(NOT SLAMSQUEEZE_NATIVE_DIR)
  get_filename_component(SLAMSQUEEZE_NATIVE_DIR "${CMAKE_CURRENT_SOURCE_DIR}/../../../native" ABSOLUTE)
endif()

# okvisConfig.cmake asks for Glog, which OKVIS2 finds with its own FindGlog.cmake (not installed)
if(SLAMSQUEEZE_LIBRARY_SOURCE AND EXISTS "${SLAMSQUEEZE_LIBRARY_SOURCE}/cmake")
  list(APPEND CMAKE_MODULE_PATH "${SLAMSQUEEZE_LIBRARY_SOURCE}/cmake")
endif()
# okvisConfig.cmake links DBoW2::DBoW2 and opengv but imports neither: DBoW2's installed config
# only sets variables, and opengv is not a dependency it asks for. Import both targets first.
find_package(opengv REQUIRED CONFIG)
if(NOT TARGET DBoW2::DBoW2)
  find_file(SLAMSQUEEZE_DBOW2_TARGETS DBoW2Targets.cmake PATHS ${CMAKE_PREFIX_PATH} PATH_SUFFIXES lib/cmake/DBoW2
            NO_DEFAULT_PATH REQUIRED)
  include(${SLAMSQUEEZE_DBOW2_TARGETS})
endif()
# okvisTargets links Boost::filesystem, which its find_dependency(Boost) (no components) does not import
find_package(Boost REQUIRED COMPONENTS filesystem system)
find_package(okvis REQUIRED)
find_package(OpenCV REQUIRED COMPONENTS core imgcodecs)
find_package(nlohmann_json 3 REQUIRED)

add_executable(okvis2_runner okvis2_runner.cpp)
target_include_directories(okvis2_runner PRIVATE ${SLAMSQUEEZE_NATIVE_DIR})
# -ffp-contract=off: the deadline iterator's arrival arithmetic stays bit-identical to Python's
target_compile_options(okvis2_runner PRIVATE -ffp-contract=off -Wall -Wno-deprecated-declarations)
# OKVIS_LIBRARIES names targets (okvis::Ceres, ...) that okvisTargets.cmake does not define; link the real ones
target_link_libraries(okvis2_runner PRIVATE okvis::okvis_multisensor_processing okvis::okvis_frontend okvis::okvis_ceres
                      okvis::okvis_common okvis::okvis_cv okvis::okvis_time okvis::okvis_timing okvis::okvis_kinematics
                      okvis::okvis_util ${OpenCV_LIBS} nlohmann_json::nlohmann_json)
# the installed OKVIS2 libraries are found at run time without LD_LIBRARY_PATH
set_target_properties(okvis2_runner PROPERTIES BUILD_RPATH "${SLAMSQUEEZE_LIBRARY_PREFIX}/lib"
                      INSTALL_RPATH "${SLAMSQUEEZE_LIBRARY_PREFIX}/lib")
