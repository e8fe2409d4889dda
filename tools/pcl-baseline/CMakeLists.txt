# PCL's region growing on jumble's recorded frames (see README.md). Not part of the Rust build.
cmake_minimum_required(VERSION 3.16)
# C as well: Debian's PCLConfig loads VTK (for pcl_io), whose MPI target needs MPI::MPI_C.
project(jumble_pcl_baseline C CXX)

set(CMAKE_CXX_STANDARD 17)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
if(NOT CMAKE_BUILD_TYPE)
  set(CMAKE_BUILD_TYPE Release)
endif()

find_package(PCL 1.10 REQUIRED COMPONENTS common io features filters search segmentation)

add_executable(region_growing region_growing.cpp)
target_include_directories(region_growing PRIVATE ${PCL_INCLUDE_DIRS})
target_compile_definitions(region_growing PRIVATE ${PCL_DEFINITIONS})
target_link_libraries(region_growing PRIVATE ${PCL_LIBRARIES})
