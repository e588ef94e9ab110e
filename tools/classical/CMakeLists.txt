# Reference tool only (not part of the hybridpf product build).
#   cmake -S tools/classical -B target/classical && cmake --build target/classical
cmake_minimum_required(VERSION 3.16)
# C is enabled only because VTK's CMake package (pulled in by PCLConfig) looks for MPI_C.
project(classical_smooth LANGUAGES C CXX)

set(CMAKE_CXX_STANDARD 17)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
if(NOT CMAKE_BUILD_TYPE AND NOT CMAKE_CONFIGURATION_TYPES)
  set(CMAKE_BUILD_TYPE Release CACHE STRING "Build type" FORCE)
endif()

find_package(CGAL REQUIRED)
find_package(Eigen3 3.1.0 QUIET)  # sets EIGEN3_FOUND / EIGEN3_INCLUDE_DIR
include(CGAL_Eigen3_support)
if(NOT TARGET CGAL::Eigen3_support)
  message(FATAL_ERROR "CGAL's jet fitting needs Eigen 3 (apt-get install libeigen3-dev)")
endif()

find_package(TBB QUIET)
include(CGAL_TBB_support)

find_package(PCL 1.10 REQUIRED COMPONENTS common search kdtree surface)

add_executable(classical_smooth classical_smooth.cpp)
target_include_directories(classical_smooth SYSTEM PRIVATE ${PCL_INCLUDE_DIRS})
target_compile_definitions(classical_smooth PRIVATE ${PCL_DEFINITIONS})
target_link_libraries(classical_smooth PRIVATE CGAL::CGAL CGAL::Eigen3_support ${PCL_LIBRARIES})
if(TARGET CGAL::TBB_support)
  target_link_libraries(classical_smooth PRIVATE CGAL::TBB_support)
  message(STATUS "classical_smooth: CGAL methods run in parallel with TBB")
else()
  message(STATUS "classical_smooth: TBB not found, CGAL methods run sequentially")
endif()
