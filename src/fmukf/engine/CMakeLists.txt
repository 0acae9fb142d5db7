# fmukf's compiled core as one shared library (built by fmukf.engine.build).
cmake_minimum_required(VERSION 3.10)
project(fmukf_engine C)
find_package(Threads)
include(${CMAKE_CURRENT_SOURCE_DIR}/sources.cmake)
add_library(fmukf_engine SHARED ${FMUKF_ENGINE_SOURCES})
set_target_properties(fmukf_engine PROPERTIES C_VISIBILITY_PRESET hidden)
if(MSVC)
  target_compile_options(fmukf_engine PRIVATE /O2 /fp:precise)
else()
  # no fused multiply-adds: the results must round as the Python reference does
  target_compile_options(fmukf_engine PRIVATE -O2 -ffp-contract=off)
  target_link_libraries(fmukf_engine m ${CMAKE_THREAD_LIBS_INIT})
endif()
