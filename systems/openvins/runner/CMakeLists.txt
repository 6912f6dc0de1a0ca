# The OpenVINS runner: our openvins_runner.cpp on the slamsqueeze C++ runner
# contract, linked against an installed libov_msckf_lib (GPL-3.0).
# `slamsqueeze build openvins` configures it with
#   -DSLAMSQUEEZE_LIBRARY_PREFIX=<openvins install> -DSLAMSQUEEZE_NATIVE_DIR=<repo>/native
cmake_minimum_required(VERSION 3.16)
project(slamsqueeze_openvins_runner CXX)

set(SLAMSQUEEZE_LIBRARY_PREFIX "" CACHE PATH "OpenVINS's install prefix (lib/libov_msckf_lib.so, include/open_vins/)")
set(SLAMSQUEEZE_NATIVE_DIR "${CMAKE_CURRENT_SOURCE_DIR}/../../../native" CACHE PATH "folder of slamsqueeze_runner.hpp")
if(NOT CMAKE_BUILD_TYPE)
  set(CMAKE_BUILD_TYPE Release)
endif()

find_library(OV_MSCKF_LIB ov_msckf_lib PATHS "${SLAMSQUEEZE_LIBRARY_PREFIX}/lib" NO_DEFAULT_PATH REQUIRED)
find_path(OV_INCLUDE core/VioManager.h PATHS "${SLAMSQUEEZE_LIBRARY_PREFIX}/include/open_vins" NO_DEFAULT_PATH REQUIRED)
find_path(SS_RUNNER_INCLUDE slamsqueeze_runner.hpp PATHS "${SLAMSQUEEZE_NATIVE_DIR}" NO_DEFAULT_PATH REQUIRED)
find_package(Eigen3 REQUIRED)
find_package(OpenCV REQUIRED)  # all of it: OpenVINS's inline camera models call cv::fisheye (calib3d)
find_package(Boost REQUIRED COMPONENTS system filesystem thread date_time)
find_package(nlohmann_json 3 REQUIRED)

add_executable(slamsqueeze_openvins_runner openvins_runner.cpp)
get_filename_component(OV_LIB_DIR "${OV_MSCKF_LIB}" DIRECTORY)
set_target_properties(slamsqueeze_openvins_runner PROPERTIES CXX_STANDARD 17 CXX_STANDARD_REQUIRED ON
                      BUILD_RPATH "${OV_LIB_DIR}" INSTALL_RPATH "${OV_LIB_DIR}")
# -ffp-contract=off: the deadline iterator's times must match the Python runner's bit for bit
target_compile_options(slamsqueeze_openvins_runner PRIVATE -ffp-contract=off -Wall)
target_compile_definitions(slamsqueeze_openvins_runner PRIVATE ROS_AVAILABLE=0)
target_include_directories(slamsqueeze_openvins_runner PRIVATE "${OV_INCLUDE}" "${SS_RUNNER_INCLUDE}" ${OpenCV_INCLUDE_DIRS})
target_link_libraries(slamsqueeze_openvins_runner PRIVATE "${OV_MSCKF_LIB}" Eigen3::Eigen ${OpenCV_LIBS} Boost::system
                      Boost::filesystem Boost::thread Boost::date_time nlohmann_json::nlohmann_json)
